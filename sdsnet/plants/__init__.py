"""Batched control-affine plants."""

from sdsnet.plants.base import ControlAffinePlant
from sdsnet.plants.bioreactor import Bioreactor
from sdsnet.plants.linear import LinearPlant

__all__ = ["ControlAffinePlant", "Bioreactor", "LinearPlant"]
