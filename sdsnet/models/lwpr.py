"""Locally weighted projection regression (Vijayakumar, D'Souza & Schaal 2005; SPEC §4.6)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from sdsnet.models.base import LearnedInverse
from sdsnet.models.base import check_hyper as _check
from sdsnet.models.lwpr_settings import check_settings
from sdsnet.models.workspace import Workspace

TINY = 1e-30  # floor of ‖u_r‖ (a projection that has seen no residual yet predicts nothing)
TRUST = 2.0  # a field's statistics count (projection added, metric adapted) once their weight ≥ TRUST · dim(x_r)
LOCAL_KINDS = ("bilinear", "linear")  # affine input: P_k(q) linear in q per field, or constant
MAX_METRIC_STEP = 0.1  # one learn call changes an entry of M_k by at most this share of M_k's mean diagonal


class LWPRInverse(LearnedInverse):
    """LWPR: Gaussian receptive fields, each with an incremental PLS regression (SPEC §4.6).

    Field k has a centre ``c_k`` and a metric ``D_k = M_kᵀ M_k`` over the weighting input ``x``;
    its weight is ``w_k = exp(−½ (x − c_k)ᵀ D_k (x − c_k))`` and the prediction is
    ``ŷ = Σ_k w_k ŷ_k / Σ_k w_k`` (normalised in the log domain, so that far from every field the
    nearest one answers instead of 0/0). Field k's local model is a PLS regression on the
    regression input ``x_r`` with ``n_proj[k, j]`` projections per output j (1 ≤ n_proj ≤ max_proj):
    ``ŷ_kj = β0 + Σ_r β_r s_r``, ``s_r = z_rᵀ u_r/‖u_r‖``, ``z_1 = x_r − x̄_k``, ``z_{r+1} = z_r − s_r p_r``.
    The outputs share the receptive fields (centre, metric, weights); each has its own PLS.

    Inputs. ``input="affine"`` (u = P(q) q̇ + s(q)): the fields live over ``x = normalise_q(q)``
    (n dims) and the local regression runs over ``x_r = [x, v, (x − c_k) ⊗ v]`` with
    ``v = q̇/qdot_scale`` (``local="bilinear"``, 2n + n² dims) or ``[x, v]`` (``"linear"``, 2n dims),
    so every local model is affine in q̇ — ``u_k = P_k(q) q̇ + s_k(q)`` with ``s_k`` linear and
    ``P_k`` linear (bilinear) or constant (linear) in q — and so is the blend
    ``u = Σ_k w̄_k(q) u_k``: the structural prior with one kind of regressor (the bilinear terms
    matter on the bioreactor, whose P(q) = A(q)⁻¹ ∝ 1/c1: relative error 0.036 → 0.020 with ~50 fields).
    ``input="generic"``: fields and regression both over
    ``x = x_r = features_input(q, q̇)`` (2n dims). x (and x_r's q-part) is clamped to [0, 1] when
    predicting; q̇ of the affine input is not (the output stays linear in q̇).

    One ``learn`` call processes its batch (the pairs inside the region, indexed out) as follows:

    1. **Creation** (greedy, in batch order): while a pair has ``max_k w_k < w_gen``, a field is
       created at the first such pair (``c = x``, ``x̄ = x_r``, ``β0 = y``; ``D`` copied from the
       field weighing it most, ``init_D·I`` if none) and the others' weights are recomputed — the
       fields sequential LWPR would create, save for metric changes between the pairs. When all
       ``max_units`` slots are in use, no field is created (``full`` counts the pairs refused).
    2. **Statistics**: the batch is one step of the recursions of SPEC §4.6 with the per-pair sums
       replaced by sums over the batch (weights below ``w_cutoff`` count 0); a field's forgetting
       ``λ_k`` multiplies its statistics once per call in which it has a weight, and anneals then
       as ``λ ← tau_lambda·λ + (1 − tau_lambda)·final_lambda`` from ``init_lambda``. A batch of one
       pair is exactly the sequential algorithm; a larger batch is its mini-batch form (the
       projection directions u_r are updated with the batch's residuals before its s_r are taken).
    3. **Projections**: the cross-validation residuals ``e_cv,r`` (with r = 0 … max_proj
       projections, from the statistics before the step) are accumulated per field and output since
       its last projection was added; a projection is added when
       ``mse_R < add_threshold · mse_{R−1}`` (the last one still reduced the error) with at least
       ``TRUST·dim(x_r)`` of weight seen, up to ``max_proj``.
    4. **Distance metric** (``update_D``): ``M ← M − init_alpha·∂J/∂M`` with
       ``J = Σ w e_cv²/W + (penalty/dim x) Σ D_ij²`` (e_cv summed over the outputs, with each
       field's projections). The gradient is the stochastic approximation that keeps how the
       weights enter J and treats ``e_cv`` (the error of the statistics before the pair: a
       leave-this-pair-out error) as given, ``∂J/∂M = −Σ_b w_b (e_b² − J)(M d_b) d_bᵀ / W +
       4 (penalty/dim x) M D``, i.e. the paper's PRESS gradient without its leverage terms (no
       meta-learning of α). A step changes an entry by at most 10 % of M's mean diagonal.
       ``diag_only=True`` (the default) adapts a diagonal M only — one width per input dimension,
       enough for a 2-D or 4-D weighting input and robust with few pairs per field; ``False`` an
       upper-triangular M.
    5. **Pruning**: if a pair has two fields with ``w > w_prune``, the narrower one (larger
       ``tr D``) of the pair with the largest second weight is removed (at most one per call).

    All state is in preallocated buffers of ``max_units`` fields with an ``active`` mask; the fields
    in use are kept in the slots ``[0, num_units())`` (a pruned field's slot takes the last field),
    a count the module keeps on the host (restored at a load, and when the guard undoes a step), so
    prediction and learning are batched tensor operations over (pairs × fields in use × outputs ×
    dims) with no Python loop over pairs. ``learn`` reads the host a few times per call (the rows
    inside the region, step 1's creation test — once more per created field — and step 5's test).

    Hyper-parameters: ``max_units`` (≥ 1), ``init_D`` (> 0, in normalised units: 1/width²),
    ``w_gen`` in (0, 1), ``w_prune`` in (w_gen, 1], ``w_cutoff`` in [0, w_gen), ``init_lambda``,
    ``final_lambda`` in (0, 1], ``tau_lambda`` in [0, 1), ``init_S2`` (> 0, the initial SS_r),
    ``add_threshold`` in (0, 1], ``local`` (affine input: ``"bilinear"`` or ``"linear"``), ``init_proj``
    in [1, max_proj], ``max_proj`` in [1, dim x_r] (``None``: dim x_r), ``update_D``, ``diag_only``,
    ``init_alpha`` (≥ 0), ``penalty`` (≥ 0).
    """

    grows = True  # receptive fields are added: under sim.compile its act and update stay eager

    def __init__(
        self,
        n: int,
        m: int,
        region_low: list[float] | tuple[float, ...],
        region_high: list[float] | tuple[float, ...],
        input: str = "affine",
        seed: int = 0,
        qdot_scale: float | list[float] = 1.0,
        *,
        max_units: int = 100,
        init_D: float = 100.0,
        w_gen: float = 0.1,
        w_prune: float = 0.9,
        w_cutoff: float = 1e-3,
        init_lambda: float = 0.99,
        final_lambda: float = 0.9999,
        tau_lambda: float = 0.99,
        init_S2: float = 1e-10,
        add_threshold: float = 0.9,
        local: str = "bilinear",
        init_proj: int = 2,
        max_proj: int | None = None,
        update_D: bool = True,
        diag_only: bool = True,
        init_alpha: float = 0.1,
        penalty: float = 1e-6,
    ) -> None:
        super().__init__(n, m, region_low, region_high, input=input, seed=seed, qdot_scale=qdot_scale)
        self.dim = self.n if self.input == "affine" else 2 * self.n  # weighting input x
        _check(local in LOCAL_KINDS, "local", local, f"one of {list(LOCAL_KINDS)}")
        self.local = local
        # regression input x_r: [x, q̇/qdot_scale] (+ (x − c) ⊗ q̇/qdot_scale) for affine, x for generic
        self.dim_r = 2 * self.n + (self.n**2 if self.input == "affine" and local == "bilinear" else 0)
        max_proj = check_settings(
            self.dim_r, max_units, init_D, w_gen, w_prune, w_cutoff, init_lambda, final_lambda, tau_lambda, init_S2,
            add_threshold, init_proj, max_proj, update_D, diag_only, init_alpha, penalty,
        )  # fmt: skip
        self.w_gen, self.w_prune, self.w_cutoff = float(w_gen), float(w_prune), float(w_cutoff)
        self.init_D, self.init_lambda, self.final_lambda = float(init_D), float(init_lambda), float(final_lambda)
        self.tau_lambda, self.init_S2, self.add_threshold = float(tau_lambda), float(init_S2), float(add_threshold)
        self.init_proj, self.max_proj = init_proj, max_proj
        self.update_D, self.diag_only = update_D, diag_only
        self.init_alpha, self.penalty = float(init_alpha), float(penalty)
        f64 = torch.float64
        K, d, dr, R = max_units, self.dim, self.dim_r, max_proj
        self.register_buffer("active", torch.zeros(K, dtype=torch.bool))  # fields in use
        self.register_buffer("centres", torch.zeros(K, d, dtype=f64))  # c_k
        self.register_buffer("metric", torch.zeros(K, d, d, dtype=f64))  # M_k (D_k = M_kᵀ M_k)
        self.register_buffer("lam", torch.zeros(K, dtype=f64))  # λ_k
        self.register_buffer("sum_w", torch.zeros(K, dtype=f64))  # W_k = Σ λ-weighted w
        self.register_buffer("mean_x", torch.zeros(K, dr, dtype=f64))  # x̄_k over x_r
        self.register_buffer("beta0", torch.zeros(K, m, dtype=f64))  # β0 (weighted mean of y)
        self.register_buffer("u_proj", torch.zeros(K, m, R, dr, dtype=f64))  # u_r
        self.register_buffer("ss", torch.full((K, m, R), self.init_S2, dtype=f64))  # SS_r = Σ w s_r²
        self.register_buffer("sr", torch.zeros(K, m, R, dtype=f64))  # SR_r = Σ w s_r res_{r−1}
        self.register_buffer("sz", torch.zeros(K, m, R, dr, dtype=f64))  # SZ_r = Σ w z_r s_r
        self.register_buffer("n_proj", torch.zeros(K, m, dtype=torch.long))  # projections in use
        self.register_buffer("sse_cv", torch.zeros(K, m, R + 1, dtype=f64))  # Σ w e_cv,r² since the last addition
        self.register_buffer("sw_cv", torch.zeros(K, m, R + 1, dtype=f64))  # Σ w since the last addition
        self.register_buffer("full", torch.zeros((), dtype=torch.long))  # pairs refused a field (all in use)
        mask = torch.eye(d, dtype=torch.bool) if diag_only else torch.ones(d, d, dtype=torch.bool).triu()
        self.register_buffer("_metric_mask", mask, persistent=False)
        self._count = 0  # fields in use, slots [0, count): active.sum(), kept on the host
        # working memory of the PLS loops, kept between calls: (B, K, m, dim_r) temporaries allocated
        # afresh cost their page faults, about as much as their arithmetic
        self._workspace = Workspace()
        self._weight_cache: tuple | None = None  # (x, (centres, metric), w̄), see _normalised_weights

    def _scratch(self, name: str, *shape: int, like: Tensor) -> Tensor | None:
        """A contiguous ``shape`` tensor in working memory kept between calls (``base.Workspace``); ``None``
        where ``like`` needs a gradient (out= cannot be differentiated: then plain temporaries)."""
        if torch.is_grad_enabled() and like.requires_grad:
            return None
        return self._workspace.get(name, shape, like)

    # ----------------------------------------------------------------------------- inputs
    def num_units(self) -> int:
        return self._count

    def _inputs(self, q: Tensor, qdot: Tensor) -> tuple[Tensor, Tensor]:
        """``(x: (B, dim), v: (B, n) or (B, 0))``: the weighting input (clamped) and, for the affine input,
        ``q̇/qdot_scale`` (unclamped)."""
        if self.input == "affine":
            return self.normalise_q(q).clamp(0.0, 1.0), qdot / self.qdot_scale.to(q.dtype)
        return self.features_input(q, qdot).clamp(0.0, 1.0), qdot[:, :0]

    def _regressors(self, x: Tensor, v: Tensor, centres: Tensor) -> Tensor:
        """The regression input of every pair for every field of ``centres: (K, dim)``: ``(B, K, dim_r)``.

        Affine: ``[x, v]`` (``local="linear"``) or ``[x, v, (x − c_k) ⊗ v]`` (``"bilinear"``); generic: ``x``."""
        count = centres.shape[0]
        parts = [x[:, None, :].expand(-1, count, -1)]
        if self.input == "affine":
            parts.append(v[:, None, :].expand(-1, count, -1))
            if self.local == "bilinear":
                rel = x[:, None, :] - centres[None]  # (B, K, n)
                parts.append((rel[..., :, None] * v[:, None, None, :]).flatten(-2))
        return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]

    def _log_weights(self, x: Tensor) -> Tensor:
        """``log w_k(x) = −½ ‖M_k (x − c_k)‖²`` of the fields in use: ``(B, K)``, K = ``num_units()``."""
        c = self._count
        diff = x[:, None, :] - self.centres[None, :c]  # (B, K, d)
        md = torch.einsum("kij,bkj->bki", self.metric[:c], diff)
        return -0.5 * md.pow(2).sum(-1)

    def _local(self, x_r: Tensor, upto: bool = False, last: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        # x_r: (B, K, dim_r), the regressors of the K fields in use
        """Every field's PLS prediction ``ŷ_k: (B, K, m)``; with ``upto`` the predictions with 0 … max_proj
        projections (each capped at the field's n_proj): ``(B, K, m, R + 1)``, and with ``last`` too the
        pair ``(that, ŷ_k)``."""
        c = self._count
        z = (x_r - self.mean_x[None, :c]).unsqueeze(2).expand(-1, -1, self.m, -1)  # (B, K, m, dr)
        y = self.beta0[:c].expand(x_r.shape[0], -1, -1)
        outs = [y]
        work = self._scratch("local_z", *z.shape, like=x_r), self._scratch("local_term", *z.shape, like=x_r)
        # every projection's direction u_r/‖u_r‖, coefficient β_r (0 where not in use) and loading SZ_r/SS_r
        u, ss = self.u_proj[:c], self.ss[:c]  # (K, m, R, dr), (K, m, R)
        direction = u / u.norm(dim=-1, keepdim=True).clamp(min=TINY)
        on = torch.arange(self.max_proj, device=u.device) < self.n_proj[:c, :, None]  # (K, m, R)
        beta = torch.where(on, self.sr[:c] / ss, torch.zeros_like(ss))
        loading = self.sz[:c] / ss[..., None]
        for r in range(self.max_proj):
            s = _project(z, direction[:, :, r], work[1])  # (B, K, m)
            y = y + beta[:, :, r] * s
            outs.append(y)
            if r + 1 < self.max_proj:
                z = _deflate(z, s, loading[:, :, r], *work)
        if not upto:
            return y
        every = self._scratch("local_every", *y.shape, len(outs), like=x_r)
        every = torch.stack(outs, dim=-1) if every is None else torch.stack(outs, dim=-1, out=every)
        return (every, y) if last else every

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        x, v = self._inputs(q, qdot)
        if self._count == 0:  # no field yet: nothing learnt
            return torch.zeros(q.shape[0], self.m, dtype=q.dtype, device=q.device)
        weight = self._normalised_weights(x)
        return self._blend(weight, self._local(self._regressors(x, v, self.centres[: self._count])))

    @staticmethod
    def _blend(weight: Tensor, local: Tensor) -> Tensor:
        """``ŷ = Σ_k w̄_k ŷ_k``: ``(B, m)`` from ``w̄: (B, K)`` and ``ŷ_k: (B, K, m)``."""
        return torch.einsum("bk,bkm->bm", weight, local)

    def _loss(self, q: Tensor, qdot: Tensor, u: Tensor, valid: Tensor) -> Tensor:
        """The mean squared error of the prediction over the pairs of ``valid``."""
        with torch.no_grad():
            return self._loss_of(self(q, qdot), u, valid)

    def _loss_of(self, prediction: Tensor, u: Tensor, valid: Tensor) -> Tensor:
        sq = (prediction - u).pow(2).sum(-1)
        return (sq * valid.to(u.dtype)).sum() / (valid.sum() * self.m)

    def _normalised_weights(self, x: Tensor) -> Tensor:
        """``w̄_k = w_k / Σ w``: ``(B, K)`` (a softmax of the log weights: never 0/0).

        On the CPU the last answer is kept with the locations and fields it was found for and given
        again while they hold the same values (compared in full): the controller asks twice per
        control step at the same state and the step's loss once more (an affine input's location
        depends on q only)."""
        c = self._count
        cacheable = x.device.type == "cpu" and not torch.compiler.is_compiling()
        cacheable = cacheable and not (torch.is_grad_enabled() and x.requires_grad)
        key = (self.centres[:c], self.metric[:c])
        cache = self._weight_cache if cacheable else None
        if cache is not None and cache[0].shape == x.shape and cache[1][0].shape[0] == c and torch.equal(cache[0], x):
            if all(torch.equal(a, b) for a, b in zip(cache[1], key)):
                return cache[2]
        weight = torch.softmax(self._log_weights(x), dim=-1)
        if cacheable:
            self._weight_cache = (x.detach().clone(), tuple(t.clone() for t in key), weight)
        return weight

    # ----------------------------------------------------------------------------- learning
    def learn(self, q: Tensor, qdot: Tensor, u: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
        """One batch step (class docstring) from the pairs whose location lies in the region box."""
        x = self.normalise_q(q) if self.input == "affine" else self.features_input(q, qdot)
        return self.learn_in_region(x, q, qdot, u, mask, self._step)

    def _fields(self) -> tuple[Tensor, ...]:
        """The per-field buffers (dim 0 = field)."""
        return (
            self.active, self.centres, self.metric, self.lam, self.sum_w, self.mean_x, self.beta0, self.u_proj,
            self.ss, self.sr, self.sz, self.n_proj, self.sse_cv, self.sw_cv,
        )  # fmt: skip

    def _step(self, q: Tensor, qdot: Tensor, u: Tensor, inside: Tensor, valid: Tensor) -> dict[str, Tensor]:
        """Steps 1–5 of the class docstring on the rows of ``inside`` (indexed out: one host read, so the
        batch sums are those of a batch holding only them).

        The loss is the error of the prediction before the step. When every pair is inside and no field
        is created, that prediction is the blend of the fields' predictions the step computes anyway
        (the same operations on the same values), so it is taken from there instead of predicting twice."""
        for t in (*self._fields(), self.full):
            self.journal(t)
        self.journal_undo(lambda kept: self._sync_count())  # a step taken back: the host count too
        rows = inside.nonzero().squeeze(-1)
        everything = rows.numel() == q.shape[0]
        loss = None if everything else self._loss(q, qdot, u, valid)
        if rows.numel() == 0:
            return {"loss": loss}
        x, v = self._inputs(q[rows], qdot[rows])
        y = u[rows]
        before = self._count
        self._create(x, v, y)
        c = self._count
        if everything and (c != before or before == 0):  # the prediction of the fields there were before
            self._count = before  # (a created field takes a slot beyond them and leaves theirs as they were)
            loss, self._count = self._loss(q, qdot, u, valid), c
        if c == 0:  # every slot refused (max_units = 0 cannot happen; kept for safety)
            return {"loss": loss, "units": torch.zeros((), dtype=u.dtype, device=u.device)}
        weight = self._log_weights(x).exp()
        weight = torch.where(weight > self.w_cutoff, weight, torch.zeros_like(weight))  # (B, K)
        touched = (weight > 0).any(0)  # (K,)
        x_r = self._regressors(x, v, self.centres[:c])
        local, last = self._local(x_r, upto=True, last=True)  # (B, K, m, R+1), before the step
        if loss is None:  # every pair inside, no field created: forward's prediction, from the same numbers
            with torch.no_grad():
                loss = self._loss_of(self._blend(self._normalised_weights(x), last), u, valid)
        res_cv = y[:, None, :, None] - local
        lam = torch.where(touched, self.lam[:c], torch.ones_like(self.lam[:c]))
        self._update_regression(x_r, y, weight, lam, touched)
        self._update_projections(weight, lam, touched, res_cv)
        if self.update_D and self.init_alpha > 0:
            self._update_metric(x, weight, touched, res_cv)
        anneal = self.tau_lambda * self.lam[:c] + (1.0 - self.tau_lambda) * self.final_lambda
        self.lam[:c] = torch.where(touched, anneal, self.lam[:c])
        self._prune(x)
        return {"loss": loss, "units": torch.full((), float(self._count), dtype=u.dtype, device=u.device)}

    def _sync_count(self) -> None:
        self._count = int(self.active.sum())

    def _create(self, x: Tensor, v: Tensor, y: Tensor) -> None:
        """Step 1: fields at the pairs no field weighs by ``w_gen`` or more, greedily in batch order."""
        K = self.active.shape[0]
        weight = torch.zeros(x.shape[0], K, dtype=x.dtype, device=x.device)
        weight[:, : self._count] = self._log_weights(x).exp()
        need = weight.amax(-1) < self.w_gen
        init = torch.diag(torch.full((self.dim,), math.sqrt(self.init_D), dtype=x.dtype, device=x.device))
        while bool(need.any()):
            b = int(need.nonzero()[0])
            k = self._count
            if k == K:  # every slot in use
                self.full += need.sum()
                return
            donor = int(weight[b].argmax())
            self.metric[k] = self.metric[donor] if bool(weight[b, donor] > 0) else init
            self.centres[k] = x[b]
            self.mean_x[k] = self._regressors(x[b : b + 1], v[b : b + 1], x[b : b + 1])[0, 0]
            self.beta0[k] = y[b]
            self.lam[k] = self.init_lambda
            self.n_proj[k] = self.init_proj
            self.ss[k] = self.init_S2
            for t in (self.sum_w, self.u_proj, self.sr, self.sz, self.sse_cv, self.sw_cv):
                t[k] = 0.0
            self.active[k] = True
            self._count = k + 1
            weight[:, k] = self._log_weights(x)[:, k].exp()
            need = need & (weight[:, k] < self.w_gen)

    def _update_regression(self, x_r: Tensor, y: Tensor, weight: Tensor, lam: Tensor, touched: Tensor) -> None:
        """Step 2: W, x̄, β0 and the PLS statistics u_r, SS_r, SR_r, SZ_r of every projection in use."""
        c = self._count
        sum_w, mean_x, beta0 = self.sum_w[:c], self.mean_x[:c], self.beta0[:c]
        kept = lam * sum_w  # λ W_old
        total = kept + weight.sum(0)
        denom = total.clamp(min=TINY)[:, None]
        col = touched[:, None]
        sum_x = torch.einsum("bk,bkd->kd", weight, x_r)
        mean_x.copy_(torch.where(col, (kept[:, None] * mean_x + sum_x) / denom, mean_x))
        beta0.copy_(torch.where(col, (kept[:, None] * beta0 + weight.T @ y) / denom, beta0))
        sum_w.copy_(torch.where(touched, total, sum_w))
        z = (x_r - mean_x[None]).unsqueeze(2).expand(-1, -1, self.m, -1)  # z_1: (B, K, m, dr)
        res = y[:, None, :] - beta0[None]  # res_0: (B, K, m)
        lam_j = lam[:, None]
        n_proj, u_all, ss_all, sr_all, sz_all = self.n_proj[:c], self.u_proj[:c], self.ss[:c], self.sr[:c], self.sz[:c]
        work = self._scratch("regression_z", *z.shape, like=x_r), self._scratch("regression_term", *z.shape, like=x_r)
        # the forgotten statistics λ·u_r, λ·SS_r, λ·SR_r, λ·SZ_r of every projection (each column is read
        # before the loop writes it)
        old_u, old_ss = lam_j[..., None, None] * u_all, lam_j[..., None] * ss_all
        old_sr, old_sz = lam_j[..., None] * sr_all, lam_j[..., None, None] * sz_all
        for r in range(self.max_proj):
            on = (r < n_proj) & col  # (K, m)
            u = old_u[:, :, r] + _weighted_moment(weight, z, res, work[1], expanded=r == 0)
            s = _project(z, u / u.norm(dim=-1, keepdim=True).clamp(min=TINY), work[1])  # (B, K, m)
            ws = weight[..., None] * s
            ss = old_ss[:, :, r] + (ws * s).sum(0)
            sr = old_sr[:, :, r] + (ws * res).sum(0)
            sz = old_sz[:, :, r] + _weighted_sum(ws, z, work[1], expanded=r == 0)
            u_all[:, :, r] = torch.where(on[..., None], u, u_all[:, :, r])
            ss_all[:, :, r] = torch.where(on, ss, ss_all[:, :, r])
            sr_all[:, :, r] = torch.where(on, sr, sr_all[:, :, r])
            sz_all[:, :, r] = torch.where(on[..., None], sz, sz_all[:, :, r])
            if r + 1 < self.max_proj:
                res = res - s * (sr / ss)
                z = _deflate(z, s, sz / ss[..., None], *work)

    def _update_projections(self, weight: Tensor, lam: Tensor, touched: Tensor, res_cv: Tensor) -> None:
        """Step 3: accumulate the cross-validation errors; add a projection where the last one still helped."""
        c = self._count
        sse, sw, n_proj = self.sse_cv[:c], self.sw_cv[:c], self.n_proj[:c]
        lam_j = lam[:, None, None]
        sse.copy_(lam_j * sse + torch.einsum("bk,bkjr->kjr", weight, res_cv.pow(2)))
        sw.copy_(lam_j * sw + weight.sum(0)[:, None, None])
        last = n_proj.unsqueeze(-1)  # R: (K, m, 1), ≥ 1
        mse = sse / sw.clamp(min=TINY)
        mse_r = mse.gather(-1, last).squeeze(-1)
        mse_prev = mse.gather(-1, last - 1).squeeze(-1)
        trusted = sw.gather(-1, last).squeeze(-1) >= TRUST * self.dim_r
        add = touched[:, None] & trusted & (n_proj < self.max_proj) & (mse_r < self.add_threshold * mse_prev)
        n_proj.add_(add.to(n_proj.dtype))
        # the errors of R and R + 1 projections compared over the same pairs: start afresh where one was added
        sse.masked_fill_(add[..., None], 0.0)
        sw.masked_fill_(add[..., None], 0.0)

    def _update_metric(self, x: Tensor, weight: Tensor, touched: Tensor, res_cv: Tensor) -> None:
        """Step 4: one gradient step on M_k of log J_err + (penalty/dim) Σ D_ij², J_err = Σ_b w e_cv²/Σ_b w."""
        c = self._count
        metric = self.metric[:c]
        idx = self.n_proj[None, :c, :, None].expand(x.shape[0], -1, -1, 1)
        e2 = res_cv.gather(-1, idx).squeeze(-1).pow(2).sum(-1)  # (B, K): e_cv² with each field's projections
        batch_w = weight.sum(0).clamp(min=TINY)  # (K,)
        j_err = (weight * e2).sum(0) / batch_w  # the batch's weighted mean e_cv²
        diff = x[:, None, :] - self.centres[None, :c]  # (B, K, d)
        md = torch.einsum("kij,bkj->bki", metric, diff)
        coef = weight * (e2 - j_err)  # (B, K)
        scale = (batch_w * j_err).clamp(min=TINY)[:, None, None]
        grad = -torch.einsum("bk,bki,bkj->kij", coef, md, diff) / scale  # ∂ log J_err / ∂M
        d_mat = metric.transpose(1, 2) @ metric
        grad = grad + (4.0 * self.penalty / self.dim) * (metric @ d_mat)
        bound = MAX_METRIC_STEP * metric.diagonal(dim1=1, dim2=2).abs().mean(-1)[:, None, None]
        step = torch.maximum(torch.minimum(-self.init_alpha * grad, bound), -bound)
        adapt = touched & (self.sum_w[:c] >= TRUST * self.dim_r)
        step = torch.where(adapt[:, None, None] & self._metric_mask, step, torch.zeros_like(step))
        metric.add_(step)

    def _prune(self, x: Tensor) -> None:
        """Step 5: of two fields both weighing a pair by more than ``w_prune``, remove the narrower (at most one
        per call; the last field moves into its slot, so the fields in use stay ``[0, num_units())``)."""
        c = self._count
        if c < 2:
            return
        top = self._log_weights(x).exp().topk(2, dim=-1)  # (B, 2)
        second = top.values[:, 1]
        b = int(second.argmax())
        if not bool(second[b] > self.w_prune):
            return
        pair = top.indices[b]
        trace = self.metric[:c].pow(2).sum((1, 2))[pair]  # tr D = ‖M‖_F²
        victim = int(pair[int(trace[1] >= trace[0])])
        for t in self._fields():
            t[victim] = t[c - 1]
        self.active[c - 1] = False
        self._count = c - 1

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._sync_count()

    def coverage(self, q: Tensor) -> Tensor:
        """``min(1, Σ_k w_k(q̂) (1 − exp(−W_k)))`` with ``w_k`` over the q-part of the fields (q̂ unclamped,
        ``D_k``'s q-block) and ``W_k`` the weight of the data field k has seen: ``(B,)`` in [0, 1]."""
        c = self._count
        qn = self.normalise_q(q)
        metric = self.metric[:c]
        d_q = (metric.transpose(1, 2) @ metric)[:, : self.n, : self.n]
        diff = qn[:, None, :] - self.centres[None, :c, : self.n]
        quad = torch.einsum("bki,kij,bkj->bk", diff, d_q, diff)
        near = torch.exp(-0.5 * quad) * (1.0 - torch.exp(-self.sum_w[:c]))
        return near.sum(-1).clamp(max=1.0)


def _project(z: Tensor, direction: Tensor, work: Tensor | None) -> Tensor:
    """``s = (z * direction).sum(-1)``: ``(B, K, m)`` from ``z: (B, K, m, dr)``, the product in ``work``
    (``None``: a fresh tensor)."""
    return (z * direction if work is None else torch.mul(z, direction, out=work)).sum(-1)


def _deflate(z: Tensor, s: Tensor, loading: Tensor, out: Tensor | None, work: Tensor | None) -> Tensor:
    """``z − s[..., None] * loading`` (the next projection's input), in ``out`` (which may be ``z``;
    ``None``: fresh tensors)."""
    if out is None or work is None:
        return z - s[..., None] * loading
    return torch.sub(z, torch.mul(s[..., None], loading, out=work), out=out)


def _weighted_moment(weight: Tensor, z: Tensor, res: Tensor, work: Tensor | None, expanded: bool) -> Tensor:
    """``einsum("bk,bkjd,bkj->kjd", weight, z, res)``: ``(K, m, dr)``, by the operations that einsum runs
    (the product w·z, then a batched product over b), the product written in ``work`` (``(B, K, m, dr)``)
    instead of fresh memory. ``expanded``: ``z`` is the first projection's input, the same for every
    output (stride 0 over m), for which einsum lays the product out ``(K, m, dr, B)``; otherwise ``z`` is
    contiguous ``(B, K, m, dr)`` and so is the product."""
    if work is None:
        return torch.einsum("bk,bkjd,bkj->kjd", weight, z, res)
    batch, count, m, dr = z.shape
    if expanded:
        prod = work.view(count, m, dr, batch)
        torch.mul(weight.T[:, None, None, :], z.permute(1, 2, 3, 0), out=prod)
        left = prod.view(count * m, dr, batch)
    else:
        torch.mul(weight[:, :, None, None], z, out=work)
        left = work.permute(1, 2, 3, 0).reshape(count * m, dr, batch)
    return torch.bmm(left, res.reshape(batch, count * m).T.unsqueeze(-1)).view(count, m, dr)


def _weighted_sum(ws: Tensor, z: Tensor, work: Tensor | None = None, expanded: bool = False) -> Tensor:
    """``einsum("bkj,bkjd->kjd", ws, z)``: the batched product einsum runs, on the same operand layouts,
    without einsum's bookkeeping. ``z: (B, K, m, dr)`` contiguous, or (``expanded``) the first projection's
    input (stride 0 over m), which einsum copies ``(K, m, B, dr)``: here into ``work``."""
    batch, count, m, dr = z.shape
    if expanded and work is None:
        return torch.einsum("bkj,bkjd->kjd", ws, z)
    left = ws.reshape(batch, count * m).T.unsqueeze(1)  # (K·m, 1, B)
    if expanded:
        right = work.view(count, m, batch, dr).copy_(z.permute(1, 2, 0, 3)).view(count * m, batch, dr)
    else:
        right = z.permute(1, 2, 0, 3).reshape(count * m, batch, dr)
    return torch.bmm(left, right).view(count, m, dr)
