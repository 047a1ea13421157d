"""The simulation half of one online-learning control interval, as one function of tensors.

``OnlineLearner.run_episode`` (``sdsnet.run.learning``) calls ``learning_interval`` once per control
instant and learns from what it returns; with ``sim.compile`` it runs as one compiled kernel (the
same policy as the rollout's, ``sdsnet.sim.compiled``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from sdsnet.control.controllers import Controller
from sdsnet.plants.base import ControlAffinePlant, all_columns


def learning_interval(
    plant: ControlAffinePlant,
    controller: Controller,
    q: Tensor,
    q_star: Tensor,
    active: Tensor,
    held: Tensor | None,
    noise: Tensor,
    exploration: float,
    dt: float,
    n_sub: int,
    integrator: str,
    control_dt: float,
    layout: Callable[[Tensor], Tensor] | None = None,
    plant_step: Callable[..., tuple[Tensor, Tensor, Tensor, Tensor]] | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Act (SDS, or the ``held`` babbling action), add exploration noise, clip, integrate one interval.

    ``q, q_star: (B, n)``, ``active: (B,)`` bool (elements still in the domain), ``held: (B, m)`` or
    ``None``, ``noise: (B, m)`` standard normal (scaled by ``exploration``). Returns ``(u, q_next,
    ok, response)``: the applied action ``(B, m)`` (0 for inactive elements), the state after the
    interval ``(B, n)``, ``ok: (B,)`` the elements whose pair is valid (active, finite action, still in
    the domain) and the measured response ``(q_next − q)/Δt_c: (B, n)``. ``layout`` (optional) is
    applied to the returned ``(B, k)`` tensors (the compiled path keeps them column-major).
    ``plant_step`` (optional) replaces ``plant_interval`` for the plant's half, given ``u`` in ``layout``:
    the online loop passes a compiled ``plant_interval`` for a growing network, whose act stays eager
    (a compiled act would be rebuilt after every growth).
    """
    u = held if held is not None else controller.act(q, q_star, active=active)
    if plant_step is None:
        return plant_interval(plant, q, u, active, noise, exploration, dt, n_sub, integrator, control_dt, layout)
    u = u if layout is None else layout(u)
    return plant_step(plant, q, u, active, noise, exploration, dt, n_sub, integrator, control_dt, layout)


def plant_interval(
    plant: ControlAffinePlant,
    q: Tensor,
    u: Tensor,
    active: Tensor,
    noise: Tensor,
    exploration: float,
    dt: float,
    n_sub: int,
    integrator: str,
    control_dt: float,
    layout: Callable[[Tensor], Tensor] | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The plant's half of ``learning_interval`` for a given action ``u: (B, m)`` (same returns)."""
    u = plant.clip(u + exploration * noise)
    u = torch.where(active.unsqueeze(-1), u, torch.zeros_like(u))
    q_next = plant.advance(q, u, dt, n_sub, integrator)
    ok = active & plant.in_domain(q_next) & all_columns(torch.isfinite(u))
    response = (q_next - q) / control_dt
    if layout is not None:
        u, q_next, response = layout(u), layout(q_next), layout(response)
    return u, q_next, ok, response
