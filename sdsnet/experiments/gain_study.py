"""``experiment=gain_study`` (SPEC §0.3, §2.2) on LinearPlant: the ultimate tracking error against Λ
for a sign-proper perturbation factor D (log–log, fitted slope; theory −1), the Λ·Δt_c where the
discrete loop breaks, and set-point steps with a sign-proper and an invertive D.
``python scripts/analyze.py experiment=gain_study``."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from omegaconf import MISSING, DictConfig  # noqa: E402

from sdsnet.analysis.gain import GainStudy as GainResult  # noqa: E402
from sdsnet.analysis.gain import gain_study, perturbation_matrix, sign_check  # noqa: E402
from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.plants.linear import LinearPlant  # noqa: E402
from sdsnet.registry import register  # noqa: E402
from sdsnet.run.builders import build_plant, runtime  # noqa: E402
from sdsnet.run.checks import FactorSpec, check_keys  # noqa: E402
from sdsnet.run.context import RunContext  # noqa: E402
from sdsnet.run.experiment import Experiment  # noqa: E402

log = logging.getLogger("sdsnet")


@dataclass
class StudySpec:
    """``experiment.study``: D = R(rotation_deg) diag(scale) and the moving set-point q*(t) = a (sin ωt, cos ωt)
    followed with one SDS episode per gain (Euler at the control interval)."""

    rotation_deg: float = 45.0
    scale: Any = 1.0  # one value or one per axis (> 0)
    gains: list[float] = MISSING  # Λ (1/s), positive and increasing
    control_dt: float = 0.01  # s
    duration_s: float = 8.0  # > one period 2π/ω
    amplitude: float = 1.0
    omega: float = 1.0  # rad/s
    field_gain: float = 1.0  # λ in v = λ (q* − q)
    fit_max_lambda_dt: float = 0.35  # the slope is fitted over fit_min_gain <= Λ, Λ·Δt_c <= this
    fit_min_gain: float = 4.0




@dataclass
class SignCheckSpec:
    """``experiment.sign_check``: set-point steps with SDS (gain Λ) for each named factor, in one batch."""

    gain: float = 20.0
    control_dt: float = 0.01
    duration_s: float = 10.0  # split evenly over the set-points
    setpoints: list[list[float]] = field(default_factory=lambda: [[0.5, 0.5], [-0.5, 1.0]])
    field_gain: float = 1.0
    factors: dict[str, FactorSpec] = field(default_factory=dict)


@dataclass
class GainStudyConfig:
    """``experiment:`` of the gain study."""

    _target_: str = "sdsnet.experiments.gain_study.GainStudy"
    name: str = MISSING
    study: StudySpec = field(default_factory=StudySpec)
    sign_check: SignCheckSpec = field(default_factory=SignCheckSpec)
    smoke: dict[str, Any] = field(
        default_factory=lambda: {"study.gains": [4.0, 8.0, 16.0, 200.0], "sign_check.duration_s": 4.0}
    )


def _positive(section: str, values: dict, keys: tuple[str, ...]) -> None:
    for key in keys:
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise ValueError(f"experiment.{section}.{key}={v} must be > 0")


class GainStudy(Experiment):
    """Ultimate tracking error vs Λ (log–log, fitted slope) and the sign-proper / invertive check on a
    2-state LinearPlant; the models are ``MatrixInverse`` of the configured factors (no network)."""

    schema: ClassVar[type] = GainStudyConfig
    schema_name: ClassVar[str] = "gain_study"
    evaluates_network: ClassVar[bool] = False  # it builds its own models

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        exp = cfg.experiment
        if network is not None:
            raise ValueError(
                f"experiment={exp.name} builds its models from the factors D of experiment.study and "
                "experiment.sign_check; it does not evaluate a network (a checkpoint)"
            )
        device, dtype = runtime(cfg)
        self.plant = plant = build_plant(cfg, device, dtype)
        if not isinstance(plant, LinearPlant) or plant.n != 2 or plant.m != 2:
            raise ValueError(f"experiment={exp.name} needs plant=linear with 2 states and 2 inputs, got {plant}")
        study = check_keys(exp.study, StudySpec, "experiment.study")
        check = check_keys(exp.sign_check, SignCheckSpec, "experiment.sign_check")
        try:
            self.d = perturbation_matrix(study.pop("rotation_deg"), study.pop("scale"))
        except ValueError as exc:
            raise ValueError(f"experiment.study: {exc}") from exc
        gains = [float(g) for g in study["gains"]]
        if not gains or any(not 0 < g < math.inf for g in gains) or sorted(gains) != gains:
            raise ValueError(f"experiment.study.gains={gains} must be positive and increasing")
        _positive("study", study, ("control_dt", "duration_s", "omega"))
        period = 2 * math.pi / study["omega"]
        if not study["duration_s"] > period:
            raise ValueError(
                f"experiment.study.duration_s={study['duration_s']} must exceed one period 2π/ω = {period:.3g} s"
            )
        top = study["fit_max_lambda_dt"] + 1e-12  # as gain_study selects them
        fit = [g for g in gains if g >= study["fit_min_gain"] and g * study["control_dt"] <= top]
        if len(fit) < 2:
            raise ValueError(
                f"experiment.study.gains={gains}: the slope needs at least 2 gains with Λ >= fit_min_gain="
                f"{study['fit_min_gain']} and Λ·control_dt <= fit_max_lambda_dt={study['fit_max_lambda_dt']}"
            )
        _positive("sign_check", check, ("gain", "control_dt", "duration_s"))
        if not check["setpoints"] or any(len(sp) != plant.n for sp in check["setpoints"]):
            raise ValueError(
                f"experiment.sign_check.setpoints={check['setpoints']}: one state of {plant.n} values each"
            )
        self.factors: dict[str, torch.Tensor] = {}
        for name, spec in (check.pop("factors") or {}).items():
            spec = check_keys(spec, FactorSpec, f"experiment.sign_check.factors.{name}")
            try:
                self.factors[str(name)] = perturbation_matrix(spec["rotation_deg"], spec["scale"])
            except ValueError as exc:
                raise ValueError(f"experiment.sign_check.factors.{name}: {exc}") from exc
        self.study, self.check = study, check

    def run(self, ctx: RunContext) -> dict:
        plant, d, study = self.plant, self.d, self.study
        start = time.perf_counter()
        result = gain_study(plant, d, **study)
        checks = sign_check(plant, self.factors, **self.check) if self.factors else {}
        mu = torch.linalg.eigvals(d)
        theory = float((2 * mu.real / mu.abs().square()).min())  # |1 − κμ| < 1 for every eigenvalue μ of D
        summary = result.summary()
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "gain_slope": summary["gain_slope"],
            "gain_study": {**summary, "theory_break_lambda_dt_no_delay": round(theory, 6)},
            "sign_check": checks,
            "wall_s": round(time.perf_counter() - start, 3),
        }
        log.info(
            "gain slope %.3f (theory −1) on Λ = %s; breaks at Λ·Δt_c = %s, diverges from %s; %s",
            result.slope,
            result.fit_gains,
            result.break_lambda_dt,
            result.diverged_from_lambda_dt,
            {k: (v["sign_proper"], v["diverged"]) for k, v in checks.items()},
        )
        for row in summary["rows"]:  # one point per gain: the step axis is Λ
            if row["ultimate_error"] is not None:
                ctx.logger.record("gain/ultimate_error", row["ultimate_error"])
                ctx.logger.dump(round(row["gain"]))
        ctx.logger.record("gain/slope", result.slope)
        for name, c in checks.items():
            ctx.logger.record(f"sign_check/{name}/diverged", c["diverged"])
        ctx.logger.dump(0)
        if ctx.wants_figures:
            ctx.figure(str(ctx.cfg.experiment.name), gain_figure(result, float(study["control_dt"])))
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "network": None, "plant": self.plant, "d": self.d, "factors": self.factors}


def gain_figure(result: GainResult, control_dt: float) -> Figure:
    """Log–log ultimate error vs Λ with the fitted line and the diverged gains marked."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ok = [(g, e) for g, e in zip(result.gains, result.error) if e is not None]
    ax.loglog([g for g, _ in ok], [e for _, e in ok], "o-", label="ultimate ‖z‖ (last period)")
    fit_x = torch.tensor(result.fit_gains, dtype=torch.float64)
    fit_y = torch.exp(result.intercept + result.slope * torch.log(fit_x))
    ax.loglog(fit_x.numpy(), fit_y.numpy(), "k--", label=f"fit: slope {result.slope:.3f} (theory −1)")
    for g, dv in zip(result.gains, result.diverged):
        if dv:
            ax.axvline(g, color="C3", alpha=0.4, lw=3)
    if result.break_lambda_dt is not None:
        ax.axvline(
            result.break_lambda_dt / control_dt, color="C1", ls=":", label=f"breaks: Λ·Δt_c = {result.break_lambda_dt}"
        )
    ax.set_xlabel("Λ (1/s)")
    ax.set_ylabel("ultimate tracking error ‖q̇ − v(q)‖")
    ax.set_title("SDS on LinearPlant, sign-proper D (red: diverged)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


register("experiment", GainStudy, "sdsnet.run.gain_study.GainStudy")  # the name before sdsnet.experiments
