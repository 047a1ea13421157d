"""The C source of the PDA map's native kernels (``native.py`` builds and loads it; each kernel's
docstring there says which torch path it replaces and why the numbers are the same).
"""

SOURCE = r"""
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

/* squared distances d (N,) of one point x (n,) to the rows of w (N, n), the coordinates summed one
   after another (as torch's (x - w).pow(2).sum(-1) for n <= 4); the differences x - w into diff (N, n)
   unless it is NULL */
static void sq_distances(const double *x, const double *w, int64_t N, int64_t n, double *diff, double *d) {
    if (n == 2) { /* the same sums, unrolled */
        double x0 = x[0], x1 = x[1];
        for (int64_t i = 0; i < N; i++) {
            double t = x0 - w[2 * i], t2 = x1 - w[2 * i + 1];
            if (diff) {
                diff[2 * i] = t;
                diff[2 * i + 1] = t2;
            }
            double s = t * t;
            double s2 = t2 * t2;
            d[i] = s + s2;
        }
        return;
    }
    for (int64_t i = 0; i < N; i++) {
        double s = 0.0;
        for (int64_t c = 0; c < n; c++) {
            double t = x[c] - w[i * n + c];
            if (diff) diff[i * n + c] = t;
            double t2 = t * t;
            s = c == 0 ? t2 : s + t2;
        }
        d[i] = s;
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
        sq_distances(xk, w, N, n, diff, d);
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
        sq_distances(xb, w, N, n, NULL, out);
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
