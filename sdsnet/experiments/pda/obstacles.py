"""The ``pda_obstacles`` experiment (SPEC §3.7): a PDA map learnt by motor babbling plans around walls.

One run: learn the map from random actions of parallel babbling plants (GDL by neural gas,
geometrical connections by competitive Hebbian learning, control connections by Hebbian
association), then drive the plant between start/target pairs, all pairs as one batch, with the
diffusion field computed once per plan (start node = source, target node = sink):

* ``inhibited``: the wall's geometrical connections are inhibited (``experiment.inhibition``);
* ``no_inhibition``: the same walls, nothing inhibited;
* ``new_obstacle``: a block unseen during learning is added to the plant and its connections are
  inhibited (no retraining), over the pairs whose straight segment crosses it; also reported
  with the block present but not signalled (``unsignalled``).

``evaluate`` (``scripts/evaluate.py checkpoint=<run>/checkpoint.pt``) runs the same planning
episodes with a saved map, without babbling. The world's pieces are in ``sdsnet.experiments.pda.world``.
"""

from __future__ import annotations

import logging
import time
from typing import Any, ClassVar

import torch
from omegaconf import DictConfig

from sdsnet.experiments.pda.settings import Settings
from sdsnet.experiments.pda.world import (
    babble,
    draw_pairs,
    inhibition,
    learn_map,
    obstacles_figure,
    record_wall,
    run_episodes,
    segments_cross,
    summary,
)
from sdsnet.models.base import InverseModel
from sdsnet.models.pda import PDAMap
from sdsnet.plants.rotation2d import Rotation2D
from sdsnet.registry import register
from sdsnet.run.builders import instantiate_checked, runtime
from sdsnet.run.checks import is_subclass_path
from sdsnet.run.context import RunContext
from sdsnet.run.experiment import Experiment

log = logging.getLogger("sdsnet")

class PdaObstacles(Experiment):
    """Learn the PDA map by babbling, then the batched planning episodes (walls inhibited, no
    inhibition, a new obstacle signalled and not); the checkpoint holds the map and its region."""

    schema: ClassVar[type] = Settings
    schema_name: ClassVar[str] = "pda_obstacles"

    def __init__(self, cfg: DictConfig, network: InverseModel | None = None) -> None:
        super().__init__(cfg, network)
        self.settings = s = Settings.from_cfg(cfg.experiment)
        device, dtype = runtime(cfg)
        if not is_subclass_path(cfg.plant._target_, Rotation2D):
            raise ValueError(f"plant={cfg.plant._target_}: pda_obstacles needs plant=rotation2d (walls, move)")
        plant = instantiate_checked(cfg.plant, "plant", dtype=dtype, device=device, walls=s.walls)
        self.network_kwargs: dict[str, Any] = {}  # constructor arguments beyond the config (for the checkpoint)
        if network is None:
            if not is_subclass_path(cfg.network._target_, PDAMap):
                raise ValueError(f"network={cfg.network._target_}: pda_obstacles needs network=pda")
            if "anneal_steps" in cfg.network and cfg.network.anneal_steps is None:
                self.network_kwargs["anneal_steps"] = s.babbling_steps
            network = instantiate_checked(
                cfg.network,
                "network",
                n=plant.n,
                m=plant.m,
                region_low=list(plant.domain_low),
                region_high=list(plant.domain_high),
                **self.network_kwargs,
            )
        elif not isinstance(network, PDAMap):
            raise ValueError(f"network={type(network).__name__}: pda_obstacles needs network=pda (a PDA map)")
        if (network.n, network.m) != (plant.n, plant.m):
            raise ValueError(f"network: a PDA map of n={network.n}, m={network.m} cannot plan on {plant}")
        self.plant = plant
        self.network: PDAMap = network.to(device=device, dtype=dtype)

    # ------------------------------------------------------------------------------ the run
    def run(self, ctx: RunContext) -> dict:
        """Pairs first (so they do not depend on the babbling budget), babbling, learning, planning."""
        wall_start = time.perf_counter()
        s, plant, network = self.settings, self.plant, self.network
        log.info(
            "pda_obstacles | %s | %s nodes (%s), %d babbling steps", plant, network.units, network.gdl, s.babbling_steps
        )
        generator = ctx.generator()  # the main stream: the pairs, then the babbling
        start, target = draw_pairs(plant, s, generator)
        learn_start = time.perf_counter()
        data = babble(plant, s, generator)
        learn_stats = learn_map(network, data, s)
        learn_s = time.perf_counter() - learn_start
        metrics, panels = self._plan(ctx, start, target)
        metrics.update(
            babbling_steps=s.babbling_steps,
            quantisation_error=round(learn_stats["quantisation_error"], 8),
            associated_fraction=round(learn_stats["associated"], 6),
            contact_fraction=round(learn_stats["contact_fraction"], 6),
            learn_s=round(learn_s, 3),
        )
        self._outputs(ctx, metrics, panels)
        ctx.checkpoint(
            network,
            network_region=[list(plant.domain_low), list(plant.domain_high)],
            network_kwargs=self.network_kwargs,
        )
        return record_wall(ctx, metrics, wall_start)

    def evaluate(self, ctx: RunContext) -> dict:
        """The planning episodes with the given map (a checkpoint's), no babbling; the same pairs."""
        wall_start = time.perf_counter()
        start, target = draw_pairs(self.plant, self.settings, ctx.generator())
        metrics, panels = self._plan(ctx, start, target)
        self._outputs(ctx, metrics, panels)
        return record_wall(ctx, metrics, wall_start)

    def _plan(self, ctx: RunContext, start: torch.Tensor, target: torch.Tensor) -> tuple[dict, list]:
        """The four batched episode sets; their metrics and the figure's panels."""
        s, plant, network = self.settings, self.plant, self.network
        wall_inh, wall_blk = inhibition(network, s.walls, s.inhibition)
        res_inh = run_episodes(network, plant, start, target, wall_inh, wall_blk, s)
        res_none = run_episodes(network, plant, start, target, None, None, s)
        crossing = segments_cross(start, target, s.new_obstacle)
        obstacle_plant = plant.with_walls(s.walls + s.new_obstacle)
        all_inh, all_blk = inhibition(network, s.walls + s.new_obstacle, s.inhibition)
        sub_s, sub_t = start[crossing], target[crossing]
        res_new = run_episodes(network, obstacle_plant, sub_s, sub_t, all_inh, all_blk, s)
        res_unsig = run_episodes(network, obstacle_plant, sub_s, sub_t, wall_inh, wall_blk, s)

        inh, none, new, unsig = summary(res_inh), summary(res_none), summary(res_new), summary(res_unsig)
        wall_cross = segments_cross(start, target, s.walls)
        metrics = {
            "experiment": str(ctx.cfg.experiment.name),
            "success_rate": inh["success_rate"],
            "success_rate_no_inhibition": none["success_rate"],
            "success_rate_new_obstacle": new["success_rate"],
            "success_rate_new_obstacle_unsignalled": unsig["success_rate"],
            "median_steps": inh["median_steps"],
            "median_path_ratio": inh["median_path_ratio"],
            "median_steps_no_inhibition": none["median_steps"],
            "median_path_ratio_no_inhibition": none["median_path_ratio"],
            "pairs": s.pairs,
            "pairs_crossing_wall": int(wall_cross.sum()),
            "pairs_new_obstacle": int(crossing.sum()),
            "success_rate_crossing_wall": (
                float(res_inh["success"][wall_cross].to(torch.float64).mean()) if bool(wall_cross.any()) else None
            ),
            "inhibited_edges": int(wall_inh.sum()) // 2 if wall_inh is not None else 0,
            "blocked_nodes": int(wall_blk.sum()) if wall_blk is not None else 0,
            "units": network.num_nodes,
            "edges": network.num_edges(),
        }
        log.info(
            "success %s (no inhibition %s, new obstacle %s of %d pairs, unsignalled %s); "
            "median steps %s, path ratio %s",
            inh["success_rate"],
            none["success_rate"],
            new["success_rate"],
            new["pairs"],
            unsig["success_rate"],
            inh["median_steps"],
            inh["median_path_ratio"],
        )
        panels = [
            ("walls inhibited" if s.inhibition != "none" else "walls", s.walls, wall_inh, res_inh),
            ("no inhibition", s.walls, None, res_none),
            ("new obstacle inhibited", s.walls + s.new_obstacle, all_inh, res_new),
        ]
        return metrics, panels

    def _outputs(self, ctx: RunContext, metrics: dict, panels: list) -> None:
        """The metrics as TensorBoard scalars and the figure (PNG and TensorBoard image)."""
        for key, value in metrics.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                ctx.logger.record(f"metrics/{key}", value)
        if ctx.wants_figures:
            fig = obstacles_figure(self.network, self.settings.inhibition, panels)
            ctx.figure("pda_obstacles", fig, tag="figures/pda_obstacles")


    def objects(self) -> dict[str, Any]:
        return {"experiment": self, "network": self.network, "plant": self.plant, "settings": self.settings}


register("experiment", PdaObstacles, "sdsnet.run.pda_obstacles.PdaObstacles")  # the name before sdsnet.experiments
