"""Objects built from a checkpoint's plain config nodes through ``sdsnet.registry``: a node's
``_target_`` names a registered class (never imported), its plain values are the constructor's
arguments. Shared by the format upgrades (``sdsnet.run.checkpoint``) and the rebuilding
(``sdsnet.run.rebuild``)."""

from __future__ import annotations

import copy

import torch

from sdsnet import registry
from sdsnet.plants.base import ControlAffinePlant


def plain_kwargs(node: dict) -> dict:
    """A config node's constructor arguments: its plain values (copied), without ``_target_`` / ``_partial_``."""
    return copy.deepcopy({k: v for k, v in node.items() if k not in ("_target_", "_partial_")})


def construct(kind: str, node: object, key: str, **runtime: object) -> object:
    """The registered ``kind`` class named by ``node['_target_']``, built from ``node``'s plain values."""
    if not isinstance(node, dict):
        raise ValueError(f"{key}: no config")
    cls = registry.lookup(kind, node.get("_target_"))
    if cls is None:
        raise ValueError(f"{key}._target_={node.get('_target_')!r} is not a registered sdsnet {kind}")
    return cls(**{**plain_kwargs(node), **runtime})


def build_saved_plant(config: dict, device: torch.device | str, dtype: torch.dtype) -> ControlAffinePlant:
    """The saved plant, its contract checked (``ControlAffinePlant.check_contract``) as a run's is."""
    plant = construct("plant", config.get("plant"), "plant", dtype=dtype, device=device)
    plant.check_contract()
    return plant


def saved_sizes(data: dict) -> tuple[int, int]:
    """``(n, m)`` of a checkpoint: its own, else those of the saved plant (built from the registry)."""
    if "n" in data and "m" in data:
        return int(data["n"]), int(data["m"])
    plant = build_saved_plant(data["config"], "cpu", torch.float64)
    return int(plant.n), int(plant.m)
