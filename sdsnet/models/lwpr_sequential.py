"""LWPR's sequential update (``LWPRInverse(update="sequential")``), a mixin of ``LWPRInverse``: every pair of a
``learn`` call is one step of the incremental algorithm of Vijayakumar, D'Souza & Schaal (2005), in batch order,
with the safeguards of the authors' library (``ipab-slmc/lwpr``; read to learn its rules, not copied). On the CPU
the loop runs in C (``lwpr_native``); elsewhere, or without a compiler, in the torch code here, the same
algorithm (``tests/test_lwpr_sequential.py`` checks the two against each other).

One pair ``(x, x_r, y)`` (x the weighting input, x_r field k's regression input) is learnt as follows:

1. Every field weighs it, ``w_k = exp(−½‖M_k (x − c_k)‖²)``; the fields with ``w_k > w_cutoff`` are updated:

   a. the means: ``x̄ ← (λW x̄ + w x_r)/(λW + w)``, ``β0`` likewise (λ, W of the first projection);
   b. per output, the PLS statistics of each projection r < n_proj with the projections *before* the pair
      (``s_r = u_rᵀ z_r``, ``z_{r+1} = z_r − s_r p_r``, the errors ``e_cv,r = y − β0 − Σ_{i≤r} β_i s_i``): its
      weight ``W_r ← λ_r W_r + w``; ``SXY_r ← (0.9 + 0.1 λ_r) SXY_r + w t_r z_r`` (t_0 = y − β0,
      t_{r+1} = e_cv,r) and ``u_r = SXY_r/‖SXY_r‖``; ``SS_r ← λ_r SS_r + w s_r²``, ``SR_r ← λ_r SR_r + w s_r t_r``,
      ``SZ_r ← λ_r SZ_r + w s_r z_r`` (``β_r = SR_r/SS_r``, ``p_r = SZ_r/SS_r``);
   c. the fit after the update, ``e = y − β0 − Σ_r β_r s_r`` (the last projection left out while its pair count
      ``n_r ≤ 2 dim x_r``), and, once ``n_0 (1 − λ_0) > 0.1``, the running errors ``E_r ← λ_r E_r + w e_cv,r²``
      and ``Σe² ← λ Σe² + w e²``;
   d. the metric (``update_D``): the gradient of ``J = E/W + (penalty/dim x) Σ D_ij²`` with the leave-one-out
      (PRESS) terms ``H_r``, ``r_r`` of the paper, damped by ``min(1, (Σe²/E)⁴)``; fields share their metric over
      the outputs, so the step is ``M ← M − α ⊙ mean over outputs``; an entry whose step would exceed
      ``0.1 max|M_ij|`` keeps its value and halves its α for good (entries of M: the diagonal, or with
      ``diag_only=False`` the upper triangle);
   e. a projection is added to an output (up to ``max_proj``; from two on, so ``init_proj=1`` keeps one) when
      ``E_R/W_R < add_threshold · E_{R−1}/W_{R−1}`` with ``n_R > 0.99 n_0`` and ``n_R (1 − λ_R) > 0.5``; then
      every projection's ``n_r ← λ_r n_r + 1`` and ``λ_r ← tau_lambda λ_r + (1 − tau_lambda) final_lambda``.
2. If no field weighs the pair more than ``w_gen``, a field is created at it (``c = x``; the metric, its α, β0 and
   the projection counts copied from the field weighing it most if that one weighs more than ``0.1 w_gen`` and is
   trusted, ``√init_D·I``, ``init_alpha``, ``y`` and ``init_proj`` otherwise); else, if two fields weigh it more than
   ``w_prune``, the narrower (larger ``tr D``) is removed.

A field is *trusted* once ``n_0 > 2 dim x_r``; it predicts with its projections in use but an untrusted last one,
and ``forward`` blends the trusted fields that weigh a point more than ``w_cutoff`` (every field where there is
none). The loss a ``learn`` call reports is the prequential error: each pair's prediction just before it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sdsnet.models import lwpr_native as native

SEQUENTIAL = ("seq_sxy", "seq_lambda", "seq_w", "seq_n", "seq_e_cv2", "seq_e2", "seq_h", "seq_r", "alpha")


class SequentialUpdates:
    """``update="sequential"`` of ``LWPRInverse`` (module docstring) on its buffers."""

    def _register_sequential(self, count: int, dim: int) -> None:
        """The per-projection statistics of the sequential algorithm, and α per entry of M_k."""
        f64, m, R, dr = torch.float64, self.m, self.max_proj, self.dim_r
        self.register_buffer("seq_sxy", torch.zeros(count, m, R, dr, dtype=f64))  # SXY_r (u_r's statistics)
        for name in ("seq_lambda", "seq_w", "seq_n", "seq_e_cv2", "seq_h", "seq_r"):  # λ_r, W_r, n_r, E_r, H_r, r_r
            self.register_buffer(name, torch.zeros(count, m, R, dtype=f64))
        self.register_buffer("seq_e2", torch.zeros(count, m, dtype=f64))  # Σe² after the update
        self.register_buffer("alpha", torch.zeros(count, dim, dim, dtype=f64))

    def _proj_used(self, c: int) -> Tensor:
        """The projections each field predicts with, ``(c, m)``: all in use, but (sequential) an untrusted last one."""
        n = self.n_proj[:c]
        if self.update_kind != "sequential":
            return n
        last = self.seq_n[:c].gather(-1, (n - 1).clamp(min=0)[..., None]).squeeze(-1)
        return n - ((n > 0) & (last <= 2.0 * self.dim_r)).to(n.dtype)

    def _trusted(self, c: int) -> Tensor:
        return self.seq_n[:c, 0, 0] > 2.0 * self.dim_r

    def _sequential_log_weights(self, lw: Tensor) -> Tensor:
        """``lw: (B, c)`` with the fields that do not predict at a point (module docstring) at −inf."""
        keep = self._trusted(lw.shape[1])[None] & (lw.exp() > self.w_cutoff)
        return torch.where(keep | ~keep.any(-1, keepdim=True), lw, torch.full_like(lw, -torch.inf))

    def _learn_sequential(self, q: Tensor, qdot: Tensor, u: Tensor, mask: Tensor | None) -> dict[str, float | Tensor]:
        """``learn`` with ``update="sequential"`` (``learn_in_region``'s contract: the pairs of ``mask`` whose
        weighting input lies in [0, 1]^dim are learnt). ``loss``: the mean over the valid pairs of the squared error
        of each one's prediction just before it (the prequential error)."""
        native_ok = native.available(self, q)
        x = None
        if self.guarded or not native_ok:
            x = self.normalise_q(q) if self.input == "affine" else self.features_input(q, qdot)
        if self.guarded:  # the guard keeps what the step changes (nothing if no pair lies inside)
            valid = torch.ones(x.shape[0], dtype=torch.bool, device=x.device) if mask is None else mask
            self.journal_keep_if((((x >= 0) & (x <= 1)).all(-1) & valid).any())
            for t in (*self._fields(), self.full):
                self.journal(t)
            self.journal_undo(lambda kept: self._sync_count())
        if native_ok:
            sq, n_valid, n_inside = native.sequential_step(self, q, qdot, u, mask)
        else:
            v = qdot / self.qdot_scale.to(qdot.dtype) if self.input == "affine" else qdot[:, :0]
            sq, n_valid, n_inside = self._torch_pairs(x, v, u, mask)
        self.__dict__["_weight_cache"] = None
        n = max(n_valid, 1)
        stats = {"loss": sq / (n * self.m), "outside": 1.0 - n_inside / n, "units": float(self._count)}
        if self.guarded:  # update_tensors' statistics are 0-dim tensors; a direct call's Python numbers (host's)
            return {k: torch.tensor(v, dtype=u.dtype, device=u.device) for k, v in stats.items()}
        return stats

    def _torch_pairs(self, x: Tensor, v: Tensor, y: Tensor, mask: Tensor | None) -> tuple[float, int, int]:
        """``lwpr_native.sequential_step`` in torch."""
        sq, n_valid, n_inside = 0.0, 0, 0
        keep = [True] * x.shape[0] if mask is None else mask.tolist()
        for b, on in enumerate(keep):
            if not on:
                continue
            n_valid += 1
            xb = x[b : b + 1]
            if bool(((xb >= 0) & (xb <= 1)).all()):
                n_inside += 1
                sq += float(self._torch_pair(xb, v[b : b + 1], y[b]))
            else:
                with torch.no_grad():
                    guess = self._predict(xb.clamp(0.0, 1.0), v[b : b + 1])[0]
                sq += float((y[b] - guess).pow(2).sum())
        return sq, n_valid, n_inside

    # ------------------------------------------------------------------- the torch code of one pair
    def _torch_pair(self, x: Tensor, v: Tensor, y: Tensor) -> Tensor:
        """One pair ``x: (1, dim)``, ``v: (1, n or 0)``, ``y: (m,)``; returns its squared error before it."""
        x, v, y = (t.to(self.centres.dtype) for t in (x, v, y))
        c = self._count
        with torch.no_grad():
            sq = (y - self._predict(x, v)[0]).pow(2).sum()
        w = self._log_weights(x)[0].exp() if c else x.new_zeros(0)
        update = (w > self.w_cutoff).nonzero().squeeze(-1)
        if update.numel():
            self._torch_update(update, w[update], x, v, y)
        top = w.topk(min(2, c)) if c else None
        w_max = float(top.values[0]) if c else 0.0
        if w_max <= self.w_gen:
            if c == self.active.shape[0]:
                self.full += 1
            else:
                i_max = int(top.indices[0]) if c else -1
                trusted = c > 0 and bool(self._trusted(c)[i_max])
                self._torch_create(x[0], y, i_max if (w_max > 0.1 * self.w_gen and trusted) else None)
        elif c >= 2 and float(top.values[1]) > self.w_prune:
            pair = top.indices
            trace = self.metric[pair].pow(2).sum((1, 2))
            victim = int(pair[int(trace[1] >= trace[0])])
            for t in self._fields():
                t[victim] = t[c - 1]
            self.active[c - 1] = False
            self._count = c - 1
        return sq

    def _torch_update(self, f: Tensor, w: Tensor, x: Tensor, v: Tensor, y: Tensor) -> None:
        """Step 1 on the fields ``f: (F,)`` with weights ``w: (F,)``."""
        R, dr = self.max_proj, self.dim_r
        xr = self._regressors(x, v, self.centres[f])[0]  # (F, dr)
        lam0, w0 = self.seq_lambda[f, 0, 0], self.seq_w[f, 0, 0]
        swl = w0 * lam0
        inv = 1.0 / (swl + w)
        mean_x = (swl[:, None] * self.mean_x[f] + w[:, None] * xr) * inv[:, None]
        xmz = xr - mean_x
        beta0 = (swl[:, None] * self.beta0[f] + w[:, None] * y[None]) * inv[:, None]
        ymz = y[None] - beta0  # (F, m)
        U, SS, SR, SZ = self.u_proj[f], self.ss[f], self.sr[f], self.sz[f]
        SXY, LAM, PW, ND = self.seq_sxy[f], self.seq_lambda[f], self.seq_w[f], self.seq_n[f]
        ECV, E2, H, RR = self.seq_e_cv2[f], self.seq_e2[f], self.seq_h[f], self.seq_r[f]
        n = self.n_proj[f]  # (F, m)
        ar = torch.arange(R, device=n.device)
        on = ar < n[..., None]  # (F, m, R)
        wr = w[:, None, None]
        s, xres, e_cv = self._projections(xmz, U, SS, SZ, on, ymz, SR)
        PW = torch.where(on, PW * LAM + wr, PW)
        ytar = torch.cat([ymz[..., None], e_cv[..., :-1]], dim=-1)
        sxy = (0.9 + 0.1 * LAM)[..., None] * SXY + (wr * ytar)[..., None] * xres
        norm2 = sxy.pow(2).sum(-1, keepdim=True)
        u_new = torch.where(norm2 > 1e-24, sxy * (1.0 / norm2.sqrt()), U)
        ws = wr * s
        o4 = on[..., None]
        SXY, U = torch.where(o4, sxy, SXY), torch.where(o4, u_new, U)
        SS, SR = torch.where(on, LAM * SS + s * ws, SS), torch.where(on, LAM * SR + ytar * ws, SR)
        SZ = torch.where(o4, LAM[..., None] * SZ + ws[..., None] * xres, SZ)
        s2, _, _ = self._projections(xmz, U, SS, SZ, on)
        idx = lambda t: t[..., None]  # noqa: E731
        last = n - 1
        last_ok = ND.gather(-1, idx(last)).squeeze(-1) > 2.0 * dr
        n_fit = torch.where(last_ok, n, n - 1)
        fit = torch.where(ar < n_fit[..., None], (SR / SS) * s2, torch.zeros_like(s2)).sum(-1)
        chosen = torch.where(last_ok | (n == 1), n - 1, n - 2)
        e_cv_r = e_cv.gather(-1, idx(chosen)).squeeze(-1)
        e = ymz - fit
        stat_ok = ND[..., 0] * (1.0 - LAM[..., 0]) > 0.1  # (F, m)
        E2 = torch.where(stat_ok, E2 * LAM.gather(-1, idx(last)).squeeze(-1) + w[:, None] * e * e, E2)
        ECV = torch.where(stat_ok[..., None] & on, ECV * LAM + wr * e_cv * e_cv, ECV)
        if self.update_D:
            H, RR = self._torch_metric(f, w, x, n, on, s2, SS, LAM, PW, ND, ECV, E2, H, RR, last_ok, e_cv_r, e)
        # a projection more where the last one still helped
        a, b = idx(last), idx((n - 2).clamp(min=0))
        mse_n = ECV.gather(-1, a).squeeze(-1) / PW.gather(-1, a).squeeze(-1) + 1e-10
        mse_p = ECV.gather(-1, b).squeeze(-1) / PW.gather(-1, b).squeeze(-1) + 1e-10
        nd_a, lam_a = ND.gather(-1, a).squeeze(-1), LAM.gather(-1, a).squeeze(-1)
        add = (n >= 2) & (n < R) & (mse_n < self.add_threshold * mse_p)
        add = add & (nd_a > 0.99 * ND[..., 0]) & (nd_a * (1.0 - lam_a) > 0.5)
        fresh = (ar == n[..., None]) & add[..., None]  # (F, m, R)
        eye = torch.eye(R, dr, dtype=U.dtype, device=U.device)
        f4 = fresh[..., None]
        U, SZ, SXY = torch.where(f4, eye, U), torch.where(f4, self.init_S2 * eye, SZ), torch.where(f4, 0.0, SXY)
        SS = torch.where(fresh, self.init_S2, SS)
        SR, ECV, H, RR, ND = (torch.where(fresh, 0.0, t) for t in (SR, ECV, H, RR, ND))
        PW, LAM = torch.where(fresh, 1e-10, PW), torch.where(fresh, self.init_lambda, LAM)
        n = n + add.to(n.dtype)
        on = ar < n[..., None]
        ND = torch.where(on, ND * LAM + 1.0, ND)
        LAM = torch.where(on, self.tau_lambda * LAM + self.final_lambda * (1.0 - self.tau_lambda), LAM)
        self.mean_x[f], self.beta0[f], self.n_proj[f] = mean_x, beta0, n
        new = {"u_proj": U, "ss": SS, "sr": SR, "sz": SZ, "seq_sxy": SXY, "seq_lambda": LAM, "seq_w": PW,
               "seq_n": ND, "seq_e_cv2": ECV, "seq_e2": E2, "seq_h": H, "seq_r": RR}  # fmt: skip
        for name, t in new.items():
            getattr(self, name)[f] = t
        self.sum_w[f], self.lam[f] = PW[:, 0, 0], LAM[:, 0, 0]

    @staticmethod
    def _projections(xmz, U, SS, SZ, on, ymz=None, SR=None):  # noqa: ANN001, ANN205
        """``s: (F, m, R)`` (0 where not ``on``), the inputs ``z_r: (F, m, R, dr)`` and (with ``ymz``, ``SR``) the
        errors ``e_cv,r: (F, m, R)`` of the projections ``U`` with loadings ``SZ/SS``."""
        F, m, R, dr = U.shape
        z = xmz[:, None, :].expand(F, m, dr)
        s, zs, errs = [], [], []
        yres = None if ymz is None else torch.zeros_like(ymz)
        for r in range(R):
            zs.append(z)
            s_r = torch.where(on[..., r], (U[:, :, r] * z).sum(-1), torch.zeros_like(SS[..., r]))
            s.append(s_r)
            if ymz is not None:
                yres = yres + torch.where(on[..., r], (SR[..., r] / SS[..., r]) * s_r, torch.zeros_like(s_r))
                errs.append(ymz - yres)
            z = z - (SZ[:, :, r] / SS[:, :, r][..., None]) * s_r[..., None]
        return torch.stack(s, -1), torch.stack(zs, 2), (torch.stack(errs, -1) if errs else None)

    def _torch_metric(self, f, w, x, n, on, s2, SS, LAM, PW, ND, ECV, E2, H, RR, last_ok, e_cv_r, e):  # noqa: ANN001, ANN202
        """Step 1d on the fields ``f``; returns the updated H_r, r_r."""
        idx = lambda t: t[..., None]  # noqa: E731
        okr = (ND * (1.0 - LAM) > 0.1) & on
        moving = okr[..., 0]  # (F, m)
        ps = torch.where(okr, s2 / SS, torch.zeros_like(s2))
        h = w[:, None] * torch.where(okr, s2 * s2 / SS, torch.zeros_like(s2)).sum(-1)
        big_e = ECV.gather(-1, idx(torch.where((n == 1) | last_ok, n - 1, n - 2))).squeeze(-1)
        tm = E2 / (big_e + 1e-10)
        tm = (tm * tm) * (tm * tm)
        tm = tm.clamp(max=1.0)
        big_w = PW[..., 0]
        dj1dw = (-big_e / big_w + e_cv_r * e_cv_r - (2.0 * e[..., None] * ps * H + 2.0 * ps * ps * RR).sum(-1)) / big_w
        M = self.metric[f]
        diff = x - self.centres[f]
        md = torch.einsum("kij,kj->ki", M, diff)
        pen = (4.0 * self.penalty / self.dim) * (M @ (M.transpose(1, 2) @ M))
        dwdm = -w[:, None, None] * md[:, :, None] * diff[:, None, :]
        ww = (w[:, None] / big_w)[..., None, None]
        grad = tm[..., None, None] * (ww * pen[:, None] + dwdm[:, None] * dj1dw[..., None, None])
        grad = torch.where(moving[..., None, None], grad, torch.zeros_like(grad)).sum(1)
        movers = moving.sum(1)
        mask = self._metric_mask
        alpha = self.alpha[f]
        step = alpha * grad / movers.clamp(min=1)[:, None, None].to(grad.dtype)
        big = torch.where(mask, M.abs(), torch.zeros_like(M)).amax((-1, -2))
        too = step > 0.1 * big[:, None, None]
        sel = (movers > 0)[:, None, None] & mask
        self.alpha[f] = torch.where(sel & too, 0.5 * alpha, alpha)
        self.metric[f] = torch.where(sel & ~too, M - step, M)
        upd = okr & moving[..., None]
        wh = (w[:, None] / (1.0 - h))[..., None]
        H = torch.where(upd, LAM * H + wh * s2 * idx(e_cv_r * tm), H)
        wr2 = (w[:, None] ** 2 * e_cv_r**2 / (1.0 - h))[..., None]
        RR = torch.where(upd, LAM * RR + wr2 * s2 * s2 * idx(tm), RR)
        return H, RR

    def _torch_create(self, x: Tensor, y: Tensor, donor: int | None) -> None:
        """Step 2's new field at ``x: (dim,)`` with target ``y: (m,)`` in slot ``num_units()``."""
        k, R, dr = self._count, self.max_proj, self.dim_r
        for t in self._fields():
            t[k] = 0
        self.centres[k] = x
        if donor is None:
            self.metric[k] = torch.eye(self.dim, dtype=x.dtype, device=x.device) * self.init_D**0.5
            self.alpha[k], self.beta0[k], self.n_proj[k] = self.init_alpha, y, self.init_proj
        else:
            self.metric[k], self.alpha[k] = self.metric[donor], self.alpha[donor]
            self.beta0[k], self.n_proj[k] = self.beta0[donor], self.n_proj[donor]
        eye = torch.eye(R, dr, dtype=x.dtype, device=x.device)
        in_use = (torch.arange(R, device=x.device) < self.n_proj[k][:, None])[..., None]  # (m, R, 1)
        self.u_proj[k] = torch.where(in_use, eye, torch.zeros_like(eye))
        self.sz[k] = self.init_S2 * eye
        self.ss[k] = self.init_S2
        self.seq_w[k] = self.seq_n[k] = 1e-10
        self.seq_lambda[k] = self.init_lambda
        self.lam[k], self.sum_w[k] = self.init_lambda, 1e-10
        self.active[k] = True
        self._count = k + 1
