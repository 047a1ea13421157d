"""Hebbian learning of the PDA map's control connections (CL) and node correlations (SPEC §3.6).

Each action–response pair ``(q, q̇, u)`` goes to its winner node ``i``: running means of ``u`` and
``q̇`` there, and the correlations of ``[q̇, 1]`` with itself and with ``u`` (the sufficient
statistics of the node's local affine inverse). The interneuron of the edge ``i→j`` whose direction
best matches ``q̇`` (positive cosine) learns too: running means of ``κ u`` into ``W_ij`` and of
``κ q̇`` into ``Ξ_ij``, with ``κ = 1`` or, with ``kappa``, the factor that makes ``W_ij`` the action
that moves the plant along the whole edge in ``edge_time`` seconds.

All running means use ``η = 1/n`` (the exact mean of what was associated), batched and in place;
a ``mask`` leaves pairs out without indexing (no host read), and only the rows a batch hits are
rewritten (``before(rows)`` is called first, so a caller can keep what they held).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from sdsnet.models.pda import native


class Connections(NamedTuple):
    """Running means of actions and responses with their counts: per edge ``action (N, N, m)``,
    ``response (N, N, n)``, ``count (N, N)`` (the CL, ``W``, ``Ξ``, ``n_ij``), or per node ``(N, m)``,
    ``(N, n)``, ``(N,)``."""

    action: Tensor
    response: Tensor
    count: Tensor


def running_mean(
    mean_u: Tensor,
    mean_xi: Tensor,
    count: Tensor,
    index: Tensor,
    u: Tensor,
    xi: Tensor,
    mask: Tensor | None = None,
) -> None:
    """In place: running means with ``η = 1/n`` of ``u`` and ``xi`` into rows ``index`` (batched, exact).

    Pairs where ``mask`` is false count for nothing (their ``index`` must still be a valid row). Only
    the rows in ``index`` are written."""
    if native.running_mean_available(mean_u, mean_xi, count, u, xi):  # the same numbers, in C
        native.running_mean(mean_u, mean_xi, count, index, u, xi, mask)
        return
    rows = mean_u.shape[0]
    if mask is None:
        ones = torch.ones_like(index)
    else:
        ones = mask.to(index.dtype)
        u = torch.where(mask.unsqueeze(-1), u, torch.zeros((), dtype=u.dtype, device=u.device))
        xi = torch.where(mask.unsqueeze(-1), xi, torch.zeros((), dtype=xi.dtype, device=xi.device))
    add = torch.zeros(rows, dtype=index.dtype, device=index.device).index_add_(0, index, ones)[index]
    sum_u = torch.zeros_like(mean_u).index_add_(0, index, u)[index]
    sum_xi = torch.zeros_like(mean_xi).index_add_(0, index, xi)[index]
    old_u, old_xi, old_count = mean_u[index], mean_xi[index], count[index]
    hit = (add > 0).unsqueeze(-1)
    total = (old_count + add).to(mean_u.dtype).clamp(min=1.0).unsqueeze(-1)
    addf = add.to(mean_u.dtype).unsqueeze(-1)
    new_u = old_u + (sum_u - addf * old_u) / total
    new_xi = old_xi + (sum_xi - addf * old_xi) / total
    # a row hit twice gets the same value twice
    mean_u.index_copy_(0, index, torch.where(hit, new_u, old_u))
    mean_xi.index_copy_(0, index, torch.where(hit, new_xi, old_xi))
    count.index_copy_(0, index, old_count + add.to(count.dtype))


def associate_nodes(
    nodes: Connections,
    corr: Tensor,
    cross: Tensor,
    i: Tensor,
    qdot: Tensor,
    u: Tensor,
    mask: Tensor | None = None,
    state: Tensor | None = None,
) -> None:
    """In place: the pairs ``(q̇, u)`` (``(B, n)``, ``(B, m)``) into their winners ``i: (B,)``: the node
    means and the correlations ``corr (N, d, d) = ⟨φ φᵀ⟩``, ``cross (N, d, m) = ⟨φ uᵀ⟩`` of ``φ = [q̇, 1]``
    (``d = n + 1``), or ``φ = [q̇, x, 1]`` (``d = 2n + 1``) with the pairs' (normalised) ``state: (B, n)``.
    Pairs where ``mask`` is false are left out."""
    big_n = nodes.count.shape[0]
    parts = (qdot,) if state is None else (qdot, state.to(qdot.dtype))
    phi = torch.cat((*parts, torch.ones_like(qdot[:, :1])), dim=-1)
    running_mean(
        corr.view(big_n, -1),
        cross.view(big_n, -1),
        nodes.count.clone(),
        i,
        (phi.unsqueeze(-1) * phi.unsqueeze(-2)).flatten(1),
        (phi.unsqueeze(-1) * u.unsqueeze(-2)).flatten(1),
        mask,
    )
    running_mean(nodes.action, nodes.response, nodes.count, i, u, qdot, mask)


def associate_edges(
    edges: Connections,
    nodes_q: Tensor,
    adjacency: Tensor,
    i: Tensor,
    qdot: Tensor,
    u: Tensor,
    kappa: bool = False,
    edge_time: float = 0.05,
    mask: Tensor | None = None,
    before: Callable[[Tensor], None] | None = None,
) -> Tensor:
    """In place: each pair into the interneuron ``i→j`` of its winner's GC best aligned with ``q̇``.

    ``nodes_q (N, n)`` the prototypes in ``q`` units, ``adjacency (N, N)`` the GCs, ``i: (B,)`` the
    winners, ``qdot: (B, n)``, ``u: (B, m)``; pairs where ``mask`` is false are left out. ``before``
    gets the flat rows ``i·N + j`` (of ``edges`` viewed as ``(N², ·)``) before they change. Returns
    ``(B,)`` bool: the pairs that found an edge (cosine > 0) and count.
    """
    big_n, n = nodes_q.shape
    m = u.shape[-1]
    dtype = nodes_q.dtype
    sq = (nodes_q * nodes_q).sum(-1)
    gram = nodes_q @ nodes_q.T
    edge_len = (sq.unsqueeze(0) + sq.unsqueeze(1) - 2.0 * gram).clamp(min=0.0).sqrt()  # (N, N)
    # ⟨q̇, w_j − w_i⟩ for every j: (B, N)
    speed = qdot.norm(dim=-1, keepdim=True)
    if native.available(nodes_q, qdot) and not kappa:  # the same, on the winners' edges only (in C)
        best, j = native.best_edge(
            qdot @ nodes_q.T, (qdot * nodes_q[i]).sum(-1, keepdim=True), edge_len, speed, adjacency, i
        )
    else:
        dot = qdot @ nodes_q.T - (qdot * nodes_q[i]).sum(-1, keepdim=True)
        cos = dot / (edge_len[i] * speed).clamp(min=torch.finfo(dtype).tiny)
        cos = torch.where(adjacency[i], cos, torch.full_like(cos, -float("inf")))
        best, j = cos.max(dim=-1)
    ok = best > 0
    if mask is not None:
        ok = ok & mask
    if kappa:
        k = dot.gather(1, j.unsqueeze(-1)) / (edge_time * speed**2)
        u, qdot = k * u, k * qdot
    rows = i * big_n + j
    if before is not None:
        before(rows)
    running_mean(
        edges.action.view(big_n * big_n, m),
        edges.response.view(big_n * big_n, n),
        edges.count.view(big_n * big_n),
        rows,
        u,
        qdot,
        ok,
    )
    return ok


def forget_dead_edges(edges: Connections, adjacency: Tensor) -> None:
    """In place: the control connections of edges that no longer exist are cleared."""
    dead = ~adjacency & (edges.count > 0)
    if bool(dead.any()):
        edges.count.masked_fill_(dead, 0)
        edges.action.masked_fill_(dead.unsqueeze(-1), 0.0)
        edges.response.masked_fill_(dead.unsqueeze(-1), 0.0)
