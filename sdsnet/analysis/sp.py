"""The perturbation factor ``D(q) = A_true(q) ∂p/∂q̇`` and sign-properness (SPEC §0.3)."""

from __future__ import annotations

import torch
from torch import Tensor

from sdsnet.models.base import InverseModel
from sdsnet.plants.base import ControlAffinePlant


def inverse_jacobian(model: InverseModel, q: Tensor, qdot: Tensor) -> Tensor:
    """``P = ∂p/∂q̇`` of ``model`` at ``(q, qdot)`` by autograd: ``(B, m, n)``.

    Rows of a batched model are independent, so one backward pass per output gives the whole
    batch. A model whose output does not depend on ``q̇`` through autograd (e.g. a table look-up)
    falls back to central differences.
    """
    q = q.detach()
    with torch.enable_grad():
        x = qdot.detach().clone().requires_grad_(True)
        out = model(q, x)
        if out.requires_grad:
            rows = []
            for i in range(out.shape[-1]):
                (g,) = torch.autograd.grad(out[:, i].sum(), x, retain_graph=i + 1 < out.shape[-1], allow_unused=True)
                rows.append(torch.zeros_like(x) if g is None else g)
            return torch.stack(rows, dim=1).detach()
    h = 1e-6 * torch.clamp(qdot.abs().max(), min=1.0)
    cols = []
    with torch.no_grad():
        for j in range(qdot.shape[-1]):
            e = torch.zeros_like(qdot)
            e[:, j] = h
            cols.append((model(q, qdot + e) - model(q, qdot - e)) / (2 * h))
    return torch.stack(cols, dim=-1)


def perturbation_factor(model: InverseModel, plant: ControlAffinePlant, q: Tensor, qdot: Tensor) -> Tensor:
    """``D(q) = A_true(q) P(q)``: ``(B, n, n)``; ``D = I`` for an exact (or additively wrong) model."""
    a = plant.A(q).expand(q.shape[0], -1, -1)
    return a @ inverse_jacobian(model, q, qdot)


def sp_eigenvalues(d: Tensor, metric: Tensor | None = None) -> Tensor:
    """Eigenvalues of the symmetrised perturbation ``D + Dᵀ`` (``(B, n)``, ascending).

    With an SPD ``metric`` ``M: (B, n, n)`` the weighted matrix ``M D + (M D)ᵀ`` is used instead
    (the model-inertia metric for mechanical plants, SPEC §2.3).
    """
    md = d if metric is None else metric @ d
    return torch.linalg.eigvalsh(md + md.transpose(-1, -2))


def sp_lambda_min(model: InverseModel, plant: ControlAffinePlant, q: Tensor, qdot: Tensor) -> Tensor:
    """``λ_min(D + Dᵀ)`` at each sample: ``(B,)``. Sign-proper where it is > 0."""
    return sp_eigenvalues(perturbation_factor(model, plant, q, qdot))[:, 0]
