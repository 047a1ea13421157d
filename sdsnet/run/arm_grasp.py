"""``experiment=arm_grasp``: a two-link arm grasps and releases a payload the model never knows (SPEC §2.3).

One batched rollout holds every case twice: the case itself (model without the payload) and its
reference twin, the same controller whose model knows the payload at every instant (the
"exact-model trajectory"). The deviation between the two, ``max_j |q_j − q_j^exact|`` (rad) at the
control instants, is summarised while holding (``grasp_s ≤ t < release_s``) and after the release.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from torch import Tensor  # noqa: E402

from sdsnet.control.controllers import Controller  # noqa: E402
from sdsnet.models.base import InverseModel, MixedInverse  # noqa: E402
from sdsnet.perturbations.mismatch import Perturbation  # noqa: E402
from sdsnet.perturbations.payload import InformedInverse, PayloadEvents, PayloadPerturbation, PayloadSchedule  # noqa: E402
from sdsnet.plants.base import ControlAffinePlant, _as_dtype  # noqa: E402
from sdsnet.run.checkpoint import run_checkpoint  # noqa: E402
from sdsnet.run.logger import RunLogger  # noqa: E402
from sdsnet.run.metrics import write_json  # noqa: E402
from sdsnet.run.setup import (  # noqa: E402
    Case,
    case_plant_params,
    instantiate_checked,
    make_network,
    parse_cases,
    resolve_device,
)
from sdsnet.sim.rollout import Protocol, RolloutResult, rollout  # noqa: E402

log = logging.getLogger("sdsnet")

PAYLOAD_KEYS = {"mass", "grasp_s", "release_s"}
_EPS = 1e-9


@dataclass
class GraspSetup:
    """Everything a grasp rollout needs, validated; batch = 2 × cases (cases, then their reference twins)."""

    nominal: ControlAffinePlant
    plant: ControlAffinePlant
    network: InverseModel
    perturbation: Perturbation
    events: PayloadEvents
    cases: list[Case]
    knows: Tensor
    gains: list[float]
    protocol: Protocol
    episode_s: float

    @property
    def n_cases(self) -> int:
        return len(self.cases)

    def episode(self) -> tuple[PayloadSchedule, InverseModel]:
        """A fresh payload schedule and the model that reads it (the schedule has state: one per rollout).

        Elements with ``knows`` use the analytic inverse of their true plant with the scheduled
        payload; the others use the configured network (the model that is never told)."""
        schedule = self.events.schedule(self.plant, 2 * self.n_cases)
        informed = InformedInverse(self.plant, schedule, torch.ones_like(self.knows))
        return schedule, MixedInverse([self.network, informed], self.knows.long())


def payload_events(node: DictConfig | dict | None, key: str = "experiment.payload") -> PayloadEvents:
    """``experiment.payload`` (``mass``, ``grasp_s``, ``release_s``) -> ``PayloadEvents``; unknown keys are errors."""
    raw = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node or {})
    unknown = sorted(set(raw) - PAYLOAD_KEYS)
    if unknown:
        raise ValueError(f"{key}: unknown key(s) {unknown}; allowed: {sorted(PAYLOAD_KEYS)}")
    return PayloadEvents(**raw, key=key)


def arm_setpoints(cfg: DictConfig, nominal: ControlAffinePlant, dtype: torch.dtype) -> Tensor:
    """The per-phase set-points ``(P, n)``: ``experiment.tip_targets`` (tip positions in m, solved by
    inverse kinematics with ``experiment.elbow``) if given, else ``experiment.setpoints`` (joint space)."""
    exp = cfg.experiment
    tips = exp.get("tip_targets")
    if tips is not None:
        tip = torch.as_tensor(OmegaConf.to_container(tips, resolve=True), dtype=dtype)
        if tip.dim() != 2 or tip.shape[-1] != 2:
            raise ValueError(f"experiment.tip_targets={tip.tolist()} must be a list of [x, y] tip positions (m)")
        q = nominal.inverse_kinematics(tip, elbow=str(exp.get("elbow", "down")), key="experiment.tip_targets")
        return torch.cat((q, torch.zeros_like(q)), dim=-1)
    sp = torch.as_tensor(OmegaConf.to_container(exp.setpoints, resolve=True), dtype=dtype)
    if sp.dim() != 2:
        raise ValueError(f"experiment.setpoints={sp.tolist()} must be a list of state vectors, one per phase")
    return sp


def build_grasp(cfg: DictConfig, cases: list[Case] | None = None) -> GraspSetup:
    """Validate and build plant, payload events, cases and protocol; nothing is simulated here."""
    device = resolve_device(str(cfg.device))
    dtype = _as_dtype(str(cfg.dtype))
    exp = cfg.experiment
    nominal: ControlAffinePlant = instantiate_checked(cfg.plant, "plant", dtype=dtype, device=device)
    if not hasattr(nominal, "free_index") or "payload" not in nominal.params:
        raise ValueError(f"experiment={exp.name} needs a mechanical plant with a payload (plant=arm), got {nominal}")
    perturbation: Perturbation = instantiate_checked(cfg.perturbation, "perturbation")
    perturbation.validate(nominal)
    cases = cases if cases is not None else parse_cases(exp.cases)
    q0 = torch.as_tensor(OmegaConf.to_container(exp.q0, resolve=True), dtype=dtype)
    if q0.dim() != 1:
        raise ValueError(f"experiment.q0={q0.tolist()} must be one state vector of length {nominal.n}")
    nominal.validate_state(q0, "experiment.q0")
    setpoints = arm_setpoints(cfg, nominal, dtype)
    nominal.validate_state(setpoints, "experiment.setpoints")
    phase_s = float(exp.phase_s)
    episode_s = phase_s * setpoints.shape[0]
    if isinstance(perturbation, PayloadPerturbation):  # perturbation=payload
        events = perturbation.events
    else:  # the payload given with the experiment (experiment.payload), or none
        events = payload_events(exp.get("payload"))
    events.validate(nominal, episode_s, len(cases))

    c = len(cases)
    perturbed = torch.tensor([case.perturbed for case in cases], dtype=torch.float64)
    mass = (events.mass.expand(c) * perturbed).repeat(2)
    twin = PayloadEvents(mass.tolist(), events.grasp_s.expand(c).repeat(2).tolist(), _release(events, c))
    knows = torch.tensor([case.model == "exact" for case in cases] + [True] * c, device=device)
    base_gain = float(cfg.controller.get("gain", 0.0))
    gains = [(case.gain if case.gain is not None else base_gain) if case.feedback else 0.0 for case in cases]
    true_params = [case_plant_params(case, nominal, perturbation, f"experiment.cases.{case.name}") for case in cases]
    plant = nominal.stacked(true_params * 2)
    network = make_network(cfg.network, nominal, perturbation, None).to(device=device, dtype=dtype)
    protocol = Protocol(
        q0=q0.expand(2 * c, -1).to(device),
        setpoints=setpoints.unsqueeze(1).expand(-1, 2 * c, -1).to(device),
        phase_s=phase_s,
        dt=float(cfg.sim.dt),
        control_dt=float(cfg.sim.control_dt),
        integrator=str(cfg.sim.integrator),
        settle_threshold_pct=float(exp.settle_threshold_pct),
    )
    protocol.validate(plant)
    if float(cfg.sim.measurement_noise) < 0:
        raise ValueError(f"sim.measurement_noise={cfg.sim.measurement_noise} must be >= 0")
    make_controller(cfg, network, gains * 2, plant)  # the controller's own checks (gain, velocity, box)
    return GraspSetup(nominal, plant, network, perturbation, twin, cases, knows, gains * 2, protocol, episode_s)


def _release(events: PayloadEvents, c: int) -> list[float | None]:
    rel = events.release_s.expand(c).repeat(2)
    return [None if not math.isfinite(float(r)) else float(r) for r in rel]


def make_controller(cfg: DictConfig, model: InverseModel, gains: list[float], plant: ControlAffinePlant) -> Controller:
    """``cfg.controller`` instantiated around ``model`` with one gain per batch element."""
    return instantiate_checked(
        cfg.controller,
        "controller",
        model=model,
        gain=gains,
        control_dt=float(cfg.sim.control_dt),
        u_low=plant.u_low,
        u_high=plant.u_high,
    )


def simulate_grasp(
    cfg: DictConfig,
    gs: GraspSetup,
    controller_factory: Callable[[InverseModel], Controller] | None = None,
) -> RolloutResult:
    """One batched grasp rollout (cases and their reference twins) with the payload schedule."""
    schedule, model = gs.episode()
    factory = controller_factory or (lambda m: make_controller(cfg, m, gs.gains, gs.plant))
    controller = factory(model)
    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    with torch.no_grad():
        return rollout(
            gs.plant,
            controller,
            gs.protocol,
            record=True,
            measurement_noise=float(cfg.sim.measurement_noise),
            generator=generator,
            plant_schedule=schedule,
        )


def _clean(x: float) -> float | None:
    return round(float(x), 6) if math.isfinite(float(x)) else None


def settle_time(t: Tensor, err: Tensor, start: float, end: float, threshold: float) -> float:
    """Time from ``start`` after which ``err`` (``(K,)``, max over joints) stays below ``threshold``
    until ``end``; NaN if it is still above at the last instant before ``end``."""
    window = (t >= start - _EPS) & (t < end - _EPS)
    tw, ew = t[window], err[window]
    above = (ew >= threshold).nonzero()
    if above.numel() == 0:
        return 0.0
    last = int(above[-1])
    if last == tw.shape[0] - 1:
        return math.nan
    return float(tw[last + 1]) - start


def grasp_metrics(result: RolloutResult, gs: GraspSetup, settle_rad: float) -> dict[str, dict]:
    """Per case: deviation from the reference twin while holding and after the release, phase-end
    errors (rad, per joint), settle times (s, max joint error below ``settle_rad``), divergence."""
    c, k = gs.n_cases, gs.nominal.n // 2
    t = result.t
    q = result.q[..., :k]
    dev = (q[:, :c] - q[:, c:]).abs().amax(-1)  # (K+1, C)
    grasp, release = gs.events.grasp_s[:c], gs.events.release_s[:c]
    phase_s = gs.protocol.phase_s
    n_phases = gs.protocol.setpoints.shape[0]
    runs = {}
    for i, case in enumerate(gs.cases):
        g, r = float(grasp.expand(c)[i]), float(release.expand(c)[i])
        hold = (t >= g - _EPS) & (t < r - _EPS)
        after = t >= r - _EPS
        dead = bool(result.diverged[i]) or bool(result.diverged[c + i])

        def stat(mask: Tensor, fn: str, i: int = i, dead: bool = dead) -> float | None:
            if dead or not bool(mask.any()):
                return None
            d = dev[mask, i]
            return _clean(d.max() if fn == "max" else d.square().mean().sqrt())

        err = (q[:, i] - result.q_star[:, i, :k]).abs().amax(-1)
        phase_end, settle = [], []
        for p in range(n_phases):
            idx = min(round((p + 1) * phase_s / gs.protocol.control_dt), q.shape[0] - 1)
            e_end = q[idx, i] - gs.protocol.setpoints[p, i, :k]
            phase_end.append([None if dead else _clean(e) for e in e_end])
            st = settle_time(t, err, p * phase_s, (p + 1) * phase_s + _EPS, settle_rad)
            settle.append(None if dead else _clean(st))
        runs[case.name] = {
            "max_dev_holding_rad": stat(hold, "max"),
            "rms_dev_holding_rad": stat(hold, "rms"),
            "max_dev_after_release_rad": stat(after, "max"),
            "rms_dev_after_release_rad": stat(after, "rms"),
            "phase_end_error_rad": phase_end,
            "settle_time_s": settle,
            "gain": gs.gains[i],
            "diverged": int(dead),
            "diverged_at_s": _clean(float(result.diverged_at_s[i])),
            "reference_diverged": int(bool(result.diverged[c + i])),
        }
    return runs


def grasp_figure(result: RolloutResult, gs: GraspSetup, title: str = "") -> plt.Figure:
    """Joint angles (top, reference dashed) and torques (bottom) vs time, one column per case."""
    c, k = gs.n_cases, gs.nominal.n // 2
    t = result.t.cpu().numpy()
    q = result.q.detach().cpu().numpy()
    u = result.u.detach().cpu().numpy()
    fig, axes = plt.subplots(2, c, figsize=(3.6 * c, 5.6), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    g, r = float(gs.events.grasp_s.reshape(-1)[0]), float(gs.events.release_s.reshape(-1)[0])
    for i, case in enumerate(gs.cases):
        ax_q, ax_u = axes[0, i], axes[1, i]
        for ax in (ax_q, ax_u):
            ax.axvspan(g, min(r, t[-1]), color="0.9", lw=0)
        diverged = bool(result.diverged[i])
        end = int((t <= float(result.diverged_at_s[i]) + _EPS).sum()) if diverged else t.shape[0]
        end_ref = int((t <= float(result.diverged_at_s[c + i]) + _EPS).sum()) if bool(result.diverged[c + i]) else None
        for j in range(k):
            name = gs.nominal.state_names[j]
            ax_q.plot(t[:end], q[:end, i, j], color=colors[j], label=name)
            ax_q.plot(t[:end_ref], q[:end_ref, c + i, j], color=colors[j], ls="--", lw=0.9, label=f"{name} exact")
            ax_u.step(
                t[: end - 1], u[: end - 1, i, j], where="post", color=colors[j + 2], label=gs.nominal.control_names[j]
            )
        ax_q.set_title(case.name + ("  (diverged)" if diverged else ""))
        ax_q.set_ylabel("joint angle (rad)")
        ax_u.set_ylabel("torque (N m)")
        ax_u.set_xlabel("time (s)")
        if diverged:
            ax_q.set_ylim(-3.5, 3.5)
            ax_u.set_ylim(-150, 150)
        if i == 0:
            ax_q.legend(loc="best", fontsize=7)
            ax_u.legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def _format(runs: dict[str, dict]) -> str:
    head = f"{'case':<14} {'max hold':>9} {'rms hold':>9} {'max after':>9} {'rms after':>9}  diverged"
    lines = [head, "-" * len(head)]
    for name, m in runs.items():
        vals = [m[k] for k in ("max_dev_holding_rad", "rms_dev_holding_rad")]
        vals += [m[k] for k in ("max_dev_after_release_rad", "rms_dev_after_release_rad")]
        cells = " ".join(f"{v:>9.4f}" if v is not None else f"{'—':>9}" for v in vals)
        lines.append(f"{name:<14} {cells}  {m['diverged']}")
    return "\n".join(lines)


def prepare(cfg: DictConfig) -> GraspSetup:
    """What ``sdsnet.run.prepare(cfg)`` calls for this runner: everything built and validated, nothing run."""
    return build_grasp(cfg)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Run ``experiment=arm_grasp``; writes metrics.json, arm_grasp.png, TensorBoard, config.yaml, checkpoint.pt."""
    out_dir = Path(out_dir)
    gs = prepare(cfg)
    log.info("%s | %s | %s", cfg.experiment.name, gs.nominal, gs.events.describe())
    result = simulate_grasp(cfg, gs)
    settle_rad = float(cfg.experiment.settle_threshold_pct) / 100.0
    runs = grasp_metrics(result, gs, settle_rad)
    metrics = {
        "experiment": str(cfg.experiment.name),
        "runs": runs,
        "payload": gs.events.describe(),
        "deviation": "max over joints of |q - q_exact| (rad) at the control instants; q_exact: same controller, "
        "model knows the payload",
        "env_steps_per_s": round(result.env_steps_per_s, 1),
        "wall_s": round(result.wall_s, 3),
    }
    write_outputs(cfg, out_dir, metrics, result, gs, figure=grasp_figure)
    log.info("\n%s", _format(runs))
    log.info("%.3g env-steps/s; outputs in %s", result.env_steps_per_s, out_dir)
    return metrics


def write_outputs(
    cfg: DictConfig,
    out_dir: Path,
    metrics: dict,
    result: RolloutResult,
    gs: GraspSetup,
    figure: Callable[..., plt.Figure] | None = None,
) -> None:
    """config.yaml, TensorBoard (trajectories, deviations, metrics), the PNG, checkpoint.pt, metrics.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + OmegaConf.to_yaml(cfg, resolve=True) + "\n```")
    if logger.enabled:
        c, k = gs.n_cases, gs.nominal.n // 2
        q, u = result.q.cpu(), result.u.cpu()
        dev = (q[:, :c, :k] - q[:, c:, :k]).abs().amax(-1)
        every = max(1, q.shape[0] // 300)
        for s in range(0, q.shape[0], every):
            for i, case in enumerate(gs.cases):
                if bool(result.diverged[i]) and float(result.t[s]) >= float(result.diverged_at_s[i]):
                    continue
                for j in range(k):
                    logger.record(f"track/q/{case.name}/{gs.nominal.state_names[j]}", float(q[s, i, j]))
                    if s < u.shape[0]:
                        logger.record(f"track/control/{case.name}/{gs.nominal.control_names[j]}", float(u[s, i, j]))
                logger.record(f"track/deviation_rad/{case.name}", float(dev[s, i]))
            logger.dump(s)
        for name, m in metrics["runs"].items():
            for key, value in m.items():
                if isinstance(value, (int, float)) and value is not None:
                    logger.record(f"metrics/{name}/{key}", value)
        logger.record("perf/env_steps_per_s", result.env_steps_per_s)
        logger.dump(0)
    if figure is not None and (bool(cfg.output.figure) or logger.enabled):
        fig = figure(result, gs, title=f"{cfg.experiment.name}: {gs.events.describe()}")
        logger.figure("figures/arm", fig)
        if bool(cfg.output.figure):
            fig.savefig(out_dir / f"{cfg.experiment.name}.png", dpi=110)
        plt.close(fig)
    logger.close()
    if bool(cfg.output.checkpoint):
        model = gs.network  # the model the controller used (it never knew the payload)
        run_checkpoint(out_dir / "checkpoint.pt", cfg, model)
    write_json(out_dir / "metrics.json", metrics)
