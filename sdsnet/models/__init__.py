"""Inverse-dynamics models ``p(q, q̇) -> u``: the analytic inverses and the networks learnt online."""

from sdsnet.models.analytic import AnalyticInverse
from sdsnet.models.base import InverseModel, LearnedInverse, MixedInverse
from sdsnet.models.cmac import CMACInverse
from sdsnet.models.informed import InformedInverse
from sdsnet.models.llm import LLMInverse
from sdsnet.models.lwpr import LWPRInverse
from sdsnet.models.matrix import MatrixInverse
from sdsnet.models.mlp import MLPInverse
from sdsnet.models.pda import PDAMap
from sdsnet.models.rbf import RBFInverse

__all__ = [
    "InverseModel",
    "LearnedInverse",
    "MixedInverse",
    "AnalyticInverse",
    "InformedInverse",
    "MatrixInverse",
    "RBFInverse",
    "CMACInverse",
    "LLMInverse",
    "LWPRInverse",
    "MLPInverse",
    "PDAMap",
]
