"""The theory as tools, run as experiments: sign-properness (``experiment=sp_arm``), the gain study
(``experiment=gain_study``) and the noise study (``experiment=noise``).

``python scripts/analyze.py experiment=<name> [checkpoint=PATH]`` (or ``scripts/train.py
experiment=<name>``, which dispatches to the same runners) writes ``metrics.json``, a figure,
TensorBoard events and ``config.yaml`` into the run directory.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from sdsnet.analysis.gain import gain_study, perturbation_matrix, sign_check  # noqa: E402
from sdsnet.analysis.noise import NoisySDS  # noqa: E402
from sdsnet.analysis.sp import SPReport, analysis_grid, sample_states, sp_report  # noqa: E402
from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.perturbations.mismatch import Perturbation  # noqa: E402
from sdsnet.plants.base import ControlAffinePlant, _as_dtype  # noqa: E402
from sdsnet.plants.linear import LinearPlant  # noqa: E402
from sdsnet.run.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from sdsnet.run.logger import RunLogger  # noqa: E402
from sdsnet.run.metrics import write_json  # noqa: E402
from sdsnet.run.setup import instantiate_checked, is_learned, make_network, resolve_device  # noqa: E402
from sdsnet.sim.rollout import Protocol, rollout  # noqa: E402

log = logging.getLogger("sdsnet")

ANALYSES = ("sdsnet.run.analysis.run_sp", "sdsnet.run.analysis.run_gain", "sdsnet.run.analysis.run_noise")


def _which(cfg: DictConfig) -> str:
    runner = str(cfg.experiment.get("runner") or "")
    if runner not in ANALYSES:
        raise ValueError(
            f"experiment={cfg.experiment.name} is not an analysis (runner {runner!r}); "
            "allowed: experiment=sp_arm | gain_study | noise (runners in sdsnet.run.analysis)"
        )
    return runner.rsplit(".", 1)[1]


def analyze(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Run the analysis named by ``cfg.experiment.runner`` (one of ``ANALYSES``)."""
    fn = {"run_sp": run_sp, "run_gain": run_gain, "run_noise": run_noise}[_which(cfg)]
    return fn(cfg, Path(out_dir))


def prepare(cfg: DictConfig) -> object:
    """What ``sdsnet.run.prepare(cfg)`` calls for these runners: the analysis built and validated, not run."""
    return {"run_sp": prepare_sp, "run_gain": prepare_gain, "run_noise": prepare_noise}[_which(cfg)](cfg)


def _keys(node: DictConfig | dict | None, allowed: set[str], key: str) -> dict:
    raw = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node or {})
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ValueError(f"{key}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    return raw


def _start(cfg: DictConfig, out_dir: Path) -> RunLogger:
    out_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(cfg, resolve=True)
    (out_dir / "config.yaml").write_text(text)
    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + text + "\n```")
    return logger


def _finish(cfg: DictConfig, out_dir: Path, logger: RunLogger, fig: plt.Figure, metrics: dict) -> None:
    logger.figure(f"figures/{cfg.experiment.name}", fig)
    if bool(cfg.output.figure):
        fig.savefig(out_dir / f"{cfg.experiment.name}.png", dpi=110)
    plt.close(fig)
    logger.dump(0)
    logger.close()
    write_json(out_dir / "metrics.json", metrics)


def _nominal(cfg: DictConfig) -> ControlAffinePlant:
    device = resolve_device(str(cfg.device))
    return instantiate_checked(cfg.plant, "plant", dtype=_as_dtype(str(cfg.dtype)), device=device)


# --------------------------------------------------------------------------------------------- sp
SP_CASE_KEYS = {"model", "plant"}
GRID_KEYS = {"low", "high", "points", "samples"}


def load_model(cfg: DictConfig, path: str, nominal: ControlAffinePlant) -> InverseModel:
    """The network of a checkpoint (analytic or learned), rebuilt from the checkpoint's config and tensors."""
    ckpt = load_checkpoint(path)
    saved = ckpt["config"]
    if not isinstance(saved, dict) or "network" not in saved or "plant" not in saved:
        raise CheckpointError(f"checkpoint {path} has no network/plant config")
    if saved["plant"].get("_target_") != cfg.plant._target_:
        raise CheckpointError(
            f"checkpoint {path} was made for plant {saved['plant'].get('_target_')}, "
            f"but this analysis uses {cfg.plant._target_}; pass the matching plant=..."
        )
    net_cfg = OmegaConf.create(saved["network"])
    region = ckpt.get("network_region") if is_learned(net_cfg) else None
    network = make_network(net_cfg, nominal, Perturbation(), region).to(device=nominal.device, dtype=nominal.dtype)
    try:
        network.load_state_dict({k: v.to(nominal.device) for k, v in ckpt["model_state"].items()})
    except (RuntimeError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(f"checkpoint {path}: model tensors do not fit the network: {first}") from exc
    return network


def sp_states(cfg: DictConfig, plant: ControlAffinePlant) -> torch.Tensor:
    """The analysis states from ``experiment.grid``: a regular grid (``points``) or ``samples`` random draws."""
    grid = _keys(cfg.experiment.get("grid"), GRID_KEYS, "experiment.grid")
    if "low" not in grid or "high" not in grid:
        raise ValueError(f"experiment.grid: needs low and high ({plant.n} values each: {', '.join(plant.state_names)})")
    if grid.get("samples"):
        gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
        return sample_states(plant, grid["low"], grid["high"], int(grid["samples"]), gen, key="experiment.grid")
    return analysis_grid(plant, grid["low"], grid["high"], grid.get("points", 9), key="experiment.grid")


@dataclass
class SPPlan:
    """The SP analysis, validated: the states and, per case, the model and the true plant."""

    nominal: ControlAffinePlant
    states: torch.Tensor
    cases: dict[str, tuple[InverseModel, ControlAffinePlant]]
    model_text: str


def prepare_sp(cfg: DictConfig) -> SPPlan:
    """Validate ``experiment.grid`` against the plant's state and build every case's model and plant.

    A case sets parameters of the model (``model``) and of the true plant (``plant``) over the
    nominal plant (after ``perturbation``'s model changes). With ``checkpoint=PATH`` the model of
    every case is the checkpoint's network (the cases' ``model`` entries are then ignored).
    """
    nominal = _nominal(cfg)
    perturbation: Perturbation = instantiate_checked(cfg.perturbation, "perturbation")
    perturbation.validate(nominal)
    states = sp_states(cfg, nominal)
    raw_cases = OmegaConf.to_container(cfg.experiment.sp_cases, resolve=True)
    if not isinstance(raw_cases, dict) or not raw_cases:
        raise ValueError("experiment.sp_cases: needs at least one case {name: {model: {...}, plant: {...}}}")
    ckpt_path = cfg.get("checkpoint")
    ckpt_model = load_model(cfg, str(ckpt_path), nominal) if ckpt_path else None
    cases = {}
    for name, spec in raw_cases.items():
        spec = _keys(spec, SP_CASE_KEYS, f"experiment.sp_cases.{name}")
        try:
            true_plant = nominal.with_params(**(spec.get("plant") or {}))
            if ckpt_model is not None:
                model = ckpt_model
            else:
                model_plant = perturbation.model_plant(nominal).with_params(**(spec.get("model") or {}))
                model = make_network(cfg.network, model_plant, Perturbation(), None)
        except ValueError as exc:
            raise ValueError(f"experiment.sp_cases.{name}: {exc}") from exc
        cases[name] = (model, true_plant)
    text = str(ckpt_path) if ckpt_path else f"{cfg.network._target_} ({perturbation.describe()})"
    return SPPlan(nominal, states, cases, text)


def run_sp(cfg: DictConfig, out_dir: Path) -> dict:
    """``D = A_true ∂p/∂q̇`` over the analysis states for each case of ``experiment.sp_cases`` (``prepare_sp``)."""
    plan = prepare_sp(cfg)
    reports: dict[str, SPReport] = {}
    summary: dict[str, dict] = {}
    start = time.perf_counter()
    for name, (model, true_plant) in plan.cases.items():
        report = sp_report(model, true_plant, plan.states)
        reports[name] = report
        summary[name] = report.summary()
        log.info(
            "sp %-16s λ_min euclidean %s  weighted %s  sign-proper %s",
            name,
            summary[name]["lambda_min_euclidean"],
            summary[name]["lambda_min_weighted"],
            summary[name]["sign_proper"],
        )
    metrics = {
        "experiment": str(cfg.experiment.name),
        "model": plan.model_text,
        "sp": summary,
        "states": int(plan.states.shape[0]),
        "free_index": list(next(iter(reports.values())).index),
        "wall_s": round(time.perf_counter() - start, 3),
    }
    logger = _start(cfg, out_dir)
    for name, s in summary.items():
        for key in ("lambda_min_euclidean", "lambda_min_weighted", "fraction_not_sign_proper"):
            if s.get(key) is not None:
                logger.record(f"sp/{name}/{key}", s[key])
        logger.record(f"sp/{name}/sign_proper", float(s["sign_proper"]))
    _finish(cfg, out_dir, logger, sp_figure(reports, plan.nominal), metrics)
    return metrics


def sp_figure(reports: dict[str, SPReport], plant: ControlAffinePlant) -> plt.Figure:
    """``λ_min`` (Euclidean solid, weighted dashed) against the state coordinate with the most distinct
    values, the minimum over the other coordinates at each value."""
    states = next(iter(reports.values())).states.cpu()
    distinct = [torch.unique(states[:, j]).numel() for j in range(states.shape[1])]
    j = max(range(len(distinct)), key=lambda i: distinct[i])
    xs, inverse = torch.unique(states[:, j], return_inverse=True)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for c, (name, rep) in enumerate(reports.items()):
        for lam, ls, tag in ((rep.lambda_euclidean, "-", "euclidean"), (rep.lambda_weighted, "--", "weighted")):
            if lam is None:
                continue
            worst = torch.full((xs.numel(),), math.inf, dtype=lam.dtype).scatter_reduce(
                0, inverse, torch.nan_to_num(lam.cpu(), nan=math.inf), reduce="amin"
            )
            ax.plot(xs.numpy(), worst.numpy(), ls=ls, color=colors[c % len(colors)], label=f"{name} ({tag})")
    ax.axhline(0.0, color="0.4", lw=0.8)
    ax.set_xlabel(plant.state_names[j])
    ax.set_ylabel("min λ_min of the symmetrised perturbation")
    ax.set_title("sign-properness: Euclidean D + Dᵀ (solid), model-inertia metric (dashed)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------- gain
STUDY_KEYS = {
    "rotation_deg",
    "scale",
    "gains",
    "control_dt",
    "duration_s",
    "amplitude",
    "omega",
    "field_gain",
    "fit_max_lambda_dt",
    "fit_min_gain",
}
CHECK_KEYS = {"gain", "control_dt", "duration_s", "setpoints", "field_gain", "factors"}


@dataclass
class GainPlan:
    """The gain study, validated: the plant, D, the study's and the sign check's settings."""

    plant: LinearPlant
    d: torch.Tensor
    study: dict
    factors: dict[str, torch.Tensor]
    check: dict


def prepare_gain(cfg: DictConfig) -> GainPlan:
    """Validate ``experiment.study`` and ``experiment.sign_check`` against a 2-state LinearPlant."""
    plant = _nominal(cfg)
    if not isinstance(plant, LinearPlant) or plant.n != 2 or plant.m != 2:
        raise ValueError(f"experiment={cfg.experiment.name} needs plant=linear with 2 states and 2 inputs, got {plant}")
    study = _keys(cfg.experiment.study, STUDY_KEYS, "experiment.study")
    check = _keys(cfg.experiment.sign_check, CHECK_KEYS, "experiment.sign_check")
    try:
        d = perturbation_matrix(study.pop("rotation_deg", 45.0), study.pop("scale", 1.0))
    except ValueError as exc:
        raise ValueError(f"experiment.study: {exc}") from exc
    gains = [float(g) for g in study.get("gains", [])]
    if not gains or any(g <= 0 for g in gains) or sorted(gains) != gains:
        raise ValueError(f"experiment.study.gains={gains} must be positive and increasing")
    for key in ("control_dt", "duration_s", "omega"):
        if key in study and not float(study[key]) > 0:
            raise ValueError(f"experiment.study.{key}={study[key]} must be > 0")
    factors = {}
    for name, spec in (check.pop("factors", None) or {}).items():
        spec = _keys(spec, {"rotation_deg", "scale"}, f"experiment.sign_check.factors.{name}")
        factors[name] = perturbation_matrix(spec.get("rotation_deg", 0.0), spec.get("scale", 1.0))
    return GainPlan(plant, d, study, factors, check)


def run_gain(cfg: DictConfig, out_dir: Path) -> dict:
    """Ultimate tracking error vs Λ (log–log, fitted slope) and the sign-proper / invertive check on a LinearPlant."""
    plan = prepare_gain(cfg)
    plant, d, study, check = plan.plant, plan.d, plan.study, plan.check
    start = time.perf_counter()
    result = gain_study(plant, d, **study)
    checks = sign_check(plant, plan.factors, **check) if plan.factors else {}
    mu = torch.linalg.eigvals(d)
    theory = float((2 * mu.real / mu.abs().square()).min())  # |1 − κμ| < 1 for every eigenvalue μ of D
    summary = result.summary()
    metrics = {
        "experiment": str(cfg.experiment.name),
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
    logger = _start(cfg, out_dir)
    logger.record("gain/slope", result.slope)
    if logger.writer is not None:  # one point per gain: the step axis is Λ
        for row in summary["rows"]:
            if row["ultimate_error"] is not None:
                logger.writer.add_scalar("gain/ultimate_error", row["ultimate_error"], round(row["gain"]))
    for name, c in checks.items():
        logger.record(f"sign_check/{name}/diverged", c["diverged"])
    _finish(cfg, out_dir, logger, gain_figure(result, float(study.get("control_dt", 0.01))), metrics)
    return metrics


def gain_figure(result, control_dt: float) -> plt.Figure:  # noqa: ANN001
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


# --------------------------------------------------------------------------------------------- noise
NOISE_KEYS = {"gain", "amplitudes", "hold_steps"}


@dataclass
class NoisePlan:
    """The noise study, validated and built: one batch of a noise-free and the noisy episodes."""

    nominal: ControlAffinePlant
    plant: ControlAffinePlant
    controller: NoisySDS
    protocol: Protocol
    amplitudes: list[float]
    equivalent: list[float]
    p_norm: float
    gain: float
    control_dt: float


def prepare_noise(cfg: DictConfig) -> NoisePlan:
    """Bounded noise at the controller inputs vs the same peak disturbance of ẇ where w is integrated.

    One batch: a noise-free episode, one per input-noise amplitude ``a`` (state units, uniform in
    ``[−a, a]``), and one per equivalent integrator-noise amplitude ``2 Λ ‖P̂(x*)‖ a / Δt_c`` — the
    largest change of the integrand that input noise ``a`` can cause through the velocity estimate,
    here not differenced. Errors: ``max_j |q_j − q_j*|`` at the end and over the last phase's final
    second (for a mechanical plant the angle block, else the whole state).
    """
    nominal = _nominal(cfg)
    settings = _keys(cfg.experiment.noise, NOISE_KEYS, "experiment.noise")
    amps = [float(a) for a in settings.get("amplitudes", [])]
    if not amps or any(a <= 0 or not math.isfinite(a) for a in amps):
        raise ValueError(f"experiment.noise.amplitudes={amps} must be a non-empty list of values > 0")
    gain = float(settings.get("gain", cfg.controller.get("gain", 1.0)))
    if not gain > 0:
        raise ValueError(f"experiment.noise.gain={gain} must be > 0")
    control_dt = float(cfg.sim.control_dt)
    perturbation: Perturbation = instantiate_checked(cfg.perturbation, "perturbation")
    perturbation.validate(nominal)
    model = make_network(cfg.network, nominal, perturbation, None)
    plant = nominal.with_params(**perturbation.plant_params(nominal))
    q0 = torch.as_tensor(OmegaConf.to_container(cfg.experiment.q0, resolve=True), dtype=nominal.dtype)
    sp = torch.as_tensor(OmegaConf.to_container(cfg.experiment.setpoints, resolve=True), dtype=nominal.dtype)
    nominal.validate_state(q0, "experiment.q0")
    nominal.validate_state(sp, "experiment.setpoints")
    x_star = sp[-1:].to(nominal.device)
    zero = torch.zeros_like(x_star)
    eye = torch.eye(nominal.n, dtype=nominal.dtype, device=nominal.device)
    with torch.no_grad():  # P̂ = ∂p/∂ẋ at the last set-point, by secants (exact for an affine model)
        p_hat = torch.stack([model(x_star, eye[j : j + 1]) - model(x_star, zero) for j in range(nominal.n)], -1)
    p_norm = float(torch.linalg.matrix_norm(p_hat[0], ord=2))
    equiv = [2.0 * gain * p_norm * a / control_dt for a in amps]
    input_amp = [0.0] + amps + [0.0] * len(amps)
    integ_amp = [0.0] + [0.0] * len(amps) + equiv
    batch = len(input_amp)
    field = instantiate_checked(cfg.controller.speed_field, "controller.speed_field")
    controller = NoisySDS(
        model,
        field,
        gain=gain,
        control_dt=control_dt,
        input_noise=input_amp,
        integrator_noise=integ_amp,
        hold_steps=int(settings.get("hold_steps", 1)),
        generator=torch.Generator(device="cpu").manual_seed(int(cfg.seed)),
    )
    protocol = Protocol(
        q0=q0.expand(batch, -1).to(nominal.device),
        setpoints=sp.unsqueeze(1).expand(-1, batch, -1).to(nominal.device),
        phase_s=float(cfg.experiment.phase_s),
        dt=float(cfg.sim.dt),
        control_dt=control_dt,
        integrator=str(cfg.sim.integrator),
    )
    protocol.validate(plant)
    return NoisePlan(nominal, plant, controller, protocol, amps, equiv, p_norm, gain, control_dt)


def run_noise(cfg: DictConfig, out_dir: Path) -> dict:
    """Bounded noise at the controller inputs vs the same peak disturbance of ẇ (``prepare_noise``)."""
    plan = prepare_noise(cfg)
    nominal, amps, equiv = plan.nominal, plan.amplitudes, plan.equivalent
    gain, control_dt, p_norm = plan.gain, plan.control_dt, plan.p_norm
    with torch.no_grad():
        result = rollout(plan.plant, plan.controller, plan.protocol, record=True)
    k = nominal.n // 2 if getattr(nominal, "free_index", None) is not None else nominal.n
    err = (result.q[..., :k] - result.q_star[..., :k]).abs().amax(-1)  # (K+1, B)
    t_end = float(result.t[-1])
    last = result.t >= t_end - min(1.0, float(cfg.experiment.phase_s)) - 1e-9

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
        "experiment": str(cfg.experiment.name),
        "noise": {
            "gain": gain,
            "control_dt": control_dt,
            "model_inverse_norm": round(p_norm, 6),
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
    logger = _start(cfg, out_dir)
    for r in rows[1:]:
        tag = f"noise/{r['injection']}/a_{r['input_noise_equivalent']:g}"
        logger.record(f"{tag}/diverged", r["diverged"])
        if r["max_error_last_s"] is not None:
            logger.record(f"{tag}/max_error_last_s", r["max_error_last_s"])
    _finish(cfg, out_dir, logger, noise_figure(result, err, rows), metrics)
    return metrics


def noise_figure(result, err: torch.Tensor, rows: list[dict]) -> plt.Figure:  # noqa: ANN001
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
