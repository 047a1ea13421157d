"""Axis-aligned box geometry shared by the plants, the PDA map and the experiments.

A box in ``n`` dimensions is the closed set ``[lo_1, hi_1] × … × [lo_n, hi_n]``, written flat as
``[lo_1, hi_1, lo_2, hi_2, ...]`` (in 2-D a rectangle ``[x0, x1, y0, y1]``); a batch of ``K`` boxes
is a ``(K, 2n)`` tensor. Used for ``Rotation2D``'s walls, the obstacles the PDA map inhibits
(``PDAMap.edges_crossing``, ``nodes_covering``) and the forbidden region of ``pda_bioreactor``.
Pure functions of tensors (any dtype and device); nothing here knows a plant or a network.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

Rect = tuple[float, float, float, float]


def as_rects(rects: Sequence[Sequence[float]] | Tensor | None, key: str) -> list[Rect]:
    """Validate a list of axis-aligned rectangles ``[x0, x1, y0, y1]`` (``x0 < x1``, ``y0 < y1``).

    Raises ``ValueError`` naming ``key`` (the config key the rectangles come from).
    """
    if rects is None:
        return []
    out = []
    for k, rect in enumerate(list(rects)):
        values = [float(v) for v in rect]
        if len(values) != 4:
            raise ValueError(f"{key}[{k}]={values}: a rectangle is [x0, x1, y0, y1] (4 values)")
        x0, x1, y0, y1 = values
        if not all(math.isfinite(v) for v in values) or not (x0 < x1 and y0 < y1):
            raise ValueError(f"{key}[{k}]={values}: needs finite values with x0 < x1 and y0 < y1")
        out.append((x0, x1, y0, y1))
    return out


def points_in_boxes(q: Tensor, boxes: Tensor) -> Tensor:
    """``(B,)`` bool: the point ``q[b]`` (``q: (B, n)``) lies in (or on the border of) one of ``boxes (K, 2n)``."""
    if boxes.shape[0] == 0:
        return torch.zeros(q.shape[:-1], dtype=torch.bool, device=q.device)
    x = q.unsqueeze(-2)  # (B, 1, n)
    inside = (x >= boxes[:, 0::2]) & (x <= boxes[:, 1::2])  # (B, K, n)
    return inside.all(dim=-1).any(dim=-1)


def grow_boxes(boxes: Tensor, margin: float) -> Tensor:
    """``boxes (K, 2n)`` grown by ``margin`` on every side (``lo − margin``, ``hi + margin``): ``(K, 2n)``."""
    sign = torch.tensor([-1.0, 1.0], dtype=boxes.dtype, device=boxes.device).repeat(boxes.shape[-1] // 2)
    return boxes + margin * sign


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


def box_points(box: Tensor, span: Tensor, resolution: float) -> Tensor:
    """A regular grid over ``box (2n,)`` with spacing about ``resolution · span`` (``span (n,)``; at most
    400 points per side, at least 2): ``(K, n)``, e.g. to find the nodes whose Voronoi cell meets the box."""
    n = span.shape[0]
    axes = []
    for k in range(n):
        lo, hi = float(box[2 * k]), float(box[2 * k + 1])
        count = int(min(400, max(2, math.ceil((hi - lo) / (resolution * float(span[k]))) + 1)))
        axes.append(torch.linspace(lo, hi, count, dtype=box.dtype, device=box.device))
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, n)
