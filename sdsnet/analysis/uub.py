"""The ultimate bound of Theorem 3.1 (SPEC §0.3) from a recorded SDS run, against the measured error.

SPEC §0.3's error equation: with ``u = p(q, v) + w`` and ``ẇ = Λ (p(q, v) − p(q, q̇))`` the speed-field
tracking error ``z = q̇ − v(q, t)`` obeys

    ż = −Λ D(q) z + r,   r = d/dt[b̂(q) + Â(q) p(q, v(q, t))] + (dÂ/dt) w − d/dt v(q, t)

(``b̂, Â`` the true plant, ``D = Â ∂p/∂q̇`` the perturbation factor; the ``d/dt v`` of SPEC's fixed
field is ``Dv(q)·q̇``, here the set-point moves, so ``∂v/∂t`` joins it), and ``V = zᵀz`` gives

    limsup ‖z‖ ≤ 2 sup ‖r‖ / (Λ Δ),   Δ = inf λ_min(D + Dᵀ) > 0.

``r`` is the rate of change of ``z`` with ``w`` held: ``r = ∂z/∂q · q̇ + ∂z/∂q* · q̇*`` of
``z(q, q*, w) = f_true(q, p(q, v(q, q*)) + w) − v(q, q*)``, so it is computed from the recorded
state, set-point and ``w`` alone (central differences along ``(q̇, q̇*)``, float64), never from
``ż`` — the term ``−Λ D z`` is what the theorem keeps apart. For a model affine in ``q̇`` (every
model here: analytic, matrix, RBF and PDA read-outs with ``input: affine``) ``p(q, v) − p(q, q̇) =
−P(q) z`` holds exactly; for a generic model ``D`` is taken at ``(q, v)``.

The sampled controller (zero-order hold over ``control_dt``) is evaluated at every integration step
of the recorded run and at the end of each interval with the held control (its left limit), so the
suprema are over the continuous-time trajectory at the resolution ``dt``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.analysis.sp import sp_lambda_min
from sdsnet.control.controllers import SDSController
from sdsnet.control.speed_field import SpeedField
from sdsnet.models.base import InverseModel
from sdsnet.plants.base import ControlAffinePlant

Reference = Callable[[Tensor], tuple[Tensor, Tensor]]  # t (...,) -> q*(t), q̇*(t): (..., n) each
FD_STEP = 1e-6  # the central differences' displacement of the state (× max(1, |q|)), float64


def ellipse(center: Sequence[float], amplitude: Sequence[float], omega: float) -> Reference:
    """The moving set-point ``q*(t) = c + a ⊙ (sin ωt, cos ωt)`` of a two-state plant and its velocity."""
    c = torch.as_tensor(list(center), dtype=torch.float64)
    a = torch.as_tensor(list(amplitude), dtype=torch.float64)

    def reference(t: Tensor) -> tuple[Tensor, Tensor]:
        s, co = torch.sin(omega * t), torch.cos(omega * t)
        cc, aa = c.to(t.device, t.dtype), a.to(t.device, t.dtype)
        return cc + aa * torch.stack((s, co), dim=-1), aa * omega * torch.stack((co, -s), dim=-1)

    return reference


class StartedSDS(SDSController):
    """SDS (SPEC §2.2) whose episodes start with a given compensatory signal ``w0: (B, m)`` instead of 0.

    With ``w0 = p_true(q0, v(q0)) − p(q0, v(q0))`` the first control is the true inverse's and the
    run starts with ``z(0) = 0`` (``start_compensation``): no start transient, whose excursion would
    leave the region where the model is analysed. Everything else is ``SDSController``'s.
    """

    def __init__(self, *args: object, w0: Tensor, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.w0 = w0.detach().clone()

    def reset(self, q0: Tensor) -> None:
        super().reset(q0)
        if self.w0.shape != self.w.shape:
            raise ValueError(f"StartedSDS: w0 has shape {tuple(self.w0.shape)}, the episodes {tuple(self.w.shape)}")
        self.w = self.w0.to(q0.device, q0.dtype).clone()


def start_compensation(
    plant: ControlAffinePlant, model: InverseModel, field: SpeedField, q0: Tensor, q_star0: Tensor
) -> Tensor:
    """``w0 = p_true(q0, v) − p(q0, v)`` with ``v = v(q0, q*0)``: the ``w`` that makes ``z(0) = 0``, ``(B, m)``."""
    with torch.no_grad():
        v = field(q0, q_star0)
        return plant.inverse(q0, v) - model(q0, v)


@dataclass
class Resampled:
    """A recorded run at every integration step: ``t: (K, S)``, ``q: (K, S, B, n)`` with ``u, w: (K, B, m)``
    held over interval k (``S = control_dt / dt + 1``: the interval's steps and its end, the left limit)."""

    t: Tensor
    q: Tensor
    u: Tensor
    w: Tensor
    q_star: Tensor  # (K, B, n): the set-point the controller was given at each control instant


def resample(
    plant: ControlAffinePlant,
    model: InverseModel,
    field: SpeedField,
    q: Tensor,
    u: Tensor,
    q_star: Tensor,
    control_dt: float,
    dt: float,
    integrator: str = "euler",
) -> Resampled:
    """The run ``q: (K+1, B, n)`` (control instants), ``u, q_star: (K, ·, ·)`` re-integrated at ``dt``
    from each recorded instant with its held control (the rollout's own steps), and ``w = u − p(q, v)``
    at each instant (the controller's compensatory signal, no actuator box)."""
    k, b, n = q_star.shape
    steps = round(control_dt / dt)
    x, hold = q[:k].reshape(-1, n), u.reshape(-1, u.shape[-1])
    states = [x]
    with torch.no_grad():
        for _ in range(steps):
            x = plant.advance(x, hold, dt, 1, integrator)
            states.append(x)
        qk, sk = q[:k].reshape(-1, n), q_star.reshape(-1, n)
        w = (hold - model(qk, field(qk, sk))).reshape(k, b, -1)
    t0 = torch.arange(k, dtype=q.dtype, device=q.device) * control_dt
    t = t0.unsqueeze(1) + torch.arange(steps + 1, dtype=q.dtype, device=q.device) * dt
    return Resampled(t=t, q=torch.stack(states).reshape(steps + 1, k, b, n).transpose(0, 1), u=u, w=w, q_star=q_star)


def perturbation_term(
    plant: ControlAffinePlant,
    model: InverseModel,
    field: SpeedField,
    q: Tensor,
    q_star: Tensor,
    q_star_dot: Tensor,
    w: Tensor,
    qdot: Tensor,
) -> Tensor:
    """SPEC §0.3's ``r = d/dt[b̂ + Â p(q, v)] + (dÂ/dt) w − dv/dt`` at ``N`` states: ``(N, n)``.

    ``q, q_star, q_star_dot, qdot: (N, n)`` (``qdot`` the true velocity), ``w: (N, m)``; the total time
    derivative of ``z(q, q*, w) = f_true(q, p(q, v(q, q*)) + w) − v(q, q*)`` at fixed ``w`` along
    ``(q̇, q̇*)``, by central differences with a state displacement of ``FD_STEP``."""

    def z(x: Tensor, xs: Tensor) -> Tensor:
        v = field(x, xs)
        return plant.f(x, model(x, v) + w) - v

    speed = torch.maximum(qdot.abs().amax(-1, keepdim=True), q_star_dot.abs().amax(-1, keepdim=True))
    delta = FD_STEP * torch.clamp(q.abs().amax(-1, keepdim=True), min=1.0)
    h = delta / torch.maximum(speed, delta)  # seconds; a state at rest gets r = 0 exactly
    with torch.no_grad():
        return (z(q + h * qdot, q_star + h * q_star_dot) - z(q - h * qdot, q_star - h * q_star_dot)) / (2 * h)


@dataclass
class BoundRows:
    """One recorded case, one entry per gain: ``delta`` (Δ over the states the run visits, up to where it
    diverged), ``sup_r`` (over the whole run), ``bound = 2 sup_r / (Λ Δ)`` (``None`` unless Δ > 0),
    ``measured`` (sup ‖z‖ over the last ``tail_s``); ``sup_r``, ``bound`` and ``measured`` are ``None``
    for a run that diverged (``stable`` false)."""

    gains: list[float]
    lambda_dt: list[float]
    stable: list[bool]
    delta: list[float | None]
    sup_r: list[float | None]
    bound: list[float | None]
    measured: list[float | None]

    def holds(self) -> list[bool | None]:
        """``measured <= bound`` where the bound applies (a stable, sign-proper run), else ``None``."""
        return [None if b is None or m is None else bool(m <= b) for b, m in zip(self.bound, self.measured)]


def ultimate_bound(
    plant: ControlAffinePlant,
    model: InverseModel,
    field: SpeedField,
    reference: Reference,
    run: Resampled,
    gains: Sequence[float],
    control_dt: float,
    tail_s: float,
    diverged: Sequence[bool],
    chunk: int = 32768,
) -> BoundRows:
    """Theorem 3.1's bound and the measured ultimate error of each episode (one per gain) of ``run``.

    ``measured`` is ``sup ‖z(t)‖``, ``z = f_true(q, u) − v(q, q*(t))``, over the last ``tail_s`` seconds
    and ``sup_r`` ``sup ‖r(t)‖`` over the run, both at every resampled step; ``delta`` is
    ``min λ_min(D + Dᵀ)`` (``D`` at ``(q, v)``) over the states the controller measured (every control
    instant of the run). ``q*(t)`` and ``q̇*(t)`` are the smooth ``reference`` (the controller saw it at
    its instants). A diverged episode (or one whose numbers are not finite) gets ``None``.
    """
    k, s, b, n = run.q.shape
    q = run.q.reshape(-1, n)
    qs, qsd = reference(run.t)  # (K, S, n)
    qs = qs.unsqueeze(2).expand(k, s, b, n).reshape(-1, n)
    qsd = qsd.unsqueeze(2).expand(k, s, b, n).reshape(-1, n)
    u = run.u.unsqueeze(1).expand(k, s, b, -1).reshape(q.shape[0], -1)
    w = run.w.unsqueeze(1).expand(k, s, b, -1).reshape(q.shape[0], -1)
    z_norm, r_norm, lam = [], [], []
    for i in range(0, q.shape[0], chunk):
        sl = slice(i, i + chunk)
        with torch.no_grad():
            qdot = plant.f(q[sl], u[sl])
            v = field(q[sl], qs[sl])
        z_norm.append((qdot - v).norm(dim=-1))
        r_norm.append(perturbation_term(plant, model, field, q[sl], qs[sl], qsd[sl], w[sl], qdot).norm(dim=-1))
    zn = torch.cat(z_norm).reshape(k, s, b)
    rn = torch.cat(r_norm).reshape(k, s, b)
    qk, sk = run.q[:, 0].reshape(-1, n), run.q_star.reshape(-1, n)  # D at the states the controller measured
    for i in range(0, qk.shape[0], chunk):
        with torch.no_grad():
            v = field(qk[i : i + chunk], sk[i : i + chunk])
        lam.append(sp_lambda_min(model, plant, qk[i : i + chunk], v))
    lm = torch.cat(lam).reshape(k, b)
    tail = run.t >= k * control_dt - tail_s - 1e-9
    out = BoundRows([float(g) for g in gains], [float(g) * control_dt for g in gains], [], [], [], [], [])
    for j, gain in enumerate(out.gains):
        delta, sup_r, measured = float(lm[..., j].min()), float(rn[..., j].max()), float(zn[..., j][tail].max())
        stable = not bool(diverged[j]) and all(math.isfinite(x) for x in (delta, sup_r, measured))
        out.stable.append(stable)
        out.delta.append(delta if math.isfinite(delta) else None)  # a diverged run froze at its last valid state
        out.sup_r.append(sup_r if stable else None)
        out.measured.append(measured if stable else None)
        out.bound.append(2.0 * sup_r / (gain * delta) if stable and delta > 0 else None)
    return out


def sign_proper_centre(
    model: InverseModel,
    plant: ControlAffinePlant,
    low: Sequence[float],
    high: Sequence[float],
    amplitude: Sequence[float],
    points: int = 11,
    angles: int = 32,
) -> tuple[list[float], float]:
    """Where to put an ellipse of semi-axes ``amplitude`` inside the box ``[low, high]`` so that the model
    is most sign-proper along it: the centre (on a ``points`` × ``points`` grid of the centres that keep
    the ellipse in the box) whose smallest ``λ_min(D + Dᵀ)`` on ``angles`` points of the ellipse
    (``D`` at ``q̇ = 0``) is largest. Returns ``(centre, that λ_min)``; ``ValueError`` if the ellipse
    does not fit in the box."""
    lo = torch.as_tensor(list(low), dtype=plant.dtype) + torch.as_tensor(list(amplitude), dtype=plant.dtype)
    hi = torch.as_tensor(list(high), dtype=plant.dtype) - torch.as_tensor(list(amplitude), dtype=plant.dtype)
    if not bool((lo <= hi).all()):
        box = f"{list(low)} .. {list(high)}"
        raise ValueError(f"an ellipse of semi-axes {list(amplitude)} does not fit in the box {box}")
    axes = [torch.linspace(float(a), float(b), points, dtype=plant.dtype) for a, b in zip(lo, hi)]
    centres = torch.cartesian_prod(*axes).reshape(-1, 2)
    phase = torch.arange(angles, dtype=plant.dtype) * (2 * math.pi / angles)
    ring = torch.as_tensor(list(amplitude), dtype=plant.dtype) * torch.stack((torch.sin(phase), torch.cos(phase)), -1)
    states = (centres.unsqueeze(1) + ring.unsqueeze(0)).reshape(-1, 2).to(plant.device)
    lam = sp_lambda_min(model, plant, states, torch.zeros_like(states)).reshape(centres.shape[0], angles).amin(-1)
    best = int(lam.argmax())
    return [float(x) for x in centres[best]], float(lam[best])
