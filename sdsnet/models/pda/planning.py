"""The PDA map's second read-out and its obstacle input: the planner's methods of ``PDAMap``.

A mixin over the map's buffers (``adjacency``, ``prototypes``, ``cc_count``, ``cc_action``,
``edge_time``, ``region_low/high``) and methods (``winner``, ``nodes_q``, ``forward``); the
algorithms are in ``planner`` (diffusion field, interneurons, action) and ``graph``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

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
            hit[self.winner(graph.box_points(box, span, resolution))] = True
        return hit
