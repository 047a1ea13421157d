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
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from sdsnet.models.pda import PLAN_MODES, PDAMap, segments_meet_boxes
from sdsnet.plants.base import _as_dtype
from sdsnet.plants.rotation2d import Rotation2D, as_rects
from sdsnet.run.checkpoint import run_checkpoint
from sdsnet.run.logger import RunLogger
from sdsnet.run.metrics import write_json
from sdsnet.run.setup import instantiate_checked, resolve_device

log = logging.getLogger("sdsnet")

INHIBITION_MODES = ("edges", "nodes", "none")


@dataclass
class Settings:
    """The validated ``experiment`` section."""

    babbling_steps: int
    babblers: int
    tau: float
    substeps: int
    action_scale: float
    walls: list[tuple[float, float, float, float]]
    new_obstacle: list[tuple[float, float, float, float]]
    pairs: int
    opposite_fraction: float
    margin: float
    min_distance: float
    max_steps: int
    step_s: float
    reach_radius: float
    inhibition: str
    readout: str
    reset_on_contact: bool


def _int(exp: DictConfig, key: str, low: int) -> int:
    value = exp.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"experiment.{key}={value!r} must be an integer >= {low}")
    return int(value)


def _float(exp: DictConfig, key: str, low: float, high: float = math.inf, low_open: bool = True) -> float:
    value = exp.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ValueError(f"experiment.{key}={value!r} must be a finite number")
    v = float(value)
    if (v <= low if low_open else v < low) or v > high:
        raise ValueError(f"experiment.{key}={v} must be in {'(' if low_open else '['}{low}, {high}]")
    return v


def _bool(exp: DictConfig, key: str) -> bool:
    value = exp.get(key)
    if not isinstance(value, bool):
        raise ValueError(f"experiment.{key}={value!r} must be true or false")
    return value


def _choice(exp: DictConfig, key: str, allowed: tuple[str, ...]) -> str:
    value = exp.get(key)
    if value not in allowed:
        raise ValueError(f"experiment.{key}={value!r} is not known; allowed: {list(allowed)}")
    return str(value)


def _rects(exp: DictConfig, key: str) -> list[tuple[float, float, float, float]]:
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


def validate(exp: DictConfig) -> Settings:
    """Check every ``experiment`` value before anything is learnt (``ValueError`` naming the key)."""
    settings = Settings(
        babbling_steps=_int(exp, "babbling_steps", 1),
        babblers=_int(exp, "babblers", 1),
        tau=_float(exp, "tau", 0.0),
        substeps=_int(exp, "substeps", 1),
        action_scale=_float(exp, "action_scale", 0.0),
        walls=_rects(exp, "walls"),
        new_obstacle=_rects(exp, "new_obstacle"),
        pairs=_int(exp, "pairs", 1),
        opposite_fraction=_float(exp, "opposite_fraction", 0.0, 1.0, low_open=False),
        margin=_float(exp, "margin", 0.0, 0.25, low_open=False),
        min_distance=_float(exp, "min_distance", 0.0, 1.0, low_open=False),
        max_steps=_int(exp, "max_steps", 1),
        step_s=_float(exp, "step_s", 0.0),
        reach_radius=_float(exp, "reach_radius", 0.0, 1.0, low_open=False),
        inhibition=_choice(exp, "inhibition", INHIBITION_MODES),
        readout=_choice(exp, "readout", PLAN_MODES),
        reset_on_contact=_bool(exp, "reset_on_contact"),
    )
    return settings


# ---------------------------------------------------------------------------------------- pieces
def draw_pairs(plant: Rotation2D, s: Settings, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``pairs`` start/target states ``(P, 2)`` in free space (away from walls, new obstacle and border by ``margin``).

    The first ``round(opposite_fraction · P)`` pairs have start and target on opposite sides of the
    first wall's centre line ``x = (x0 + x1)/2`` (0.5 without walls); the others are uniform. All
    pairs are at least ``min_distance`` apart.
    """
    line = 0.5 * (s.walls[0][0] + s.walls[0][1]) if s.walls else 0.5
    forced = round(s.opposite_fraction * s.pairs)
    starts: list[Tensor] = []
    targets: list[Tensor] = []
    count = 0
    for _ in range(1000):
        if count >= s.pairs:
            break
        a = plant.sample_free(256, generator, margin=s.margin, extra_walls=s.new_obstacle)
        b = plant.sample_free(256, generator, margin=s.margin, extra_walls=s.new_obstacle)
        ok = (a - b).norm(dim=-1) >= s.min_distance
        if count < forced:
            ok &= (a[:, 0] - line) * (b[:, 0] - line) < 0
        take = min(s.pairs, forced) - count if count < forced else s.pairs - count
        starts.append(a[ok][:take])
        targets.append(b[ok][:take])
        count += starts[-1].shape[0]
    if count < s.pairs:
        raise ValueError(f"experiment.min_distance={s.min_distance} / margin={s.margin}: cannot draw the pairs")
    return torch.cat(starts), torch.cat(targets)


def babble(plant: Rotation2D, s: Settings, generator: torch.Generator) -> dict[str, Tensor]:
    """Motor babbling: ``babblers`` plants apply uniform random actions in ``[−a, a]^m`` for ``tau`` s each.

    With ``reset_on_contact`` a plant that touched a wall or the border is put back at a random
    free state (otherwise it sticks to walls and over-samples their surface).

    Returns ``q_from, q_to (S, n)``, ``u (S, m)`` and ``contact (S,)`` for ``S = babbling_steps``
    samples, in time order (one row per plant per round).
    """
    q = plant.sample_free(s.babblers, generator, margin=0.0)
    rounds = math.ceil(s.babbling_steps / s.babblers)
    q_from, q_to, actions, contacts = [], [], [], []
    for _ in range(rounds):
        u = s.action_scale * (2.0 * torch.rand(s.babblers, plant.m, generator=generator, dtype=plant.dtype) - 1.0)
        u = u.to(plant.device)
        nxt, contact = plant.move(q, u, s.tau, s.substeps, return_contact=True)
        q_from.append(q)
        q_to.append(nxt)
        actions.append(u)
        contacts.append(contact)
        q = nxt
        if s.reset_on_contact and bool(contact.any()):
            fresh = plant.sample_free(s.babblers, generator, margin=0.0)
            q = torch.where(contact.unsqueeze(-1), fresh, q)
    cut = s.babbling_steps
    return {
        "q_from": torch.cat(q_from)[:cut],
        "q_to": torch.cat(q_to)[:cut],
        "u": torch.cat(actions)[:cut],
        "contact": torch.cat(contacts)[:cut],
    }


def learn_map(network: PDAMap, data: dict[str, Tensor], s: Settings) -> dict[str, float]:
    """Geometry (GDL + GCs) from every visited state, then the CCs from the contact-free pairs."""
    q_from = data["q_from"]
    stats: dict[str, float] = {}
    for k in range(0, q_from.shape[0], 256):
        stats = network.learn_geometry(q_from[k : k + 256])
    free = ~data["contact"]
    assoc = []
    for k in range(0, q_from.shape[0], 8192):
        sl = slice(k, k + 8192)
        f = free[sl]
        out = network.learn_controls(q_from[sl][f], data["q_to"][sl][f], data["u"][sl][f], s.tau)
        assoc.append(out["associated"] * float(f.sum()))
    stats["associated"] = sum(assoc) / max(1.0, float(free.sum()))
    stats["contact_fraction"] = float(data["contact"].to(torch.float64).mean())
    return stats


def run_episodes(
    network: PDAMap,
    plant: Rotation2D,
    start: Tensor,
    target: Tensor,
    inhibited: Tensor | None,
    blocked: Tensor | None,
    s: Settings,
) -> dict[str, Tensor]:
    """All pairs as one batch: the field once per plan, then ``plan_action`` → ``plant.move`` until reached.

    Reached: the plant is in the target node's cell or within ``reach_radius`` of the target.
    Returns per pair ``success``, ``steps``, ``length`` (path length), ``straight`` and the
    ``path (T+1, P, 2)``.
    """
    s_node, t_node = network.winner(start), network.winner(target)
    field = network.diffusion_field(s_node, t_node, inhibited, blocked)

    def reached(q: Tensor) -> Tensor:
        return (network.winner(q) == t_node) | ((q - target).norm(dim=-1) <= s.reach_radius)

    q = start.clone()
    done = reached(q)
    steps = torch.zeros(q.shape[0], dtype=torch.long, device=q.device)
    length = torch.zeros(q.shape[0], dtype=q.dtype, device=q.device)
    path = [q]
    for _ in range(s.max_steps):
        if bool(done.all()):
            break
        u = network.plan_action(q, field, inhibited, blocked, mode=s.readout)
        nxt = plant.move(q, u, s.step_s, s.substeps)
        nxt = torch.where(done.unsqueeze(-1), q, nxt)
        length += (nxt - q).norm(dim=-1)
        steps += (~done).long()
        q = nxt
        path.append(q)
        done = done | reached(q)
    return {
        "success": done,
        "steps": steps,
        "length": length,
        "straight": (target - start).norm(dim=-1),
        "path": torch.stack(path),
    }


def segments_cross(start: Tensor, target: Tensor, rects: list) -> Tensor:
    """``(P,)`` bool: the straight segment start→target meets one of the rectangles ``[x0, x1, y0, y1]``."""
    boxes = torch.tensor(rects, dtype=start.dtype, device=start.device).reshape(-1, 4)
    return segments_meet_boxes(start, target, boxes)


def _inhibition(network: PDAMap, rects: list, mode: str) -> tuple[Tensor | None, Tensor | None]:
    if mode == "none" or not rects:
        return None, None
    if mode == "edges":
        return network.edges_crossing(rects), None
    return None, network.nodes_covering(rects)


def _summary(res: dict[str, Tensor]) -> dict[str, float | int | None]:
    ok = res["success"]
    count = int(ok.numel())
    out: dict[str, float | int | None] = {
        "success_rate": float(ok.to(torch.float64).mean()) if count else None,
        "reached": int(ok.sum()),
        "pairs": count,
        "median_steps": None,
        "median_path_ratio": None,
    }
    if bool(ok.any()):
        out["median_steps"] = float(res["steps"][ok].to(torch.float64).median())
        ratio = res["length"][ok] / res["straight"][ok].clamp(min=1e-12)
        out["median_path_ratio"] = round(float(ratio.median()), 6)
    return out


# ---------------------------------------------------------------------------------------- figure
def _figure(network: PDAMap, s: Settings, panels: list[tuple[str, list, Tensor | None, dict]]) -> Figure:
    """GDL nodes and GCs (inhibited ones red), walls, and the paths (green reached, red failed)."""
    fig = Figure(figsize=(5.0 * len(panels), 5.2))
    nodes = network.nodes_q().detach().cpu()
    adj = torch.triu(network.adjacency.cpu(), diagonal=1)
    for k, (title, rects, inhibited, res) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        inh = inhibited.cpu() if inhibited is not None else torch.zeros_like(adj)
        ii, jj = adj.nonzero(as_tuple=True)
        segments = torch.stack((nodes[ii], nodes[jj]), dim=1).numpy()
        bad = inh[ii, jj].numpy()
        ax.add_collection(LineCollection(segments[~bad], colors="0.75", linewidths=0.6, zorder=1))
        ax.add_collection(LineCollection(segments[bad], colors="tab:red", linewidths=1.4, zorder=1))
        ax.scatter(nodes[:, 0], nodes[:, 1], s=6, color="0.35", zorder=2)
        for x0, x1, y0, y1 in rects:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.2", alpha=0.8, zorder=3))
        path = res["path"].detach().cpu()
        for p in range(path.shape[1]):
            good = bool(res["success"][p])
            last = int(res["steps"][p]) + 1
            ax.plot(
                path[:last, p, 0],
                path[:last, p, 1],
                color="tab:green" if good else "tab:red",
                lw=0.8,
                alpha=0.7,
                zorder=4,
            )
            ax.plot(path[0, p, 0], path[0, p, 1], "o", ms=2.5, color="tab:blue", zorder=5)
        rate = float(res["success"].to(torch.float64).mean()) if res["success"].numel() else float("nan")
        ax.set_title(f"{title}: {int(res['success'].sum())}/{res['success'].numel()} reached ({100 * rate:.0f} %)")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.suptitle(f"PDA map: {network.num_nodes} nodes, {network.num_edges()} GCs, inhibition={s.inhibition}")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------------------------- run
def prepare(cfg: DictConfig) -> tuple[Settings, Rotation2D, PDAMap]:
    """Validate the experiment and build plant and map, before any learning."""
    s = validate(cfg.experiment)
    device = resolve_device(str(cfg.device))
    dtype = _as_dtype(str(cfg.dtype))
    plant = instantiate_checked(cfg.plant, "plant", dtype=dtype, device=device, walls=s.walls)
    if not isinstance(plant, Rotation2D):
        raise ValueError(f"plant={cfg.plant._target_}: pda_obstacles needs plant=rotation2d (walls, move)")
    extra = {}
    if "anneal_steps" in cfg.network and cfg.network.anneal_steps is None:
        extra["anneal_steps"] = s.babbling_steps
    network = instantiate_checked(
        cfg.network,
        "network",
        n=plant.n,
        m=plant.m,
        region_low=list(plant.domain_low),
        region_high=list(plant.domain_high),
        **extra,
    )
    if not isinstance(network, PDAMap):
        raise ValueError(f"network={cfg.network._target_}: pda_obstacles needs network=pda")
    return s, plant, network.to(device=device, dtype=dtype)


def run(cfg: DictConfig, out_dir: Path | str) -> dict:
    """Learn the PDA map by babbling, run the three batched episode sets, write the run directory."""
    wall_start = time.perf_counter()
    out_dir = Path(out_dir)
    s, plant, network = prepare(cfg)
    log.info(
        "pda_obstacles | %s | %s nodes (%s), %d babbling steps", plant, network.units, network.gdl, s.babbling_steps
    )

    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    start, target = draw_pairs(plant, s, generator)  # first, so pairs do not depend on the babbling budget
    learn_start = time.perf_counter()
    data = babble(plant, s, generator)
    learn_stats = learn_map(network, data, s)
    learn_s = time.perf_counter() - learn_start

    wall_inh, wall_blk = _inhibition(network, s.walls, s.inhibition)
    res_inh = run_episodes(network, plant, start, target, wall_inh, wall_blk, s)
    res_none = run_episodes(network, plant, start, target, None, None, s)
    crossing = segments_cross(start, target, s.new_obstacle)
    obstacle_plant = plant.with_walls(s.walls + s.new_obstacle)
    all_inh, all_blk = _inhibition(network, s.walls + s.new_obstacle, s.inhibition)
    sub_s, sub_t = start[crossing], target[crossing]
    res_new = run_episodes(network, obstacle_plant, sub_s, sub_t, all_inh, all_blk, s)
    res_unsig = run_episodes(network, obstacle_plant, sub_s, sub_t, wall_inh, wall_blk, s)

    inh, none, new, unsig = _summary(res_inh), _summary(res_none), _summary(res_new), _summary(res_unsig)
    wall_cross = segments_cross(start, target, s.walls)
    metrics = {
        "experiment": "pda_obstacles",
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
        "babbling_steps": s.babbling_steps,
        "quantisation_error": round(learn_stats["quantisation_error"], 8),
        "associated_fraction": round(learn_stats["associated"], 6),
        "contact_fraction": round(learn_stats["contact_fraction"], 6),
        "learn_s": round(learn_s, 3),
    }
    log.info(
        "success %s (no inhibition %s, new obstacle %s of %d pairs, unsignalled %s); median steps %s, path ratio %s",
        inh["success_rate"],
        none["success_rate"],
        new["success_rate"],
        new["pairs"],
        unsig["success_rate"],
        inh["median_steps"],
        inh["median_path_ratio"],
    )
    _write_outputs(
        cfg,
        network,
        s,
        metrics,
        out_dir,
        [
            ("walls inhibited" if s.inhibition != "none" else "walls", s.walls, wall_inh, res_inh),
            ("no inhibition", s.walls, None, res_none),
            ("new obstacle inhibited", s.walls + s.new_obstacle, all_inh, res_new),
        ],
        wall_start,
    )
    return metrics


def _write_outputs(
    cfg: DictConfig, network: PDAMap, s: Settings, metrics: dict, out_dir: Path, panels: list, wall_start: float
) -> None:
    """config.yaml, figure, TensorBoard (scalars, figure, config), checkpoint, metrics.json (last)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(cfg, resolve=True)
    (out_dir / "config.yaml").write_text(text)
    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + text + "\n```")
    for key, value in metrics.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "experiment":
            logger.record(f"metrics/{key}", value)
    if bool(cfg.output.figure) or bool(cfg.output.tensorboard):
        fig = _figure(network, s, panels)
        logger.figure("figures/pda_obstacles", fig)
        if bool(cfg.output.figure):
            fig.savefig(out_dir / "pda_obstacles.png", dpi=110)
    if bool(cfg.output.checkpoint):
        run_checkpoint(out_dir / "checkpoint.pt", cfg, network)
    metrics["wall_s"] = round(time.perf_counter() - wall_start, 3)
    logger.record("perf/wall_s", metrics["wall_s"])
    logger.dump(0)
    logger.close()
    write_json(out_dir / "metrics.json", metrics)
