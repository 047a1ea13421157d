"""The sizes of ``experiment=param_efficiency``'s sweep: each size's network config, its checked
numbers (``experiment.<key>`` named in every error) and ``Size``, what the experiment keeps of a size."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import DictConfig

from sdsnet.experiments.param_efficiency import report
from sdsnet.run.builders import is_learned
from sdsnet.run.config import group_config


def number(key: str, value: object, low: float = 0.0, strict: bool = True) -> float:
    return report.check_number(f"experiment.{key}", value, low, strict)


def precisions(key: str, raw: object) -> list[float]:
    values = list(raw) if isinstance(raw, (list, tuple)) else None
    if not values:
        raise ValueError(f"experiment.{key}={raw!r} must be a non-empty list of numbers > 0 (RMS error, %)")
    return [number(key, v) for v in values]


def network_config(name: str, spec: dict, value: object) -> DictConfig:
    """``conf/network/<name>.yaml`` with ``spec["key"]=value`` and ``spec["overrides"]`` applied."""
    try:
        cfg = group_config("network", name)
    except ValueError as exc:
        raise ValueError(f"experiment.sweep.{name}: {exc}") from exc
    if not is_learned(cfg):
        raise ValueError(f"experiment.sweep.{name}: network={name} has nothing to learn; use a learnt network")
    for k in [spec["key"], *(spec.get("overrides") or {}), *([spec["anneal_key"]] if spec.get("anneal_key") else [])]:
        if k not in cfg:
            raise ValueError(f"experiment.sweep.{name}: {k!r} is not a key of network={name}; keys: {sorted(cfg)}")
    cfg[spec["key"]] = value
    for k, v in (spec.get("overrides") or {}).items():
        cfg[k] = v
    return cfg


@dataclass
class Size:
    """One size of the sweep: its network and value, its units and budget (from the first seed's build)."""

    network: str
    value: object
    spec: dict
    grows: bool  # units added on demand (the budget is set after babbling)
    units: int  # at construction (0 for a network that grows)
    episodes: int  # the budget (the floor for a network that grows)
