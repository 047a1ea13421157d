"""The gain study (SPEC §0.3, §2.2): ultimate tracking error ∝ 1/Λ for a sign-proper perturbation,
the discrete-time limit Λ·Δt_c where that breaks, and an invertive perturbation that diverges."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.analysis.sp import sp_eigenvalues
from sdsnet.control.controllers import SDSController
from sdsnet.control.speed_field import ProportionalField
from sdsnet.models.matrix import MatrixInverse
from sdsnet.plants.linear import LinearPlant
from sdsnet.sim.rollout import Protocol, rollout


def perturbation_matrix(rotation_deg: float, scale: Sequence[float] | float = 1.0) -> Tensor:
    """``D = R(θ) diag(scale)`` (2×2): a rotation by ``rotation_deg`` degrees after an axis scaling.

    ``D + Dᵀ`` is positive definite (sign-proper) for small rotations and indefinite or negative
    definite beyond 90° (invertive).
    """
    th = math.radians(float(rotation_deg))
    s = torch.as_tensor(scale, dtype=torch.float64).expand(2)
    if not bool((s > 0).all()):
        raise ValueError(f"scale={s.tolist()} must be > 0")
    rot = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
    return rot @ torch.diag(s)


def circle_protocol(
    batch: int, duration_s: float, control_dt: float, amplitude: float, omega: float, dt: float | None = None
) -> Protocol:
    """A moving set-point ``q*(t) = a (sin ωt, cos ωt)``, one phase per control interval; start on it."""
    steps = round(duration_s / control_dt)
    t = torch.arange(steps, dtype=torch.float64) * control_dt
    sp = torch.stack((amplitude * torch.sin(omega * t), amplitude * torch.cos(omega * t)), dim=-1)
    sp = sp.unsqueeze(1).expand(-1, batch, -1).contiguous()
    return Protocol(
        q0=sp[0].clone(),
        setpoints=sp,
        phase_s=control_dt,
        dt=dt or control_dt,
        control_dt=control_dt,
        integrator="euler",
    )


def fit_loglog(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """Least-squares line ``log y = slope · log x + intercept``: ``(slope, intercept)``."""
    lx = torch.log(torch.as_tensor(x, dtype=torch.float64))
    ly = torch.log(torch.as_tensor(y, dtype=torch.float64))
    if lx.numel() < 2:
        raise ValueError(f"fit_loglog: needs at least 2 points, got {lx.numel()}")
    xm, ym = lx.mean(), ly.mean()
    slope = float(((lx - xm) * (ly - ym)).sum() / (lx - xm).square().sum())
    return slope, float(ym - slope * xm)


@dataclass
class GainStudy:
    """Result of ``gain_study``: one row per gain (``error`` is None where the run diverged)."""

    gains: list[float]
    lambda_dt: list[float]
    error: list[float | None]
    diverged: list[bool]
    slope: float
    intercept: float
    fit_gains: list[float]
    break_lambda_dt: float | None
    diverged_from_lambda_dt: float | None
    sp_lambda_min: float

    def summary(self) -> dict:
        """JSON-ready: per-gain rows, the fitted slope and where the discrete-time loop breaks."""
        return {
            "gain_slope": round(self.slope, 6),
            "gain_intercept": round(self.intercept, 6),
            "fit_gains": self.fit_gains,
            "break_lambda_dt": self.break_lambda_dt,
            "diverged_from_lambda_dt": self.diverged_from_lambda_dt,
            "sp_lambda_min": round(self.sp_lambda_min, 6),
            "rows": [
                {
                    "gain": g,
                    "lambda_dt": round(k, 6),
                    "ultimate_error": None if e is None else round(e, 9),
                    "diverged": d,
                }
                for g, k, e, d in zip(self.gains, self.lambda_dt, self.error, self.diverged)
            ],
        }


def gain_study(
    plant: LinearPlant,
    d: Tensor,
    gains: Sequence[float],
    control_dt: float = 0.01,
    duration_s: float = 8.0,
    amplitude: float = 1.0,
    omega: float = 1.0,
    field_gain: float = 1.0,
    fit_max_lambda_dt: float = 0.35,
    fit_min_gain: float = 4.0,
) -> GainStudy:
    """SDS on ``plant`` with a model whose perturbation factor is ``d``, one batch element per gain,
    following a moving set-point (``circle_protocol``).

    The *ultimate tracking error* of each gain is ``max ‖z‖`` over the last period ``2π/ω``,
    ``z = q̇ − v(q)`` the instantaneous speed-field error right after each control instant (true
    plant velocity under the applied control). The slope of ``log error`` vs ``log Λ`` is fitted over
    ``fit_min_gain ≤ Λ`` and ``Λ·Δt_c ≤ fit_max_lambda_dt`` (the continuous-time regime; theory −1).
    ``break_lambda_dt`` is the first ``Λ·Δt_c`` at which the error stops decreasing with Λ (or the
    run diverges); ``diverged_from_lambda_dt`` the first that diverges.
    """
    gains = [float(g) for g in gains]
    if not gains or any(g <= 0 for g in gains) or sorted(gains) != gains:
        raise ValueError(f"gains={gains} must be positive and increasing")
    if not (duration_s > 2 * math.pi / omega):
        raise ValueError(f"duration_s={duration_s} must exceed one period 2π/ω = {2 * math.pi / omega:.3g} s")
    batch = len(gains)
    model = MatrixInverse.with_factor(plant, d)
    field = ProportionalField(field_gain)
    controller = SDSController(model, field, gain=gains, control_dt=control_dt)
    protocol = circle_protocol(batch, duration_s, control_dt, amplitude, omega)
    with torch.no_grad():
        result = rollout(plant, controller, protocol, record=True)
    k = result.u.shape[0]
    q = result.q[:k].reshape(-1, plant.n)
    qs = result.q_star[:k].reshape(-1, plant.n)
    z = (plant.f(q, result.u.reshape(-1, plant.m)) - field(q, qs)).reshape(k, batch, plant.n).norm(dim=-1)
    last = result.t[:k] >= duration_s - 2 * math.pi / omega
    err = z[last].amax(0)
    diverged = [bool(x) for x in result.diverged]
    errors = [None if dv or not math.isfinite(float(e)) else float(e) for e, dv in zip(err, diverged)]
    fit = [i for i, g in enumerate(gains) if g >= fit_min_gain and g * control_dt <= fit_max_lambda_dt + 1e-12]
    fit = [i for i in fit if errors[i] is not None]
    slope, intercept = fit_loglog([gains[i] for i in fit], [errors[i] for i in fit])
    brk, div_from = None, None
    for i in range(len(gains)):
        if diverged[i] and div_from is None:
            div_from = gains[i] * control_dt
        if brk is None and (errors[i] is None or (i > 0 and errors[i - 1] is not None and errors[i] > errors[i - 1])):
            brk = gains[i] * control_dt
    d_t = torch.as_tensor(d, dtype=torch.float64).reshape(-1, plant.n, plant.n)
    return GainStudy(
        gains=gains,
        lambda_dt=[g * control_dt for g in gains],
        error=errors,
        diverged=diverged,
        slope=slope,
        intercept=intercept,
        fit_gains=[gains[i] for i in fit],
        break_lambda_dt=None if brk is None else round(brk, 6),
        diverged_from_lambda_dt=None if div_from is None else round(div_from, 6),
        sp_lambda_min=float(sp_eigenvalues(d_t)[:, 0].min()),
    )


def sign_check(
    plant: LinearPlant,
    factors: dict[str, Tensor],
    gain: float = 20.0,
    control_dt: float = 0.01,
    duration_s: float = 10.0,
    setpoints: Sequence[Sequence[float]] = ((0.5, 0.5), (-0.5, 1.0)),
    field_gain: float = 1.0,
) -> dict[str, dict]:
    """Set-point steps with SDS (gain Λ) for each named perturbation factor ``D`` in one batch:
    per case ``λ_min(D + Dᵀ)``, the eigenvalues' smallest real part, the final error norm and
    whether it diverged (left the plant's domain)."""
    names = list(factors)
    d = torch.stack([torch.as_tensor(factors[k], dtype=torch.float64) for k in names])
    batch = len(names)
    model = MatrixInverse.with_factor(plant, d)
    controller = SDSController(model, ProportionalField(field_gain), gain=gain, control_dt=control_dt)
    sp = torch.as_tensor(setpoints, dtype=torch.float64)
    phase_s = duration_s / sp.shape[0]
    protocol = Protocol(
        q0=torch.zeros(batch, plant.n, dtype=torch.float64),
        setpoints=sp.unsqueeze(1).expand(-1, batch, -1).contiguous(),
        phase_s=phase_s,
        dt=control_dt,
        control_dt=control_dt,
    )
    with torch.no_grad():
        result = rollout(plant, controller, protocol, record=True)
    lam = sp_eigenvalues(d)[:, 0]
    real = torch.linalg.eigvals(d).real.amin(-1)
    out = {}
    for i, name in enumerate(names):
        dv = bool(result.diverged[i])
        final = float((result.q[-1, i] - sp[-1]).norm())
        out[name] = {
            "sp_lambda_min": round(float(lam[i]), 6),
            "sign_proper": bool(lam[i] > 0),
            "min_real_eigenvalue_D": round(float(real[i]), 6),
            "final_error": None if dv or not math.isfinite(final) else round(final, 9),
            "diverged": int(dv),
            "diverged_at_s": None if not dv else round(float(result.diverged_at_s[i]), 6),
        }
    return out
