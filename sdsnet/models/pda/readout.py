"""Read-out 1 of the PDA map: a local affine inverse ``u = P_i q̇ + s_i`` per GDL node (for SDS).

Each node fits ``[P_i, s_i]`` by ridge-regularised least squares, either on the mean pairs of its
control connections and its own (``readout="connections"``, each pair weighted 1 or by its number
of samples) or on all its samples, from the node correlations (``readout="correlation"``);
``neighbour_weight > 0`` lets a node's GC neighbours' statistics join its fit. ``forward`` uses the
winner's inverse or blends the ``blend`` nearest ones; ``coverage`` says where the map has data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.models.pda.hebbian import Connections

READOUTS = ("connections", "correlation")


@dataclass(frozen=True)
class LocalFit:
    """How the local inverses are fitted: ``readout`` (``"connections"`` or ``"correlation"``),
    ``count_weighted`` (a connection's mean pair weighs its number of samples instead of 1),
    ``neighbour_weight`` (weight of the GC neighbours' statistics) and the relative ``ridge``."""

    readout: str = "connections"
    count_weighted: bool = False
    neighbour_weight: float = 0.0
    ridge: float = 1e-6

    @classmethod
    def checked(cls, readout: str, count_weighted: bool, neighbour_weight: float, ridge: float) -> LocalFit:
        """From the ``network.*`` keys of the same names (``ValueError`` naming the key)."""
        if not (math.isfinite(float(ridge)) and ridge >= 0):
            raise ValueError(f"network.ridge={ridge} must be >= 0")
        if not (math.isfinite(float(neighbour_weight)) and neighbour_weight >= 0):
            raise ValueError(f"network.neighbour_weight={neighbour_weight} must be >= 0")
        if not isinstance(count_weighted, bool):
            raise ValueError(f"network.count_weighted={count_weighted!r} must be true or false")
        if readout not in READOUTS:
            raise ValueError(f"network.readout={readout!r} is not known; allowed: {list(READOUTS)}")
        return cls(readout, count_weighted, float(neighbour_weight), float(ridge))


def local_inverses(
    edges: Connections, nodes: Connections, corr: Tensor, cross: Tensor, adjacency: Tensor, fit: LocalFit
) -> tuple[Tensor, Tensor]:
    """``P (N, m, n)`` and ``s (N, m)`` of the local inverses ``u = P_i q̇ + s_i``, fitted as ``fit`` says.

    ``edges`` / ``nodes``: the control connections and the nodes' own running means; ``corr (N, n+1,
    n+1)`` and ``cross (N, n+1, m)`` the node correlations (``hebbian.associate_nodes``);
    ``adjacency (N, N)`` the GCs (for ``fit.neighbour_weight``); the ridge is relative to the mean diagonal.
    """
    dtype = corr.dtype
    big_n, n = nodes.response.shape
    if fit.readout == "correlation":  # least squares over the node's samples, from its correlations
        count = nodes.count.to(dtype).view(big_n, 1, 1)
        gram, rhs = corr * count, cross * count
    else:  # from the control connections' mean pairs (and the node's own)
        xi = torch.cat((edges.response, nodes.response.unsqueeze(1)), dim=1)  # (N, N+1, n)
        act = torch.cat((edges.action, nodes.action.unsqueeze(1)), dim=1)  # (N, N+1, m)
        counts = torch.cat((edges.count, nodes.count.unsqueeze(1)), dim=1).to(dtype)
        # each connection's mean pair weighs 1, or its number of samples
        weight = counts if fit.count_weighted else (counts > 0).to(dtype)
        phi = torch.cat((xi, torch.ones_like(xi[..., :1])), dim=-1)  # (N, N+1, n+1)
        gram = phi.transpose(1, 2) @ (phi * weight.unsqueeze(-1))
        rhs = phi.transpose(1, 2) @ (act * weight.unsqueeze(-1))
    if fit.neighbour_weight > 0:  # neighbour training: the node's GC neighbours' connections join its fit
        adj = adjacency.to(dtype)
        gram = gram + fit.neighbour_weight * (adj @ gram.reshape(big_n, -1)).reshape(gram.shape)
        rhs = rhs + fit.neighbour_weight * (adj @ rhs.reshape(big_n, -1)).reshape(rhs.shape)
    scale = gram.diagonal(dim1=1, dim2=2).sum(-1) / (n + 1)
    lam = fit.ridge * scale + 1e-12
    eye = torch.eye(n + 1, dtype=dtype, device=corr.device)
    theta = torch.linalg.solve(gram + lam.view(big_n, 1, 1) * eye, rhs)  # (N, n+1, m)
    return theta[:, :n, :].transpose(1, 2).contiguous(), theta[:, n, :].contiguous()


def affine(p_mat: Tensor, s: Tensor, i: Tensor, qdot: Tensor) -> Tensor:
    """``u = P_i q̇ + s_i`` of node ``i: (B,)`` for ``qdot: (B, n)``: ``(B, m)``."""
    return (p_mat[i] @ qdot.unsqueeze(-1)).squeeze(-1) + s[i]


def blended(p_mat: Tensor, s: Tensor, near: Tensor, d2: Tensor, width: float, qdot: Tensor) -> Tensor:
    """The local inverses of the nodes ``near: (B, k)`` at squared distances ``d2: (B, k)``, blended with
    weights ``softmax(−d²/σ²)`` (``σ = width``): ``(B, m)``."""
    weights = torch.softmax(-d2 / width**2, dim=-1)  # (B, k)
    local = (p_mat[near] @ qdot.unsqueeze(1).unsqueeze(-1)).squeeze(-1) + s[near]
    return (weights.unsqueeze(-1) * local).sum(1)


def coverage(best_d2: Tensor, count: Tensor, width: float) -> Tensor:
    """``exp(−d²/σ²)`` of the squared distance ``best_d2: (B,)`` to the winner, 0 where the winner's
    sample ``count: (B,)`` is 0."""
    return torch.exp(-best_d2 / width**2) * (count > 0).to(best_d2.dtype)
