"""The batched closed-loop rollout and its metrics (the integrators are the leaf module ``sdsnet.integrators``)."""

from sdsnet.sim.rollout import Protocol, RolloutResult, rollout

__all__ = ["Protocol", "RolloutResult", "rollout"]
