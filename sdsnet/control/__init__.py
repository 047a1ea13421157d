"""Speed fields, the static and SDS controllers, and the controllers SDS is compared with."""

from sdsnet.control.baselines import DisturbanceObserver, FeedbackErrorLearning, PIController, TimeDelayControl
from sdsnet.control.controllers import Controller, SDSController, StaticController
from sdsnet.control.noisy import NoisySDS
from sdsnet.control.second_order import SecondOrderField
from sdsnet.control.speed_field import ProportionalField, SpeedField

__all__ = [
    "Controller",
    "SDSController",
    "StaticController",
    "NoisySDS",
    "SpeedField",
    "ProportionalField",
    "SecondOrderField",
    "PIController",
    "DisturbanceObserver",
    "TimeDelayControl",
    "FeedbackErrorLearning",
]
