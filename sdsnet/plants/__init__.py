"""Batched control-affine plants."""

from sdsnet.plants.arm import TwoLinkArm
from sdsnet.plants.base import ControlAffinePlant, as_dtype
from sdsnet.plants.bioreactor import Bioreactor
from sdsnet.plants.linear import LinearPlant
from sdsnet.plants.mechanical import MechanicalPlant
from sdsnet.plants.rotation2d import Rotation2D

__all__ = ["ControlAffinePlant", "MechanicalPlant", "Bioreactor", "LinearPlant", "TwoLinkArm", "Rotation2D", "as_dtype"]
