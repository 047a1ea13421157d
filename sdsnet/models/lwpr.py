"""Locally weighted projection regression (Vijayakumar, D'Souza & Schaal 2005; SPEC §4.6)."""

from __future__ import annotations

import torch
from torch import Tensor

from sdsnet.models.base import LearnedInverse
from sdsnet.models.base import check_hyper as _check
from sdsnet.models.lwpr_pls import TINY, PLSUpdates, deflate, project
from sdsnet.models.lwpr_sequential import SEQUENTIAL, SequentialUpdates
from sdsnet.models.lwpr_settings import check_settings
from sdsnet.models.workspace import Workspace

LOCAL_KINDS = ("bilinear", "linear")  # affine input: P_k(q) linear in q per field, or constant
METRIC_RULES = ("batch", "running")  # step 4's J: the batch's weighted mean error, or the field's running one
UPDATES = ("batch", "sequential")  # a learn call's pairs as one batch step, or one step each (lwpr_sequential)


class LWPRInverse(SequentialUpdates, PLSUpdates, LearnedInverse):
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
    ``u = Σ_k w̄_k(q) u_k`` (the bilinear terms matter on the bioreactor, whose P(q) = A(q)⁻¹ ∝ 1/c1: relative
    error 0.036 → 0.020 with ~50 fields). ``input="generic"``: fields and regression both over
    ``x = x_r = features_input(q, q̇)`` (2n dims). x (and x_r's q-part) is clamped to [0, 1] when predicting.

    ``update="sequential"`` learns each pair in turn by the reference algorithm (``lwpr_sequential``, in C on the
    CPU). With ``update="batch"`` (the default), one ``learn`` call processes its batch (the pairs inside the
    region, indexed out) as follows:

    1. **Creation** (greedy, in batch order): while a pair has ``max_k w_k < w_gen``, a field is created at the first
       such pair (``c = x``, ``x̄ = x_r``, ``β0 = y``; ``D`` copied from the field weighing it most, ``init_D·I`` if
       none) and the others' weights are recomputed — the fields sequential LWPR would create, save for metric changes
       between the pairs. When all ``max_units`` slots are in use, no field is created (``full`` counts the pairs
       refused).
    2. **Statistics**: the batch is one step of the recursions of SPEC §4.6 with the per-pair sums replaced by sums over
       the batch (weights below ``w_cutoff`` count 0); a field's forgetting ``λ_k`` multiplies its statistics once per
       call in which it has a weight, and anneals then as ``λ ← tau_lambda·λ + (1 − tau_lambda)·final_lambda`` from
       ``init_lambda`` (the projection directions u_r are updated with the batch's residuals before its s_r are taken).
    3. **Projections**: the cross-validation residuals ``e_cv,r`` (with r = 0 … max_proj projections, from the
       statistics before the step) are accumulated per field and output since its last projection was added; a
       projection is added when ``mse_R < add_threshold · mse_{R−1}`` (the last one still reduced the error) with at
       least ``TRUST·dim(x_r)`` of weight seen, up to ``max_proj``.
    4. **Distance metric** (``update_D``): ``M ← M − init_alpha·∂J/∂M`` with
       ``J = Σ w e_cv²/W + (penalty/dim x) Σ D_ij²`` (e_cv summed over the outputs, with each field's projections). The
       gradient is the stochastic approximation that keeps how the weights enter J and treats ``e_cv`` (the error of the
       statistics before the pair: a leave-this-pair-out error) as given,
       ``∂J/∂M = −Σ_b w_b (e_b² − J)(M d_b) d_bᵀ / W + 4 (penalty/dim x) M D`` (the PRESS gradient without its
       leverage terms). A step changes an entry by at most 10 % of M's mean diagonal. ``diag_only=True`` (the
       default) adapts a diagonal M only, ``False`` an upper-triangular M.
    5. **Pruning**: if a pair has two fields with ``w > w_prune``, the narrower one (larger ``tr D``) of the pair with
       the largest second weight is removed (at most one per call).

    The buffers and how the steps are batched: the module docstring of ``sdsnet.models.lwpr_pls``.

    Args:
        n, m, region_low, region_high, input, seed, qdot_scale: As for ``LearnedInverse``.
        max_units: The slots for fields (≥ 1; step 1).
        init_D: A new field's metric is ``init_D·I`` if no field weighs its pair (> 0, in normalised units: 1/width²).
        w_gen: In (0, 1) (step 1).
        w_prune: In (w_gen, 1] (step 5).
        w_cutoff: In [0, w_gen) (step 2).
        init_lambda, final_lambda: A new field's forgetting ``λ`` and the value it anneals to, in (0, 1] (step 2).
        tau_lambda: In [0, 1) (step 2).
        init_S2: The initial SS_r (> 0).
        add_threshold: In (0, 1] (step 3).
        local: Affine input: ``"bilinear"`` or ``"linear"`` (above).
        init_proj: A new field's projections per output, in [1, max_proj].
        max_proj: In [1, dim x_r] (``None``: dim x_r).
        update_D, diag_only: Whether the metric is adapted, and whether only its diagonal (step 4).
        init_alpha: The metric's step size α (≥ 0; step 4).
        penalty: The metric's penalty (≥ 0; step 4).
        metric_rule: Step 4's error J: ``"batch"`` (the batch's weighted mean; a batch of one pair leaves only the
            penalty) or ``"running"`` (the field's running E/W, the reference library's safeguards;
            ``PLSUpdates._update_metric_running``).
        update: ``"batch"`` (steps 1–5, a learn call's pairs as one step) or ``"sequential"`` (``lwpr_sequential``).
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
        metric_rule: str = "batch",
        update: str = "batch",
    ) -> None:
        super().__init__(n, m, region_low, region_high, input=input, seed=seed, qdot_scale=qdot_scale)
        self.dim = self.n if self.input == "affine" else 2 * self.n  # weighting input x
        _check(local in LOCAL_KINDS, "local", local, f"one of {list(LOCAL_KINDS)}")
        _check(metric_rule in METRIC_RULES, "metric_rule", metric_rule, f"one of {list(METRIC_RULES)}")
        _check(update in UPDATES, "update", update, f"one of {list(UPDATES)}")
        rule_ok = update == "batch" or metric_rule == "batch"
        _check(rule_ok, "metric_rule", metric_rule, "'batch' with update=sequential (it has its own)")
        self.local, self.metric_rule, self.update_kind = local, metric_rule, update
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
        if metric_rule == "running":  # step 4's running statistics and per-entry step sizes (lwpr_pls)
            self._register_running(K, d)
        if update == "sequential":  # its per-projection statistics (lwpr_sequential)
            self._register_sequential(K, d)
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
        on = torch.arange(self.max_proj, device=u.device) < self._proj_used(c)[:, :, None]  # (K, m, R)
        beta = torch.where(on, self.sr[:c] / ss, torch.zeros_like(ss))
        loading = self.sz[:c] / ss[..., None]
        for r in range(self.max_proj):
            s = project(z, direction[:, :, r], work[1])  # (B, K, m)
            y = y + beta[:, :, r] * s
            outs.append(y)
            if r + 1 < self.max_proj:
                z = deflate(z, s, loading[:, :, r], *work)
        if not upto:
            return y
        every = self._scratch("local_every", *y.shape, len(outs), like=x_r)
        every = torch.stack(outs, dim=-1) if every is None else torch.stack(outs, dim=-1, out=every)
        return (every, y) if last else every

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        return self._predict(*self._inputs(q, qdot)).to(q.dtype)

    def _predict(self, x: Tensor, v: Tensor) -> Tensor:
        """``forward`` from the inputs ``_inputs`` gives: ``(B, m)``."""
        if self._count == 0:  # no field yet: nothing learnt
            return torch.zeros(x.shape[0], self.m, dtype=x.dtype, device=x.device)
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
        sequential = self.update_kind == "sequential"  # (then which fields are trusted matters too)
        key = (self.centres[:c], self.metric[:c], *((self.seq_n[:c, 0, 0],) if sequential else ()))
        cache = self._weight_cache if cacheable else None
        if cache is not None and cache[0].shape == x.shape and cache[1][0].shape[0] == c and torch.equal(cache[0], x):
            if all(torch.equal(a, b) for a, b in zip(cache[1], key)):
                return cache[2]
        log_w = self._log_weights(x)
        weight = torch.softmax(self._sequential_log_weights(log_w) if sequential else log_w, dim=-1)
        if cacheable:
            self._weight_cache = (x.detach().clone(), tuple(t.clone() for t in key), weight)
        return weight

    # ----------------------------------------------------------------------------- learning
    def learn(self, q: Tensor, qdot: Tensor, u: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
        """One batch step (class docstring) from the pairs whose location lies in the region box.

        Args:
            q, qdot, u, mask: As for ``LearnedInverse.learn``.
        """
        if self.update_kind == "sequential":
            return self._learn_sequential(q, qdot, u, mask)
        x = self.normalise_q(q) if self.input == "affine" else self.features_input(q, qdot)
        return self.learn_in_region(x, q, qdot, u, mask, self._step)

    def _fields(self) -> tuple[Tensor, ...]:
        """The per-field buffers (dim 0 = field)."""
        extra = (self.sum_e_cv2, self.sum_e2, self.alpha) if self.metric_rule == "running" else ()
        if self.update_kind == "sequential":  # (sum_w and lam then mirror projection 0's seq_w and seq_lambda)
            extra = tuple(getattr(self, name) for name in SEQUENTIAL)
        return (
            self.active, self.centres, self.metric, self.lam, self.sum_w, self.mean_x, self.beta0, self.u_proj,
            self.ss, self.sr, self.sz, self.n_proj, self.sse_cv, self.sw_cv, *extra,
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
        if self.update_D and self.init_alpha > 0 and self.metric_rule == "running":
            self._update_metric_running(x, x_r, y, weight, lam, touched, res_cv)
        elif self.update_D and self.init_alpha > 0:
            self._update_metric(x, weight, touched, res_cv)
        anneal = self.tau_lambda * self.lam[:c] + (1.0 - self.tau_lambda) * self.final_lambda
        self.lam[:c] = torch.where(touched, anneal, self.lam[:c])
        self._prune(x)
        return {"loss": loss, "units": torch.full((), float(self._count), dtype=u.dtype, device=u.device)}

    def _sync_count(self) -> None:
        self._count = int(self.active.sum())

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._sync_count()

    def coverage(self, q: Tensor) -> Tensor:
        """``min(1, Σ_k w_k(q̂) (1 − exp(−W_k)))`` with ``w_k`` over the q-part of the fields (q̂ unclamped,
        ``D_k``'s q-block) and ``W_k`` the weight of the data field k has seen: ``(B,)`` in [0, 1].

        Args:
            q: States, shape (B, n).
        """
        c = self._count
        qn = self.normalise_q(q)
        metric = self.metric[:c]
        d_q = (metric.transpose(1, 2) @ metric)[:, : self.n, : self.n]
        diff = qn[:, None, :] - self.centres[None, :c, : self.n]
        quad = torch.einsum("bki,kij,bkj->bk", diff, d_q, diff)
        near = torch.exp(-0.5 * quad) * (1.0 - torch.exp(-self.sum_w[:c]))
        return near.sum(-1).clamp(max=1.0)
