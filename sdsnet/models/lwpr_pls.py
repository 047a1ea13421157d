"""LWPR's batch learning steps 1–5 (SPEC §4.6) as a mixin of ``LWPRInverse``: creating fields (``_create``),
the incremental PLS regression of every field (``_update_regression``), adding projections
(``_update_projections``), the metric's gradient step (``_update_metric``) and pruning (``_prune``), with the
batched products they are built of (the operations ``einsum`` runs, written into working memory).

The buffers of ``LWPRInverse`` (the five steps of one ``learn`` call are listed in its docstring): all
state is in preallocated buffers of ``max_units`` fields with an ``active`` mask; the fields in use are
kept in the slots ``[0, num_units())`` (a pruned field's slot takes the last field), a count the module
keeps on the host (restored at a load, and when the guard undoes a step), so prediction and learning are
batched tensor operations over (pairs × fields in use × outputs × dims) with no Python loop over pairs.
``learn`` reads the host a few times per call (the rows inside the region, step 1's creation test — once
more per created field — and step 5's test).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

TINY = 1e-30  # floor of ‖u_r‖ (a projection that has seen no residual yet predicts nothing)
TRUST = 2.0  # a field's statistics count (projection added, metric adapted) once their weight ≥ TRUST · dim(x_r)
MAX_METRIC_STEP = 0.1  # one learn call changes an entry of M_k by at most this share of M_k's mean diagonal


class PLSUpdates:
    """Steps 1–5 of ``LWPRInverse._step`` on its buffers (the fields in use are ``[0, self._count)``)."""

    def _register_running(self, count: int, dim: int) -> None:
        """The buffers of ``metric_rule="running"``: E_k = Σ λ-weighted w e_cv², Σ λ-weighted w e² after the
        update, and α_k per entry of M_k."""
        self.register_buffer("sum_e_cv2", torch.zeros(count, dtype=torch.float64))
        self.register_buffer("sum_e2", torch.zeros(count, dtype=torch.float64))
        self.register_buffer("alpha", torch.zeros(count, dim, dim, dtype=torch.float64))

    def _init_running(self, k: int, donor: int | None) -> None:
        """A new field k's running sums (0) and step sizes (the donor's, as the reference copies them)."""
        self.sum_e_cv2[k] = self.sum_e2[k] = 0.0
        self.alpha[k] = self.alpha[donor] if donor is not None else self.init_alpha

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
            if self.metric_rule == "running":
                self._init_running(k, donor if bool(weight[b, donor] > 0) else None)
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
            u = old_u[:, :, r] + weighted_moment(weight, z, res, work[1], expanded=r == 0)
            s = project(z, u / u.norm(dim=-1, keepdim=True).clamp(min=TINY), work[1])  # (B, K, m)
            ws = weight[..., None] * s
            ss = old_ss[:, :, r] + (ws * s).sum(0)
            sr = old_sr[:, :, r] + (ws * res).sum(0)
            sz = old_sz[:, :, r] + weighted_sum(ws, z, work[1], expanded=r == 0)
            u_all[:, :, r] = torch.where(on[..., None], u, u_all[:, :, r])
            ss_all[:, :, r] = torch.where(on, ss, ss_all[:, :, r])
            sr_all[:, :, r] = torch.where(on, sr, sr_all[:, :, r])
            sz_all[:, :, r] = torch.where(on[..., None], sz, sz_all[:, :, r])
            if r + 1 < self.max_proj:
                res = res - s * (sr / ss)
                z = deflate(z, s, sz / ss[..., None], *work)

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

    def _metric_terms(self, x: Tensor, res_cv: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Step 4's per-pair terms: e_cv² with each field's projections, summed over the outputs ``(B, K)``; the
        offsets d = x − c_k ``(B, K, d)``; and M_k d ``(B, K, d)``."""
        c = self._count
        idx = self.n_proj[None, :c, :, None].expand(x.shape[0], -1, -1, 1)
        e2 = res_cv.gather(-1, idx).squeeze(-1).pow(2).sum(-1)
        diff = x[:, None, :] - self.centres[None, :c]
        return e2, diff, torch.einsum("kij,bkj->bki", self.metric[:c], diff)

    def _update_metric_running(
        self, x: Tensor, x_r: Tensor, y: Tensor, weight: Tensor, lam: Tensor, touched: Tensor, res_cv: Tensor
    ) -> None:
        """Step 4 with ``metric_rule="running"``, the reference library's rule in batch form: J = E_k/W_k from the
        field's running (forgotten) sums, not the batch's mean, so that a batch of one pair moves the metric too;
        ``∂J/∂M = −Σ_b w_b (e_cv,b² − E/W)(M d_b) d_bᵀ / W + (Σ_b w_b/W)·4 (penalty/dim) M D``; the step is
        damped by ``min(1, (Σe²/E)⁴)`` (Σe²: the running error after the update); an entry whose step would
        exceed 0.1 max|M_ii| is not changed and its α_k is halved for good (the reference's safeguard, in
        place of the 10 % clip of ``_update_metric``)."""
        c = self._count
        metric, alpha = self.metric[:c], self.alpha[:c]
        e2_cv, diff, md = self._metric_terms(x, res_cv)
        e2 = (y[:, None, :] - self._local(x_r)).pow(2).sum(-1)  # (B, K): the fit after this step's update
        sum_cv, sum_e2 = self.sum_e_cv2[:c], self.sum_e2[:c]
        sum_cv.copy_(torch.where(touched, lam * sum_cv + (weight * e2_cv).sum(0), sum_cv))
        sum_e2.copy_(torch.where(touched, lam * sum_e2 + (weight * e2).sum(0), sum_e2))
        big_w = self.sum_w[:c].clamp(min=TINY)  # W, this step's pairs included
        coef = weight * (e2_cv - (sum_cv / big_w)[None])
        grad = -torch.einsum("bk,bki,bkj->kij", coef, md, diff) / big_w[:, None, None]
        pen = (weight.sum(0) / big_w)[:, None, None] * (4.0 * self.penalty / self.dim)
        grad = grad + pen * (metric @ (metric.transpose(1, 2) @ metric))
        damp = (sum_e2 / (sum_cv + 1e-10)).pow(4).clamp(max=1.0)
        delta = alpha * damp[:, None, None] * grad
        too_big = delta > MAX_METRIC_STEP * metric.diagonal(dim1=1, dim2=2).abs().amax(-1)[:, None, None]
        adapt = (touched & (self.sum_w[:c] >= TRUST * self.dim_r))[:, None, None] & self._metric_mask
        alpha.copy_(torch.where(adapt & too_big, 0.5 * alpha, alpha))
        metric.sub_(torch.where(adapt & ~too_big, delta, torch.zeros_like(delta)))

    def _update_metric(self, x: Tensor, weight: Tensor, touched: Tensor, res_cv: Tensor) -> None:
        """Step 4: one gradient step on M_k of log J_err + (penalty/dim) Σ D_ij², J_err = Σ_b w e_cv²/Σ_b w."""
        c = self._count
        metric = self.metric[:c]
        e2, diff, md = self._metric_terms(x, res_cv)
        batch_w = weight.sum(0).clamp(min=TINY)  # (K,)
        j_err = (weight * e2).sum(0) / batch_w  # the batch's weighted mean e_cv²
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


def project(z: Tensor, direction: Tensor, work: Tensor | None) -> Tensor:
    """``s = (z * direction).sum(-1)``: ``(B, K, m)`` from ``z: (B, K, m, dr)``, the product in ``work``
    (``None``: a fresh tensor)."""
    return (z * direction if work is None else torch.mul(z, direction, out=work)).sum(-1)


def deflate(z: Tensor, s: Tensor, loading: Tensor, out: Tensor | None, work: Tensor | None) -> Tensor:
    """``z − s[..., None] * loading`` (the next projection's input), in ``out`` (which may be ``z``;
    ``None``: fresh tensors)."""
    if out is None or work is None:
        return z - s[..., None] * loading
    return torch.sub(z, torch.mul(s[..., None], loading, out=work), out=out)


def weighted_moment(weight: Tensor, z: Tensor, res: Tensor, work: Tensor | None, expanded: bool) -> Tensor:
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


def weighted_sum(ws: Tensor, z: Tensor, work: Tensor | None = None, expanded: bool = False) -> Tensor:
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
