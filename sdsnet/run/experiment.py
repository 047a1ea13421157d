"""Train and evaluate as plain functions of a resolved config (the scripts only wrap them in Hydra)."""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

import sdsnet
from sdsnet.run.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sdsnet.run.figures import tracking_figure
from sdsnet.run.logger import RunLogger
from sdsnet.run.metrics import case_metrics, format_table, write_json
from sdsnet.run.setup import Setup, build, is_learned
from sdsnet.sim.rollout import RolloutResult, rollout

log = logging.getLogger("sdsnet")


def _simulate(cfg: DictConfig, setup: Setup) -> RolloutResult:
    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    with torch.no_grad():
        return rollout(
            setup.plant,
            setup.controller,
            setup.protocol,
            record=True,
            measurement_noise=float(cfg.sim.measurement_noise),
            generator=generator,
        )


def _write_outputs(cfg: DictConfig, setup: Setup, result: RolloutResult, out_dir: Path, extra: dict) -> dict:
    """metrics.json, the figure, TensorBoard events, the resolved config and the checkpoint."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [c.name for c in setup.cases]
    plant = setup.plant
    runs = case_metrics(result, names)
    metrics = {
        "experiment": str(cfg.experiment.name),
        "runs": runs,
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
        save_checkpoint(
            out_dir / "checkpoint.pt",
            {
                "config": OmegaConf.to_container(cfg, resolve=True),
                "model_class": f"{type(setup.network).__module__}.{type(setup.network).__qualname__}",
                "model_state": {k: v.detach().cpu().clone() for k, v in setup.network.state_dict().items()},
                "controller_state": {k: v.detach().cpu().clone() for k, v in setup.controller.state_dict().items()},
                "plant_class": cfg.plant._target_,
            },
        )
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
    result = _simulate(cfg, setup)
    metrics = _write_outputs(cfg, setup, result, out_dir, {})
    log.info("\n%s", format_table(metrics["runs"], setup.plant.state_names))
    log.info("%.3g env-steps/s; outputs in %s", result.env_steps_per_s, out_dir)
    return metrics


def evaluate(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Rebuild the network and controller from ``cfg.checkpoint`` and run ``cfg.experiment`` with them.

    The plant, perturbation and experiment come from ``cfg``; the network's tensors and the
    controller's config come from the checkpoint (episodes start with w = 0).
    """
    out_dir = Path(out_dir)
    if OmegaConf.is_missing(cfg, "checkpoint") or not cfg.checkpoint:
        raise CheckpointError("checkpoint=PATH is required (a checkpoint.pt written by scripts/train.py)")
    ckpt = load_checkpoint(cfg.checkpoint)
    saved = ckpt["config"]
    if not isinstance(saved, dict) or "network" not in saved or "controller" not in saved or "plant" not in saved:
        raise CheckpointError(f"checkpoint {cfg.checkpoint} has no network/controller/plant config")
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
    result = _simulate(cfg, setup)
    eval_cfg = OmegaConf.merge(cfg, {"network": net_cfg, "controller": ctl_cfg})
    metrics = _write_outputs(eval_cfg, setup, result, out_dir, {"checkpoint": str(cfg.checkpoint)})
    log.info("\n%s", format_table(metrics["runs"], setup.plant.state_names))
    return metrics
