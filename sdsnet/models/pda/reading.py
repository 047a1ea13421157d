"""``PDAMap``'s read-out 1 as a mixin: the local affine inverses fitted from the control connections
(cached until the map learns), ``forward`` (the smooth or nearest blend of them, ``readout``) and the
kept blend that lets the three reads per control step at one state share one computation."""

from __future__ import annotations

from torch import Tensor

from sdsnet.models.pda import native, readout


class ReadoutMixin:
    """``forward`` of the PDA map from its buffers (``prototypes``, ``adjacency``, the node statistics)."""

    # ------------------------------------------------------------------ read-out 1: local affine inverse
    def _fitted(self) -> Tensor:
        """``Θ (N, m, d)`` of the local inverses ``u = Θ_i z``, ``z = [q̇, (x), 1]`` (cached until learning)."""
        p0 = self.prototypes
        if self._fit is not None and self._fit.dtype == p0.dtype and self._fit.device == p0.device:
            return self._fit
        self._fit = readout.local_inverses(
            self._edges(), self._nodes(), self.node_corr, self.node_cross, self.adjacency, self.local_fit
        )
        return self._fit

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        """``u = p(q, q̇)``: ``(B, m)`` — the activity-weighted blend of the local inverses over the active
        node's GC neighbourhood (``readout="smooth"``, ``readout.smooth``), or the winner's local inverse
        (``"nearest"``, blended over the ``blend`` nearest nodes when ``blend > 1``)."""
        theta = self._fitted()
        x = self._x(q)
        z = readout.features(qdot.to(theta.dtype), x, theta.shape[-1])
        if self.readout == "smooth":
            return readout.apply(self._smooth_blend(q, x, theta), z)
        d2 = self._sqdist(x)
        if self.blend == 1:
            return readout.affine(theta, d2.argmin(dim=-1), z)
        near = d2.topk(self.blend, dim=-1, largest=False)
        return readout.blended(theta, near.indices, near.values, self._width(), z)

    def _predict(self, q: Tensor, qdot: Tensor, rows: Tensor) -> Tensor:
        """``forward(q, qdot)`` on the rows of bool ``rows: (B,)``; the other rows (zeros in ``q``) may hold
        any finite or non-finite values (with the smooth read-out: those of the last states it was read at)."""
        if self.readout != "smooth":
            return self(q, qdot)
        theta = self._fitted()
        x = self._x(q)
        z = readout.features(qdot.to(theta.dtype), x, theta.shape[-1])
        return readout.apply(self._smooth_blend(q, x, theta, rows), z)

    def _smooth_blend(self, q: Tensor, x: Tensor, theta: Tensor, rows: Tensor | None = None) -> Tensor:
        """``readout.smooth_blend`` at the states ``q`` (normalised ``x``): ``(B, m, d)``.

        The blend depends on the state only, and per control step the map is read at one state three
        times (the controller's ``p(q, v_des)`` and ``p(q, q̂̇)``, then the loss of the pairs learnt
        there), so the last blend is kept (on the CPU, eagerly, without autograd) and reused while ``q``,
        ``Θ``, the prototypes, the GCs and the region are what it was made from; with ``rows`` (bool ``(B,)``)
        only those rows of ``q`` must match (the others are zero). The same numbers as computing it again.
        On the CPU the distances, the three nearest nodes and the weights come from ``native``'s kernels."""
        made_of = (theta, self.prototypes, self.adjacency, self.region_low, self.region_high)
        kept = self._blend.get(q, made_of, self._width(), rows)  # theta is a new tensor once the map learnt
        if kept is not None:
            return kept
        if native.nearest_available(x, self.prototypes):  # distances and the three nearest in one pass
            divisor = -(2.0 * self._width() ** 2)  # y = exp((d² − d²_min) / −2σ²), as readout.smooth_blend
            arg, _, indices = native.nearest(x, self.prototypes, min(3, self.num_nodes), divisor=divisor)
            blend = readout.blend_activities(theta, arg.exp_(), indices, self.adjacency)
        else:
            blend = readout.smooth_blend(theta, self._sqdist(x), self.adjacency, self._width())
        self._blend.put(q, made_of, blend, self._width())
        return blend

    def _width(self) -> float:
        return self.coverage_width if self.coverage_width is not None else self.num_nodes ** (-1.0 / self.n)
