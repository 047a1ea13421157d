"""Speed fields, the static controller and the SDS controller."""

from sdsnet.control.controllers import Controller, SDSController, StaticController
from sdsnet.control.speed_field import ProportionalField, SpeedField

__all__ = ["Controller", "SDSController", "StaticController", "SpeedField", "ProportionalField"]
