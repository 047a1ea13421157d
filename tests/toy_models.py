"""A small learned model for tests of the online loop that do not depend on a particular network."""

from __future__ import annotations

import torch
from torch import Tensor

from sdsnet import registry
from sdsnet.models.base import LearnedInverse


class PolyInverse(LearnedInverse):
    """``u = W φ(q) ⊗ [q̇, 1]`` with cubic polynomial features in q, fitted by exact least squares."""

    def __init__(self, n, m, region_low, region_high, input="affine", seed=0, qdot_scale=1.0, ridge=1e-8):
        super().__init__(n, m, region_low, region_high, input=input, seed=seed, qdot_scale=qdot_scale)
        f = self._phi(torch.zeros(1, n, dtype=torch.float64), torch.zeros(1, n, dtype=torch.float64)).shape[-1]
        self.register_buffer("gram", torch.eye(f, dtype=torch.float64) * ridge)
        self.register_buffer("moment", torch.zeros(f, m, dtype=torch.float64))
        self.register_buffer("weight", torch.zeros(f, m, dtype=torch.float64))

    def _phi(self, q: Tensor, qdot: Tensor) -> Tensor:
        z = self.normalise_q(q)
        basis = torch.cat([torch.ones_like(z[:, :1]), z, z**2, z**3], -1)
        x = torch.cat([qdot, torch.ones_like(qdot[:, :1])], -1)
        return (basis.unsqueeze(-1) * x.unsqueeze(-2)).flatten(1)

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        return self._phi(q, qdot) @ self.weight

    def learn(self, q: Tensor, qdot: Tensor, u: Tensor) -> dict[str, float]:
        p = self._phi(q, qdot)
        loss = float(((p @ self.weight - u) ** 2).mean())
        self.gram += p.T @ p
        self.moment += p.T @ u
        # in place: the weight keeps the (row-major) layout it was created with, which is also the layout
        # load_state_dict restores; solve's own result is column-major, and a product with a matrix laid out
        # the other way round may round differently (another BLAS kernel), so a resumed run would differ
        self.weight.copy_(torch.linalg.solve(self.gram, self.moment))
        return {"loss": loss}

    def coverage(self, q: Tensor) -> Tensor:
        inside = ((self.normalise_q(q) >= 0) & (self.normalise_q(q) <= 1)).all(-1)
        return inside.to(q.dtype)

    def num_units(self) -> int:
        return self.weight.numel()


registry.register("network", PolyInverse)  # so that its checkpoints load (resume) like a shipped network's
