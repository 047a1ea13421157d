"""The PDA map's second read-out and its obstacle input: the planner's methods of ``PDAMap``.

A mixin over the map's buffers (``adjacency``, ``prototypes``, ``cc_count``, ``cc_action``,
``edge_time``, ``region_low/high``) and methods (``winner``, ``_sqdist``, ``_x``, ``nodes_q``,
``forward``); the algorithms are in ``planner`` (diffusion field, interneurons, action, the ``Plan``
and the planner's velocity for a plant with drift) and ``graph``; the box geometry in ``sdsnet.geometry``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from sdsnet.geometry import box_points
from sdsnet.models.pda import graph, planner


class PlanningMixin:
    """Diffusion-field planning and obstacle inhibition over a ``PDAMap``'s graph (SPEC §3.4–3.5)."""

    # ------------------------------------------------------------------ read-out 2: the planner
    def conductance(self, inhibited: Tensor | None = None, blocked_nodes: Tensor | None = None) -> Tensor:
        """``(N, N)`` bool: the GCs that carry diffusion (``g_ij = 1``): neither inhibited nor of a blocked node."""
        return graph.conductance(self.adjacency, inhibited, blocked_nodes)

    def components(self, g: Tensor) -> Tensor:
        """Connected-component label (smallest node index) of each node of the graph ``g: (N, N)`` bool."""
        return graph.components(g)

    def diffusion_field(
        self,
        start: int | Tensor,
        target: int | Tensor,
        inhibited: Tensor | None = None,
        blocked_nodes: Tensor | None = None,
        method: str = "solve",
        tol: float = 1e-12,
        max_iter: int = 200_000,
    ) -> Tensor:
        """Steady-state diffusion field (SPEC §3.4): ``a_start = 1``, ``a_target = 0``, harmonic elsewhere.

        ``start``/``target``: node indices (ints -> ``(N,)``; ``(P,)`` tensors -> ``(P, N)``, one plan each).
        ``inhibited (N, N)`` bool: GCs with ``g_ij = 0``; ``blocked_nodes (N,)`` bool: nodes whose GCs all
        have ``g = 0``. ``method``, ``tol``, ``max_iter``: see ``planner.diffusion_field``.
        """
        g = self.conductance(inhibited, blocked_nodes)
        return planner.diffusion_field(g, start, target, self.prototypes.dtype, method, tol, max_iter)

    def interneurons(
        self, field: Tensor, inhibited: Tensor | None = None, blocked_nodes: Tensor | None = None
    ) -> Tensor:
        """INL activities ``e_ij = g_ij [a_i − a_j]₊`` for a field ``(N,)`` or ``(P, N)``: ``(..., N, N)``."""
        return planner.interneurons(field, self.conductance(inhibited, blocked_nodes))

    def plan_action(
        self,
        q: Tensor,
        field: Tensor,
        inhibited: Tensor | None = None,
        blocked_nodes: Tensor | None = None,
        mode: str = "action",
    ) -> Tensor:
        """The planner's action for states ``q: (B, n)`` under ``field`` (``(N,)`` shared or ``(B, N)``): ``(B, m)``.

        ``mode="action"`` (SPEC §3.5): the interneuron-weighted control connections of the winner's
        downhill GCs; ``mode="velocity"``: the velocity along the field through read-out 1. See
        ``planner.plan_action``.
        """
        return planner.plan_action(
            field,
            self.winner(q),
            self.conductance(inhibited, blocked_nodes),
            self.cc_count,
            self.cc_action,
            self.nodes_q(),
            self.edge_time,
            lambda v: self.forward(q, v),
            mode=mode,
        )

    # ------------------------------------------------------------------ plans for a plant with drift
    def winner_among(self, q: Tensor, allowed: Tensor) -> Tensor:
        """The nearest node to ``q: (B, n)`` among the ``allowed`` ones (``(N,)`` or ``(B, N)`` bool): ``(B,)`` long."""
        d2 = self._sqdist(self._x(q))
        return torch.where(allowed.to(device=d2.device), d2, torch.full_like(d2, float("inf"))).argmin(dim=-1)

    def make_plan(
        self,
        start_q: Tensor,
        target_q: Tensor,
        inhibited: Tensor | None = None,
        blocked_nodes: Tensor | None = None,
        method: str = "solve",
    ) -> planner.Plan:
        """One diffusion field per start/target pair ``start_q, target_q: (P, n)``, computed once (SPEC §3.4).

        The sink is the node nearest the target among those with a conducting GC, the source the node
        nearest the start among those connected to the sink; the plan's ``members`` are the nodes of the
        sink's component (see ``planner.Plan``). ``inhibited``, ``blocked_nodes``: as ``diffusion_field``.
        """
        g = self.conductance(inhibited, blocked_nodes)
        lab = graph.components(g)
        connected = g.any(dim=1)
        if not bool(connected.any()):  # no GC conducts: every node is its own plan
            connected = torch.ones_like(connected)
        sink = self.winner_among(target_q, connected)
        members = lab.unsqueeze(0) == lab[sink].unsqueeze(1)  # (P, N)
        source = self.winner_among(start_q, members)
        field = planner.diffusion_field(g, source, sink, self.prototypes.dtype, method)
        return planner.Plan(field, source, sink, g, members, inhibited, blocked_nodes)

    def plan_command(
        self, q: Tensor, q_star: Tensor, plan: planner.Plan, field_gain: float | Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """What the plan asks at states ``q: (B, n)`` (``B = P``, one plan each) with set-points ``q_star (B, n)``.

        The current node ``i`` is the nearest of the plan's members; its interneurons ``e_ij`` give
        ``v_plan (B, n)`` (``planner.planned_velocity``, gain ``field_gain`` λ) and the CCs' action
        ``u_cc (B, m)`` with ``has_cc (B,)`` (``planner.planned_action``); ``at_sink (B,)``: ``i`` is the
        sink node (where ``v_plan = λ (q* − q)``). Returns ``(v_plan, u_cc, has_cc, at_sink)``.
        """
        i = self.winner_among(q, plan.members)
        e = planner.downhill(plan.field.to(self.prototypes.dtype), i, plan.g)
        at_sink = i == plan.sink
        v_plan = planner.planned_velocity(e, i, at_sink, self.nodes_q(), q.to(e.dtype), q_star.to(e.dtype), field_gain)
        u_cc, has_cc = planner.planned_action(e, i, self.cc_count, self.cc_action)
        return v_plan, u_cc, has_cc & ~at_sink, at_sink

    # ------------------------------------------------------------------ obstacles
    def edges_crossing(self, rects: Sequence[Sequence[float]] | Tensor) -> Tensor:
        """``(N, N)`` bool: GCs whose segment ``w_i w_j`` (``q`` units) meets a box.

        ``rects``: ``(K, 2n)`` boxes ``[lo_1, hi_1, lo_2, hi_2, ...]`` (2-D: ``[x0, x1, y0, y1]``).
        A new obstacle is signalled by inhibiting these edges; nothing is retrained.
        """
        dtype, dev = self.prototypes.dtype, self.prototypes.device
        boxes = torch.as_tensor(rects, dtype=dtype, device=dev).reshape(-1, 2 * self.n)
        return graph.crossing_edges(self.nodes_q(), self.adjacency, boxes)

    def nodes_covering(self, rects: Sequence[Sequence[float]] | Tensor, resolution: float = 0.005) -> Tensor:
        """``(N,)`` bool: nodes "receiving obstacle input" — whose Voronoi cell meets a box (2-D boxes).

        Found by sampling each box on a grid of ``resolution`` (normalised units, at most 400 points per side).
        """
        dtype, dev = self.prototypes.dtype, self.prototypes.device
        boxes = torch.as_tensor(rects, dtype=dtype, device=dev).reshape(-1, 2 * self.n)
        hit = torch.zeros(self.num_nodes, dtype=torch.bool, device=dev)
        span = self.region_high.to(dtype) - self.region_low.to(dtype)
        for box in boxes:
            hit[self.winner(box_points(box, span, resolution))] = True
        return hit
