"""Train and evaluate as plain functions of a resolved config (the scripts only wrap them in Hydra)."""

from __future__ import annotations

import importlib
import logging
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf, open_dict

import sdsnet
from sdsnet.run.checkpoint import CheckpointError, load_checkpoint, run_checkpoint
from sdsnet.run.figures import tracking_figure
from sdsnet.run.logger import RunLogger
from sdsnet.run.metrics import case_metrics, format_table, write_json
from sdsnet.run.setup import Setup, build, is_learned, simulate
from sdsnet.sim.rollout import RolloutResult

log = logging.getLogger("sdsnet")


def _table(setup: Setup, runs: dict[str, dict]) -> list[dict]:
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


def _write_outputs(cfg: DictConfig, setup: Setup, result: RolloutResult, out_dir: Path, extra: dict) -> dict:
    """metrics.json, the figure, TensorBoard events, the resolved config and the checkpoint."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [c.name for c in setup.cases]
    plant = setup.plant
    runs = case_metrics(result, names)
    metrics = {
        "experiment": str(cfg.experiment.name),
        "runs": runs,
        "table": _table(setup, runs),
        "env_steps_per_s": round(result.env_steps_per_s, 1),
        **extra,
    }
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + OmegaConf.to_yaml(cfg, resolve=True) + "\n```")
    logger.trajectories(result, names, plant.state_names, plant.control_names)
    for name, m in runs.items():
        for p, errs in enumerate(m["phase_end_error_pct"]):
            for s, e in zip(plant.state_names, errs):
                if e is not None:
                    logger.record(f"metrics/{name}/phase{p + 1}_end_error_pct/{s}", e)
        logger.record(f"metrics/{name}/diverged", m["diverged"])
    logger.record("perf/env_steps_per_s", result.env_steps_per_s)
    logger.dump(0)
    if bool(cfg.output.figure) or bool(cfg.output.tensorboard):
        ideal = torch.stack([plant.inverse(qs, torch.zeros_like(qs)) for qs in result.q_star])
        fig = tracking_figure(
            result,
            names,
            plant.state_names,
            plant.control_names,
            ideal,
            title=f"{cfg.experiment.name}: {setup.perturbation.describe()}",
        )
        logger.figure("figures/tracking", fig)
        if bool(cfg.output.figure):
            fig.savefig(out_dir / f"{cfg.experiment.name}.png", dpi=110)
        plt.close(fig)
    logger.close()

    if bool(cfg.output.checkpoint):
        run_checkpoint(out_dir / "checkpoint.pt", cfg, setup.network, setup.controller.state_dict())
    write_json(out_dir / "metrics.json", metrics)
    return metrics


def train(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Run the configured experiment; returns its metrics dict.

    ``experiment.runner`` names the function that runs it (``runner(cfg, out_dir) -> metrics``);
    without one, the tracking experiment below runs (build → batched rollout → outputs).
    """
    runner = cfg.experiment.get("runner")
    if cfg.get("resume"):  # the checkpoint's experiment decides what continues
        saved = load_checkpoint(cfg.resume)["config"]
        runner = saved.get("experiment", {}).get("runner")
        if not runner:
            raise CheckpointError(f"resume={cfg.resume}: the checkpoint is not from an online-learning run")
    if runner:
        try:
            fn = get_method(str(runner))
        except Exception as exc:
            raise ValueError(f"experiment.runner={runner!r} cannot be imported: {exc}") from exc
        return fn(cfg, Path(out_dir))
    return run_tracking(cfg, out_dir)


def prepare(cfg: DictConfig) -> object:
    """Build and validate everything ``cfg`` would run, without running it.

    The tracking experiment returns its ``Setup``; an experiment with a ``runner`` returns what the
    runner module's ``prepare(cfg)`` returns (every runner module defines one).
    """
    runner = cfg.experiment.get("runner")
    if not runner:
        return build(cfg)
    module_name = str(runner).rsplit(".", 1)[0]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"experiment.runner={runner!r} cannot be imported: {exc}") from exc
    if not hasattr(module, "prepare"):
        raise ValueError(f"experiment.runner={runner!r}: module {module_name} defines no prepare(cfg)")
    return module.prepare(cfg)


def run_tracking(cfg: DictConfig, out_dir: Path | str) -> dict:
    """The tracking experiment (Fig. 3 protocol): one batched rollout over the experiment's cases.

    Everything is validated before the simulation starts; the checkpoint is written only after
    the run succeeded.
    """
    out_dir = Path(out_dir)
    setup = build(cfg)
    log.info(
        "sdsnet %s | %s | plant %s | %s",
        sdsnet.__version__,
        cfg.experiment.name,
        setup.nominal,
        setup.perturbation.describe(),
    )
    result = simulate(cfg, setup)
    metrics = _write_outputs(cfg, setup, result, out_dir, {})
    log.info("\n%s", format_table(metrics["runs"], setup.plant.state_names))
    log.info("%.3g env-steps/s; outputs in %s", result.env_steps_per_s, out_dir)
    return metrics


PROTOCOL_GROUPS = ("experiment", "perturbation", "plant", "sim")


def _with_checkpoint_protocol(cfg: DictConfig, saved: dict) -> DictConfig:
    """Under a Hydra run without ``experiment=`` on the command line: the checkpoint's experiment,
    perturbation, plant and simulation settings, then the command line's overrides of their keys."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.override_parser.overrides_parser import OverridesParser

    if not HydraConfig.initialized():
        return cfg
    task = list(HydraConfig.get().overrides.task)
    overrides = OverridesParser.create().parse_overrides(task)
    keys = {o.key_or_group for o in overrides}
    if "experiment" in keys:
        return cfg
    groups = [o.key_or_group for o in overrides if o.key_or_group in PROTOCOL_GROUPS[1:]]
    if groups:
        raise ValueError(f"choosing {groups[0]}=... for an evaluation needs experiment=... too")
    merged = cfg.copy()
    with open_dict(merged):
        for g in PROTOCOL_GROUPS:
            if g in saved:
                merged[g] = saved[g]  # replaced whole, not merged
    for o in overrides:
        if o.key_or_group.split(".", 1)[0] in PROTOCOL_GROUPS:
            OmegaConf.update(merged, o.key_or_group, o.value(), force_add=True)
    return merged


def evaluate(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Rebuild the network and controller from ``cfg.checkpoint`` and run ``cfg.experiment`` with them.

    The network's tensors and the controller's config come from the checkpoint (episodes start
    with w = 0). The plant, perturbation, simulation and experiment come from ``cfg`` — except on
    the command line without ``experiment=``: then they are the checkpoint's own (the run is
    re-evaluated as it was trained), with the command line's ``key=value`` overrides of them applied.
    """
    out_dir = Path(out_dir)
    if OmegaConf.is_missing(cfg, "checkpoint") or not cfg.checkpoint:
        raise CheckpointError("checkpoint=PATH is required (a checkpoint.pt written by scripts/train.py)")
    ckpt = load_checkpoint(cfg.checkpoint)
    saved = ckpt["config"]
    if not isinstance(saved, dict) or "network" not in saved or "controller" not in saved or "plant" not in saved:
        raise CheckpointError(f"checkpoint {cfg.checkpoint} has no network/controller/plant config")
    cfg = _with_checkpoint_protocol(cfg, saved)
    if saved["plant"].get("_target_") != cfg.plant._target_:
        raise CheckpointError(
            f"checkpoint {cfg.checkpoint} was made for plant {saved['plant'].get('_target_')}, "
            f"but this evaluation uses {cfg.plant._target_}; pass the matching plant=..."
        )
    net_cfg = OmegaConf.create(saved["network"])
    ctl_cfg = OmegaConf.create(saved["controller"])
    region = ckpt.get("network_region") if is_learned(net_cfg) else None
    setup = build(cfg, network_cfg=net_cfg, controller_cfg=ctl_cfg, region=region)
    try:
        setup.network.load_state_dict({k: v.to(setup.device) for k, v in ckpt["model_state"].items()})
    except (RuntimeError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(f"checkpoint {cfg.checkpoint}: model tensors do not fit the network: {first}") from exc
    log.info("evaluating %s on %s (%s)", cfg.checkpoint, cfg.experiment.name, setup.perturbation.describe())
    result = simulate(cfg, setup)
    eval_cfg = cfg.copy()
    with open_dict(eval_cfg):  # the network and controller that actually ran: the checkpoint's
        eval_cfg.network = net_cfg
        eval_cfg.controller = ctl_cfg
    metrics = _write_outputs(eval_cfg, setup, result, out_dir, {"checkpoint": str(cfg.checkpoint)})
    log.info("\n%s", format_table(metrics["runs"], setup.plant.state_names))
    return metrics
