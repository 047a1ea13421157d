"""Tracking experiments (``fig3``, ``fig3_clipped``, ``gain_limit``, ``linear_step``, ``robustness``):
one batched rollout of a set-point protocol over the experiment's cases."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from omegaconf import MISSING

import sdsnet
from sdsnet.models.base import InverseModel
from sdsnet.run.builders import CaseSpec, Setup, build, simulate
from sdsnet.run.context import RunContext
from sdsnet.run.experiment import Experiment
from sdsnet.run.figures import tracking_figure
from sdsnet.run.metrics import case_metrics, format_table
from sdsnet.sim.rollout import RolloutResult

log = logging.getLogger("sdsnet")


@dataclass
class TrackingConfig:
    """``experiment:`` of a tracking run: the protocol (often composed from ``protocol/``) and the cases."""

    _target_: str = "sdsnet.run.tracking.Tracking"
    name: str = MISSING
    q0: list[float] = MISSING  # start state, one value per state
    setpoints: list[list[float]] = MISSING  # one set-point per phase
    phase_s: float = MISSING  # seconds per phase
    settle_threshold_pct: float = 2.0  # settle time: |e| stays below this (%)
    tv_window_s: float = 20.0  # control_tv: total variation of each control over the last this-many s of a phase
    # one episode per case, in one batched rollout: name -> CaseSpec keys, checked by parse_cases (a
    # dict of dataclasses would refuse a case added on the command line, +experiment.cases.x={...})
    cases: dict[str, Any] = field(default_factory=dict)
    smoke: dict[str, Any] = field(default_factory=lambda: {"phase_s": 5.0})  # debug=smoke budget


def case_table(setup: Setup, runs: dict[str, dict]) -> list[dict]:
    """One row per case: what it is (model, feedback, true-plant parameters) and its worst phase-end error."""
    rows = []
    for c in setup.cases:
        m = runs[c.name]
        worst = None
        if not m["diverged"]:
            worst = [max(abs(p[j]) for p in m["phase_end_error_pct"]) for j in range(len(setup.plant.state_names))]
        overrides = {**(c.plant_params or {}), **{f"{k}_scale": v for k, v in (c.plant_scale or {}).items()}}
        rows.append(
            {
                "case": c.name,
                "model": c.model,
                "feedback": c.feedback,
                "perturbed": c.perturbed,
                "plant": overrides,
                "max_abs_phase_end_error_pct": worst,
                "diverged": m["diverged"],
            }
        )
    return rows


def _significant(x: float, digits: int = 6) -> float | None:
    """``x`` to ``digits`` significant digits (a minimiser needs resolution near zero); None if not finite."""
    return None if not math.isfinite(x) else float(f"{x:.{digits}g}")


def summary(setup: Setup, result: RolloutResult, table: list[dict]) -> dict[str, float | int | None]:
    """What a sweeper minimises (``optimized_metric``): over the cases that use the configured model
    with feedback (all cases if none does), the worst |phase-end error| of the first state and the
    worst RMS error of the first state, in %, to 6 significant digits; ``None`` if one diverged."""
    rows = [i for i, c in enumerate(setup.cases) if c.model == "network" and c.feedback] or list(range(len(table)))
    diverged = bool(result.diverged[rows].any())
    end = result.phase_end_error_pct[:, rows, 0].abs().max()
    rms = result.rms_error_pct[rows, 0].max()
    return {
        "worst_phase_end_abs_error_pct": None if diverged else _significant(float(end)),
        "worst_rms_error_pct": None if diverged else _significant(float(rms)),
        "diverged": sum(int(r["diverged"]) for r in table),
    }


def tracking_outputs(ctx: RunContext, setup: Setup, result: RolloutResult, title: str, step: int = 0) -> dict:
    """Metrics of a recorded tracking rollout, its per-control-step TensorBoard curves and its figure."""
    names = [c.name for c in setup.cases]
    plant = setup.plant
    runs = case_metrics(result, names)
    table = case_table(setup, runs)
    metrics = {
        "experiment": str(ctx.cfg.experiment.name),
        "runs": runs,
        "table": table,
        "summary": summary(setup, result, table),
        "env_steps_per_s": round(result.env_steps_per_s, 1),
    }
    logger = ctx.logger
    logger.trajectories(result, names, plant.state_names, plant.control_names, prefix="track" if not step else "eval")
    for name, m in runs.items():
        for p, errs in enumerate(m["phase_end_error_pct"]):
            for s, e in zip(plant.state_names, errs):
                if e is not None:
                    logger.record(f"metrics/{name}/phase{p + 1}_end_error_pct/{s}", e)
        logger.record(f"metrics/{name}/diverged", m["diverged"])
    logger.record("perf/env_steps_per_s", result.env_steps_per_s)
    logger.dump(step)
    if ctx.wants_figures:
        ideal = torch.stack([plant.inverse(qs, torch.zeros_like(qs)) for qs in result.q_star])
        fig = tracking_figure(result, names, plant.state_names, plant.control_names, ideal, title=title)
        ctx.figure(str(ctx.cfg.experiment.name), fig, step=step, tag="figures/tracking")
    return metrics


class Tracking(Experiment):
    """The set-point protocol of ``experiment`` (q0, set-points, phases) over ``experiment.cases``,
    one episode per case in one batched rollout; the checkpoint holds the model the cases used."""

    schema: ClassVar[type] = TrackingConfig
    schema_name: ClassVar[str] = "tracking"

    def __init__(self, cfg, network: InverseModel | None = None) -> None:  # noqa: ANN001 - DictConfig
        super().__init__(cfg, network)
        self.setup = build(cfg, network=network)
        self.network = self.setup.network

    def run(self, ctx: RunContext) -> dict:
        setup = self.setup
        log.info(
            "sdsnet %s | %s | plant %s | %s",
            sdsnet.__version__,
            ctx.cfg.experiment.name,
            setup.nominal,
            setup.perturbation.describe(),
        )
        result = simulate(ctx.cfg, setup, generator=ctx.generator())
        title = f"{ctx.cfg.experiment.name}: {setup.perturbation.describe()}"
        metrics = tracking_outputs(ctx, setup, result, title)
        ctx.checkpoint(setup.network, setup.controller.episode_state())
        log.info("\n%s", format_table(metrics["runs"], setup.plant.state_names))
        log.info("%.3g env-steps/s", result.env_steps_per_s)
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "setup": self.setup, "network": self.setup.network}

    def benchmark(self, contenders: list, reference=None):  # noqa: ANN001, ANN201 - DictConfig, PreparedBenchmark
        """Every contender (``sdsnet.run.benchmark.Contender``) on this protocol and model beside its
        reference on the exact model — its own twin, or the shared ``reference`` controller — in one
        batched rollout (a ``PreparedBenchmark``: built and validated, nothing runs here)."""
        from omegaconf import open_dict

        from sdsnet.run.benchmark import PreparedBenchmark, controller_bank, pairs, tracking_row, with_bank

        labels = [c.label for c in contenders]
        refs = ["reference"] if reference is not None else [f"{label}_exact" for label in labels]
        if not labels or len(set(labels + refs)) != len(labels) + len(refs):
            raise ValueError(f"benchmark: contenders {labels} must be one or more distinct names (not {refs})")
        cfg = self.cfg.copy()
        with open_dict(cfg):
            cases = {n: CaseSpec(model="network") for n in labels}
            cfg.experiment.cases = {**cases, **{n: CaseSpec(model="exact") for n in refs}}
        setup = build(cfg, network=self.network)
        bank, by_label = controller_bank(contenders, setup.model, float(cfg.sim.control_dt), setup.plant, reference)
        layout = pairs(len(labels), reference is not None)
        name = str(cfg.experiment.name)

        def table(result: RolloutResult) -> list[dict]:
            return [tracking_row(result, i, r, name, label) for label, (i, r) in zip(labels, layout)]

        return PreparedBenchmark(cfg, with_bank(setup, bank), labels, layout, table, by_label)
