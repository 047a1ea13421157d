"""``experiment=sp_arm``: sign-properness as a tool (SPEC §0.3, §2.3) — ``D = A_true ∂p/∂q̇`` over a
grid (or random draws) of the state for each case of ``experiment.sp_cases``, ``λ_min(D + Dᵀ)`` in the
Euclidean metric and in the model-inertia metric. ``python scripts/analyze.py experiment=sp_arm
[checkpoint=PATH]``: with a checkpoint, its network is the model of every case."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from omegaconf import MISSING, DictConfig, OmegaConf  # noqa: E402

from sdsnet.analysis.sp import SPReport, analysis_grid, sample_states, sp_report  # noqa: E402
from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.perturbations.mismatch import Perturbation  # noqa: E402
from sdsnet.plants.base import ControlAffinePlant  # noqa: E402
from sdsnet.registry import register  # noqa: E402
from sdsnet.run.builders import build_perturbation, build_plant, make_network, runtime  # noqa: E402
from sdsnet.run.checks import check_keys  # noqa: E402
from sdsnet.run.context import RunContext, stream_generator  # noqa: E402
from sdsnet.run.experiment import Experiment  # noqa: E402
from sdsnet.run.rebuild import checkpoint_network  # noqa: E402

log = logging.getLogger("sdsnet")


@dataclass
class GridSpec:
    """``experiment.grid``: the box of analysis states, one value per state on each side."""

    low: list[float] = MISSING
    high: list[float] = MISSING
    points: Any = 9  # per dimension: one integer for all, or one per state (1 takes the box centre)
    samples: Optional[int] = None  # noqa: UP007, UP045 - N random states from the box instead of the grid


@dataclass
class SPCase:
    """One entry of ``experiment.sp_cases``: parameters of the model and of the true plant (over nominal)."""

    model: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)


@dataclass
class SpArmConfig:
    """``experiment:`` of the sign-properness analysis."""

    _target_: str = "sdsnet.experiments.sp_arm.SpArm"
    name: str = MISSING
    grid: GridSpec = field(default_factory=GridSpec)
    sp_cases: dict[str, SPCase] = field(default_factory=dict)
    smoke: dict[str, Any] = field(default_factory=lambda: {"grid.points": [1, 9, 1, 1]})




def sp_states(cfg: DictConfig, plant: ControlAffinePlant) -> torch.Tensor:
    """The analysis states from ``experiment.grid``: a regular grid (``points``) or ``samples`` random
    draws (the run's main random stream)."""
    grid = cfg.experiment.grid
    if OmegaConf.is_missing(grid, "low") or OmegaConf.is_missing(grid, "high"):
        raise ValueError(f"experiment.grid: needs low and high ({plant.n} values each: {', '.join(plant.state_names)})")
    g = check_keys(grid, GridSpec, "experiment.grid")
    if g.get("samples") is not None:
        gen = stream_generator(int(cfg.seed), "main")
        return sample_states(plant, g["low"], g["high"], int(g["samples"]), gen, key="experiment.grid")
    return analysis_grid(plant, g["low"], g["high"], g["points"], key="experiment.grid")




class SpArm(Experiment):
    """``D = A_true ∂p/∂q̇`` over the analysis states for each case of ``experiment.sp_cases``.

    A case sets parameters of the model (``model``) and of the true plant (``plant``) over the
    nominal plant (after ``perturbation``'s model changes). With ``checkpoint=PATH`` (or a network
    given by ``sdsnet.run.evaluate``) the model of every case is that network (the cases' ``model``
    entries are then ignored). Nothing is learnt: no checkpoint is written.
    """

    schema: ClassVar[type] = SpArmConfig
    schema_name: ClassVar[str] = "sp_arm"

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        device, dtype = runtime(cfg)
        self.nominal = nominal = build_plant(cfg, device, dtype)
        perturbation = build_perturbation(cfg, nominal)
        self.states = sp_states(cfg, nominal)
        if not cfg.experiment.sp_cases:
            raise ValueError("experiment.sp_cases: needs at least one case {name: {model: {...}, plant: {...}}}")
        ckpt_path = cfg.get("checkpoint")
        if network is None and ckpt_path:
            network = checkpoint_network(cfg, str(ckpt_path), device, dtype)
        if network is not None:
            network = network.to(device=device, dtype=dtype)
        self.network = network
        self.cases: dict[str, tuple[InverseModel, ControlAffinePlant]] = {}
        for name, spec in OmegaConf.to_container(cfg.experiment.sp_cases, resolve=True).items():
            spec = check_keys(spec, SPCase, f"experiment.sp_cases.{name}")
            try:
                true_plant = nominal.with_params(**(spec.get("plant") or {}))
                if network is not None:
                    model = network
                else:
                    model_plant = perturbation.model_plant(nominal).with_params(**(spec.get("model") or {}))
                    model = make_network(cfg.network, model_plant, Perturbation(), None)
            except ValueError as exc:
                raise ValueError(f"experiment.sp_cases.{name}: {exc}") from exc
            self.cases[str(name)] = (model, true_plant)
        if ckpt_path:
            self.model_text = str(ckpt_path)
        elif network is not None:
            self.model_text = type(network).__name__
        else:
            self.model_text = f"{cfg.network._target_} ({perturbation.describe()})"

    def run(self, ctx: RunContext) -> dict:
        reports: dict[str, SPReport] = {}
        summary: dict[str, dict] = {}
        start = time.perf_counter()
        for name, (model, true_plant) in self.cases.items():
            reports[name] = report = sp_report(model, true_plant, self.states)
            summary[name] = s = report.summary()
            log.info(
                "sp %-16s λ_min euclidean %s  weighted %s  sign-proper %s",
                name,
                s["lambda_min_euclidean"],
                s["lambda_min_weighted"],
                s["sign_proper"],
            )
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "model": self.model_text,
            "sp": summary,
            "states": int(self.states.shape[0]),
            "free_index": list(next(iter(reports.values())).index),
            "wall_s": round(time.perf_counter() - start, 3),
        }
        for name, s in summary.items():
            for key in ("lambda_min_euclidean", "lambda_min_weighted", "fraction_not_sign_proper"):
                if s.get(key) is not None:
                    ctx.logger.record(f"sp/{name}/{key}", s[key])
            ctx.logger.record(f"sp/{name}/sign_proper", float(s["sign_proper"]))
        ctx.logger.dump(0)
        if ctx.wants_figures:
            ctx.figure(str(ctx.cfg.experiment.name), sp_figure(reports, self.nominal))
        return metrics

    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "network": self.network, "states": self.states, "cases": self.cases}


def sp_figure(reports: dict[str, SPReport], plant: ControlAffinePlant) -> Figure:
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


register("experiment", SpArm, "sdsnet.run.sp_arm.SpArm")  # the name before sdsnet.experiments
