"""Integrators, the batched closed-loop rollout and its metrics."""

from sdsnet.sim.integrators import INTEGRATORS, euler_step, get_integrator, integrate, rk4_step, substeps

__all__ = ["INTEGRATORS", "euler_step", "rk4_step", "get_integrator", "integrate", "substeps"]
from sdsnet.sim.rollout import Protocol, RolloutResult, rollout  # noqa: E402

__all__ += ["Protocol", "RolloutResult", "rollout"]
