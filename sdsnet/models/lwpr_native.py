"""The native (C) kernel of LWPR's sequential update (``LWPRInverse(update="sequential")``), on the CPU.

One pair at a time, torch spends ~2.5 ms of dispatch on a step whose arithmetic takes ~2 µs (394 against
~5e5 pairs/s on the cross function): the kernel in ``lwpr_sequential.c`` (package data) runs the batch's loop
over pairs in C, on the module's float64 buffers in place. It is built like the PDA map's kernels
(``sdsnet.models.native_build``); where it cannot be had (no compiler), or the buffers are not on the CPU or
not float64, ``lwpr_sequential`` runs the same algorithm in torch. ``ENABLED = False`` (or ``SDSNET_NATIVE=0``)
forces the torch code.
"""

from __future__ import annotations

import ctypes
import functools
import os
from importlib import resources

import torch
from torch import Tensor

from sdsnet.models import native_build

SOURCE = resources.files("sdsnet.models").joinpath("lwpr_sequential.c").read_text()

ENABLED = os.environ.get("SDSNET_NATIVE", "1") != "0"

# the kernel's buffers, in its order (the buffer enum of lwpr_sequential.c)
BUFFERS = (
    "active", "centres", "metric", "lam", "sum_w", "mean_x", "beta0", "u_proj", "ss", "sr", "sz", "n_proj",
    "seq_sxy", "seq_lambda", "seq_w", "seq_n", "seq_e_cv2", "seq_e2", "seq_h", "seq_r", "alpha",
    "region_low", "region_high", "qdot_scale",
)  # fmt: skip


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled kernel, or ``None`` if it cannot be had."""
    lib = native_build.build(SOURCE, "lwpr_sequential")
    if lib is not None:
        fn = lib.sdsnet_lwpr_sequential
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_int64] + [ctypes.c_void_p] * 3
    return lib


def available(net: torch.nn.Module, q: Tensor) -> bool:
    """Whether the kernel can run ``net``'s step on the pairs at ``q``: CPU, float64 buffers (``module.to(dtype)``
    converts them all alike), not being compiled, a compiler at hand."""
    centres = net._buffers["centres"]  # (not Module.__getattr__: this runs once per learn call)
    return (
        ENABLED
        and q.device.type == "cpu"
        and centres.device.type == "cpu"
        and centres.dtype == torch.float64
        and library() is not None
        and not torch.compiler.is_compiling()
    )


def _arguments(net: torch.nn.Module) -> tuple[ctypes.Array, ctypes.Array, ctypes.Array]:
    """The kernel's dims, hyper-parameters and buffer addresses for ``net``, kept while none of them changes."""
    buffers = net._buffers
    hyper = (
        net.w_gen, net.w_prune, net.w_cutoff, net.init_D**0.5, net.init_lambda, net.final_lambda, net.tau_lambda,
        net.init_S2, net.add_threshold, net.init_alpha, net.penalty,
    )  # fmt: skip
    key = (hyper, tuple(map(Tensor.data_ptr, map(buffers.__getitem__, BUFFERS))))
    cached = net.__dict__.get("_native_arguments")
    if cached is None or cached[0] != key:
        dims = (  # the sizes and switches: fixed at construction
            net.dim, net.n if net.input == "affine" else 0, net.m, net.max_proj, net.dim_r, buffers["active"].shape[0],
            int(net.input == "affine" and net.local == "bilinear"), int(net.diag_only), int(net.update_D),
            net.init_proj, 0, 0, net.n, int(net.input != "affine"),
        )  # fmt: skip
        arrays = ((ctypes.c_int64 * len(dims))(*dims), (ctypes.c_double * len(hyper))(*hyper),
                  (ctypes.c_void_p * len(BUFFERS))(*key[1]))  # fmt: skip
        cached = net.__dict__["_native_arguments"] = (key, arrays)
    return cached[1]


def _float64(t: Tensor) -> Tensor:
    return t if t.dtype == torch.float64 and t.is_contiguous() else t.to(torch.float64).contiguous()


def sequential_step(
    net: torch.nn.Module, q: Tensor, qdot: Tensor, y: Tensor, valid: Tensor | None
) -> tuple[float, int, int]:
    """The pairs ``(q, qdot) -> y`` (``(B, n)``, ``(B, n)``, ``(B, m)``) of ``valid: (B,)`` (``None``: all) whose
    weighting input lies in [0, 1]^dim learnt one after another by ``net``'s buffers in place
    (``lwpr_sequential``). Returns the sum over the valid pairs and the outputs of the squared error of each one's
    prediction just before it, the number of valid pairs and that of pairs learnt. Needs ``available``."""
    lib = library()
    dims, hp, pointers = _arguments(net)
    full = net._buffers["full"]
    before = int(full)
    dims[10], dims[11] = net._count, before
    q, qdot, y = _float64(q), _float64(qdot), _float64(y)
    mask = None if valid is None else valid.to(torch.uint8).contiguous()
    sq_err, counts = ctypes.c_double(0.0), (ctypes.c_int64 * 2)()
    status = lib.sdsnet_lwpr_sequential(dims, hp, pointers, q.data_ptr(), qdot.data_ptr(), y.data_ptr(),
                                        q.shape[0], None if mask is None else mask.data_ptr(), ctypes.byref(sq_err),
                                        counts)  # fmt: skip
    if status != 0:
        raise MemoryError("LWPR's sequential kernel could not allocate its working memory")
    net._count = dims[10]
    if dims[11] != before:
        full.fill_(dims[11])
    return sq_err.value, counts[0], counts[1]
