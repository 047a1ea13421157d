"""The world of ``pda_obstacles`` (SPEC §3.7): start/target pairs, motor babbling, learning the PDA map
from the babbling data, batched planning episodes, obstacle inhibition, the per-set summary and the
figure. Pure functions of the plant, the map and the validated ``experiment`` settings
(``sdsnet.experiments.pda.settings.Settings``); the experiment (``PdaObstacles``) runs them. Also the
batched episodes of ``pda_bioreactor`` (``run_pairs``, ``reach_summary``) and its figure
(``bioreactor_plan_figure``)."""

from __future__ import annotations

import math
import time

import torch
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from torch import Tensor

from sdsnet.control.controllers import Controller
from sdsnet.experiments.pda.settings import Settings
from sdsnet.geometry import points_in_boxes, segments_meet_boxes
from sdsnet.integrators import substeps
from sdsnet.models.pda import PDAMap
from sdsnet.plants.base import ControlAffinePlant
from sdsnet.plants.rotation2d import Rotation2D
from sdsnet.run.context import RunContext
from sdsnet.run.metrics import clean_float

Panel = tuple[str, list, "Tensor | None", dict]  # a figure panel: title, obstacles, inhibited edges, episodes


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


def inhibition(network: PDAMap, rects: list, mode: str) -> tuple[Tensor | None, Tensor | None]:
    """What the obstacles ``rects`` inhibit: ``(inhibited edges, None)`` for ``edges``,
    ``(None, blocked nodes)`` for ``nodes``, ``(None, None)`` for ``none`` or no obstacle."""
    if mode == "none" or not rects:
        return None, None
    if mode == "edges":
        return network.edges_crossing(rects), None
    return None, network.nodes_covering(rects)


def summary(res: dict[str, Tensor]) -> dict[str, float | int | None]:
    """Success rate, reached and pair counts, median steps and median path / straight ratio of the reached."""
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


def obstacles_figure(network: PDAMap, inhibition_mode: str, panels: list[Panel]) -> Figure:
    """One panel per ``(title, rects, inhibited edges, episodes)``: GDL nodes and GCs (inhibited ones
    red), the obstacles, and the paths (green reached, red failed)."""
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
    fig.suptitle(f"PDA map: {network.num_nodes} nodes, {network.num_edges()} GCs, inhibition={inhibition_mode}")
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------ pda_bioreactor
def run_pairs(
    plant: ControlAffinePlant,
    controller: Controller,
    start: Tensor,
    target: Tensor,
    region: Tensor,
    time_limit_s: float,
    reach_pct: float,
    dt: float,
    control_dt: float,
    integrator: str,
) -> dict[str, Tensor]:
    """All pairs as one batched simulation: control every ``control_dt``, ``dt`` substeps, until reached.

    ``start, target: (P, n)``; ``region (1, 2n)`` the forbidden box, checked at every substep. An element
    stops when reached (``100 |q − q*|/scale < reach_pct`` in every state, checked at the control
    instants), when it leaves the plant's domain or at ``time_limit_s`` (s). Returns ``reached``,
    ``entered``, ``left_domain`` ``(P,)`` bool, ``time_s (P,)`` (the time reached, ``inf`` if not) and
    ``path (T+1, P, n)`` (the states at the control instants).
    """
    n_sub = substeps(dt, control_dt)
    scale = plant.error_scale(target).abs()
    q = start.clone()
    controller.reset(q)

    def reached(x: Tensor) -> Tensor:
        return (100.0 * (x - target).abs() / scale < reach_pct).all(dim=-1)

    done = reached(q)
    entered = points_in_boxes(q, region)
    left = torch.zeros_like(done)
    time_s = torch.where(done, torch.zeros_like(q[:, 0]), torch.full_like(q[:, 0], math.inf))
    path = [q]
    for k in range(round(time_limit_s / control_dt)):
        running = ~(done | left)
        if not bool(running.any()):
            break
        u = controller.act(q, target, active=running)
        for _ in range(n_sub):
            nxt = plant.advance(q, u, dt, 1, integrator)
            q = torch.where(running.unsqueeze(-1), nxt, q)
            entered |= running & points_in_boxes(q, region)
        out = running & ~plant.in_domain(q)
        left |= out
        now = running & ~out & reached(q)
        time_s = torch.where(now, torch.full_like(time_s, (k + 1) * control_dt), time_s)
        done |= now
        path.append(q)
    return {"reached": done, "entered": entered, "left_domain": left, "time_s": time_s, "path": torch.stack(path)}


def reach_summary(res: dict[str, Tensor], crossing: Tensor) -> dict[str, object]:
    """``success_rate`` (reached, never in the region), ``success_rate_crossing`` (over the pairs whose
    straight line crosses the region), ``forbidden_entries`` (pairs that entered it), ``reached``,
    ``left_domain`` and ``median_time_to_target_s`` (over the pairs that reached the target)."""
    ok = res["reached"] & ~res["entered"]
    times = res["time_s"][res["reached"]]
    return {
        "success_rate": clean_float(float(ok.double().mean())),
        "success_rate_crossing": clean_float(float(ok[crossing].double().mean())) if bool(crossing.any()) else None,
        "forbidden_entries": int(res["entered"].sum()),
        "reached": int(res["reached"].sum()),
        "left_domain": int(res["left_domain"].sum()),
        "median_time_to_target_s": clean_float(float(times.median())) if times.numel() else None,
    }


def bioreactor_plan_figure(
    network: PDAMap,
    region: list[float],
    inhibited: Tensor,
    start: Tensor,
    target: Tensor,
    results: dict[str, dict[str, Tensor]],
    crossing: Tensor,
    count: int,
    state_names: tuple[str, ...],
    readout: str,
) -> Figure:
    """``pda_bioreactor``: one panel per controller (``results``: name -> ``run_pairs`` output) with the
    map's GDL nodes and GCs (inhibited ones red), the forbidden ``region`` and the trajectories of
    ``count`` pairs (crossing pairs first; green: reached without entering the region, red: failed)."""
    fig = Figure(figsize=(5.2 * len(results), 5.4))
    nodes = network.nodes_q().detach().cpu()
    adj = torch.triu(network.adjacency.cpu(), diagonal=1)
    ii, jj = adj.nonzero(as_tuple=True)
    segments = torch.stack((nodes[ii], nodes[jj]), dim=1).numpy()
    bad = inhibited.cpu()[ii, jj].numpy()
    order = torch.cat((crossing.nonzero().squeeze(-1), (~crossing).nonzero().squeeze(-1))).cpu()[:count]
    shown = [start.detach().cpu(), target.detach().cpu()]
    shown += [res["path"].detach().cpu()[:, order].reshape(-1, start.shape[-1]) for res in results.values()]
    ends = torch.cat(shown)
    ends = ends[torch.isfinite(ends).all(dim=-1)]
    span = ends.max(0).values - ends.min(0).values
    lo, hi = ends.min(0).values - 0.05 * span, ends.max(0).values + 0.05 * span
    x0, x1, y0, y1 = region
    titles = {"action": "planner, CC action", "velocity": "planner, p(q, v_plan)", "proportional": "v = λ(q* − q)"}
    for k, (name, res) in enumerate(results.items()):
        ax = fig.add_subplot(1, len(results), k + 1)
        ax.add_collection(LineCollection(segments[~bad], colors="0.78", linewidths=0.6, zorder=1))
        ax.add_collection(LineCollection(segments[bad], colors="tab:red", linewidths=1.2, zorder=1))
        ax.scatter(nodes[:, 0], nodes[:, 1], s=6, color="0.4", zorder=2)
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.2", alpha=0.5, zorder=3))
        path = res["path"].detach().cpu()
        ok = (res["reached"] & ~res["entered"]).cpu()
        for p in order.tolist():
            colour = "tab:green" if bool(ok[p]) else "tab:red"
            ax.plot(path[:, p, 0], path[:, p, 1], color=colour, lw=0.9, alpha=0.8, zorder=4)
            ax.plot(float(start[p, 0]), float(start[p, 1]), "o", ms=3, color="tab:blue", zorder=5)
            ax.plot(float(target[p, 0]), float(target[p, 1]), "x", ms=4, color="k", zorder=5)
        rate = float(ok.double().mean())
        entered = int(res["entered"].sum())
        mark = " (headline)" if name == readout else ""
        ax.set_title(f"{titles.get(name, name)}{mark}\nsuccess {100 * rate:.0f} %, {entered} entered the region")
        ax.set_xlim(float(lo[0]), float(hi[0]))
        ax.set_ylim(float(lo[1]), float(hi[1]))
        ax.set_xlabel(state_names[0])
        ax.set_ylabel(state_names[1])
    fig.suptitle(
        f"PDA map on the bioreactor: {network.num_nodes} nodes, {network.num_edges()} GCs, "
        f"{int(inhibited.sum()) // 2} inhibited by the forbidden region"
    )
    fig.tight_layout()
    return fig


def record_wall(ctx: RunContext, metrics: dict, wall_start: float) -> dict:
    """``metrics["wall_s"]``: the run's wall time since ``wall_start`` (``time.perf_counter``), also
    logged as ``perf/wall_s``; returns ``metrics``."""
    metrics["wall_s"] = round(time.perf_counter() - wall_start, 3)
    ctx.logger.record("perf/wall_s", metrics["wall_s"])
    ctx.logger.dump(0)
    return metrics
