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
cache folder (``$SDSNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/sdsnet`` or ``~/.cache/sdsnet``) and loaded
with ``ctypes``. Without a compiler, or where the ``*available`` checks say no (not the CPU, not
float64, ``n > 4``, autograd, under ``torch.compile``), the callers run their torch code;
``ENABLED = False`` (or ``SDSNET_NATIVE=0``) forces that everywhere. ``tests/test_pda.py`` checks each
kernel against its torch path.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from torch import Tensor

ENABLED = os.environ.get("SDSNET_NATIVE", "1") != "0"
MAX_DIM = 4  # torch sums a last dimension of up to 4 one coordinate after another (see base.squared_distances)

_SOURCE = r"""
#include <stdint.h>
#include <string.h>


/* idx = 0..N-1 ordered by (d, index), NaN last: a bucket sort (the buckets are monotone in d, filled in
   index order), then an insertion sort by (key, index) inside each bucket. work: 2N + 2 int64 */
static void rank_sort(const double *d, const uint64_t *key, int64_t *idx, int64_t *work, int64_t len) {
    int64_t *bucket = work, *start = work + len; /* start: len + 2 entries */
    double top = 0.0;
    for (int64_t i = 0; i < len; i++)
        if (d[i] > top) top = d[i]; /* NaN compares false */
    int64_t nb = len; /* buckets 0..nb-1, and nb for NaN */
    double scale = (top > 0.0 && top <= 1.7976931348623157e308) ? (double)(nb - 1) / top : 0.0;
    for (int64_t b = 0; b <= nb + 1; b++) start[b] = 0;
    for (int64_t i = 0; i < len; i++) {
        int64_t b;
        if (d[i] != d[i]) b = nb;
        else {
            double v = d[i] * scale;
            b = v >= (double)(nb - 1) ? nb - 1 : (v > 0.0 ? (int64_t)v : 0);
        }
        bucket[i] = b;
        start[b + 1]++;
    }
    for (int64_t b = 0; b <= nb; b++) start[b + 1] += start[b];
    for (int64_t i = 0; i < len; i++) idx[start[bucket[i]]++] = i; /* start[b] now ends bucket b */
    int64_t lo = 0;
    for (int64_t b = 0; b <= nb; b++) {
        int64_t hi = start[b];
        for (int64_t p = lo + 1; p < hi; p++) {
            int64_t v = idx[p], q = p;
            while (q > lo && key[idx[q - 1]] > key[v]) { idx[q] = idx[q - 1]; q--; } /* equal keys: index order kept */
            idx[q] = v;
        }
        lo = hi;
    }
}

/* w (N, n) in place; x (K, n); g (K, N): the step of rank r for sample k; out: best (K,), winner,
   runner_up (K,); work: diff (N, n), d (N,), key (N,), idx (N,), tmp (2N + 2,), h (N,) */
void sdsnet_neural_gas(double *w, const double *x, const double *g, int64_t N, int64_t n, int64_t K,
                       double *best, int64_t *winner, int64_t *runner_up, double *diff, double *d,
                       uint64_t *key, int64_t *idx, int64_t *tmp, double *h) {
    (void)h;
    /* wmin: a lower bound of every |w| coordinate (0 if one is NaN), kept through the updates */
    double wmin = 1.0 / 0.0;
    for (int64_t e = 0; e < N * n; e++) {
        double a = w[e] < 0 ? -w[e] : w[e];
        if (a != a) wmin = 0.0;
        else if (a < wmin) wmin = a;
    }
    for (int64_t k = 0; k < K; k++) {
        const double *xk = x + k * n;
        double dmax = 0.0; /* the largest |x_k - w| coordinate (NaN stays NaN) */
        if (n == 2) { /* the same sums, unrolled */
            double x0 = xk[0], x1 = xk[1];
            for (int64_t i = 0; i < N; i++) {
                double t = x0 - w[2 * i], t2 = x1 - w[2 * i + 1];
                diff[2 * i] = t;
                diff[2 * i + 1] = t2;
                double s = t * t;
                double s2 = t2 * t2;
                d[i] = s + s2;
            }
        } else {
            for (int64_t i = 0; i < N; i++) {
                double s = 0.0;
                for (int64_t c = 0; c < n; c++) {
                    double t = xk[c] - w[i * n + c];
                    diff[i * n + c] = t;
                    double t2 = t * t;
                    s = c == 0 ? t2 : s + t2;
                }
                d[i] = s;
            }
        }
        for (int64_t e = 0; e < N * n; e++) {
            double a = diff[e] < 0 ? -diff[e] : diff[e];
            if (a > dmax || a != a) dmax = a;
        }
        for (int64_t i = 0; i < N; i++) {
            double s = d[i];
            uint64_t bits;
            memcpy(&bits, &s, sizeof bits);
            key[i] = s != s ? UINT64_MAX : (s == 0.0 ? 0 : bits);
        }
        const double *gk = g + k * N;
        /* ranks >= R leave every coordinate as it is: |round(g_r diff)| < 2^-54 |w| rounds away (so they
           need not be ranked or applied); R >= 2 for the winner and runner-up */
        int64_t R = N;
        double scale = dmax * 72057594037927936.0; /* 2^56 */
        while (R > 2 && gk[R - 1] * scale < wmin) R--;
        if (R > 32) {
            rank_sort(d, key, idx, tmp, N);
        } else { /* the R smallest by (key, index), in order */
            int64_t count = 0;
            for (int64_t i = 0; i < N; i++) {
                uint64_t kv = key[i];
                if (count == R) {
                    if (!(kv < key[idx[R - 1]])) continue;
                    count--;
                }
                int64_t p = count;
                while (p > 0 && key[idx[p - 1]] > kv) { idx[p] = idx[p - 1]; p--; }
                idx[p] = i;
                count++;
            }
        }
        for (int64_t r = 0; r < R; r++) {
            int64_t i = idx[r];
            double hi = gk[r];
            for (int64_t c = 0; c < n; c++) {
                double t = hi * diff[i * n + c];
                double v = w[i * n + c] + t;
                w[i * n + c] = v;
                double a = v < 0 ? -v : v;
                if (a != a) wmin = 0.0;
                else if (a < wmin) wmin = a;
            }
        }
        best[k] = d[idx[0]];
        winner[k] = idx[0];
        runner_up[k] = idx[1];
    }
}

/* connect_winners for the valid samples in turn (competitive Hebbian learning with ageing), in place on
   a symmetric adj (N, N) uint8 and age (N, N) int64: the winner's edges age by one, the winner-runner-up
   edge is made (or refreshed) with age 0, the winner's edges older than limit[k] die. Only the entries of
   the edges this changes are written (both directions); each one's flat index and values before the batch
   go to touched, old_adj, old_age (their number to *n_touched). Writes the flat indices of the edges that
   died and are not alive at the end to dead and returns their number. flags: N*N zeroed bytes (work). */
static inline void remember(int64_t e, const uint8_t *adj, const int64_t *age, uint8_t *flags, int64_t *touched,
                            uint8_t *old_adj, int64_t *old_age, int64_t *n_touched) {
    if (flags[e] & 1) return;
    flags[e] |= 1;
    touched[*n_touched] = e;
    old_adj[*n_touched] = adj[e];
    old_age[*n_touched] = age[e];
    (*n_touched)++;
}

int64_t sdsnet_connect_winners(uint8_t *adj, int64_t *age, const int64_t *a, const int64_t *b, const double *limit,
                               const uint8_t *valid, int64_t N, int64_t K, uint8_t *flags, int64_t *dead,
                               int64_t *touched, uint8_t *old_adj, int64_t *old_age, int64_t *n_touched) {
    *n_touched = 0;
    for (int64_t k = 0; k < K; k++) {
        if (!valid[k]) continue;
        int64_t w = a[k], r = b[k];
        double T = limit[k];
        uint8_t *aw = adj + w * N;
        int64_t *gw = age + w * N;
        for (int64_t j = 0; j < N; j++) {
            if (!aw[j] && j != r) continue;
            remember(w * N + j, adj, age, flags, touched, old_adj, old_age, n_touched);
            remember(j * N + w, adj, age, flags, touched, old_adj, old_age, n_touched);
            if (aw[j]) gw[j] += 1;
        }
        aw[r] = 1;
        adj[r * N + w] = 1;
        gw[r] = 0;
        for (int64_t j = 0; j < N; j++) {
            if (!aw[j]) continue;
            if ((double)gw[j] > T) {
                aw[j] = 0;
                adj[j * N + w] = 0;
                flags[w * N + j] |= 2;
                flags[j * N + w] |= 2;
            }
            age[j * N + w] = gw[j];
        }
        age[r * N + w] = gw[r];
    }
    int64_t count = 0;
    for (int64_t i = 0; i < *n_touched; i++) {
        int64_t e = touched[i];
        if ((flags[e] & 2) && !adj[e]) dead[count++] = e;
    }
    return count;
}

/* squared distances of x (B, n) to w (N, n), the coordinates summed one after another (into d2 (B, N)
   unless it is NULL), and per row the k nearest nodes in order as k argmin passes would give them
   (the smallest value, NaN first, ties by index; a picked node counts as +inf for the later passes):
   values and indices (B, k). With divisor != 0, d2 then holds (d2 - the row's smallest) / divisor. */
void sdsnet_nearest(const double *x, const double *w, int64_t B, int64_t N, int64_t n, int64_t k,
                    double *d2, double *values, int64_t *indices, double *row, double divisor) {
    for (int64_t b = 0; b < B; b++) {
        const double *xb = x + b * n;
        double *out = d2 ? d2 + b * N : row;
        int finite = 1;
        if (n == 2) { /* the same sums, unrolled */
            double x0 = xb[0], x1 = xb[1];
            for (int64_t i = 0; i < N; i++) {
                double t = x0 - w[2 * i], t2 = x1 - w[2 * i + 1];
                double s = t * t;
                double s2 = t2 * t2;
                out[i] = s + s2;
            }
        } else {
            for (int64_t i = 0; i < N; i++) {
                double s = 0.0;
                for (int64_t c = 0; c < n; c++) {
                    double t = xb[c] - w[i * n + c];
                    double t2 = t * t;
                    s = c == 0 ? t2 : s + t2;
                }
                out[i] = s;
            }
        }
        for (int64_t i = 0; i < N; i++) finite &= out[i] <= 1.7976931348623157e308; /* false for NaN and +inf */
        int64_t *ib = indices + b * k;
        double *vb = values + b * k;
        if (finite && k <= 3) { /* one pass, the k smallest so far in order (strict <: ties by index) */
            double v0 = 1.0 / 0.0, v1 = v0, v2 = v0;
            int64_t i0 = -1, i1 = -1, i2 = -1;
            for (int64_t i = 0; i < N; i++) {
                double v = out[i];
                if (v < v2) {
                    if (v < v1) {
                        v2 = v1; i2 = i1;
                        if (v < v0) { v1 = v0; i1 = i0; v0 = v; i0 = i; }
                        else { v1 = v; i1 = i; }
                    } else { v2 = v; i2 = i; }
                }
            }
            int64_t found[3] = {i0, i1, i2};
            for (int64_t r = 0; r < k; r++) { ib[r] = found[r]; vb[r] = out[found[r]]; }
        } else for (int64_t r = 0; r < k; r++) { /* k argmin passes */
            int64_t pick = -1;
            double best = 0.0;
            for (int64_t i = 0; i < N; i++) {
                double v = out[i];
                for (int64_t p = 0; p < r; p++)
                    if (ib[p] == i) v = 1.0 / 0.0;
                if (pick < 0) { pick = i; best = v; continue; }
                if (best != best) break; /* a NaN: the first one wins */
                if (v != v || v < best) { pick = i; best = v; }
            }
            ib[r] = pick;
            vb[r] = out[pick];
        }
        if (d2 && divisor != 0.0) { /* (d2 - the smallest) / divisor in place, the smooth read-out's exponent */
            double v0 = vb[0];
            for (int64_t i = 0; i < N; i++) out[i] = (out[i] - v0) / divisor;
        }
    }
}

/* the best-aligned GC of each pair's winner: over j with adj[i_b][j], cos = (dot[b][j] - own[b]) /
   max(len[i_b][j] * speed[b], tiny), the largest (ties and NaN: the first), -inf and j = 0 where the winner
   has no edge; as torch.where(adjacency[i], cos, -inf).max(-1) gives it. best, j: (B,) */
void sdsnet_best_edge(const double *dot, const double *own, const double *len, const double *speed,
                      const uint8_t *adj, const int64_t *i, int64_t B, int64_t N, double tiny,
                      double *best, int64_t *j) {
    for (int64_t b = 0; b < B; b++) {
        const double *db = dot + b * N;
        const double *lb = len + i[b] * N;
        const uint8_t *ab = adj + i[b] * N;
        double top = -1.0 / 0.0;
        int64_t arg = 0;
        for (int64_t c = 0; c < N; c++) {
            if (!ab[c]) continue;
            double den = lb[c] * speed[b];
            if (den < tiny) den = tiny;
            double v = (db[c] - own[b]) / den;
            if (v != v) { top = v; arg = c; break; }
            if (v > top) { top = v; arg = c; }
        }
        best[b] = top;
        j[b] = arg;
    }
}

/* hebbian.running_mean in place: the pairs (u (K, a), xi (K, b)) into rows index (K,) of mean_u (R, a),
   mean_xi (R, b), count (R,); a pair where mask is 0 counts for nothing (mask NULL: all count). Each row's
   sums run over its pairs in sample order from +0, as index_add_ adds them; then
   mean + (sum - n * mean) / max(count + n, 1). work: slot (R,) all -1 on entry (and on return),
   rows (K,), adds (K,), sums (K, a + b). */
void sdsnet_running_mean(double *mean_u, double *mean_xi, int64_t *count, const int64_t *index, const double *u,
                         const double *xi, const uint8_t *mask, int64_t K, int64_t a, int64_t b, int64_t *slot,
                         int64_t *rows, int64_t *adds, double *sums) {
    int64_t used = 0, width = a + b;
    for (int64_t k = 0; k < K; k++) {
        int64_t r = index[k];
        int64_t s = slot[r];
        if (s < 0) {
            s = slot[r] = used++;
            rows[s] = r;
            adds[s] = 0;
            for (int64_t c = 0; c < width; c++) sums[s * width + c] = 0.0;
        }
        int on = mask ? mask[k] != 0 : 1;
        adds[s] += on;
        double *sum = sums + s * width;
        for (int64_t c = 0; c < a; c++) sum[c] = sum[c] + (on ? u[k * a + c] : 0.0);
        for (int64_t c = 0; c < b; c++) sum[a + c] = sum[a + c] + (on ? xi[k * b + c] : 0.0);
    }
    for (int64_t s = 0; s < used; s++) {
        int64_t r = rows[s], n = adds[s];
        slot[r] = -1;
        int64_t old_count = count[r];
        count[r] = old_count + n;
        if (n <= 0) continue;
        double total = (double)(old_count + n);
        if (total < 1.0) total = 1.0;
        double nf = (double)n;
        const double *sum = sums + s * width;
        for (int64_t c = 0; c < a; c++) {
            double old = mean_u[r * a + c];
            double t = nf * old;
            t = sum[c] - t;
            t = t / total;
            mean_u[r * a + c] = old + t;
        }
        for (int64_t c = 0; c < b; c++) {
            double old = mean_xi[r * b + c];
            double t = nf * old;
            t = sum[a + c] - t;
            t = t / total;
            mean_xi[r * b + c] = old + t;
        }
    }
}

/* the smooth read-out's unnormalised weights, in place on y (B, N): y_j (g_1 [j in N(t_1)] + g_2 [j in N(t_2)])
   with g_r added at t_r itself (after, in that order), for gate (B, 2) and top (B, 2) */
void sdsnet_smooth_weights(double *y, const double *gate, const int64_t *top, const uint8_t *adj, int64_t B,
                           int64_t N) {
    for (int64_t b = 0; b < B; b++) {
        int64_t t0 = top[2 * b], t1 = top[2 * b + 1];
        double g0 = gate[2 * b], g1 = gate[2 * b + 1];
        const uint8_t *a0 = adj + t0 * N, *a1 = adj + t1 * N;
        double *yb = y + b * N;
        for (int64_t j = 0; j < N; j++) {
            double m = (a0[j] ? g0 : 0.0 * g0) + (a1[j] ? g1 : 0.0 * g1);
            if (j == t0) m = m + g0;
            if (j == t1) m = m + g1;
            yb[j] = yb[j] * m;
        }
    }
}
"""


def _cache_dir() -> Path:
    if os.environ.get("SDSNET_CACHE_DIR"):
        return Path(os.environ["SDSNET_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sdsnet"


@functools.cache
def library() -> ctypes.CDLL | None:
    """The compiled kernel (built on first use, then taken from the cache), or ``None`` if it cannot be had."""
    compiler = os.environ.get("CC") or "cc"
    if sys.platform == "win32" or shutil.which(compiler) is None:
        return None
    flags = ["-O2", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math"]
    machine = f"{sys.platform}-{platform.machine()}"  # a cache folder may be shared between machines
    tag = hashlib.sha256(("\0".join([_SOURCE, compiler, machine, *flags])).encode()).hexdigest()[:16]
    for folder in (_cache_dir(), Path(tempfile.gettempdir()) / "sdsnet"):
        path = folder / f"pda_neural_gas_{tag}.so"
        try:
            if not path.exists():
                folder.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=folder) as work:
                    src, out = Path(work) / "kernel.c", Path(work) / "kernel.so"
                    src.write_text(_SOURCE)
                    command = [compiler, *flags, "-o", str(out), str(src)]
                    subprocess.run(command, check=True, capture_output=True, timeout=120)
                    os.replace(out, path)  # atomic: a concurrent process sees all of it or nothing
            lib = ctypes.CDLL(str(path))
        except (OSError, subprocess.SubprocessError):
            continue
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
    return None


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
