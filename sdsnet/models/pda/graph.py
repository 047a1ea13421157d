"""The PDA map's graph (SPEC §3.1, §3.4): geometrical connections (GCs) between GDL nodes, their
ages, and the inhibition and blocking that take GCs out of the diffusion.

The GCs are a symmetric ``(N, N)`` bool adjacency without diagonal, learnt by competitive Hebbian
learning (``connect_winners`` for one sample, ``connect_winners_batch`` for a batch in sample order,
with ``age (N, N)`` counting the winner's steps since each edge was last refreshed). A new
obstacle is signalled, without retraining, by *inhibiting* GCs
(``inhibited (N, N)`` bool, e.g. those ``crossing_edges`` finds) or *blocking* nodes (``blocked
(N,)`` bool: all their GCs); ``conductance`` is what is left to carry the diffusion.
The box geometry (segments meeting boxes) is in ``sdsnet.geometry``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from sdsnet.geometry import segments_meet_boxes


def connect_winners(adj: Tensor, age: Tensor, winner: int, runner_up: int, max_age: float) -> bool:
    """Competitive Hebbian learning with ageing, in place on a symmetric ``adj (N, N)`` and ``age (N, N)``.

    The winner's edges age by one, the winner–runner-up edge is created (or refreshed) with age 0,
    and the winner's edges older than ``max_age`` die. Returns whether any edge died (a host read).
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


def connect_winners_batch(
    adj: Tensor,
    age: Tensor,
    winner: Tensor,
    runner_up: Tensor,
    max_age: Tensor,
    valid: Tensor,
    before: Callable[[Tensor], None] | None = None,
) -> tuple[Tensor, Tensor]:
    """``connect_winners`` for the samples of a batch in turn (those where ``valid: (K,)`` holds), in place.

    ``winner``, ``runner_up``: ``(K,)`` long; ``max_age``: ``(K,)``. The same result as the loop, with
    the samples as one event list per edge: an edge changes only when one of its ends wins. Along
    its events it ages by one while it lives, is reset to age 0 (and lives) when its two ends are
    winner and runner-up, and dies at the first event that leaves it older than that sample's
    ``max_age``; so per edge the last reset (or the state before the batch) and the events after
    it give the final state (a segmented scan). Assumes a symmetric ``age``.

    Returns the flat indices ``i·N + j`` (both directions) of the edges the batch touched, ``(E,)``,
    and whether each still lives, ``(E,)`` bool (the control connections of the dead ones are cleared).
    Only those entries of ``adj`` and ``age`` (viewed as ``(N²,)``) are written; ``before`` gets them first.
    """
    big_n = adj.shape[0]
    dev = adj.device
    ks = valid.nonzero().squeeze(-1)  # one host read (the size of the event list follows from it)
    a, b, limit = winner[ks], runner_up[ks], max_age[ks]
    refreshed = torch.zeros_like(adj)
    refreshed[a, b] = True
    refreshed[b, a] = True
    rows = (adj | refreshed)[a]  # (K', N): the edges alive before the batch or refreshed in it, at each winner
    event, other = rows.nonzero(as_tuple=True)  # in sample order
    if event.numel() == 0:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return empty, torch.zeros(0, dtype=torch.bool, device=dev)
    ai = a[event]
    edge = torch.minimum(ai, other) * big_n + torch.maximum(ai, other)
    edge, order = torch.sort(edge, stable=True)  # per edge, its events in sample order
    event, other = event[order], other[order]
    reset = other == b[event]  # winner and runner-up are this edge's ends
    limit = limit[event]
    count = edge.numel()
    index = torch.arange(count, device=dev)
    first = torch.ones(count, dtype=torch.bool, device=dev)
    first[1:] = edge[1:] != edge[:-1]
    last = torch.ones(count, dtype=torch.bool, device=dev)
    last[:-1] = first[1:]
    seg_first = first | reset
    seg_start = torch.where(seg_first, index, 0).cummax(0).values
    from_reset = reset[seg_start]  # the segment starts at a reset (else: the state before the batch)
    alive0 = adj.view(-1)[edge]
    age0 = age.view(-1)[edge]
    steps = index - seg_start + (~from_reset).long()  # events since the segment's starting state
    aged = torch.where(from_reset, 0, age0) + steps
    lives = from_reset | alive0  # alive at the segment's start
    dies = lives & (steps >= 1) & (aged > limit)
    segment = seg_first.long().cumsum(0) - 1
    first_death = torch.full((count,), count, dtype=torch.long, device=dev)  # per segment (at most one per event)
    first_death.scatter_reduce_(0, segment, torch.where(dies, index, count), reduce="amin")
    ends = last.nonzero().squeeze(-1)  # each edge's last event
    death = first_death[segment[ends]]
    died = death < count
    alive = lives[ends] & ~died
    age_end = torch.where(died, aged[death.clamp(max=count - 1)], torch.where(lives[ends], aged[ends], age0[ends]))
    e = edge[ends]
    i, j = e // big_n, e % big_n
    both = torch.cat((i * big_n + j, j * big_n + i))
    alive2, age2 = torch.cat((alive, alive)), torch.cat((age_end, age_end)).to(age.dtype)
    if before is not None:
        before(both)
    adj.view(-1).index_copy_(0, both, alive2)
    age.view(-1).index_copy_(0, both, age2)
    return both, alive2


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
