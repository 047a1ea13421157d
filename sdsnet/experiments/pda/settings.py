"""The schema of ``pda_obstacles`` (``Settings``) and its range checks: what the world's functions
(``sdsnet.experiments.pda.world``) and the experiment (``sdsnet.experiments.pda.obstacles``) read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf

from sdsnet.geometry import as_rects
from sdsnet.models.pda import PLAN_MODES
from sdsnet.run.checks import check_bool, check_choice, check_float, check_int

INHIBITION_MODES = ("edges", "nodes", "none")
Rect = tuple[float, float, float, float]


@dataclass
class Settings:
    """``experiment:`` of ``pda_obstacles`` (the schema); ``from_cfg`` checks the ranges."""

    _target_: str = "sdsnet.experiments.pda.obstacles.PdaObstacles"
    name: str = MISSING
    # learning: motor babbling
    babbling_steps: int = MISSING  # action–response pairs (samples)
    babblers: int = MISSING  # babbling plants in parallel
    tau: float = MISSING  # s each random action is held
    substeps: int = MISSING  # Euler substeps per move (walls are detected per substep)
    action_scale: float = MISSING  # babbling actions uniform in [-a, a]^m
    # the world: rectangles [x0, x1, y0, y1] (one may be given flat)
    walls: list[Any] = field(default_factory=list)
    new_obstacle: list[Any] = field(default_factory=list)
    # evaluation
    pairs: int = MISSING
    opposite_fraction: float = MISSING
    margin: float = MISSING
    min_distance: float = MISSING
    max_steps: int = MISSING
    step_s: float = MISSING
    reach_radius: float = MISSING
    inhibition: str = "edges"  # edges | nodes | none
    readout: str = "action"  # one of sdsnet.models.pda.PLAN_MODES
    reset_on_contact: bool = True
    smoke: dict[str, Any] = field(default_factory=lambda: {"babbling_steps": 2000, "pairs": 10})

    @classmethod
    def from_cfg(cls, exp: DictConfig) -> Settings:
        """Check every ``experiment`` value before anything is learnt (``ValueError`` naming the key)."""
        return cls(
            name=str(exp.get("name")),
            babbling_steps=check_int(exp, "babbling_steps", 1),
            babblers=check_int(exp, "babblers", 1),
            tau=check_float(exp, "tau", 0.0),
            substeps=check_int(exp, "substeps", 1),
            action_scale=check_float(exp, "action_scale", 0.0),
            walls=_rects(exp, "walls"),
            new_obstacle=_rects(exp, "new_obstacle"),
            pairs=check_int(exp, "pairs", 1),
            opposite_fraction=check_float(exp, "opposite_fraction", 0.0, 1.0, low_open=False),
            margin=check_float(exp, "margin", 0.0, 0.25, low_open=False),
            min_distance=check_float(exp, "min_distance", 0.0, 1.0, low_open=False),
            max_steps=check_int(exp, "max_steps", 1),
            step_s=check_float(exp, "step_s", 0.0),
            reach_radius=check_float(exp, "reach_radius", 0.0, 1.0, low_open=False),
            inhibition=check_choice(exp, "inhibition", INHIBITION_MODES),
            readout=check_choice(exp, "readout", PLAN_MODES),
            reset_on_contact=check_bool(exp, "reset_on_contact"),
        )


def _rects(exp: DictConfig, key: str) -> list[Rect]:
    raw = exp.get(key)
    raw = OmegaConf.to_container(raw, resolve=True) if OmegaConf.is_config(raw) else raw
    if raw is None:
        return []
    if not isinstance(raw, (list, tuple)):
        raise ValueError(f"experiment.{key}={raw!r} must be a list of rectangles [x0, x1, y0, y1]")
    if raw and not isinstance(raw[0], (list, tuple)):
        raw = [raw]  # one rectangle given flat
    rects = as_rects(raw, f"experiment.{key}")
    for k, (x0, x1, y0, y1) in enumerate(rects):
        if x1 <= 0 or x0 >= 1 or y1 <= 0 or y0 >= 1:
            raise ValueError(f"experiment.{key}[{k}]={[x0, x1, y0, y1]} does not meet the unit square")
    return rects
