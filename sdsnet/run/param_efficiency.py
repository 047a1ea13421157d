"""Parameter efficiency: tracking error vs the number of units, with SDS and with the static controller.

The seed paper's claim: SDS "relaxes the number of parameters required to achieve a given
precision". Every network of the sweep learns online (the same budget for every size, the main
job's ``Learn`` setup and ``OnlineLearner`` loop), then runs the evaluation protocol with and
without the dynamic feedback; the table holds the phase-end errors per size and the ratio of
units the static controller needs for the precision SDS reaches.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import MISSING, DictConfig, OmegaConf, open_dict  # noqa: E402

from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.run.builders import Setup, build, simulate  # noqa: E402
from sdsnet.run.config import group_config  # noqa: E402
from sdsnet.run.context import RunContext  # noqa: E402
from sdsnet.run.experiment import Experiment  # noqa: E402
from sdsnet.run.learning import OnlineLearner  # noqa: E402
from sdsnet.run.metrics import case_metrics  # noqa: E402
from sdsnet.run.online import Learn, LearnConfig  # noqa: E402

log = logging.getLogger("sdsnet")

COMPARED = ("learned_feedback", "learned_no_feedback")


@dataclass
class SweepSpec:
    """One entry of ``experiment.sweep``: the network config's key that sets its size, and its values."""

    key: str = "units"
    values: list[Any] = MISSING
    overrides: dict[str, Any] = field(default_factory=dict)  # other keys of the network config


@dataclass
class ParamEfficiencyConfig(LearnConfig):
    """``experiment:`` of ``param_efficiency``: the main job's (``train`` budget, protocol, cases), the
    sweep ``{network: {key, values, overrides}}`` and the precisions whose unit counts are compared."""

    _target_: str = "sdsnet.run.param_efficiency.ParamEfficiency"
    precision_pct: Any = MISSING  # one number > 0 or a list of them (max phase-end |e_c1|, %)
    sweep: dict[str, SweepSpec] = field(default_factory=dict)
    smoke: dict[str, Any] = field(
        default_factory=lambda: {
            "train.episodes": 1,
            "train.batch": 4,
            "train.episode_s": 10.0,
            "train.grid_points": 3,
            "phase_s": 2.5,
            "sweep.rbf.values": [4, 9],
            "sweep.cmac.values": [2, 3],
            "sweep.llm.values": [4, 16],
            "sweep.pda.values": [9, 16],
        }
    )


def network_config(name: str, key: str, value: object, overrides: dict | None = None) -> DictConfig:
    """``conf/network/<name>.yaml`` with ``key=value`` and ``overrides`` applied."""
    try:
        cfg = group_config("network", name)
    except ValueError as exc:
        raise ValueError(f"experiment.sweep.{name}: {exc}") from exc
    if key not in cfg:
        raise ValueError(f"experiment.sweep.{name}.key={key!r} is not a key of network={name}; keys: {sorted(cfg)}")
    cfg[key] = value
    for k, v in (overrides or {}).items():
        cfg[k] = v
    return cfg


def _max_abs(errors: list[list[float | None]]) -> float | None:
    values = [abs(x) for phase in errors for x in phase[:1] if x is not None]
    return max(values) if values and len(values) == len(errors) else None


def units_for(rows: list[dict], column: str, precision: float) -> int | None:
    """Smallest number of units whose ``column`` (max phase-end |e_c1| in %) is within ``precision``."""
    ok = [r["units"] for r in rows if r[column] is not None and r[column] <= precision]
    return min(ok) if ok else None


def precisions(cfg: DictConfig) -> list[float]:
    """``experiment.precision_pct``: one value or a list, each > 0."""
    raw = cfg.experiment.precision_pct
    values = list(raw) if OmegaConf.is_list(raw) else [raw]
    if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in values):
        raise ValueError(f"experiment.precision_pct={raw} must be a number > 0 or a list of them")
    return [float(v) for v in values]


def unit_ratios(rows: list[dict], networks: list[str], levels: list[float]) -> dict[str, list[dict]]:
    """Per network and precision: the fewest units reaching it with SDS and static, and their ratio
    (a lower bound ``largest / units_sds`` when the static controller never gets there)."""
    ratios: dict[str, list[dict]] = {}
    for name in networks:
        net_rows = [r for r in rows if r["network"] == name]
        largest = max(r["units"] for r in net_rows)
        ratios[name] = []
        for precision in levels:
            n_sds = units_for(net_rows, "sds_max_abs_error_pct", precision)
            n_static = units_for(net_rows, "static_max_abs_error_pct", precision)
            entry = {"precision_pct": precision, "units_sds": n_sds, "units_static": n_static, "ratio": None}
            if n_sds is not None and n_static is not None:
                entry["ratio"] = n_static / n_sds
            elif n_sds is not None:
                entry["ratio_lower_bound"] = largest / n_sds
            ratios[name].append(entry)
    return ratios


def sweep_figure(rows: list[dict], networks: list[str], levels: list[float]):  # noqa: ANN201 - Figure
    """Max phase-end |e_c1| vs units (log-log): SDS solid, static dashed, the precisions dotted."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, name in enumerate(networks):
        net_rows = sorted((r for r in rows if r["network"] == name), key=lambda r: r["units"])
        for col, style, label in (
            ("sds_max_abs_error_pct", "-o", "SDS"),
            ("static_max_abs_error_pct", "--s", "static"),
        ):
            pts = [(r["units"], max(r[col], 1e-6)) for r in net_rows if r[col] is not None]
            if pts:
                ax.loglog(*zip(*pts), style, color=colors[i % len(colors)], label=f"{name} {label}")
    for precision in levels:
        ax.axhline(precision, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("units")
    ax.set_ylabel("max phase-end |error c1| (%)")
    ax.set_title("tracking error vs units: SDS (solid) and static (dashed)")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


@dataclass
class SweepJob:
    """One size of the sweep: its network option and size value, its config, learner and evaluation setup."""

    network: str
    value: object
    cfg: DictConfig
    learner: OnlineLearner
    setup: Setup


class ParamEfficiency(Experiment):
    """For each (network, size) of ``experiment.sweep``: learn online with the main job's budget
    (a ``Learn`` setup per size, its ``OnlineLearner`` loop), then the protocol with and without SDS."""

    schema: ClassVar[type] = ParamEfficiencyConfig
    schema_name: ClassVar[str] = "param_efficiency"
    evaluates_network: ClassVar[bool] = False  # it builds its own models

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        if network is not None:
            raise ValueError("experiment param_efficiency learns its own networks; it does not evaluate a checkpoint")
        self.levels = precisions(cfg)
        missing = sorted(set(COMPARED) - set(cfg.experiment.cases))
        if missing:
            raise ValueError(f"experiment.cases: the sweep compares cases {missing}; they are missing")
        sweep = OmegaConf.to_container(cfg.experiment.sweep, resolve=True)
        if not isinstance(sweep, dict) or not sweep:
            raise ValueError("experiment.sweep: needs {network: {key: ..., values: [...]}} entries")
        self.networks = list(sweep)
        self.jobs: list[SweepJob] = []
        for name, spec in sweep.items():
            if not spec.get("values"):
                raise ValueError(f"experiment.sweep.{name}.values: needs at least one value")
            for value in spec["values"]:  # every size built (and so validated) before any learning
                job_cfg = cfg.copy()
                with open_dict(job_cfg):
                    job_cfg.network = network_config(name, spec.get("key", "units"), value, spec.get("overrides"))
                    job_cfg.experiment.train.progress = False
                learner = Learn(job_cfg).learner  # the main job's setup: plant, network, controller, budget
                self.jobs.append(SweepJob(name, value, job_cfg, learner, build(job_cfg, network=learner.network)))
        self.setup = self.jobs[0].setup  # the evaluation protocol (each size has its own, with its network)

    def run(self, ctx: RunContext) -> dict:
        rows, runs = [], {}
        start = time.perf_counter()
        for job in self.jobs:
            name, learner, setup = job.network, job.learner, job.setup
            t0 = time.perf_counter()
            while learner.episode < learner.s.episodes:
                learner.run_episode()
            result = simulate(job.cfg, setup, record=False, generator=ctx.generator())  # the learnt network
            cases = case_metrics(result, [c.name for c in setup.cases])
            units = int(learner.network.num_units())
            probe = learner.probe.measure(learner.network)
            sds, static = (cases[c]["phase_end_error_pct"] for c in COMPARED)
            row = {
                "network": name,
                "value": job.value,
                "units": units,
                "sds_phase_end_error_pct": sds,
                "static_phase_end_error_pct": static,
                "sds_max_abs_error_pct": _max_abs(sds),
                "static_max_abs_error_pct": _max_abs(static),
                "diverged": {k: v["diverged"] for k, v in cases.items()},
                "network_error_rel": round(probe["network_error_rel"], 6),
                "control_steps": learner.control_steps,
                "wall_s": round(time.perf_counter() - t0, 3),
            }
            rows.append(row)
            for case, m in cases.items():
                runs[f"{name}@{units}/{case}"] = m
            for col in ("sds_max_abs_error_pct", "static_max_abs_error_pct"):
                if row[col] is not None:
                    ctx.logger.record(f"sweep/{name}/{col}", row[col])
            ctx.logger.record(f"sweep/{name}/network_error_rel", row["network_error_rel"])
            ctx.logger.dump(units)
            log.info(
                "%-5s units=%5d  SDS max|e_c1|=%s  static max|e_c1|=%s  network error %.3f  (%.1f s)",
                name,
                units,
                row["sds_max_abs_error_pct"],
                row["static_max_abs_error_pct"],
                row["network_error_rel"],
                row["wall_s"],
            )
        ratios = unit_ratios(rows, self.networks, self.levels)
        if ctx.wants_figures:
            fig = sweep_figure(rows, self.networks, self.levels)
            ctx.figure("param_efficiency", fig, tag="figures/param_efficiency")
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "runs": runs,
            "sweep": rows,
            "units_ratio": ratios,
            "wall_s": round(time.perf_counter() - start, 3),
        }
        lines = [f"{'network':<8}{'units':>7}{'SDS max|e1| %':>16}{'static max|e1| %':>19}{'net err':>9}"]
        for r in rows:
            sds = "—" if r["sds_max_abs_error_pct"] is None else f"{r['sds_max_abs_error_pct']:.4f}"
            sta = "—" if r["static_max_abs_error_pct"] is None else f"{r['static_max_abs_error_pct']:.3f}"
            lines.append(f"{r['network']:<8}{r['units']:>7}{sds:>16}{sta:>19}{r['network_error_rel']:>9.3f}")
        log.info("\n%s\nunits ratio (static/SDS): %s", "\n".join(lines), ratios)
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "jobs": self.jobs, "learners": [(j.network, j.value, j.learner) for j in self.jobs]}
