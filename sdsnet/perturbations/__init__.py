"""Perturbations: how the true plant differs from the model the controller uses."""

from sdsnet.perturbations.drift import DriftPerturbation
from sdsnet.perturbations.mismatch import NoPerturbation, ParameterMismatch, Perturbation

__all__ = ["Perturbation", "NoPerturbation", "ParameterMismatch", "DriftPerturbation"]
