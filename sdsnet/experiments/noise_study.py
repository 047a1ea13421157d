"""``experiment=noise`` (SPEC §0.4): bounded noise at the controller inputs is compensated; the same
peak disturbance where w is integrated can destabilise. ``python scripts/analyze.py experiment=noise``."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from omegaconf import MISSING, DictConfig  # noqa: E402

from sdsnet.control.noisy import NoisySDS  # noqa: E402
from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.plants.mechanical import MechanicalPlant  # noqa: E402
from sdsnet.registry import register  # noqa: E402
from sdsnet.run.builders import (  # noqa: E402
    build_perturbation,
    build_plant,
    instantiate_checked,
    make_network,
    protocol_states,
    runtime,
)
from sdsnet.run.checks import check_keys  # noqa: E402
from sdsnet.run.context import RunContext  # noqa: E402
from sdsnet.run.experiment import Experiment  # noqa: E402
from sdsnet.sim.rollout import Protocol, RolloutResult, rollout  # noqa: E402

log = logging.getLogger("sdsnet")


@dataclass
class NoiseSpec:
    """``experiment.noise``: Λ, the noise amplitudes and how long each draw is held."""

    gain: Optional[float] = None  # noqa: UP007, UP045 - Λ (1/s); null: controller.gain (the plant's task.gain)
    amplitudes: list[float] = MISSING  # a (state units) of the input noise, uniform in [−a, a]
    hold_steps: int = 1  # a new draw every hold_steps control instants


@dataclass
class NoiseConfig:
    """``experiment:`` of the noise study: the noise and the set-point protocol (``protocol/``)."""

    _target_: str = "sdsnet.experiments.noise_study.NoiseStudy"
    name: str = MISSING
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    q0: list[float] = MISSING  # start state, one value per state
    setpoints: list[list[float]] = MISSING  # one set-point per phase
    phase_s: float = MISSING  # seconds per phase
    settle_threshold_pct: float = 2.0
    smoke: dict[str, Any] = field(default_factory=lambda: {"noise.amplitudes": [0.01], "phase_s": 1.0})


class NoiseStudy(Experiment):
    """Bounded noise at the controller inputs vs the same peak disturbance of ẇ where w is integrated.

    One batch: a noise-free episode, one per input-noise amplitude ``a`` (state units, uniform in
    ``[−a, a]``), and one per equivalent integrator-noise amplitude ``2 Λ ‖P̂(x*)‖ a / Δt_c`` — the
    largest change of the integrand that input noise ``a`` can cause through the velocity estimate,
    here not differenced. Errors: ``max_j |q_j − q_j*|`` at the end and over the last phase's final
    second (for a mechanical plant the angle block, else the whole state). The noise is drawn from
    the run's main random stream; nothing is learnt, no checkpoint is written.
    """

    schema: ClassVar[type] = NoiseConfig
    schema_name: ClassVar[str] = "noise"
    evaluates_network: ClassVar[bool] = False  # it builds its own models

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        exp = cfg.experiment
        device, dtype = runtime(cfg)
        self.nominal = nominal = build_plant(cfg, device, dtype)
        settings = check_keys(exp.noise, NoiseSpec, "experiment.noise")
        amps = [float(a) for a in settings["amplitudes"]]
        if not amps or any(a <= 0 or not math.isfinite(a) for a in amps):
            raise ValueError(f"experiment.noise.amplitudes={amps} must be a non-empty list of values > 0")
        gain = float(settings["gain"] if settings["gain"] is not None else cfg.controller.get("gain", 1.0))
        if not 0 < gain < math.inf:
            raise ValueError(f"experiment.noise.gain={gain} must be > 0")
        control_dt = float(cfg.sim.control_dt)
        perturbation = build_perturbation(cfg, nominal)
        model = network if network is not None else make_network(cfg.network, nominal, perturbation, None)
        self.network = model = model.to(device=device, dtype=dtype)
        self.plant = nominal.with_params(**perturbation.plant_params(nominal))
        q0, sp = protocol_states(exp, nominal, dtype)
        x_star = sp[-1:].to(device)
        zero = torch.zeros_like(x_star)
        eye = torch.eye(nominal.n, dtype=dtype, device=device)
        with torch.no_grad():  # P̂ = ∂p/∂ẋ at the last set-point, by secants (exact for an affine model)
            p_hat = torch.stack([model(x_star, eye[j : j + 1]) - model(x_star, zero) for j in range(nominal.n)], -1)
        self.p_norm = float(torch.linalg.matrix_norm(p_hat[0], ord=2))
        self.amplitudes = amps
        self.equivalent = [2.0 * gain * self.p_norm * a / control_dt for a in amps]
        self.gain, self.control_dt = gain, control_dt
        input_amp = [0.0] + amps + [0.0] * len(amps)
        integ_amp = [0.0] + [0.0] * len(amps) + self.equivalent
        batch = len(input_amp)
        speed_field = instantiate_checked(cfg.controller.speed_field, "controller.speed_field")
        self.controller = NoisySDS(
            model,
            speed_field,
            gain=gain,
            control_dt=control_dt,
            input_noise=input_amp,
            integrator_noise=integ_amp,
            hold_steps=int(settings["hold_steps"]),
        )
        self.protocol = Protocol(
            q0=q0.expand(batch, -1).to(device),
            setpoints=sp.unsqueeze(1).expand(-1, batch, -1).to(device),
            phase_s=float(exp.phase_s),
            dt=float(cfg.sim.dt),
            control_dt=control_dt,
            integrator=str(cfg.sim.integrator),
            settle_threshold_pct=float(exp.settle_threshold_pct),
        )
        self.protocol.validate(self.plant)

    def run(self, ctx: RunContext) -> dict:
        nominal, amps, equiv = self.nominal, self.amplitudes, self.equivalent
        self.controller.generator = ctx.generator()  # the main stream: the seed itself
        with torch.no_grad():
            result = rollout(self.plant, self.controller, self.protocol, record=True)
        k = nominal.n // 2 if isinstance(nominal, MechanicalPlant) else nominal.n
        err = (result.q[..., :k] - result.q_star[..., :k]).abs().amax(-1)  # (K+1, B)
        t_end = float(result.t[-1])
        last = result.t >= t_end - min(1.0, float(ctx.cfg.experiment.phase_s)) - 1e-9

        def row(i: int, injection: str, amplitude: float, units: str, input_equiv: float | None) -> dict:
            dv = bool(result.diverged[i])
            return {
                "injection": injection,
                "amplitude": float(f"{amplitude:.6g}"),
                "units": units,
                "input_noise_equivalent": input_equiv,
                "final_error": None if dv else round(float(err[-1, i]), 9),
                "max_error_last_s": None if dv else round(float(err[last, i].max()), 9),
                "diverged": int(dv),
                "diverged_at_s": None if not dv else round(float(result.diverged_at_s[i]), 6),
            }

        rows = [row(0, "none", 0.0, "-", None)]
        rows += [row(1 + j, "input", a, "state units", a) for j, a in enumerate(amps)]
        rows += [
            row(1 + len(amps) + j, "integrator", e, "control units / s", a) for j, (a, e) in enumerate(zip(amps, equiv))
        ]
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "noise": {
                "gain": self.gain,
                "control_dt": self.control_dt,
                "model_inverse_norm": round(self.p_norm, 6),
                "error": "max over joints/states of |q - q*| (final instant; max over the last second)",
                "rows": rows,
            },
            "wall_s": round(result.wall_s, 3),
        }
        for r in rows:
            log.info(
                "noise %-10s a=%-10.4g (input-equivalent %s): final %s, last-second max %s, diverged %d",
                r["injection"],
                r["amplitude"],
                r["input_noise_equivalent"],
                r["final_error"],
                r["max_error_last_s"],
                r["diverged"],
            )
        for r in rows[1:]:
            tag = f"noise/{r['injection']}/a_{r['input_noise_equivalent']:g}"
            ctx.logger.record(f"{tag}/diverged", r["diverged"])
            if r["max_error_last_s"] is not None:
                ctx.logger.record(f"{tag}/max_error_last_s", r["max_error_last_s"])
        ctx.logger.dump(0)
        if ctx.wants_figures:
            ctx.figure(str(ctx.cfg.experiment.name), noise_figure(result, err, rows))
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "network": self.network, "controller": self.controller, "plant": self.plant}


def noise_figure(result: RolloutResult, err: torch.Tensor, rows: list[dict]) -> Figure:
    """Tracking error vs time, one line per noise level, inputs (left) and integrator (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.0), sharey=True)
    t = result.t.cpu().numpy()
    for i, r in enumerate(rows):
        if r["injection"] == "none":
            continue
        ax = axes[0] if r["injection"] == "input" else axes[1]
        end = int((result.t <= float(result.diverged_at_s[i])).sum()) if r["diverged"] else t.shape[0]
        label = f"a = {r['input_noise_equivalent']:g}" + (" input-equivalent" if ax is axes[1] else "")
        label += " (diverged)" if r["diverged"] else ""
        ax.semilogy(t[:end], err[:end, i].clamp(min=1e-8).cpu().numpy(), lw=0.9, label=label)
    for ax, title in zip(axes, ("noise at the controller inputs", "same peak noise where w is integrated")):
        ax.semilogy(t, err[:, 0].clamp(min=1e-8).cpu().numpy(), color="k", lw=0.8, label="no noise")
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("tracking error max |q − q*|")
    fig.tight_layout()
    return fig


register("experiment", NoiseStudy, "sdsnet.run.noise_study.NoiseStudy")  # the name before sdsnet.experiments
