"""Read-out 1 of the PDA map: local affine inverses ``u = P_i q̇ + s_i`` per GDL node (for SDS).

Each node fits ``[P_i, s_i]`` by ridge-regularised least squares, either on the mean pairs of its
control connections and its own (``fit="connections"``, each pair weighted 1 or by its number
of samples) or on all its samples, from the node correlations (``fit="correlation"``);
``neighbour_weight > 0`` lets a node's GC neighbours' statistics join its fit.

How ``forward`` combines them (``readout``):

* ``"smooth"`` (``smooth``): an associative blend over the active node's geometrical
  neighbourhood, weighted by the GDL activities — continuous in ``q`` and affine in ``q̇``;
* ``"nearest"`` (``affine`` / ``blended``): the winner's inverse (``blend = 1``, piecewise affine,
  discontinuous across cell boundaries) or a softmax blend of the ``blend`` nearest nodes'.

``coverage`` says where the map has data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.models.pda import native
from sdsnet.models.pda.hebbian import Connections

FITS = ("connections", "correlation")
READOUTS = ("smooth", "nearest")


@dataclass(frozen=True)
class LocalFit:
    """How the local inverses are fitted: ``fit`` (``"connections"`` or ``"correlation"``),
    ``count_weighted`` (a connection's mean pair weighs its number of samples instead of 1),
    ``neighbour_weight`` (weight of the GC neighbours' statistics) and the relative ``ridge``."""

    fit: str = "connections"
    count_weighted: bool = False
    neighbour_weight: float = 0.0
    ridge: float = 1e-6

    @classmethod
    def checked(cls, fit: str, count_weighted: bool, neighbour_weight: float, ridge: float) -> LocalFit:
        """From the ``network.*`` keys of the same names (``ValueError`` naming the key)."""
        if not (math.isfinite(float(ridge)) and ridge >= 0):
            raise ValueError(f"network.ridge={ridge} must be >= 0")
        if not (math.isfinite(float(neighbour_weight)) and neighbour_weight >= 0):
            raise ValueError(f"network.neighbour_weight={neighbour_weight} must be >= 0")
        if not isinstance(count_weighted, bool):
            raise ValueError(f"network.count_weighted={count_weighted!r} must be true or false")
        if fit not in FITS:
            raise ValueError(f"network.fit={fit!r} is not known; allowed: {list(FITS)}")
        return cls(fit, count_weighted, float(neighbour_weight), float(ridge))


def local_inverses(
    edges: Connections, nodes: Connections, corr: Tensor, cross: Tensor, adjacency: Tensor, fit: LocalFit
) -> Tensor:
    """``Θ (N, m, d)``: the local inverses ``u = Θ_i z`` on the features ``z = [q̇, 1]`` (``d = n + 1``:
    ``Θ_i = [P_i, s_i]``) or ``z = [q̇, x, 1]`` (``d = 2n + 1``, when the node correlations hold the state:
    ``Θ_i = [P_i, G_i, s_i]``, ``u = P_i q̇ + G_i x + s_i``), fitted as ``fit`` says.

    ``edges`` / ``nodes``: the control connections and the nodes' own running means; ``corr (N, d, d)``
    and ``cross (N, d, m)`` the node correlations (``hebbian.associate_nodes``); ``adjacency (N, N)``
    the GCs (for ``fit.neighbour_weight``); the ridge is relative to the mean diagonal.
    """
    dtype = corr.dtype
    big_n, n = nodes.response.shape
    d = corr.shape[-1] if fit.fit == "correlation" else n + 1
    if fit.fit == "correlation":  # least squares over the node's samples, from its correlations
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
    scale = gram.diagonal(dim1=1, dim2=2).sum(-1) / d
    lam = fit.ridge * scale + 1e-12
    eye = torch.eye(d, dtype=dtype, device=corr.device)
    theta = torch.linalg.solve(gram + lam.view(big_n, 1, 1) * eye, rhs)  # (N, d, m)
    return theta.transpose(1, 2).contiguous()


def features(qdot: Tensor, x: Tensor, d: int) -> Tensor:
    """``z = [q̇, 1]`` or ``[q̇, x, 1]`` (``d = 2n + 1``) of ``qdot, x: (B, n)``: ``(B, d)``."""
    parts = (qdot,) if d == qdot.shape[-1] + 1 else (qdot, x.to(qdot.dtype))
    return torch.cat((*parts, torch.ones_like(qdot[:, :1])), dim=-1)


def affine(theta: Tensor, i: Tensor, z: Tensor) -> Tensor:
    """``u = Θ_i z`` of node ``i: (B,)`` for the features ``z: (B, d)``: ``(B, m)``."""
    return (theta[i] @ z.unsqueeze(-1)).squeeze(-1)


def blended(theta: Tensor, near: Tensor, d2: Tensor, width: float, z: Tensor) -> Tensor:
    """The local inverses of the nodes ``near: (B, k)`` at squared distances ``d2: (B, k)``, blended with
    weights ``softmax(−d²/σ²)`` (``σ = width``): ``(B, m)``."""
    weights = torch.softmax(-d2 / width**2, dim=-1)  # (B, k)
    local = (theta[near] @ z.unsqueeze(1).unsqueeze(-1)).squeeze(-1)  # (B, k, m)
    return (weights.unsqueeze(-1) * local).sum(1)


def smooth(theta: Tensor, d2: Tensor, adjacency: Tensor, width: float, z: Tensor) -> Tensor:
    """The associative read-out: ``u = Σ_j α_j(q) Θ_j z`` with ``Σ_j α_j = 1``: ``(B, m)``.

    ``d2: (B, N)`` squared distances of the (normalised) state to the prototypes, ``adjacency (N, N)``
    the GCs, ``width`` the σ of the GDL activities ``y_j = exp(−d_j²/2σ²)``. The weights are the
    activities of the active node's closed GC neighbourhood ``N̄(i) = {i} ∪ N(i)``, made continuous
    by gating with the first two nodes' *soft-winner* strengths ``g_r = y_(r) − y_(3)`` (rank ``r``
    of the distances; ``g_2 = 0`` where the runner-up and the third swap):

        α_j ∝ y_j Σ_{r=1,2} g_r [j ∈ N̄(i_r)]

    Where the winner and the runner-up swap both neighbourhoods are in, with the same gates, so
    ``α`` — and ``u`` — is continuous in ``q`` (and affine in ``q̇``): no chattering across cell
    boundaries. Activities are taken relative to the winner's (``exp(−(d² − d²_min)/2σ²)``), which
    cancels in the normalisation and cannot underflow far from the map.

    The same as ``apply(smooth_blend(theta, d2, adjacency, width), z)``: the blend depends on the state
    only, so a caller with several ``q̇`` for one state can reuse it.
    """
    return apply(smooth_blend(theta, d2, adjacency, width), z)


def smooth_blend(
    theta: Tensor, d2: Tensor, adjacency: Tensor, width: float, near: tuple[Tensor, Tensor] | None = None
) -> Tensor:
    """``Σ_j α_j(q) Θ_j``: ``(B, m, d)``, the blended local inverse of ``smooth`` (``d2`` is left as it was);
    ``near``: the values and indices of the ``min(3, N)`` smallest entries of each row of ``d2``, in order,
    if the caller has them (``(B, k)`` each, as ``_nearest_k`` gives them)."""
    big_n = d2.shape[-1]
    values, indices = _nearest_k(d2, min(3, big_n)) if near is None else near
    # y = exp(−(d² − d²_min)/2σ²), 1 at the winner; dividing by −2σ² is negating and dividing by 2σ²
    y = (d2 - values[:, :1]).div_(-(2.0 * width**2)).exp_()  # (B, N)
    return blend_activities(theta, y, indices, adjacency)


def blend_activities(theta: Tensor, y: Tensor, indices: Tensor, adjacency: Tensor) -> Tensor:
    """``smooth_blend`` from the activities ``y: (B, N)`` (1 at the winner; overwritten) and the indices of
    the ``min(3, N)`` nearest nodes ``(B, k)``: the gates, the weights ``α``, the blend ``(B, m, d)``."""
    big_n = y.shape[-1]
    y_near = y.gather(1, indices)  # (B, k)
    third = y_near[:, 2:3] if indices.shape[1] == 3 else torch.zeros_like(y_near[:, :1])
    gate = (y_near[:, :2] - third).clamp_min(0.0)  # (B, 2): soft winner and runner-up
    gate[:, 0] += 1e-12  # a three-way tie (y_(1) = y_(3)) keeps the winner's neighbourhood in
    top = indices[:, :2]
    if native.weights_available(y, top):  # the same numbers in one pass
        alpha = native.smooth_weights(y, gate, top, adjacency)
    else:
        # Σ_r g_r [j ∈ N(i_r)], then the nodes themselves (a 0/1 times g is exact, so the sum is the one of
        # the (B, 2, N) product summed over its middle dimension)
        adj = adjacency.to(y.dtype)
        member = adj[top[:, 0]].mul_(gate[:, :1])
        member.addcmul_(adj[top[:, 1]], gate[:, 1:2])
        member.scatter_add_(1, top, gate)  # (B, N)
        alpha = y.mul_(member)
    alpha = alpha.div_(alpha.sum(-1, keepdim=True))  # > 0: the winner is in its own neighbourhood
    m, d = theta.shape[1], theta.shape[2]
    return (alpha @ theta.reshape(big_n, m * d)).reshape(-1, m, d)


def apply(blend: Tensor, z: Tensor) -> Tensor:
    """``u = Θ z`` for per-row local inverses ``blend: (B, m, d)`` and features ``z: (B, d)``: ``(B, m)``."""
    return (blend @ z.unsqueeze(-1)).squeeze(-1)


def _nearest_k(d2: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` smallest entries of each row of ``d2: (B, N)`` and their indices, in order: ``(B, k)`` each
    (``topk``; eagerly, for a few ``k``, as many ``argmin`` passes, ties by index, ~3× faster)."""
    if k > 3 or torch.compiler.is_compiling() or d2.requires_grad:
        near = d2.topk(k, dim=-1, largest=False)
        return near.values, near.indices
    work = d2.clone() if k > 1 else d2
    picked = []
    for r in range(k):
        i = work.argmin(-1, keepdim=True)
        picked.append(i)
        if r + 1 < k:
            work.scatter_(1, i, math.inf)
    indices = torch.cat(picked, dim=1)
    return d2.gather(1, indices), indices


def coverage(best_d2: Tensor, count: Tensor, width: float) -> Tensor:
    """``exp(−d²/σ²)`` of the squared distance ``best_d2: (B,)`` to the winner, 0 where the winner's
    sample ``count: (B,)`` is 0."""
    return torch.exp(-best_d2 / width**2) * (count > 0).to(best_d2.dtype)
