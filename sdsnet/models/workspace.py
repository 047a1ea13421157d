"""``Workspace``: working memory a model keeps between calls (the LLM's and LWPR's learning loops)."""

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
