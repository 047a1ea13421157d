"""Fixed-step integrators for ``q̇ = f(q, u)`` under a zero-order-hold control.

A leaf module (it imports nothing from sdsnet): plants use it for their generic ``advance``, the
rollout for its step function.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from torch import Tensor

VectorField = Callable[[Tensor, Tensor], Tensor]


def euler_step(f: VectorField, q: Tensor, u: Tensor, dt: float) -> Tensor:
    """One explicit Euler step (the paper's integrator): ``q + dt f(q, u)``. Shapes ``(B, n)``."""
    return q + dt * f(q, u)


def rk4_step(f: VectorField, q: Tensor, u: Tensor, dt: float) -> Tensor:
    """One classical Runge–Kutta step with ``u`` held constant over the step. Shapes ``(B, n)``."""
    k1 = f(q, u)
    k2 = f(q + 0.5 * dt * k1, u)
    k3 = f(q + 0.5 * dt * k2, u)
    k4 = f(q + dt * k3, u)
    return q + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


INTEGRATORS: dict[str, Callable[[VectorField, Tensor, Tensor, float], Tensor]] = {
    "euler": euler_step,
    "rk4": rk4_step,
}


def get_integrator(name: str) -> Callable[[VectorField, Tensor, Tensor, float], Tensor]:
    """The step function called ``name``; ``ValueError`` naming the allowed ones otherwise."""
    if name not in INTEGRATORS:
        raise ValueError(f"sim.integrator={name!r} is not known; allowed: {sorted(INTEGRATORS)}")
    return INTEGRATORS[name]


def substeps(dt: float, control_dt: float) -> int:
    """Number of integration steps per control interval; validates ``dt`` and ``control_dt``."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"sim.dt={dt} must be a finite number > 0")
    if not (math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"sim.control_dt={control_dt} must be a finite number > 0")
    ratio = control_dt / dt
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"sim.control_dt={control_dt} must be an integer multiple (>= 1) of sim.dt={dt}; the ratio is {ratio}"
        )
    return k


def integrate(f: VectorField, q: Tensor, u: Tensor, dt: float, steps: int, method: str = "euler") -> Tensor:
    """``steps`` fixed steps of ``method`` from ``q: (B, n)`` with ``u: (B, m)`` held."""
    step = get_integrator(method)
    for _ in range(steps):
        q = step(f, q, u, dt)
    return q
