"""Console entry points (``sdsnet-train``, ``sdsnet-evaluate``, ``sdsnet-analyze``, ``sdsnet-bench``).

Each is a thin Hydra application over the configs shipped in the package (``pkg://sdsnet.conf``);
the work is done by the plain functions of ``sdsnet.run``, which tests call without a subprocess.
A bad value or checkpoint ends the command with one line on stderr and exit status 2; the value
of ``optimized_metric`` (when set) is returned so a Hydra sweeper can minimise it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from sdsnet.run.config import CONFIG_PATH


def _entry(config_name: str, fn_name: str) -> Callable[[], None]:
    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=config_name)
    def main(cfg: DictConfig) -> float | None:
        import sdsnet.run as run
        from sdsnet.run.checkpoint import CheckpointError

        try:
            metrics, _ = getattr(run, fn_name)(cfg, HydraConfig.get().runtime.output_dir)
        except (CheckpointError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            if HydraConfig.get().mode.name == "MULTIRUN":
                raise  # a sweep records the failed job and goes on
            sys.exit(2)
        return run.metric_value(metrics, cfg.get("optimized_metric"))

    return main


train = _entry("train", "train")
evaluate = _entry("evaluate", "evaluate")
analyze = _entry("analyze", "analyze")


def bench() -> None:
    """``sdsnet-bench``: the rollout benchmark (``scripts/bench.py``'s options)."""
    from sdsnet.bench import main

    main()
