"""Range checks of an experiment's plain keys: a ``ValueError`` naming ``experiment.<key>``, the value
and the allowed range, raised before any work starts (the PDA experiments' settings); a node's keys
against its schema (``check_keys``), a list of seeds (``check_seeds``) and the schema of a perturbation
factor D (``FactorSpec``, shared by ``gain_study`` and ``uub``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf


def check_int(exp: DictConfig, key: str, low: int) -> int:
    """``experiment.<key>`` as an integer ``>= low`` (``ValueError`` naming the key and the value)."""
    value = exp.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"experiment.{key}={value!r} must be an integer >= {low}")
    return int(value)


def check_float(exp: DictConfig, key: str, low: float, high: float = math.inf, low_open: bool = True) -> float:
    """``experiment.<key>`` as a finite number in ``(low, high]`` (``[low, high]`` unless ``low_open``)."""
    value = exp.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ValueError(f"experiment.{key}={value!r} must be a finite number")
    v = float(value)
    if (v <= low if low_open else v < low) or v > high:
        raise ValueError(f"experiment.{key}={v} must be in {'(' if low_open else '['}{low}, {high}]")
    return v


def check_bool(exp: DictConfig, key: str) -> bool:
    """``experiment.<key>`` as ``true`` / ``false``."""
    value = exp.get(key)
    if not isinstance(value, bool):
        raise ValueError(f"experiment.{key}={value!r} must be true or false")
    return value


def check_choice(exp: DictConfig, key: str, allowed: tuple[str, ...]) -> str:
    """``experiment.<key>`` as one of ``allowed``."""
    value = exp.get(key)
    if value not in allowed:
        raise ValueError(f"experiment.{key}={value!r} is not known; allowed: {list(allowed)}")
    return str(value)


def is_subclass_path(target: object, base: type) -> bool:
    """Whether the class path ``target`` names a subclass of ``base`` (``False`` if it cannot be imported)."""
    try:
        cls = get_class(str(target))
    except Exception:  # noqa: BLE001 - hydra raises several types for a bad path
        return False
    return isinstance(cls, type) and issubclass(cls, base)


def check_positive(key: str, value: object, high: float = math.inf) -> float:
    """``value`` (the plain value at ``experiment.<key>``) as a float in (0, high]; else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= high:
        raise ValueError(f"experiment.{key}={value!r} must be a number in (0, {high}]")
    return float(value)


def check_pair(key: str, value: object) -> list[float]:
    """``value`` (the plain value at ``experiment.<key>``) as a list of 2 floats; else ``ValueError``."""
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(isinstance(v, (int, float)) for v in value):
        raise ValueError(f"experiment.{key}={value!r} must be a list of 2 numbers")
    return [float(v) for v in value]

def check_keys(node: DictConfig | dict, schema: type, key: str) -> dict:
    """``node`` as a plain dict, refusing keys that ``schema`` (a dataclass) does not have: the schema
    already refuses them at compose time, except those forced in with ``+key=value``."""
    raw = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node or {})
    allowed = set(schema.__dataclass_fields__)
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ValueError(f"{key}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    return raw


def check_seeds(exp: DictConfig) -> list[int]:
    """``experiment.seeds``: a non-empty list of distinct integers >= 0."""
    seeds = list(exp.seeds)
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if not seeds or bad or len(set(seeds)) != len(seeds):
        raise ValueError(f"experiment.seeds={seeds}: needs at least one seed, each an integer >= 0 and given once")
    return seeds


@dataclass
class FactorSpec:
    """One perturbation factor of ``experiment.sign_check.factors``: D = R(rotation_deg) diag(scale)."""

    rotation_deg: float = 0.0
    scale: Any = 1.0
