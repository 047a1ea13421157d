"""Checkpoints: tensors and primitives only (``torch.load(..., weights_only=True)``), written atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

import sdsnet

FORMAT = "sdsnet-checkpoint-v1"


class CheckpointError(Exception):
    """A checkpoint that is missing, truncated, corrupted or not an sdsnet checkpoint."""


def save_checkpoint(path: Path | str, payload: dict) -> Path:
    """Write ``payload`` (plus format and package version) to ``path`` via a temp file and rename.

    ``payload`` must hold only tensors, containers and primitives; a failure leaves no file behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = {"format": FORMAT, "version": sdsnet.__version__, **payload}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(full, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def run_checkpoint(
    path: Path | str,
    cfg: object,
    network: torch.nn.Module,
    controller_state: dict[str, torch.Tensor] | None = None,
    **extra: object,
) -> Path:
    """Write a run's checkpoint: the resolved config, the network's class and tensors (on the CPU),
    the controller's state, the plant class and any ``extra`` entries (tensors and primitives)."""
    from omegaconf import OmegaConf

    return save_checkpoint(
        path,
        {
            "config": OmegaConf.to_container(cfg, resolve=True),
            "model_class": f"{type(network).__module__}.{type(network).__qualname__}",
            "model_state": {k: v.detach().cpu().clone() for k, v in network.state_dict().items()},
            "controller_state": {k: v.detach().cpu().clone() for k, v in (controller_state or {}).items()},
            "plant_class": cfg.plant._target_,
            **extra,
        },
    )


REQUIRED = ("config", "model_state", "controller_state", "version")


def load_checkpoint(path: Path | str) -> dict:
    """Load and check a checkpoint; ``CheckpointError`` with a one-line reason otherwise."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for truncated / foreign files
        text = str(exc).strip()
        reason = text.splitlines()[0].split(". ")[0] if text else type(exc).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read (truncated, corrupted or not a torch file): {reason}"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not an sdsnet checkpoint (expected format {FORMAT!r})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} is incomplete: missing {missing}")
    return data
