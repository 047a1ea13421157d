"""Run an analysis: ``python scripts/analyze.py experiment=sp_arm|gain_study|noise [checkpoint=PATH]``."""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from sdsnet.run import CheckpointError
from sdsnet.run.analysis import analyze


@hydra.main(version_base="1.3", config_path="../conf", config_name="analyze")
def main(cfg: DictConfig) -> None:
    try:
        analyze(cfg, HydraConfig.get().runtime.output_dir)
    except (CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
