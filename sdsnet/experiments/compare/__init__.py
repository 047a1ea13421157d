"""``experiment=compare``: SDS beside the controllers it is measured against (SPEC §2.5, §4.1, §4.7).

Same plant, same model, same speed field, same Λ (Λ·Δt_c = 0.5): the controllers of
``experiment.controllers`` — options of ``conf/controller/`` (static inverse, SDS, PI on the integrated
speed-field error, a first-order disturbance observer, time-delay control) — on each benchmark of
``experiment.benchmarks``: a shipped experiment (``experiment=fig3``: the bioreactor, model γ/1.13;
``experiment=arm_grasp``: a 2 kg payload the model never knows) composed with its ``overrides``, whose
experiment class runs the controllers in one batched rollout (its ``benchmark`` method), so the
numbers are those of the same protocol. With learned networks (``experiment.fel``), feedback-error
learning (``conf/controller/fel.yaml``) beside SDS, each with a network it learnt itself:

* ``fel.learn: online`` (default): the SDS row's network is the main job's — ``experiment=learn_bioreactor
  network=<fel.network_option>`` with this run's seed (what ``python scripts/train.py network=<option>``
  learns); each FEL row's network is a fresh copy of the same network with the same motor-babbling
  episodes, then learnt by FEL from its own feedback-error signal over the rest of the same budget
  (the same start and set-point boxes, episode length and batch). FEL's feedback gain is swept over
  ``fel.feedback_gains``; every gain is a row (``fel_<option>_k<gain>``) and ``metrics["fel_sweep"]``
  names the best (the smallest worst phase-end error among those that did not diverge). The rows are
  evaluated on ``fel.benchmark`` composed with ``fel.overrides`` (default ``perturbation=task``: the
  plant 13 % off in γ, as the main job evaluates), against SDS on that plant's exact model.
* ``fel.learn: offline``: the old rows — ``fel.network`` fitted offline to the benchmark's (approximate)
  model, one FEL gain.

Every row says what its model is (``model``). One table in ``metrics.json["table"]``, ``compare.md``
and ``compare.png``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional

import torch
from omegaconf import MISSING, DictConfig, OmegaConf

from sdsnet.experiments.compare.report import COLUMNS, compare_figure, fel_sweep, format_table, model_text
from sdsnet.models.base import InverseModel
from sdsnet.registry import register
from sdsnet.run.benchmark import (
    BenchmarkRun,
    Contender,
    PreparedBenchmark,
    clean,
    compose_benchmark,
    controller_config,
)
from sdsnet.run.builders import build_controller, build_plant, instantiate_checked, is_learned, runtime
from sdsnet.run.config import group_config, group_options
from sdsnet.run.context import RunContext
from sdsnet.run.experiment import Experiment, experiment_class, make_experiment
from sdsnet.run.schema import experiment_classes
from sdsnet.sim import Protocol, rollout

log = logging.getLogger("sdsnet")

LEARN_MODES = ("online", "offline")


@dataclass
class LearnedRows:
    """``experiment.fel``: controllers with their own copy of a learned network, each compared with
    ``reference`` on the exact model (module docstring; ``controllers: []``: none)."""

    benchmark: str = "fig3"  # one of experiment.benchmarks
    controllers: list[str] = field(default_factory=lambda: ["sds", "fel"])  # conf/controller/ options; []: none
    reference: str = "sds"  # the controller on the exact model that the rows deviate from
    learn: str = "online"  # online: learnt from interaction (module docstring) | offline: fitted to the model
    network_option: str = "rbf"  # learn=online: the conf/network/ option the main job learns
    train_overrides: list[str] = field(default_factory=list)  # learn=online: keys over experiment=learn_bioreactor
    overrides: list[str] = field(default_factory=lambda: ["perturbation=task"])  # learn=online: over the benchmark
    feedback_gains: list[float] = field(default_factory=lambda: [0.25, 0.5, 1.0, 2.0, 4.0])  # FEL's k, swept
    label: str = "learned_rbf"  # learn=offline: row suffix
    region_low: Optional[list[float]] = None  # noqa: UP007, UP045 - null: the benchmark's task region
    region_high: Optional[list[float]] = None  # noqa: UP007, UP045
    pretrain_samples: int = 4000  # offline fit to the benchmark's model over the region
    pretrain_qdot: float = 0.05  # |q̇| range of the fit
    network: dict[str, Any] = field(default_factory=dict)  # a learned network config (_target_: ...)


@dataclass
class CompareConfig:
    """``experiment:`` of ``experiment=compare``."""

    _target_: str = "sdsnet.experiments.compare.Compare"
    name: str = MISSING
    controllers: list[str] = MISSING  # options of conf/controller/
    controller_settings: dict[str, Any] = field(default_factory=dict)  # name -> keys over its yaml
    benchmarks: dict[str, Any] = field(default_factory=dict)  # shipped experiment -> {overrides: [key=value, ...]}
    fel: LearnedRows = field(default_factory=LearnedRows)  # fel.controllers=[]: no learned-network rows
    smoke: dict[str, Any] = field(default_factory=lambda: {"fel.pretrain_samples": 500})  # + each benchmark's




def benchmark_classes() -> list[str]:
    """The experiment classes that can benchmark controllers (for messages)."""
    return sorted(cls.__name__ for cls in experiment_classes().values() if callable(getattr(cls, "benchmark", None)))


class Compare(Experiment):
    """Every controller on every benchmark (and the learned-network rows), one batched rollout each."""

    schema: ClassVar[type] = CompareConfig
    schema_name: ClassVar[str] = "compare"
    evaluates_network: ClassVar[bool] = False  # it builds its own models

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        exp = cfg.experiment
        names, options = list(exp.controllers), group_options("controller")
        unknown = sorted(set(names) - set(options))
        if unknown or not names:
            raise ValueError(f"experiment.controllers: unknown {unknown}; allowed: {options} (at least one)")
        self.settings = OmegaConf.to_container(exp.controller_settings, resolve=True) or {}
        bad = sorted(set(self.settings) - set(options))
        if bad:
            raise ValueError(f"experiment.controller_settings: unknown controller(s) {bad}; allowed: {options}")
        self.experiments: dict[str, Experiment] = {}
        self.prepared: dict[str, PreparedBenchmark] = {}
        for name, spec in (OmegaConf.to_container(exp.benchmarks, resolve=True) or {}).items():
            spec = spec or {}
            bad = sorted(set(spec) - {"overrides"})
            if bad or not isinstance(spec.get("overrides", []), list):
                raise ValueError(
                    f"experiment.benchmarks.{name}: unknown key(s) {bad}; allowed: overrides (a list of key=value)"
                )
            experiment = self._benchmark_experiment(cfg, str(name), [str(o) for o in spec.get("overrides", [])])
            contenders = [Contender(n, self._controller(experiment.cfg, n)) for n in names]
            self.prepared[str(name)] = self._prepare(str(name), experiment, contenders)
        self.learned: PreparedBenchmark | None = None
        self.nets: list[InverseModel] = []
        if exp.fel.controllers:
            self._prepare_learned(exp.fel)

    # ------------------------------------------------------------------------------ building
    def _benchmark_experiment(self, cfg: DictConfig, name: str, overrides: list[str], store: bool = True) -> Experiment:
        shipped = group_options("experiment")
        if name not in shipped:
            raise ValueError(
                f"experiment.benchmarks: {name!r} is not a benchmark; allowed: the shipped experiments {shipped}"
            )
        composed = compose_benchmark(cfg, name, overrides)
        cls = experiment_class(composed)
        if not callable(getattr(cls, "benchmark", None)):  # checked before it is built (compare in compare)
            raise ValueError(
                f"experiment.benchmarks.{name}: experiment={name} ({cls.__name__}) cannot run a set of "
                f"controllers; allowed: experiments of {benchmark_classes()}"
            )
        experiment = make_experiment(composed)
        if store:
            self.experiments[name] = experiment
        return experiment

    def _controller(self, bench: DictConfig, name: str) -> DictConfig:
        return controller_config(bench, name, self.settings.get(name))

    @staticmethod
    def _prepare(name: str, experiment: Experiment, contenders: list[Contender], reference=None):  # noqa: ANN001, ANN205
        try:
            return experiment.benchmark(contenders, reference=reference)
        except ValueError as exc:
            raise ValueError(f"experiment.benchmarks.{name}: {exc}") from exc

    def _prepare_learned(self, spec: DictConfig) -> None:
        options = group_options("controller")
        if spec.benchmark not in self.experiments:
            raise ValueError(
                f"experiment.fel.benchmark={spec.benchmark!r}: allowed one of experiment.benchmarks "
                f"{list(self.experiments)}"
            )
        unknown = sorted(set(spec.controllers) - set(options)) + ([] if spec.reference in options else [spec.reference])
        if unknown:
            raise ValueError(f"experiment.fel: unknown controller(s) {unknown}; allowed: {options}")
        if spec.learn not in LEARN_MODES:
            raise ValueError(f"experiment.fel.learn={spec.learn!r} is not known; allowed: {list(LEARN_MODES)}")
        if spec.learn == "online":
            self._prepare_online(spec)
            return
        node = OmegaConf.create(OmegaConf.to_container(spec.network, resolve=True))
        if "_target_" not in node or not is_learned(node):
            raise ValueError("experiment.fel.network: needs a learned network config (_target_: ...)")
        experiment = self.experiments[spec.benchmark]
        bench = experiment.cfg
        device, dtype = runtime(bench)
        nominal = build_plant(bench, device, dtype)
        low = list(spec.region_low if spec.region_low is not None else bench.task.region_low)
        high = list(spec.region_high if spec.region_high is not None else bench.task.region_high)
        kind = str(node._target_).rsplit(".", 1)[-1]
        for _ in spec.controllers:  # each controller its own copy of the network
            net = instantiate_checked(
                node, "experiment.fel.network", n=nominal.n, m=nominal.m, region_low=low, region_high=high
            )
            self.nets.append(net.to(device=device, dtype=dtype))
        contenders = [
            Contender(f"{n}_{spec.label}", self._controller(bench, n), model=net)
            for n, net in zip(spec.controllers, self.nets)
        ]
        self.region = (low, high)
        self.learned_models = {
            c.label: f"{kind} fitted offline to the benchmark's model ({int(spec.pretrain_samples)} samples)"
            for c in contenders
        }
        self.learned = self._prepare(spec.benchmark, experiment, contenders, self._controller(bench, spec.reference))

    def _prepare_online(self, spec: DictConfig) -> None:
        """``fel.learn=online``: one main-job learner per row (each its own network), the evaluation benchmark."""
        networks = group_options("network")
        if spec.network_option not in networks:
            raise ValueError(f"experiment.fel.network_option={spec.network_option!r}; allowed: {networks}")
        if not is_learned(group_config("network", spec.network_option)):
            raise ValueError(f"experiment.fel.network_option={spec.network_option}: needs a learned network")
        gains = [float(k) for k in spec.feedback_gains]
        if "fel" in spec.controllers and (not gains or not all(math.isfinite(k) and k > 0 for k in gains)):
            raise ValueError(f"experiment.fel.feedback_gains={gains}: one or more finite gains > 0")
        cfg = self.cfg
        train_ov = [f"network={spec.network_option}", *[str(o) for o in spec.train_overrides]]
        bench_ov = [*self._benchmark_overrides(spec.benchmark), *[str(o) for o in spec.overrides]]
        evaluation = self.evaluation = self._benchmark_experiment(cfg, str(spec.benchmark), bench_ov, store=False)
        bench = evaluation.cfg
        opt = spec.network_option
        self.learners: dict[str, tuple[Experiment, float | None]] = {}  # row label -> (Learn experiment, FEL k)
        contenders = []
        for name in spec.controllers:
            for k in gains if name == "fel" else [None]:
                label = f"{name}_{opt}" if k is None else f"{name}_{opt}_k{k:g}"
                if label in self.learners:
                    raise ValueError(f"experiment.fel.controllers: {name} twice")
                learn = make_experiment(compose_benchmark(cfg, "learn_bioreactor", train_ov))
                keys = {} if k is None else {"feedback_gain": k}
                contenders.append(Contender(label, controller_config(bench, name, keys), model=learn.network))
                self.learners[label] = (learn, k)
                self.nets.append(learn.network)
        s = next(iter(self.learners.values()))[0].settings
        budget = f"{s.episodes} episodes x {s.batch} plants x {s.episode_s:g} s, seed {int(cfg.seed)}"
        self.learned_models = {
            label: f"{opt} learnt online under SDS (main job: {budget})" if k is None
            else f"{opt} learnt online by FEL, k = {k:g} ({s.babble_episodes} babbling episode(s), then FEL; {budget})"
            for label, (_, k) in self.learners.items()
        }  # fmt: skip
        self.learned = self._prepare(
            spec.benchmark, evaluation, contenders, controller_config(bench, spec.reference, None)
        )

    def _benchmark_overrides(self, name: str) -> list[str]:
        spec = (OmegaConf.to_container(self.cfg.experiment.benchmarks, resolve=True) or {}).get(name) or {}
        return [str(o) for o in spec.get("overrides", [])]

    # ------------------------------------------------------------------------------ running
    def _pretrain(self, ctx: RunContext) -> None:
        """``fel.learn=offline``: fit every learned network to the benchmark's model on random states of the region."""
        spec = ctx.cfg.experiment.fel
        experiment = self.experiments[spec.benchmark]
        model, (device, dtype) = experiment.network, runtime(experiment.cfg)
        gen = ctx.generator()
        lo, hi = (torch.as_tensor(x, dtype=dtype) for x in self.region)
        q = lo + (hi - lo) * torch.rand(int(spec.pretrain_samples), lo.shape[0], generator=gen, dtype=dtype)
        qdot = float(spec.pretrain_qdot) * (2 * torch.rand(q.shape, generator=gen, dtype=dtype) - 1)
        q, qdot = q.to(device), qdot.to(device)  # drawn on the CPU (the generator), used on the device
        with torch.no_grad():
            target = model(q, qdot)
            for net in self.nets:
                net.update(q, qdot, target)

    def _learn_online(self, ctx: RunContext) -> dict[str, dict]:
        """``fel.learn=online``: every row's network learns; returns ``{label: training summary}``."""
        out = {}
        for label, (learn, k) in self.learners.items():
            t0 = time.perf_counter()
            learner, s = learn.learner, learn.settings
            if k is None:  # the main job's loop: SDS produces the pairs
                diverged = 0
                while learner.episode < s.episodes:
                    diverged += int(learner.run_episode()["track/diverged"])
                summary = {"episodes": learner.episode, "diverged_plants": diverged}
            else:  # the same babbling, then FEL learns from its own feedback error over the rest of the budget
                while learner.episode < min(s.babble_episodes, s.episodes):
                    learner.run_episode()
                summary = train_fel(learn, k, ctx.generator(f"fel_train_{label}"))
            probe = learner.probe.measure(learn.network)
            summary.update({k2: clean(v) for k2, v in probe.items()}, wall_s=round(time.perf_counter() - t0, 3))
            out[label] = summary
            log.info("learnt %s: %s", label, summary)
        return out

    def run(self, ctx: RunContext) -> dict:
        start = time.perf_counter()
        table: list[dict] = []
        curves: dict[str, dict[str, tuple]] = {}
        plants: dict[str, object] = {}

        def add(name: str, out: BenchmarkRun) -> None:
            table.extend(out.rows)
            curves.setdefault(name, {}).update(out.curves)
            plants[name] = out.plant

        for name, prepared in self.prepared.items():
            t0 = time.perf_counter()
            out = prepared.run(ctx.generator())
            model = model_text(self.experiments[name])
            out.rows[:] = [{**r, "model": model} for r in out.rows]
            add(name, out)
            log.info("benchmark %s: %.1f s", name, time.perf_counter() - t0)
        extra: dict[str, Any] = {}
        if self.learned is not None:
            spec = ctx.cfg.experiment.fel
            training = self._learn_online(ctx) if spec.learn == "online" else self._pretrain(ctx)
            out = self.learned.run(ctx.generator())
            for row, net in zip(out.rows, self.nets):
                row["model"] = self.learned_models[row["controller"]]
                stats = getattr(self.learned.controllers[row["controller"]], "stats", None) or {}
                if "u_fb_norm" in stats:  # a controller that learns from its feedback command (FEL)
                    row["u_fb_norm_end"] = clean(stats["u_fb_norm"])
                    row["fel_updates"] = int(getattr(net, "updates", torch.tensor(0)))
                if training:
                    row["training"] = training[row["controller"]]
            if spec.learn == "online":
                out.rows[:] = [{**r, "benchmark": f"{r['benchmark']}, {', '.join(spec.overrides)}"} for r in out.rows]
                extra["fel_sweep"] = fel_sweep(out.rows, self.learners)
            add(f"{spec.benchmark}_learned" if spec.learn == "online" else str(spec.benchmark), out)
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "table": table,
            "columns": dict(COLUMNS),
            **extra,
            "wall_s": round(time.perf_counter() - start, 3),
        }
        text = format_table(table)
        ctx.text_file("compare.md", text)
        for r in table:
            tag = f"compare/{r['benchmark']}/{r['controller']}"
            for p, e in enumerate(r["phase_end_error"]):
                if e is not None:
                    ctx.logger.record(f"{tag}/phase{p + 1}_end_error", e)
            if r["peak_deviation"] is not None:
                ctx.logger.record(f"{tag}/peak_deviation", r["peak_deviation"])
            ctx.logger.record(f"{tag}/diverged", r["diverged"])
        ctx.logger.dump(0)
        if ctx.wants_figures:
            ctx.figure("compare", compare_figure(curves, plants), tag="figures/compare")
        log.info("\n%s", text)
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "benchmarks": self.experiments, "prepared": self.prepared, "nets": self.nets}


def train_fel(learn: Experiment, gain: float, gen: torch.Generator) -> dict:
    """FEL learning ``learn.network`` online over the episodes of ``learn``'s budget that remain after its
    babbling: episodes of ``batch`` plants from the start box towards set-points of the set-point box,
    FEL (``conf/controller/fel.yaml``, feedback gain ``gain``) updating the network from its own
    feedback-error signal inside ``act``. Returns ``{"episodes", "diverged_plants", "fel_updates"}``."""
    learner, s, cfg = learn.learner, learn.settings, learn.cfg
    nominal = learner.nominal
    node = controller_config(cfg, "fel", {"feedback_gain": float(gain)})
    controller = build_controller(node, learn.network, learner.control_dt, nominal)

    def box(low: list[float], high: list[float]) -> torch.Tensor:
        lo, hi = (torch.as_tensor(x, dtype=nominal.dtype) for x in (low, high))
        return (lo + (hi - lo) * torch.rand(s.batch, lo.numel(), generator=gen, dtype=nominal.dtype)).to(nominal.device)

    diverged = 0
    while learner.episode < s.episodes:
        protocol = Protocol(
            q0=box(s.start_low, s.start_high), setpoints=box(s.setpoint_low, s.setpoint_high).unsqueeze(0),
            phase_s=s.episode_s, dt=learner.dt, control_dt=learner.control_dt, integrator=learner.integrator,
        )  # fmt: skip
        result = rollout(nominal, controller, protocol, compile=False)
        diverged += int(result.diverged.sum())
        learner.episode += 1
    return {"episodes": learner.episode, "diverged_plants": diverged, "fel_updates": int(learn.network.updates)}


register("experiment", Compare, "sdsnet.run.compare.Compare")  # the name before sdsnet.experiments
