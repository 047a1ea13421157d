"""The set-point tracking protocol every tracking-type experiment shares: its schema
(``TrackingConfig``, which ``learn``, ``arm_grasp`` and a plugin's experiment extend) and the outputs
of one recorded tracking rollout (``tracking_outputs``: metrics, the case table, the sweeper's summary,
TensorBoard curves, the figure). The experiments themselves live in ``sdsnet.experiments``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import MISSING

from sdsnet.run.builders import Setup
from sdsnet.run.context import RunContext
from sdsnet.run.figures import tracking_figure
from sdsnet.run.metrics import case_metrics
from sdsnet.sim.rollout import RolloutResult


@dataclass
class TrackingConfig:
    """``experiment:`` of a tracking run: the protocol (often composed from ``protocol/``) and the cases."""

    _target_: str = "sdsnet.experiments.tracking.Tracking"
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
