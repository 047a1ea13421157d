"""The PDA map's graph (SPEC §3.1, §3.4): geometrical connections (GCs) between GDL nodes, their
ages, and the inhibition and blocking that take GCs out of the diffusion.

The GCs are a symmetric ``(N, N)`` bool adjacency without diagonal, learnt by competitive Hebbian
learning (``connect_winners``, with ``age (N, N)`` counting the winner's steps since each edge
was last refreshed). A new obstacle is signalled, without retraining, by *inhibiting* GCs
(``inhibited (N, N)`` bool, e.g. those ``crossing_edges`` finds) or *blocking* nodes (``blocked
(N,)`` bool: all their GCs); ``conductance`` is what is left to carry the diffusion.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor


def connect_winners(adj: np.ndarray, age: np.ndarray, winner: int, runner_up: int, max_age: float) -> bool:
    """Competitive Hebbian learning with ageing, in place on a symmetric ``adj (N, N)`` and ``age (N, N)``.

    The winner's edges age by one, the winner–runner-up edge is created (or refreshed) with age 0,
    and the winner's edges older than ``max_age`` die. Returns whether any edge died.
    """
    row = age[winner]
    row += adj[winner]
    adj[winner, runner_up] = adj[runner_up, winner] = True
    row[runner_up] = 0
    old = adj[winner] & (row > max_age)
    died = bool(old.any())
    if died:
        adj[winner, old] = False
        adj[old, winner] = False
    age[:, winner] = row
    return died


def conductance(adjacency: Tensor, inhibited: Tensor | None = None, blocked_nodes: Tensor | None = None) -> Tensor:
    """``(N, N)`` bool: the GCs that carry diffusion (``g_ij = 1``): neither inhibited nor of a blocked node."""
    g = adjacency.clone()
    if inhibited is not None:
        g &= ~inhibited.to(device=g.device, dtype=torch.bool)
    if blocked_nodes is not None:
        b = blocked_nodes.to(device=g.device, dtype=torch.bool)
        g &= ~(b.unsqueeze(0) | b.unsqueeze(1))
    return g


def components(g: Tensor) -> Tensor:
    """Connected-component label (smallest node index) of each node of the graph ``g: (N, N)`` bool."""
    big_n = g.shape[0]
    lab = torch.arange(big_n, device=g.device)
    fill = torch.full((big_n, big_n), big_n, device=g.device, dtype=lab.dtype)
    for _ in range(big_n):
        new = torch.minimum(lab, torch.where(g, lab.unsqueeze(0), fill).min(dim=1).values)
        if torch.equal(new, lab):
            break
        lab = new
    return lab


def segments_meet_boxes(p0: Tensor, p1: Tensor, boxes: Tensor) -> Tensor:
    """``(E,)`` bool: segment ``p0[e] p1[e]`` (``(E, n)`` each) meets one of the closed ``boxes (K, 2n)``.

    Boxes are ``[lo_1, hi_1, lo_2, hi_2, ...]``; the slab method, exact for axis-aligned boxes.
    """
    if boxes.shape[0] == 0 or p0.shape[0] == 0:
        return torch.zeros(p0.shape[0], dtype=torch.bool, device=p0.device)
    p = p0.unsqueeze(1)  # (E, 1, n)
    d = (p1 - p0).unsqueeze(1)
    lo, hi = boxes[:, 0::2].unsqueeze(0), boxes[:, 1::2].unsqueeze(0)  # (1, K, n)
    parallel = d == 0
    safe = torch.where(parallel, torch.ones_like(d), d)
    t1, t2 = (lo - p) / safe, (hi - p) / safe
    inf = torch.full_like(t1, float("inf"))
    t_in = torch.where(parallel, -inf, torch.minimum(t1, t2)).max(dim=-1).values.clamp(min=0.0)
    t_out = torch.where(parallel, inf, torch.maximum(t1, t2)).min(dim=-1).values.clamp(max=1.0)
    slab = (~parallel | ((p >= lo) & (p <= hi))).all(dim=-1)
    return ((t_in <= t_out) & slab).any(dim=-1)


def crossing_edges(nodes_q: Tensor, adjacency: Tensor, boxes: Tensor) -> Tensor:
    """``(N, N)`` bool: GCs whose segment ``w_i w_j`` (nodes ``(N, n)``) meets one of ``boxes (K, 2n)``."""
    out = torch.zeros_like(adjacency)
    ii, jj = torch.triu(adjacency, diagonal=1).nonzero(as_tuple=True)
    if boxes.shape[0] == 0 or ii.numel() == 0:
        return out
    hit = segments_meet_boxes(nodes_q[ii], nodes_q[jj], boxes)
    out[ii[hit], jj[hit]] = True
    out[jj[hit], ii[hit]] = True
    return out


def box_points(box: Tensor, span: Tensor, resolution: float) -> Tensor:
    """A regular grid over ``box (2n,)`` with spacing about ``resolution · span`` (at most 400 points
    per side, at least 2): ``(K, n)``, to find the nodes whose Voronoi cell meets the box."""
    n = span.shape[0]
    axes = []
    for k in range(n):
        lo, hi = float(box[2 * k]), float(box[2 * k + 1])
        count = int(min(400, max(2, math.ceil((hi - lo) / (resolution * float(span[k]))) + 1)))
        axes.append(torch.linspace(lo, hi, count, dtype=box.dtype, device=box.device))
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, n)


# --------------------------------------------------------------------------------------------- node indices
def select_nodes(t: Tensor, dims: int, keep: Tensor | None = None, add: int = 0) -> Tensor:
    """A per-node tensor (its first ``dims`` dimensions index nodes) restricted to the nodes in the bool
    mask ``keep`` (all if ``None``), with ``add`` zeroed nodes appended."""
    if keep is not None:
        idx = keep.nonzero().squeeze(-1)
        for d in range(dims):
            t = t.index_select(d, idx)
    if add:
        for d in range(dims):
            shape = list(t.shape)
            shape[d] = add
            t = torch.cat((t, t.new_zeros(shape)), dim=d)
    return t.contiguous()


def reindex_nodes(t: Tensor, dims: int, origin: Tensor) -> Tensor:
    """A per-node tensor renumbered: new node ``k`` takes old node ``origin[k]``'s values (``-1``: zeros)."""
    valid = origin >= 0
    src = origin.clamp(min=0)
    for d in range(dims):
        t = t.index_select(d, src)
        shape = [1] * t.dim()
        shape[d] = -1
        t = t * valid.view(shape).to(t.dtype) if t.dtype != torch.bool else t & valid.view(shape)
    return t.contiguous()
