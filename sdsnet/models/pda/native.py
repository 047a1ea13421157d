"""Native (C) kernels for the PDA map's per-sample loops and its (B, N) passes, on the CPU.

While the neighbourhood range λ is large every node moves towards every sample by a rank-dependent
step, so sample ``k + 1`` sees the prototypes sample ``k`` left: neural gas (``gdl.neural_gas``) cannot
be batched, and in torch each sample costs half a dozen tiny ops (a sort among them), ~40 µs, most of
it dispatch. The kernels here run such loops, and a few batched passes that torch spreads over a dozen
ops, in C with the same float64 operations in the same order (no FMA contraction, sums one term after
another as torch adds them), so every number is bit for bit the torch path's:

* ``neural_gas``: the sample-by-sample loop (``diff = x_k − w``, the squared distance summed one
  coordinate after another as torch does for ``n ≤ 4``, a stable ranking by a bucket sort,
  ``w ← w + h ⊙ diff``); ranks whose step rounds away on every coordinate (once λ has annealed, all
  but the first few) are neither ranked nor applied — ~1-5 µs a sample;
* ``connect_winners``: competitive Hebbian learning with ageing, one sample after another
  (``graph.connect_winners_batch``'s result), with what it overwrote kept for the guard;
* ``nearest``: squared distances with the nearest nodes (``argmin`` passes), optionally the smooth
  read-out's exponent; ``smooth_weights``: its gated neighbourhood weights;
* ``best_edge``: each pair's best-aligned edge of its winner (``hebbian.associate_edges``);
* ``running_mean``: the Hebbian running means (``hebbian.running_mean``, sums in sample order as
  ``index_add_`` adds them).

The C source below is compiled once with the system's C compiler (``$CC`` or ``cc``, ~0.2 s) into a
cache folder and loaded with ``ctypes`` (``sdsnet.models.native_build``). Without a compiler, or where
the ``*available`` checks say no (not the CPU, not float64, ``n > 4``, autograd, under ``torch.compile``),
the callers run their torch code; ``ENABLED = False`` (or ``SDSNET_NATIVE=0``) forces that everywhere.
``tests/test_pda.py`` checks each kernel against its torch path.
"""

from __future__ import annotations

import ctypes
import functools
import os

import torch
from torch import Tensor

from sdsnet.models import native_build
from sdsnet.models.pda.native_source import SOURCE

ENABLED = os.environ.get("SDSNET_NATIVE", "1") != "0"
MAX_DIM = 4  # torch sums a last dimension of up to 4 one coordinate after another (see base.squared_distances)


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled kernel (built on first use, then taken from the cache), or ``None`` if it cannot be had."""
    lib = native_build.build(SOURCE, "pda_neural_gas")
    if lib is not None:
        fn = lib.sdsnet_neural_gas
        fn.restype = None
        fn.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_int64] * 3 + [ctypes.c_void_p] * 9
        fn = lib.sdsnet_nearest
        fn.restype = None
        fn.argtypes = [ctypes.c_void_p] * 2 + [ctypes.c_int64] * 4 + [ctypes.c_void_p] * 4 + [ctypes.c_double]
        fn = lib.sdsnet_smooth_weights
        fn.restype = None
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int64] * 2
        fn = lib.sdsnet_best_edge
        fn.restype = None
        fn.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_int64] * 2 + [ctypes.c_double] + [ctypes.c_void_p] * 2
        fn = lib.sdsnet_running_mean
        fn.restype = None
        fn.argtypes = [ctypes.c_void_p] * 7 + [ctypes.c_int64] * 3 + [ctypes.c_void_p] * 4
        fn = lib.sdsnet_connect_winners
        fn.restype = ctypes.c_int64
        fn.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_int64] * 2 + [ctypes.c_void_p] * 6
    return lib


def available(w: Tensor, x: Tensor) -> bool:
    """Whether ``neural_gas`` can run the loop for prototypes ``w: (N, n)`` and samples ``x: (K, n)``."""
    return (
        ENABLED
        and w.device.type == "cpu"
        and w.dtype == torch.float64
        and x.dtype == torch.float64
        and x.device.type == "cpu"
        and 2 <= w.shape[0]
        and 1 <= w.shape[1] <= MAX_DIM
        and not w.requires_grad
        and not torch.compiler.is_compiling()
        and library() is not None
    )


def neural_gas(w: Tensor, x: Tensor, steps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``gdl.neural_gas``'s loop, in place on ``w: (N, n)``: sample ``k`` of ``x: (K, n)`` moves the node of
    rank ``r`` by ``steps[k, r]`` (``(K, N)``) of its way towards it. Returns each sample's squared distance
    to its winner before its update, the winner and the runner-up (``(K,)`` each). Needs ``available``."""
    big_n, n = w.shape
    count = x.shape[0]
    lib = library()
    assert lib is not None
    work = w if w.is_contiguous() else w.contiguous()
    x, steps = x.contiguous(), steps.to(torch.float64).contiguous()
    best = torch.empty(count, dtype=torch.float64)
    winner = torch.empty(count, dtype=torch.long)
    runner_up = torch.empty(count, dtype=torch.long)
    diff = torch.empty(big_n, n, dtype=torch.float64)
    d = torch.empty(big_n, dtype=torch.float64)
    key = torch.empty(big_n, dtype=torch.long)
    idx = torch.empty(big_n, dtype=torch.long)
    tmp = torch.empty(2 * big_n + 2, dtype=torch.long)
    h = torch.empty(big_n, dtype=torch.float64)
    tensors = (work, x, steps, best, winner, runner_up, diff, d, key, idx, tmp, h)
    ptr = [ctypes.c_void_p(t.data_ptr()) for t in tensors]
    lib.sdsnet_neural_gas(*ptr[:3], big_n, n, count, *ptr[3:])
    if work is not w:
        w.copy_(work)
    return best, winner, runner_up


def graph_available(adj: Tensor, age: Tensor) -> bool:
    """Whether ``connect_winners`` can run for ``adj (N, N)`` bool and ``age (N, N)`` long."""
    return (
        ENABLED
        and adj.device.type == "cpu"
        and age.device.type == "cpu"
        and adj.dtype == torch.bool
        and age.dtype == torch.long
        and adj.is_contiguous()
        and age.is_contiguous()
        and not torch.compiler.is_compiling()
        and library() is not None
    )


def connect_winners(
    adj: Tensor, age: Tensor, winner: Tensor, runner_up: Tensor, max_age: Tensor, valid: Tensor
) -> tuple[Tensor, tuple[Tensor, Tensor, Tensor]]:
    """``graph.connect_winners_batch`` (the same adjacency and ages), in place, one valid sample after another.

    Returns the flat indices ``i·N + j`` (both directions) of the edges that died in the batch and are not
    alive at its end, ``(E,)`` (``connect_winners_batch``'s touched edges that no longer live), and
    ``(index, adj, age)``: the flat indices of the entries it wrote with what they held before (to undo
    it). Needs ``graph_available``; assumes a symmetric ``adj`` and ``age``."""
    big_n = adj.shape[0]
    count = winner.shape[0]
    lib = library()
    assert lib is not None
    winner, runner_up = winner.to(torch.long).contiguous(), runner_up.to(torch.long).contiguous()
    limit, valid = max_age.to(torch.float64).contiguous(), valid.to(torch.bool).contiguous()
    size = big_n * big_n
    flags = torch.zeros(size, dtype=torch.uint8)
    dead, touched, old_age = (torch.empty(size, dtype=torch.long) for _ in range(3))
    old_adj = torch.empty(size, dtype=torch.bool)
    n_touched = ctypes.c_int64(0)
    tensors = (adj, age, winner, runner_up, limit, valid)
    ptr = [ctypes.c_void_p(t.data_ptr()) for t in tensors]
    work = [ctypes.c_void_p(t.data_ptr()) for t in (flags, dead, touched, old_adj, old_age)]
    found = lib.sdsnet_connect_winners(*ptr, big_n, count, *work, ctypes.byref(n_touched))
    k = n_touched.value
    return dead[:found], (touched[:k], old_adj[:k], old_age[:k])


def nearest_available(x: Tensor, w: Tensor) -> bool:
    """Whether ``nearest`` can run for states ``x: (B, n)`` and prototypes ``w: (N, n)``."""
    return available(w, x) and not x.requires_grad


def nearest(
    x: Tensor, w: Tensor, k: int, distances: bool = True, divisor: float = 0.0
) -> tuple[Tensor | None, Tensor, Tensor]:
    """``base.squared_distances(x, w)`` ``(B, N)`` (``None`` unless ``distances``) and each row's ``k`` nearest
    nodes, as ``k`` passes of ``argmin`` find them (ties by index; a node found counts as +inf for the later
    passes): their squared distances and indices, ``(B, k)`` each. The same numbers; needs ``nearest_available``.
    With a ``divisor``, the first tensor is ``(d² − d²_min) / divisor`` instead (as torch computes it)."""
    lib = library()
    assert lib is not None
    x, w = x.contiguous(), w.contiguous()
    (batch, n), big_n = x.shape, w.shape[0]
    d2 = torch.empty(batch, big_n, dtype=torch.float64) if distances else None
    values = torch.empty(batch, k, dtype=torch.float64)
    indices = torch.empty(batch, k, dtype=torch.long)
    row = torch.empty(big_n, dtype=torch.float64)
    out = [None if t is None else ctypes.c_void_p(t.data_ptr()) for t in (d2, values, indices, row)]
    lib.sdsnet_nearest(ctypes.c_void_p(x.data_ptr()), ctypes.c_void_p(w.data_ptr()), batch, big_n, n, k, *out, divisor)
    return d2, values, indices


def best_edge(
    dot: Tensor, own: Tensor, edge_len: Tensor, speed: Tensor, adjacency: Tensor, i: Tensor
) -> tuple[Tensor, Tensor]:
    """``torch.where(adjacency[i], (dot − own) / (edge_len[i] · speed).clamp(min=tiny), −inf).max(-1)`` for
    ``dot: (B, N)``, ``own, speed: (B, 1)``, ``edge_len (N, N)``, ``adjacency (N, N)`` bool and the winners
    ``i: (B,)``, computed on the winners' edges only: ``(best, j)``, ``(B,)`` each (float64, on the CPU)."""
    lib = library()
    assert lib is not None
    batch, big_n = dot.shape
    tensors = [t.contiguous() for t in (dot, own, edge_len, speed, adjacency, i.to(torch.long))]
    best = torch.empty(batch, dtype=torch.float64)
    j = torch.empty(batch, dtype=torch.long)
    ptr = [ctypes.c_void_p(t.data_ptr()) for t in tensors]
    tiny = torch.finfo(torch.float64).tiny
    lib.sdsnet_best_edge(*ptr, batch, big_n, tiny, ctypes.c_void_p(best.data_ptr()), ctypes.c_void_p(j.data_ptr()))
    return best, j


def running_mean_available(mean_u: Tensor, mean_xi: Tensor, count: Tensor, u: Tensor, xi: Tensor) -> bool:
    """Whether ``running_mean`` can run on these tensors (CPU, float64 contiguous means, long counts)."""
    return (
        ENABLED
        and all(t.device.type == "cpu" for t in (mean_u, mean_xi, count, u, xi))
        and all(t.dtype == torch.float64 for t in (mean_u, mean_xi, u, xi))
        and count.dtype == torch.long
        and mean_u.dim() == mean_xi.dim() == 2
        and mean_u.is_contiguous()
        and mean_xi.is_contiguous()
        and count.is_contiguous()
        and not torch.compiler.is_compiling()
        and library() is not None
    )


def running_mean(
    mean_u: Tensor, mean_xi: Tensor, count: Tensor, index: Tensor, u: Tensor, xi: Tensor, mask: Tensor | None
) -> None:
    """``hebbian.running_mean`` in place, the same numbers (needs ``running_mean_available``)."""
    lib = library()
    assert lib is not None
    rows, a = mean_u.shape
    b = mean_xi.shape[1]
    batch = index.shape[0]
    index, u, xi = index.to(torch.long).contiguous(), u.contiguous(), xi.contiguous()
    mask_t = None if mask is None else mask.to(torch.bool).contiguous()
    slot = torch.full((rows,), -1, dtype=torch.long)
    work = (torch.empty(batch, dtype=torch.long), torch.empty(batch, dtype=torch.long))
    sums = torch.empty(batch, a + b, dtype=torch.float64)
    tensors = (mean_u, mean_xi, count, index, u, xi)
    ptr = [ctypes.c_void_p(t.data_ptr()) for t in tensors]
    ptr.append(None if mask_t is None else ctypes.c_void_p(mask_t.data_ptr()))
    rest = [ctypes.c_void_p(t.data_ptr()) for t in (slot, *work, sums)]
    lib.sdsnet_running_mean(*ptr, batch, a, b, *rest)


def weights_available(y: Tensor, top: Tensor) -> bool:
    """Whether ``smooth_weights`` can run for activities ``y: (B, N)`` and the two nearest ``top: (B, 2)``."""
    return (
        ENABLED
        and y.device.type == "cpu"
        and y.dtype == torch.float64
        and y.is_contiguous()
        and top.shape[-1] == 2
        and not y.requires_grad
        and not torch.compiler.is_compiling()
        and library() is not None
    )


def smooth_weights(y: Tensor, gate: Tensor, top: Tensor, adjacency: Tensor) -> Tensor:
    """In place on ``y (B, N)`` and returned: ``y · (g₁ adjacency[t₁] + g₂ adjacency[t₂])`` with ``g_r`` added
    at ``t_r`` (``readout.blend_activities``' weights before normalising; the same numbers)."""
    lib = library()
    assert lib is not None
    batch, big_n = y.shape
    tensors = (y, gate.to(torch.float64).contiguous(), top.to(torch.long).contiguous(), adjacency.contiguous())
    lib.sdsnet_smooth_weights(*[ctypes.c_void_p(t.data_ptr()) for t in tensors], batch, big_n)
    return y
