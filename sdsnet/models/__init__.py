"""Inverse-dynamics models ``p(q, q̇) -> u``."""

from sdsnet.models.analytic import AnalyticInverse
from sdsnet.models.base import InverseModel, MixedInverse

__all__ = ["InverseModel", "MixedInverse", "AnalyticInverse"]
