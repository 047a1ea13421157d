"""Learning while controlling (SPEC §2.6): a network learns the inverse dynamics online from
SDS-controlled action–response pairs, then is evaluated on the Fig. 3 protocol."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import MISSING, dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor
from tqdm import tqdm

from sdsnet.analysis.sp import sp_lambda_min
from sdsnet.control.controllers import Controller
from sdsnet.control.speed_field import SpeedField
from sdsnet.models.analytic import AnalyticInverse
from sdsnet.models.base import LearnedInverse
from sdsnet.perturbations.mismatch import Perturbation
from sdsnet.plants.base import ControlAffinePlant, _as_dtype
from sdsnet.run.checkpoint import CheckpointError, load_checkpoint, run_checkpoint
from sdsnet.run.figures import tracking_figure
from sdsnet.run.logger import RunLogger
from sdsnet.run.metrics import _clean, case_metrics, format_table, write_json
from sdsnet.run.setup import build, instantiate_checked, is_learned, make_network, resolve_device, simulate
from sdsnet.sim.integrators import substeps
from sdsnet.sim.rollout import RolloutResult

log = logging.getLogger("sdsnet")

PAIR_STATES = ("start", "midpoint", "end")


@dataclass
class TrainSettings:
    """``experiment.train``: the online-learning budget and how episodes are drawn (validated)."""

    episodes: int
    batch: int
    episode_s: float
    region_low: list[float]
    region_high: list[float]
    setpoint_low: list[float]
    setpoint_high: list[float]
    start_low: list[float]
    start_high: list[float]
    babble_episodes: int = 1
    babble_u_low: list[float] = field(default_factory=list)
    babble_u_high: list[float] = field(default_factory=list)
    babble_hold_steps: int = 4
    exploration_noise: float = 0.0
    pair_state: str = "start"
    eval_every: int = 5
    checkpoint_every: int = 5
    grid_points: int = 9
    probe_low: list[float] | None = None
    probe_high: list[float] | None = None
    progress: bool = True

    @classmethod
    def from_cfg(cls, cfg: DictConfig, plant: ControlAffinePlant) -> TrainSettings:
        raw = OmegaConf.to_container(cfg, resolve=True)
        unknown = sorted(set(raw) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"experiment.train: unknown key(s) {unknown}; allowed: {sorted(cls.__dataclass_fields__)}")
        missing = sorted(
            k
            for k, f in cls.__dataclass_fields__.items()
            if k not in raw and f.default is MISSING and f.default_factory is MISSING
        )
        if missing:
            raise ValueError(f"experiment.train: missing key(s) {missing}")
        s = cls(**raw)
        for key in (
            "episodes",
            "batch",
            "babble_hold_steps",
            "grid_points",
            "babble_episodes",
            "eval_every",
            "checkpoint_every",
        ):
            if isinstance(getattr(s, key), bool) or not isinstance(getattr(s, key), int):
                raise ValueError(f"experiment.train.{key}={getattr(s, key)!r} must be an integer")
        for key in ("episode_s", "exploration_noise"):
            value = getattr(s, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"experiment.train.{key}={value!r} must be a finite number")
        for key in ("episodes", "batch", "babble_hold_steps", "grid_points"):
            if int(getattr(s, key)) < 1:
                raise ValueError(f"experiment.train.{key}={getattr(s, key)} must be an integer >= 1")
        for key in ("babble_episodes", "eval_every", "checkpoint_every"):
            if int(getattr(s, key)) < 0:
                raise ValueError(f"experiment.train.{key}={getattr(s, key)} must be an integer >= 0")
        if not s.episode_s > 0:
            raise ValueError(f"experiment.train.episode_s={s.episode_s} must be > 0")
        if not s.exploration_noise >= 0:
            raise ValueError(f"experiment.train.exploration_noise={s.exploration_noise} must be >= 0")
        if s.pair_state not in PAIR_STATES:
            raise ValueError(f"experiment.train.pair_state={s.pair_state!r}; allowed: {list(PAIR_STATES)}")
        if s.probe_low is None:
            s.probe_low = list(s.setpoint_low)
        if s.probe_high is None:
            s.probe_high = list(s.setpoint_high)
        for lo_key, hi_key in (
            ("region_low", "region_high"),
            ("setpoint_low", "setpoint_high"),
            ("start_low", "start_high"),
            ("probe_low", "probe_high"),
        ):
            lo = torch.tensor(getattr(s, lo_key), dtype=torch.float64)
            hi = torch.tensor(getattr(s, hi_key), dtype=torch.float64)
            plant.validate_state(lo, f"experiment.train.{lo_key}")
            plant.validate_state(hi, f"experiment.train.{hi_key}")
            if not bool((lo <= hi).all()):
                raise ValueError(f"experiment.train.{lo_key}={lo.tolist()} must be <= {hi_key}={hi.tolist()}")
        if s.babble_episodes > 0:
            for key in ("babble_u_low", "babble_u_high"):
                if len(getattr(s, key)) != plant.m:
                    raise ValueError(
                        f"experiment.train.{key}={getattr(s, key)}: needs {plant.m} values "
                        f"({', '.join(plant.control_names)})"
                    )
        return s


def _uniform(gen: torch.Generator, low: list[float], high: list[float], batch: int, like: Tensor) -> Tensor:
    lo = torch.tensor(low, dtype=torch.float64)
    hi = torch.tensor(high, dtype=torch.float64)
    r = torch.rand(batch, lo.shape[0], generator=gen, dtype=torch.float64)
    return (lo + r * (hi - lo)).to(like.device, like.dtype)


class Probe:
    """A fixed grid to measure the network against the analytic inverse of the nominal plant.

    ``q`` spans ``grid_points`` per dimension of the probe box (default: the set-point box, where
    the network has to control); ``qdot`` takes, at each grid point,
    the desired velocities towards a few set-points of the set-point box (the velocities SDS asks
    the model for). Reports the relative RMS error ``‖p − p_true‖ / ‖p_true‖`` and the smallest
    eigenvalue of ``D + Dᵀ`` over the grid.
    """

    def __init__(self, plant: ControlAffinePlant, s: TrainSettings, speed_field: SpeedField) -> None:
        axes = [
            torch.linspace(lo, hi, s.grid_points, dtype=plant.dtype, device=plant.device)
            for lo, hi in zip(s.probe_low, s.probe_high)
        ]
        grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, plant.n)
        corners = (
            torch.stack(
                torch.meshgrid(
                    *[torch.tensor([lo, hi], dtype=plant.dtype) for lo, hi in zip(s.setpoint_low, s.setpoint_high)],
                    indexing="ij",
                ),
                dim=-1,
            )
            .reshape(-1, plant.n)
            .to(plant.device)
        )
        targets = torch.cat((corners, 0.5 * (corners.min(0).values + corners.max(0).values).unsqueeze(0)))
        self.q = grid.repeat_interleave(targets.shape[0], dim=0)
        self.qdot = speed_field(self.q, targets.repeat(grid.shape[0], 1))
        self.plant = plant
        self.oracle = AnalyticInverse(plant)
        with torch.no_grad():
            self.u_true = self.oracle(self.q, self.qdot)

    def measure(self, network: LearnedInverse) -> dict[str, float]:
        with torch.no_grad():
            u = network(self.q, self.qdot)
            err = float((u - self.u_true).square().sum(-1).mean().sqrt() / self.u_true.square().sum(-1).mean().sqrt())
            coverage = float(network.coverage(self.q).mean())
        lam = float(sp_lambda_min(network, self.plant, self.q, self.qdot).min())
        return {"network_error_rel": err, "sp_lambda_min": lam, "coverage": coverage}


def _evaluate(cfg: DictConfig, network: LearnedInverse, record: bool) -> tuple[RolloutResult, object]:
    setup = build(cfg, network=network)
    return simulate(cfg, setup, record=record), setup


def _explicit_groups() -> set[str] | None:
    """Config groups chosen on the command line (None outside a Hydra run: then all are compared)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized():
            return None
        return {o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task if "=" in o}
    except Exception:  # noqa: BLE001 - no Hydra context
        return None


def _check_resume(cfg: DictConfig, ckpt: dict) -> None:
    saved = ckpt["config"]
    explicit = _explicit_groups()
    for group in ("plant", "network"):
        if explicit is not None and group not in explicit:
            continue
        theirs = saved.get(group, {}).get("_target_")
        ours = cfg[group].get("_target_")
        if theirs != ours:
            raise CheckpointError(
                f"resume: the checkpoint is for {group} {theirs}, this run asks for {ours}; "
                f"resume with the same {group} (or drop resume=)"
            )
    if "train_state" not in ckpt:
        raise CheckpointError("resume: the checkpoint holds no training state (it is not from an online run)")


class OnlineLearner:
    """The state of one online-learning run and its loop body (``run_episode``).

    Built by ``make_learner(cfg)``, which validates everything before any learning. Randomness
    (start states, set-points, babbling actions, exploration noise) comes from ``self.gen``, seeded
    with ``cfg.seed`` and saved by ``state()``, so a resumed run continues identically.
    """

    def __init__(self, cfg: DictConfig, nominal: ControlAffinePlant, network: LearnedInverse, s: TrainSettings):
        self.cfg, self.nominal, self.network, self.s = cfg, nominal, network, s
        self.dt = float(cfg.sim.dt)
        self.control_dt = float(cfg.sim.control_dt)
        self.n_sub = substeps(self.dt, self.control_dt)
        self.integrator = str(cfg.sim.integrator)
        self.steps = round(s.episode_s / self.control_dt)
        if self.steps < 2:
            raise ValueError(f"experiment.train.episode_s={s.episode_s} must span at least 2 control intervals")
        self.controller: Controller = instantiate_checked(
            cfg.controller,
            "controller",
            model=network,
            control_dt=self.control_dt,
            u_low=nominal.u_low,
            u_high=nominal.u_high,
        )
        self.probe = Probe(nominal, s, self.controller.speed_field)
        self.gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
        self.like = torch.empty(0, dtype=nominal.dtype, device=nominal.device)
        self.episode, self.control_steps, self.wall_s = 0, 0, 0.0
        self.history: dict[str, list[float]] = {}

    def state(self) -> dict:
        """Counters, generator state and learning curves (tensors and primitives only)."""
        return {
            "episode": self.episode,
            "generator_state": self.gen.get_state(),
            "control_steps": self.control_steps,
            "wall_s": self.wall_s,
            "history": self.history,
        }

    def load(self, ts: dict) -> None:
        """Restore what ``state`` returned."""
        self.gen.set_state(ts["generator_state"])
        self.episode, self.control_steps = int(ts["episode"]), int(ts["control_steps"])
        self.wall_s = float(ts["wall_s"])
        self.history = {k: list(v) for k, v in ts["history"].items()}

    def run_episode(self) -> dict[str, float]:
        """One episode of ``batch`` plants: measure → control → step → learn; returns its statistics."""
        s, plant, network, controller = self.s, self.nominal, self.network, self.controller
        start = time.perf_counter()
        q = _uniform(self.gen, s.start_low, s.start_high, s.batch, self.like)
        q_star = _uniform(self.gen, s.setpoint_low, s.setpoint_high, s.batch, self.like)
        babbling = self.episode < s.babble_episodes
        noise = torch.randn(self.steps, s.batch, plant.m, generator=self.gen, dtype=torch.float64)
        noise = noise.to(plant.device, plant.dtype)
        if babbling:
            held = _uniform(self.gen, s.babble_u_low, s.babble_u_high, s.batch * self.steps, self.like)
            held = held.reshape(self.steps, s.batch, -1)
            held = held[(torch.arange(self.steps) // s.babble_hold_steps) * s.babble_hold_steps]
        controller.reset(q)
        active = torch.ones(s.batch, dtype=torch.bool, device=plant.device)
        sq_err = torch.zeros(s.batch, plant.n, dtype=plant.dtype, device=plant.device)
        samples = torch.zeros(s.batch, dtype=plant.dtype, device=plant.device)  # per element, until it diverged
        scale = plant.error_scale(q_star)
        losses, rejected = [], 0
        for k in range(self.steps):
            with torch.no_grad():
                u = held[k] if babbling else controller.act(q, q_star, active=active)
                u = plant.clip(u + s.exploration_noise * noise[k])
                u = torch.where(active.unsqueeze(-1), u, torch.zeros_like(u))
                q_next = plant.advance(q, u, self.dt, self.n_sub, self.integrator)
                ok = active & plant.in_domain(q_next) & torch.isfinite(u).all(-1)
                response = (q_next - q) / self.control_dt  # the measured response over the interval
                at = {"start": q, "midpoint": 0.5 * (q + q_next), "end": q_next}[s.pair_state]
            if bool(ok.any()):  # the pair: (state, response) -> the effective action u = p(q, v) + w
                stats = network.update(at[ok], response[ok], u[ok])
                rejected += int(stats.get("rejected", 0.0))
                if "loss" in stats:
                    losses.append(float(stats["loss"]))
            self.control_steps += int(ok.sum())
            with torch.no_grad():
                q = torch.where(ok.unsqueeze(-1), q_next, q)
                active = ok
                err = 100.0 * (q - q_star) / scale
                sq_err += torch.where(active.unsqueeze(-1), err.square(), torch.zeros_like(err))
                samples += active.to(samples.dtype)
        self.wall_s += time.perf_counter() - start
        self.episode += 1

        # the RMS over the episodes that did not diverge (NaN if all did: not logged)
        rms = (sq_err[active].sum(0) / samples[active].sum()).sqrt()
        row = {f"track/rms_error_pct/{name}": float(rms[j]) for j, name in enumerate(plant.state_names)}
        row["track/diverged"] = float(s.batch - int(active.sum()))
        row["learn/loss"] = sum(losses) / len(losses) if losses else math.nan
        row["learn/rejected_updates"] = float(rejected)
        row["learn/units"] = float(network.num_units())
        row["learn/control_steps"] = float(self.control_steps)
        row.update({f"learn/{k}": v for k, v in self.probe.measure(network).items()})
        return row

    def evaluate(self, record: bool = False) -> tuple[RolloutResult, object]:
        """The experiment's evaluation protocol (Fig. 3) with the current network."""
        return _evaluate(self.cfg, self.network, record=record)


def make_learner(cfg: DictConfig) -> OnlineLearner:
    """Build and validate plant, network, controller and settings of an online-learning run."""
    device = resolve_device(str(cfg.device))
    dtype = _as_dtype(str(cfg.dtype))
    nominal: ControlAffinePlant = instantiate_checked(cfg.plant, "plant", dtype=dtype, device=device)
    perturbation: Perturbation = instantiate_checked(cfg.perturbation, "perturbation")
    perturbation.validate(nominal)
    if "train" not in cfg.experiment:
        raise ValueError(f"experiment {cfg.experiment.name} has no experiment.train section to learn from")
    s = TrainSettings.from_cfg(cfg.experiment.train, nominal)
    if not is_learned(cfg.network):
        raise ValueError(
            f"experiment {cfg.experiment.name} learns a network: network={cfg.network._target_} has nothing to "
            "learn; use network=pda|rbf|cmac|llm|mlp"
        )
    network = make_network(cfg.network, nominal, perturbation, (s.region_low, s.region_high)).to(device, dtype)
    build(cfg, network=network)  # validates the evaluation protocol before any learning
    return OnlineLearner(cfg, nominal, network, s)


prepare = make_learner  # what sdsnet.run.prepare(cfg) calls for this runner


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Learn online, evaluating and checkpointing periodically, then evaluate on the Fig. 3 protocol.

    Episodes of ``experiment.train.batch`` plants run in parallel with set-points and start states
    drawn from the configured boxes; the first ``babble_episodes`` use random held actions (motor
    babbling) so that the network has something to start from. Each control step's pair
    ``(q_k, (q_{k+1} − q_k)/Δt_c, u_k)`` — the *effective* action, SPEC §2.6 — updates the network.
    Every ``eval_every`` episodes the Fig. 3 protocol runs with the current network; every
    ``checkpoint_every`` episodes (and at the end) a checkpoint is written, from which
    ``resume=PATH`` continues with the same result.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt = None
    if cfg.get("resume"):
        ckpt = load_checkpoint(cfg.resume)
        _check_resume(cfg, ckpt)
        resumed_cfg = OmegaConf.create(ckpt["config"])
        resumed_cfg.resume = cfg.resume
        explicit = _explicit_groups()
        if explicit is None or "experiment.train.episodes" in explicit:  # extending the budget is allowed
            resumed_cfg.experiment.train.episodes = cfg.experiment.train.episodes
        cfg = resumed_cfg
    learner = make_learner(cfg)
    network, nominal, s = learner.network, learner.nominal, learner.s
    if ckpt is not None:
        network.load_state_dict({k: v.to(nominal.device) for k, v in ckpt["model_state"].items()})
        learner.load(ckpt["train_state"])
        log.info("resuming %s from episode %d", cfg.resume, learner.episode)

    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + OmegaConf.to_yaml(cfg, resolve=True) + "\n```")
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    def checkpoint() -> None:
        run_checkpoint(
            out_dir / "checkpoint.pt",
            cfg,
            network,
            network_region=[list(s.region_low), list(s.region_high)],
            train_state=learner.state(),
        )

    bar = tqdm(
        total=s.episodes,
        initial=learner.episode,
        disable=not s.progress,
        desc=f"learn {type(network).__name__}",
        unit="ep",
    )
    while learner.episode < s.episodes:
        row = learner.run_episode()
        ep = learner.episode
        if s.eval_every and (ep % s.eval_every == 0 or ep == s.episodes):
            result, setup = learner.evaluate()
            for i, c in enumerate(setup.cases):
                for p, value in enumerate(result.phase_end_error_pct[:, i, 0].tolist()):
                    row[f"eval/{c.name}/phase{p + 1}_end_error_pct/{nominal.state_names[0]}"] = value
        for tag, value in row.items():
            learner.history.setdefault(tag, []).append(value)
            if math.isfinite(value):
                logger.record(tag, value)
        logger.dump(ep)
        bar.update(1)
        bar.set_postfix(err=f"{row['learn/network_error_rel']:.3f}", units=int(row["learn/units"]))
        if s.checkpoint_every and ep % s.checkpoint_every == 0 and ep < s.episodes:
            checkpoint()
    bar.close()
    control_steps, wall_s = learner.control_steps, learner.wall_s

    result, setup = _evaluate(cfg, network, record=True)
    names = [c.name for c in setup.cases]
    probe_final = learner.probe.measure(network)
    metrics = {
        "experiment": str(cfg.experiment.name),
        "runs": case_metrics(result, names),
        "env_steps_per_s": round(result.env_steps_per_s, 1),
        "learning": {
            "network": type(network).__name__,
            "control_steps": control_steps,
            "episodes": s.episodes,
            "wall_s": round(wall_s, 3),
            "units": int(network.num_units()),
            "rejected_updates": int(network.rejected),
            "network_error_rel": _clean(probe_final["network_error_rel"]),
            "sp_lambda_min": _clean(probe_final["sp_lambda_min"]),
            "coverage": _clean(probe_final["coverage"]),
        },
    }
    ideal = torch.stack([setup.plant.inverse(x, torch.zeros_like(x)) for x in result.q_star])
    fig = tracking_figure(
        result,
        names,
        nominal.state_names,
        nominal.control_names,
        ideal,
        title=f"{cfg.experiment.name}: {type(network).__name__}, {setup.perturbation.describe()}",
    )
    logger.figure("figures/tracking", fig)
    if bool(cfg.output.figure):
        fig.savefig(out_dir / f"{cfg.experiment.name}.png", dpi=110)
    plt.close(fig)
    if hasattr(network, "figure"):
        gfig = network.figure(nominal.state_names)
        logger.figure("figures/network", gfig)
        if bool(cfg.output.figure):
            gfig.savefig(out_dir / "network.png", dpi=110)
        plt.close(gfig)
    logger.close()
    if bool(cfg.output.checkpoint):
        checkpoint()
    write_json(out_dir / "metrics.json", metrics)
    log.info("\n%s", format_table(metrics["runs"], nominal.state_names))
    log.info("learning: %s", metrics["learning"])
    return metrics
