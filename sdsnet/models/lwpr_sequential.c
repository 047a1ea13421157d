/* LWPR's sequential update (LWPRInverse(update="sequential"); loaded and built by sdsnet/models/lwpr_native.py).

   One call runs the pairs of a batch through the algorithm one after another, on the module's buffers in place
   (row-major float64, the shapes of LWPRInverse.__init__ and lwpr_sequential.py). Written for sdsnet from the
   recursions of Vijayakumar, D'Souza & Schaal (2005) and SPEC section 4.6; lwpr_sequential.py's docstring states
   the algorithm step by step, and its torch code is what tests/test_lwpr_sequential.py checks this kernel
   against. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* dims: d, nv, m, R, dr, K, bilinear, diag_only, update_D, init_proj, count (in/out), full (in/out), n, generic */
enum { D_, NV_, M_, R_, DR_, K_, BIL_, DIAG_, UPD_, IPROJ_, COUNT_, FULL_, N_, GEN_ };
/* hp */
enum { WGEN, WPRUNE, WCUT, SQRTD, ILAM, FLAM, TLAM, IS2, ADDT, IALPHA, PEN };
/* buffers */
enum { ACTIVE, CENTRES, METRIC, LAM, SUMW, MEANX, BETA0, U, SS, SR, SZ, NPROJ,
       SXY, PLAM, PW, NDATA, ECV2, E2, PH, PR, ALPHA, LOW, HIGH, QS, NBUF };

typedef struct {
    int64_t d, nv, m, R, dr, K, bilinear, diag, upd, iproj;
    const double *hp;
    uint8_t *active; double *c, *M, *lam, *sumw, *mx, *b0, *u, *ss, *sr, *sz; int64_t *np;
    double *sxy, *plam, *pw, *nd, *ecv2, *e2, *ph, *pr, *alpha;
} Net;

static double dot(const double *a, const double *b, int64_t n) {
    double s = 0.0;
    for (int64_t i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}


/* log w_k(x) = -1/2 |M_k (x - c_k)|^2; dx = x - c_k, md = M_k dx */
static double log_weight(const Net *t, int64_t k, const double *x, double *dx, double *md) {
    int64_t d = t->d;
    const double *c = t->c + k * d, *M = t->M + k * d * d;
    double q = 0.0;
    for (int64_t i = 0; i < d; i++) dx[i] = x[i] - c[i];
    for (int64_t i = 0; i < d; i++) {
        md[i] = t->diag ? M[i * d + i] * dx[i] : dot(M + i * d, dx, d);
        q += md[i] * md[i];
    }
    return -0.5 * q;
}

/* the regression input of field k: [x, v, (x - c_k) (x) v] (affine, bilinear), [x, v], or x (generic) */
static void regressor(const Net *t, int64_t k, const double *x, const double *v, double *xr) {
    int64_t d = t->d, nv = t->nv;
    memcpy(xr, x, d * sizeof(double));
    if (nv) memcpy(xr + d, v, nv * sizeof(double));
    if (t->bilinear) {
        const double *c = t->c + k * d;
        for (int64_t i = 0; i < d; i++)
            for (int64_t j = 0; j < nv; j++) xr[d + nv + i * nv + j] = (x[i] - c[i]) * v[j];
    }
}

static int64_t idx(const Net *t, int64_t k, int64_t j, int64_t r) { return (k * t->m + j) * t->R + r; }

static int trusted(const Net *t, int64_t k) { return t->nd[idx(t, k, 0, 0)] > 2.0 * t->dr; }

/* projections used to predict with: the last one only once its statistics count */
static int64_t used_proj(const Net *t, int64_t k, int64_t j) {
    int64_t n = t->np[k * t->m + j];
    return (n > 0 && t->nd[idx(t, k, j, n - 1)] <= 2.0 * t->dr) ? n - 1 : n;
}

/* field k's prediction y_k (m) at its regression input xr (as forward computes it) */
static void predict_field(const Net *t, int64_t k, const double *xr, double *z, double *y) {
    int64_t dr = t->dr;
    for (int64_t j = 0; j < t->m; j++) {
        int64_t n = used_proj(t, k, j);
        double out = t->b0[k * t->m + j];
        for (int64_t i = 0; i < dr; i++) z[i] = xr[i] - t->mx[k * dr + i];
        for (int64_t r = 0; r < n; r++) {
            int64_t o = idx(t, k, j, r);
            const double *u = t->u + o * dr, *sz = t->sz + o * dr;
            double norm = sqrt(dot(u, u, dr));
            double s = dot(z, u, dr) / (norm > 1e-30 ? norm : 1e-30);
            out += (t->sr[o] / t->ss[o]) * s;
            for (int64_t i = 0; i < dr; i++) z[i] -= s * (sz[i] / t->ss[o]);
        }
        y[j] = out;
    }
}

/* projection r's statistics as a freshly added one (U = P = e_r) */
static void init_projection(Net *t, int64_t k, int64_t j, int64_t r, double n_data) {
    const double *hp = t->hp;
    int64_t dr = t->dr, o = idx(t, k, j, r);
    memset(t->u + o * dr, 0, dr * sizeof(double));
    memset(t->sz + o * dr, 0, dr * sizeof(double));
    memset(t->sxy + o * dr, 0, dr * sizeof(double));
    t->u[o * dr + r] = 1.0;
    t->sz[o * dr + r] = hp[IS2];
    t->ss[o] = hp[IS2];
    t->sr[o] = t->ecv2[o] = t->ph[o] = t->pr[o] = 0.0;
    t->pw[o] = 1e-10;
    t->nd[o] = n_data;
    t->plam[o] = hp[ILAM];
}

/* the work of one output of field k for its pair; returns whether it moves the metric (grad += its term) */
typedef struct { double *xres, *s, *e_cv, *ytar, *ps, *inv; } Work;

/* ypre (if not NULL): the output's prediction before the pair, from the same projections: s_r is linear in z and
   x_r - (new mean) = (x_r - old mean) swl/(swl + w), so it is b0_old + (swl + w)/swl sum_{r < used} beta_r s_r */
static int update_output(Net *t, int64_t k, int64_t j, const double *xmz, double ymz, double w,
                         const double *dx, const double *md, const double *pen, double *grad, Work *wk,
                         double *ypre, double scale) {
    int64_t dr = t->dr, d = t->d, n = t->np[k * t->m + j], used = ypre ? used_proj(t, k, j) : 0;
    double *xres = wk->xres, *s = wk->s, *e_cv = wk->e_cv, *ytar = wk->ytar;
    /* projections with the statistics before the pair: s_r, the residual inputs, the errors e_cv,r */
    memcpy(xres, xmz, dr * sizeof(double));
    double yres = 0.0;
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        double inv = 1.0 / t->ss[o];
        s[r] = dot(t->u + o * dr, xres + r * dr, dr);
        if (r + 1 < n)
            for (int64_t i = 0; i < dr; i++) xres[(r + 1) * dr + i] = xres[r * dr + i] - (t->sz[o * dr + i] * inv) * s[r];
        yres += (t->sr[o] * inv) * s[r];
        if (r + 1 == used) *ypre += scale * yres;
        t->pw[o] = t->pw[o] * t->plam[o] + w;
        e_cv[r] = ymz - yres;
    }
    ytar[0] = ymz;
    for (int64_t r = 0; r + 1 < n; r++) ytar[r + 1] = e_cv[r];
    /* the PLS statistics; U follows SXY (forgotten faster: 0.9 + 0.1 lambda) */
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        double lam = t->plam[o], slow = 0.9 + 0.1 * lam, wy = w * ytar[r], ws = w * s[r], norm = 0.0;
        double *sxy = t->sxy + o * dr, *u = t->u + o * dr, *sz = t->sz + o * dr;
        for (int64_t i = 0; i < dr; i++) {
            sxy[i] = sxy[i] * slow + wy * xres[r * dr + i];
            norm += sxy[i] * sxy[i];
        }
        if (norm > 1e-24) {
            norm = 1.0 / sqrt(norm);
            for (int64_t i = 0; i < dr; i++) u[i] = norm * sxy[i];
        }
        t->ss[o] = lam * t->ss[o] + s[r] * ws;
        t->sr[o] = lam * t->sr[o] + ytar[r] * ws;
        for (int64_t i = 0; i < dr; i++) sz[i] = lam * sz[i] + ws * xres[r * dr + i];
        wk->inv[r] = 1.0 / t->ss[o];
    }
    /* the projections and the fit after the update */
    double *z = xres;  /* reused */
    memcpy(z, xmz, dr * sizeof(double));
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        s[r] = dot(t->u + o * dr, z, dr);
        for (int64_t i = 0; i < dr; i++) z[i] -= s[r] * (t->sz[o * dr + i] * wk->inv[r]);
    }
    int last_ok = t->nd[idx(t, k, j, n - 1)] > 2.0 * dr;
    int64_t n_fit = last_ok ? n : n - 1;
    double fit = 0.0;
    for (int64_t r = 0; r < n_fit; r++) fit += (t->sr[idx(t, k, j, r)] * wk->inv[r]) * s[r];
    double e_cv_r = e_cv[(last_ok || n == 1) ? n - 1 : n - 2], e = ymz - fit;
    int64_t o0 = idx(t, k, j, 0);
    if (t->nd[o0] * (1.0 - t->plam[o0]) > 0.1) {
        t->e2[k * t->m + j] = t->e2[k * t->m + j] * t->plam[idx(t, k, j, n - 1)] + w * e * e;
        for (int64_t r = 0; r < n; r++) {
            int64_t o = idx(t, k, j, r);
            t->ecv2[o] = t->ecv2[o] * t->plam[o] + w * e_cv[r] * e_cv[r];
        }
    }
    if (!t->upd || !(t->nd[o0] * (1.0 - t->plam[o0]) > 0.1)) return 0;
    /* the metric's gradient of this output: J = E/W with the leave-one-out (PRESS) terms H, r */
    double h = 0.0, big_w = t->pw[o0], E;
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        int ok = t->nd[o] * (1.0 - t->plam[o]) > 0.1;
        wk->ps[r] = ok ? s[r] * wk->inv[r] : 0.0;
        if (ok) h += s[r] * s[r] * wk->inv[r];
    }
    h *= w;
    E = t->ecv2[idx(t, k, j, (n == 1 || last_ok) ? n - 1 : n - 2)];
    double tm = t->e2[k * t->m + j] / (E + 1e-10);
    tm *= tm;
    tm *= tm;
    if (tm > 1.0) tm = 1.0;
    double dj1dw = -E / big_w + e_cv_r * e_cv_r;
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        dj1dw -= 2.0 * e * wk->ps[r] * t->ph[o] + 2.0 * wk->ps[r] * wk->ps[r] * t->pr[o];
    }
    dj1dw /= big_w;
    double ww = w / big_w;
    for (int64_t a = 0; a < d; a++)  /* the adapted entries: the diagonal, or the upper triangle */
        for (int64_t b = a; b < (t->diag ? a + 1 : d); b++)
            grad[a * d + b] += tm * (ww * pen[a * d + b] + (-w * md[a] * dx[b]) * dj1dw);
    for (int64_t r = 0; r < n; r++) {
        int64_t o = idx(t, k, j, r);
        if (t->nd[o] * (1.0 - t->plam[o]) > 0.1) {
            t->ph[o] = t->plam[o] * t->ph[o] + (w / (1.0 - h)) * s[r] * e_cv_r * tm;
            t->pr[o] = t->plam[o] * t->pr[o] + (w * w * e_cv_r * e_cv_r / (1.0 - h)) * s[r] * s[r] * tm;
        }
    }
    return 1;
}

/* a new projection where the last one still lowered the cross-validation error */
static void maybe_add_projection(Net *t, int64_t k, int64_t j) {
    int64_t n = t->np[k * t->m + j];
    if (n < 2 || n >= t->R) return;
    int64_t a = idx(t, k, j, n - 1), b = idx(t, k, j, n - 2), o0 = idx(t, k, j, 0);
    double mse_n = t->ecv2[a] / t->pw[a] + 1e-10, mse_prev = t->ecv2[b] / t->pw[b] + 1e-10;
    if (mse_n < t->hp[ADDT] * mse_prev && t->nd[a] > 0.99 * t->nd[o0] && t->nd[a] * (1.0 - t->plam[a]) > 0.5) {
        init_projection(t, k, j, n, 0.0);
        t->np[k * t->m + j] = n + 1;
    }
}

/* the penalty's gradient 4 (penalty/d) M D (D = M^T M, in `work`) on the entries of M that are adapted */
static void penalty_gradient(const Net *t, int64_t k, double *pen, double *work) {
    int64_t d = t->d;
    const double *M = t->M + k * d * d;
    double scale = 4.0 * t->hp[PEN] / (double) d;
    memset(pen, 0, d * d * sizeof(double));
    if (t->diag) {
        for (int64_t a = 0; a < d; a++) pen[a * d + a] = scale * (M[a * d + a] * (M[a * d + a] * M[a * d + a]));
        return;
    }
    for (int64_t p = 0; p < d; p++)
        for (int64_t b = 0; b < d; b++) {
            double sum = 0.0;
            for (int64_t q = 0; q < d; q++) sum += M[q * d + p] * M[q * d + b];
            work[p * d + b] = sum;
        }
    for (int64_t a = 0; a < d; a++)
        for (int64_t b = a; b < d; b++) {
            double sum = 0.0;
            for (int64_t p = 0; p < d; p++) sum += M[a * d + p] * work[p * d + b];
            pen[a * d + b] = scale * sum;
        }
}

static void update_field(Net *t, int64_t k, const double *xr, const double *y, double w,
                         const double *dx, const double *md, double *grad, double *pen, double *xmz, Work *wk,
                         double *ypre) {
    int64_t dr = t->dr, d = t->d, m = t->m;
    int64_t o00 = idx(t, k, 0, 0);
    double swl = t->pw[o00] * t->plam[o00], inv = 1.0 / (swl + w);
    for (int64_t i = 0; i < dr; i++) {
        t->mx[k * dr + i] = (swl * t->mx[k * dr + i] + w * xr[i]) * inv;
        xmz[i] = xr[i] - t->mx[k * dr + i];
    }
    if (t->upd) penalty_gradient(t, k, pen, grad);
    memset(grad, 0, d * d * sizeof(double));
    int64_t moving = 0;
    for (int64_t j = 0; j < m; j++) {
        double *b0 = t->b0 + k * m + j;
        if (ypre) ypre[j] = *b0;
        *b0 = (swl * *b0 + w * y[j]) * inv;
        moving += update_output(t, k, j, xmz, y[j] - *b0, w, dx, md, pen, grad, wk, ypre ? ypre + j : NULL,
                                (swl + w) / swl);
    }
    if (moving) {  /* M <- M - alpha (the outputs' mean gradient); a step over 0.1 max|M| halves alpha instead */
        double *M = t->M + k * d * d, *alpha = t->alpha + k * d * d, big = 0.0;
        for (int64_t a = 0; a < d; a++)
            for (int64_t b = a; b < (t->diag ? a + 1 : d); b++)
                if (fabs(M[a * d + b]) > big) big = fabs(M[a * d + b]);
        for (int64_t a = 0; a < d; a++)
            for (int64_t b = a; b < (t->diag ? a + 1 : d); b++) {
                double step = alpha[a * d + b] * grad[a * d + b] / (double) moving;
                if (step > 0.1 * big) alpha[a * d + b] *= 0.5;
                else M[a * d + b] -= step;
            }
    }
    for (int64_t j = 0; j < m; j++) {
        maybe_add_projection(t, k, j);
        for (int64_t r = 0; r < t->np[k * m + j]; r++) {
            int64_t o = idx(t, k, j, r);
            t->nd[o] = t->nd[o] * t->plam[o] + 1.0;
            t->plam[o] = t->hp[TLAM] * t->plam[o] + t->hp[FLAM] * (1.0 - t->hp[TLAM]);
        }
    }
    t->sumw[k] = t->pw[o00];
    t->lam[k] = t->plam[o00];
}

/* copy field `from` into slot `to` (every buffer) */
static void move_field(Net *t, int64_t to, int64_t from) {
    int64_t d = t->d, dr = t->dr, m = t->m, mr = m * t->R;
#define MV(p, n) memcpy((p) + to * (n), (p) + from * (n), (n) * sizeof(*(p)))
    MV(t->c, d); MV(t->M, d * d); MV(t->alpha, d * d); MV(t->lam, 1); MV(t->sumw, 1); MV(t->mx, dr);
    MV(t->b0, m); MV(t->np, m); MV(t->e2, m); MV(t->u, mr * dr); MV(t->sz, mr * dr); MV(t->sxy, mr * dr);
    MV(t->ss, mr); MV(t->sr, mr); MV(t->plam, mr); MV(t->pw, mr); MV(t->nd, mr); MV(t->ecv2, mr);
    MV(t->ph, mr); MV(t->pr, mr);
#undef MV
    t->active[to] = t->active[from];
}

static void create_field(Net *t, int64_t k, int64_t donor, const double *x, const double *y) {
    const double *hp = t->hp;
    int64_t d = t->d, dr = t->dr, m = t->m;
    memcpy(t->c + k * d, x, d * sizeof(double));
    for (int64_t i = 0; i < d * d; i++) {
        t->M[k * d * d + i] = donor >= 0 ? t->M[donor * d * d + i] : (i % (d + 1) == 0 ? hp[SQRTD] : 0.0);
        t->alpha[k * d * d + i] = donor >= 0 ? t->alpha[donor * d * d + i] : hp[IALPHA];
    }
    memset(t->mx + k * dr, 0, dr * sizeof(double));
    for (int64_t j = 0; j < m; j++) {
        t->b0[k * m + j] = donor >= 0 ? t->b0[donor * m + j] : y[j];
        t->np[k * m + j] = donor >= 0 ? t->np[donor * m + j] : t->iproj;
        t->e2[k * m + j] = 0.0;
        for (int64_t r = 0; r < t->R; r++) {
            init_projection(t, k, j, r, 1e-10);
            if (r >= t->np[k * m + j]) t->u[idx(t, k, j, r) * dr + r] = 0.0;  /* not in use yet */
        }
    }
    t->lam[k] = hp[ILAM];
    t->sumw[k] = 1e-10;
    t->active[k] = 1;
}

/* the pairs (q, qd) -> y of mask `valid` (NULL: all) whose weighting input x (normalised over the region) lies in
   [0, 1]^d are learnt in order; every valid pair's squared error before it goes to sq_err (predicted at x clamped
   to [0, 1]^d); counts: the valid pairs, the pairs learnt */
int sdsnet_lwpr_sequential(int64_t *dims, const double *hp, void **buf, const double *q, const double *qd,
                           const double *y, int64_t batch, const uint8_t *valid, double *sq_err, int64_t *counts) {
    Net t = {dims[D_], dims[NV_], dims[M_], dims[R_], dims[DR_], dims[K_], dims[BIL_], dims[DIAG_], dims[UPD_],
             dims[IPROJ_], hp,
             buf[ACTIVE], buf[CENTRES], buf[METRIC], buf[LAM], buf[SUMW], buf[MEANX], buf[BETA0], buf[U], buf[SS],
             buf[SR], buf[SZ], buf[NPROJ], buf[SXY], buf[PLAM], buf[PW], buf[NDATA], buf[ECV2], buf[E2], buf[PH],
             buf[PR], buf[ALPHA]};
    int64_t d = t.d, dr = t.dr, m = t.m, K = t.K, R = t.R, count = dims[COUNT_];
    /* below this weight a field is neither updated nor can it matter to creation, a donor or pruning */
    double floor_w = hp[WCUT] < 0.1 * hp[WGEN] ? hp[WCUT] : 0.1 * hp[WGEN], log_floor = log(floor_w);
    int64_t n = dims[N_], generic = dims[GEN_];
    const double *low = buf[LOW], *high = buf[HIGH], *qs = buf[QS];
    /* working memory, one block: per field, per output, per input and per projection */
    double *block = malloc((3 * K + 2 * m + 3 * d + 2 * d * d + 3 * dr + R * dr + 5 * R + t.nv + 1) * sizeof(double));
    if (!block) return -1;
    double *next = block;
#define TAKE(size) (next += (size), next - (size))
    double *wt = TAKE(K), *lw = TAKE(K), *use_d = TAKE(K), *yk = TAKE(m), *yhat = TAKE(m);
    double *dx = TAKE(d), *md = TAKE(d), *xin = TAKE(d), *grad = TAKE(d * d), *pen = TAKE(d * d);
    double *xr = TAKE(dr), *xmz = TAKE(dr), *z = TAKE(dr), *vb = TAKE(t.nv + 1);
    Work wk = {TAKE(R * dr), TAKE(R), TAKE(R), TAKE(R), TAKE(R), TAKE(R)};
#undef TAKE
    uint8_t *use = (uint8_t *) use_d;  /* K flags in K doubles' room */
    *sq_err = 0.0;
    counts[0] = counts[1] = 0;
    for (int64_t b = 0; b < batch; b++) {
        if (valid && !valid[b]) continue;
        const double *yb = y + b * m, *xb = xin;
        int inside = 1;
        for (int64_t i = 0; i < d; i++) {  /* base.normalise_q, features_input */
            double xi = i < n ? (q[b * n + i] - low[i]) / (high[i] - low[i]) : qd[b * n + i - n] / (2.0 * qs[i - n]) + 0.5;
            inside &= xi >= 0.0 && xi <= 1.0;
            xin[i] = xi < 0.0 ? 0.0 : (xi > 1.0 ? 1.0 : xi);
        }
        for (int64_t i = 0; !generic && i < n; i++) vb[i] = qd[b * n + i] / qs[i];
        counts[0] += 1;
        counts[1] += inside;
        double w_max = 0.0, w_sec = 0.0, top = -INFINITY, total = 0.0;
        int64_t i_max = -1, i_sec = -1, any_trusted = 0;
        /* pass 1: the weights before the pair; which fields predict it (forward's rule) */
        for (int64_t k = 0; k < count; k++) {
            lw[k] = log_weight(&t, k, xb, dx, md);
            use[k] = 0;
            wt[k] = 0.0;
            if (lw[k] < log_floor) continue;
            double w = wt[k] = exp(lw[k]);
            if (w > w_sec) {
                if (w > w_max) { i_sec = i_max; w_sec = w_max; i_max = k; w_max = w; }
                else { i_sec = k; w_sec = w; }
            }
            if (w > hp[WCUT] && trusted(&t, k)) use[k] = 1, any_trusted = 1;
        }
        for (int64_t k = 0; k < count; k++)
            if (!any_trusted || use[k]) {
                use[k] = 1;
                if (lw[k] > top) top = lw[k];
            }
        /* pass 2: each field's prediction before the pair (where it counts), then its update */
        double inv_top = any_trusted ? exp(-top) : 0.0;  /* the trusted fields' weights are over the cut-off */
        for (int64_t j = 0; j < m; j++) yhat[j] = 0.0;
        for (int64_t k = 0; k < count; k++) {
            double w = wt[k];
            if (!use[k] && !(w > hp[WCUT])) continue;
            int learn = inside && w > hp[WCUT];
            /* the prediction taken from the update where the field has seen more weight than the pair's */
            int fused = use[k] && learn && t.pw[idx(&t, k, 0, 0)] * t.plam[idx(&t, k, 0, 0)] > w;
            regressor(&t, k, xb, vb, xr);
            if (use[k] && !fused) predict_field(&t, k, xr, z, yk);
            if (learn) {
                log_weight(&t, k, xb, dx, md);
                update_field(&t, k, xr, yb, w, dx, md, grad, pen, xmz, &wk, fused ? yk : NULL);
            }
            if (use[k]) {
                double a = any_trusted ? wt[k] * inv_top : exp(lw[k] - top);
                total += a;
                for (int64_t j = 0; j < m; j++) yhat[j] += a * yk[j];
            }
        }
        for (int64_t j = 0; j < m; j++) {
            double e = yb[j] - (count > 0 ? yhat[j] / total : 0.0);
            *sq_err += e * e;
        }
        if (!inside) continue;
        if (w_max <= hp[WGEN]) {
            if (count == K) dims[FULL_] += 1;
            else {
                int64_t donor = (i_max >= 0 && w_max > 0.1 * hp[WGEN] && trusted(&t, i_max)) ? i_max : -1;
                create_field(&t, count, donor, xb, yb);
                count += 1;
            }
        } else if (w_sec > hp[WPRUNE] && count >= 2) {
            double ta = 0.0, tb = 0.0;
            for (int64_t i = 0; i < d * d; i++) {
                ta += t.M[i_max * d * d + i] * t.M[i_max * d * d + i];
                tb += t.M[i_sec * d * d + i] * t.M[i_sec * d * d + i];
            }
            int64_t victim = tb >= ta ? i_sec : i_max;
            if (victim != count - 1) move_field(&t, victim, count - 1);
            t.active[count - 1] = 0;
            count -= 1;
        }
    }
    dims[COUNT_] = count;
    free(block);
    return 0;
}
