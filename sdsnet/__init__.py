"""sdsnet: robust neurocontrol with static and dynamic state feedback (SDS) through inverse dynamics."""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Loaded on first use, so that ``import sdsnet`` stays light (no torch, no Hydra) and free of cycles.
_LAZY = {
    "load_checkpoint": ("sdsnet.run.rebuild", "open_checkpoint"),  # path -> Checkpoint (objects)
    "load_network": ("sdsnet.run.rebuild", "load_network"),  # path -> the network, ready to evaluate
    "Checkpoint": ("sdsnet.run.rebuild", "Checkpoint"),
    "CheckpointError": ("sdsnet.run.checkpoint", "CheckpointError"),
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> object:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sdsnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
