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
