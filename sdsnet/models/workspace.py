"""Memory a model keeps between calls: ``Workspace`` (the LLM's and LWPR's learning loops' buffers) and
``StateMemo`` (the last answer at one state, for the reads a control step makes there: RBF, the PDA map)."""

from __future__ import annotations

import math

import torch
from torch import Tensor


class Workspace:
    """Working memory kept between calls: ``get(name, shape, like)`` is a contiguous ``shape`` tensor of
    ``like``'s dtype and device whose contents are undefined, valid until the next request for ``name``
    (the same view while the shape stays; one growing buffer per name). Temporaries allocated afresh on
    every call cost their page faults, about as much as their arithmetic. Traced (``torch.compile``):
    a plain temporary."""

    def __init__(self) -> None:
        self.buffers: dict[str, Tensor] = {}
        self.views: dict[str, tuple[tuple[int, ...], Tensor]] = {}  # the last view of each name

    def get(self, name: str, shape: tuple[int, ...], like: Tensor) -> Tensor:
        if torch.compiler.is_compiling():
            return torch.empty(shape, dtype=like.dtype, device=like.device)
        last = self.views.get(name)  # the view given last time, if of the same shape
        if last is not None and last[0] == shape and last[1].dtype == like.dtype and last[1].device == like.device:
            return last[1]
        size = math.prod(shape)
        buf = self.buffers.get(name)
        if buf is None or buf.numel() < size or buf.dtype != like.dtype or buf.device != like.device:
            buf = self.buffers[name] = torch.empty(size, dtype=like.dtype, device=like.device)
        view = buf[:size].view(shape)
        self.views[name] = (shape, view)
        return view


class StateMemo:
    """The last value computed at a state, given again while nothing it was made from has changed.

    Per control step a network is read several times at one state (the controller's ``p(q, v_des)``
    and ``p(q, q̂̇)``, then the pairs' error in ``learn``); what depends on the state only can be
    computed once. ``get(x, made_of, extra)`` returns the kept value if ``x`` holds the values it was
    made for (compared in full: a host read, free on the CPU; with ``rows``, a bool ``(B,)``, only those
    rows must match and the others be zero), the tensors of ``made_of`` are the same objects, unchanged
    (their ``_version``), and ``extra`` (hashable) compares equal; else ``None``. ``put`` keeps a new one.
    Only on the CPU, eagerly and without autograd (``usable``): elsewhere nothing is kept. The numbers
    are those of computing the value again.
    """

    def __init__(self) -> None:
        self.entry: tuple | None = None

    @staticmethod
    def usable(x: Tensor) -> bool:
        return x.device.type == "cpu" and not x.requires_grad and not torch.compiler.is_compiling()

    def get(self, x: Tensor, made_of: tuple[Tensor, ...], extra: object = None, rows: Tensor | None = None):  # noqa: ANN201
        entry = self.entry if self.usable(x) else None
        if entry is None or len(entry[0]) != len(made_of) or not all(a is b for a, b in zip(entry[0], made_of)):
            return None
        kept_x = entry[2]
        if (
            entry[1] != (tuple(t._version for t in made_of), extra)
            or kept_x.shape != x.shape
            or kept_x.dtype != x.dtype
        ):
            return None
        kept_x = kept_x if rows is None else torch.where(rows.unsqueeze(-1), kept_x, 0.0)
        return entry[3] if torch.equal(kept_x, x) else None

    def put(self, x: Tensor, made_of: tuple[Tensor, ...], value: Tensor, extra: object = None) -> None:
        keep = self.usable(x) and not value.requires_grad
        versions = tuple(t._version for t in made_of)
        self.entry = (made_of, (versions, extra), x.detach().clone(), value) if keep else None
