"""Read-out 2 of the PDA map: the diffusion field and the planner (SPEC §3.4–§3.5).

A target node is held at ``a = 0`` and the start node at ``a = 1``; the steady-state diffusion over
the conducting GCs is harmonic elsewhere. The interneurons ``e_ij = g_ij [a_i − a_j]₊`` of the
current node's GCs then point downhill, towards the target, and drive the control connections.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.models.pda.graph import components

FIELD_METHODS = ("solve", "jacobi")
PLAN_MODES = ("action", "velocity")


def diffusion_field(
    g: Tensor,
    start: int | Tensor,
    target: int | Tensor,
    dtype: torch.dtype = torch.float64,
    method: str = "solve",
    tol: float = 1e-12,
    max_iter: int = 200_000,
) -> Tensor:
    """Steady-state diffusion field on the conducting GCs ``g: (N, N)`` bool: ``a_start = 1``,
    ``a_target = 0``, harmonic elsewhere.

    ``start``/``target``: node indices (ints -> ``(N,)``; ``(P,)`` tensors -> ``(P, N)``, one plan each).
    ``method="solve"``: dense solve of the Laplace system with the Dirichlet rows replaced (computed
    once per plan); ``"jacobi"``: Jacobi relaxation until the largest change is below ``tol``. Nodes in
    a component holding neither the start nor the target get 0; in a component holding only the start
    every node gets 1 (no downhill anywhere, the plan fails). If start == target the field is 0 in its
    component.
    """
    if method not in FIELD_METHODS:
        raise ValueError(f"diffusion_field: method={method!r}; allowed: {list(FIELD_METHODS)}")
    single = not isinstance(start, Tensor) or start.dim() == 0
    dev = g.device
    starts = torch.as_tensor(start, device=dev).reshape(-1).long()
    targets = torch.as_tensor(target, device=dev).reshape(-1).long()
    if starts.shape != targets.shape:
        raise ValueError(f"diffusion_field: {starts.numel()} starts but {targets.numel()} targets")
    big_n = g.shape[0]
    if bool(((starts < 0) | (starts >= big_n) | (targets < 0) | (targets >= big_n)).any()):
        raise ValueError(f"diffusion_field: node indices must be in [0, {big_n})")
    gf = g.to(dtype)
    deg = gf.sum(dim=1)
    lab = components(g)
    plans = starts.shape[0]
    rows = torch.arange(plans, device=dev)
    anchored = (lab.unsqueeze(0) == lab[starts].unsqueeze(1)) | (lab.unsqueeze(0) == lab[targets].unsqueeze(1))
    fixed = torch.zeros(plans, big_n, dtype=torch.bool, device=dev)
    value = torch.zeros(plans, big_n, dtype=gf.dtype, device=dev)
    fixed[rows, starts] = True
    value[rows, starts] = 1.0
    fixed[rows, targets] = True
    value[rows, targets] = 0.0
    free = anchored & ~fixed
    if method == "solve":
        lap = torch.diag(deg) - gf
        eye = torch.eye(big_n, dtype=gf.dtype, device=dev)
        out = []
        chunk = max(1, 4_000_000 // (big_n * big_n))
        for k in range(0, plans, chunk):
            fr = free[k : k + chunk]
            mat = torch.where(fr.unsqueeze(-1), lap.unsqueeze(0), eye.unsqueeze(0))
            out.append(torch.linalg.solve(mat, value[k : k + chunk].unsqueeze(-1)).squeeze(-1))
        a = torch.cat(out)
    else:
        inv_deg = torch.where(deg > 0, 1.0 / deg.clamp(min=1.0), torch.zeros_like(deg))
        a = value.clone()
        for _ in range(int(max_iter)):
            new = torch.where(free, (a @ gf) * inv_deg, value)
            change = float((new - a).abs().max())
            a = new
            if change < tol:
                break
    a = torch.where(fixed, value, torch.where(free, a, torch.zeros_like(a))).clamp(0.0, 1.0)
    return a[0] if single else a


@dataclass(frozen=True)
class Plan:
    """One diffusion field per plan, with what the obstacles took out of it (SPEC §3.4).

    ``field (P, N)``: ``a = 1`` at ``source (P,)``, ``0`` at ``sink (P,)``, harmonic elsewhere on the
    conducting GCs ``g (N, N)`` bool (neither ``inhibited (N, N)`` nor of ``blocked (N,)`` nodes);
    ``members (P, N)`` bool: the nodes connected to the plan's sink through ``g`` — the only ones that
    compete for the current node (a node whose GCs are all inhibited takes no part in the plan: its
    cell is shared out among its neighbours).
    """

    field: Tensor
    source: Tensor
    sink: Tensor
    g: Tensor
    members: Tensor
    inhibited: Tensor | None = None
    blocked: Tensor | None = None


def downhill(field: Tensor, winner: Tensor, g: Tensor) -> Tensor:
    """The interneurons of the winners' GCs, ``e_ij = g_ij [a_i − a_j]₊`` for ``i = winner (B,)``, under
    ``field (B, N)`` and the conducting GCs ``g (N, N)``: ``(B, N)`` (row ``b``: ``e_{i_b j}`` for every ``j``)."""
    return (field.gather(1, winner.unsqueeze(-1)) - field).clamp(min=0.0) * g[winner].to(field.dtype)


def planned_velocity(
    e: Tensor,
    winner: Tensor,
    at_sink: Tensor,
    nodes_q: Tensor,
    q: Tensor,
    q_star: Tensor,
    field_gain: float | Tensor,
) -> Tensor:
    """The planner's desired velocity ``v_plan: (B, n)`` for a plant with drift (SPEC §3.5).

    ``e (B, N)``: the winner's interneurons (``downhill``), ``at_sink (B,)`` bool: the winner is the
    plan's sink node, ``nodes_q (N, n)`` the prototypes ``w_j`` (``q`` units), ``q, q_star (B, n)``,
    ``field_gain`` λ (1/s, a scalar or ``(B, 1)``):

    * along the field: ``v = λ Σ_j e_ij (w_j − w_i) / Σ_j e_ij``, the interneuron-weighted mean of the
      winner's downhill edges (SPEC §3.5, "desired velocity implied"), constant over the cell, so the
      plant leaves it (aiming at a point, ``λ (Σ_j e_ij w_j / Σ_j e_ij − q)``, has a fixed point inside
      the cell wherever that mean of the downhill neighbours lies in it);
    * in the sink node's cell: ``v = λ (q* − q)``, the proportional field to the set-point itself;
    * no downhill GC (a plateau, a node cut off from the sink): ``v = 0`` (hold where it is).

    ``winner (B,)`` is the node ``i`` each row's ``e`` belongs to.
    """
    total = e.sum(-1, keepdim=True)
    mean_edge = (e @ nodes_q) / total.clamp(min=torch.finfo(e.dtype).tiny) - nodes_q[winner]
    v_path = torch.where(total > 0, field_gain * mean_edge, torch.zeros_like(q))
    return torch.where(at_sink.unsqueeze(-1), field_gain * (q_star - q), v_path)


def planned_action(e: Tensor, winner: Tensor, edges_count: Tensor, edges_action: Tensor) -> tuple[Tensor, Tensor]:
    """The control connections of the active interneurons: ``u = Σ_j e_ij W_ij / Σ_j e_ij`` (SPEC §3.5).

    ``e (B, N)`` the winner's interneurons (``downhill``), ``winner (B,)``, ``edges_count (N, N)`` the
    samples behind each CC, ``edges_action (N, N, m)`` the CCs ``W_ij``; only GCs with data count.
    Returns ``u (B, m)`` and ``(B,)`` bool: a downhill GC with data exists (else ``u = 0``).
    """
    e_data = e * (edges_count[winner] > 0).to(e.dtype)
    total = e_data.sum(-1, keepdim=True)
    u = (e_data.unsqueeze(-1) * edges_action[winner].to(e.dtype)).sum(1) / total.clamp(min=torch.finfo(e.dtype).tiny)
    has = total.squeeze(-1) > 0
    return torch.where(has.unsqueeze(-1), u, torch.zeros_like(u)), has


def interneurons(field: Tensor, g: Tensor) -> Tensor:
    """INL activities ``e_ij = g_ij [a_i − a_j]₊`` for a field ``(N,)`` or ``(P, N)``: ``(..., N, N)``."""
    return (field.unsqueeze(-1) - field.unsqueeze(-2)).clamp(min=0.0) * g.to(field.dtype)


def plan_action(
    field: Tensor,
    winner: Tensor,
    g: Tensor,
    edges_count: Tensor,
    edges_action: Tensor,
    nodes_q: Tensor,
    edge_time: float,
    readout: Callable[[Tensor], Tensor],
    mode: str = "action",
) -> Tensor:
    """The planner's action at the winners ``winner: (B,)`` under ``field`` (``(N,)`` shared or ``(B, N)``).

    The interneurons ``e_ij = g_ij [a_i − a_j]₊`` of the GCs of ``i`` (``g: (N, N)`` conducting) drive CL:

    * ``mode="action"`` (SPEC §3.5): ``u = Σ_j e_ij W_ij / Σ_j e_ij`` over the edges with data
      (``edges_count (N, N) > 0``, ``W = edges_action (N, N, m)``; a node whose downhill edges have
      none falls back to the velocity mode);
    * ``mode="velocity"``: the desired velocity along the field, ``v = Σ_j e_ij (w_j − w_i) /
      (edge_time Σ_j e_ij)`` (``nodes_q (N, n)``), through read-out 1: ``u = readout(v)``.

    Where no edge of ``i`` leads downhill (the target node, a plateau) ``u = 0``. ``(B, m)``.
    """
    if mode not in PLAN_MODES:
        raise ValueError(f"plan_action: mode={mode!r}; allowed: {list(PLAN_MODES)}")
    dtype = nodes_q.dtype
    batch, big_n = winner.shape[0], nodes_q.shape[0]
    field = field.to(dtype)
    field = field.unsqueeze(0).expand(batch, -1) if field.dim() == 1 else field
    if field.shape != (batch, big_n):
        raise ValueError(f"plan_action: field must be (N,) or (B, N) = ({batch}, {big_n})")
    i = winner
    e = downhill(field, i, g)  # (B, N)
    total = e.sum(-1, keepdim=True)
    tiny = torch.finfo(dtype).tiny
    if mode == "action":
        e_data = e * (edges_count[i] > 0).to(dtype)
        total_data = e_data.sum(-1, keepdim=True)
        u = (e_data.unsqueeze(-1) * edges_action[i]).sum(1) / total_data.clamp(min=tiny)
        fallback = (total > 0) & (total_data <= 0)
        if not bool(fallback.any()):
            return torch.where(total > 0, u, torch.zeros_like(u))
    v = (e.unsqueeze(-1) * (nodes_q.unsqueeze(0) - nodes_q[i].unsqueeze(1))).sum(1)
    u_vel = readout(v / (edge_time * total.clamp(min=tiny)))
    if mode == "action":
        u_vel = torch.where(fallback, u_vel, u)
    return torch.where(total > 0, u_vel, torch.zeros_like(u_vel))
