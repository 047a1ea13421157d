"""GDL: the nodes of the PDA map, self-organised from visited states (SPEC §3.1, §4.3).

Neural gas (Martinetz et al.; step size and neighbourhood range annealed) or growing neural gas
(Fritzke 1995; nodes inserted where the accumulated error is largest, removed when isolated). Both
run sample after sample; winner and runner-up of each sample are connected by competitive Hebbian
learning (``graph``). Prototypes are in region-normalised coordinates. All of it is torch, on the
prototypes' device.

Neural gas moves every node by ``ε exp(−rank/λ)`` towards each sample. Once λ is annealed so far that
``ε e^{−1/λ}`` cannot change any prototype at double precision (``winner_only``), only the winner
moves, and a batch runs as online k-means in a few vectorised rounds instead of one sample at a time
(``winner_take_all``: the numbers of the sample-by-sample loop, bit for bit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.models.base import squared_distances as _squared_distances
from sdsnet.models.pda.graph import connect_winners

GDL_KINDS = ("neural_gas", "gng")
COORD_BOUND = 21.0  # |x − w| per coordinate: states are clamped to [−10, 11] normalised units, so are prototypes


def annealing_pair(value: float | Sequence[float], key: str, low: float, high: float, low_open: bool = True) -> tuple:
    """Validate an (initial, final) annealing pair in ``(low, high]`` (or ``[low, high]``); a number is both."""
    try:
        values = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except TypeError:
        values = (float(value), float(value))  # type: ignore[arg-type]
    if len(values) != 2:
        raise ValueError(f"network.{key}={list(values)}: needs [initial, final]")
    for v in values:
        below = v <= low if low_open else v < low
        if not math.isfinite(v) or below or v > high:
            bracket = "(" if low_open else "["
            raise ValueError(f"network.{key}={list(values)}: each value must be in {bracket}{low}, {high}]")
    return values


def anneal(pair: tuple[float, float], frac: Tensor) -> Tensor:
    """Exponential annealing ``v_i (v_f / v_i)^frac`` (SPEC §4.3) at the fractions ``frac`` of the schedule."""
    return pair[0] * (pair[1] / pair[0]) ** frac


def _check_int(key: str, value: object, low: int = 1) -> int:
    if isinstance(value, bool) or int(value) != value or value < low:  # type: ignore[operator, call-overload]
        raise ValueError(f"network.{key}={value} must be an integer >= {low}")
    return int(value)  # type: ignore[call-overload]


@dataclass(frozen=True)
class NeuralGasSchedule:
    """Neural gas's annealed ``[initial, final]`` step size ``eps``, neighbourhood range ``lam`` and
    maximum edge age ``age`` (TRN), each annealed over ``steps`` samples; ``checked`` validates."""

    eps: tuple[float, float]
    lam: tuple[float, float]
    age: tuple[float, float]
    steps: int

    @classmethod
    def checked(
        cls, ng_eps: Sequence[float], ng_lambda: Sequence[float], edge_age: Sequence[float], anneal_steps: int
    ) -> NeuralGasSchedule:
        """From the keys ``network.ng_eps``, ``ng_lambda``, ``edge_age``, ``anneal_steps`` (``ValueError``)."""
        return cls(
            annealing_pair(ng_eps, "ng_eps", 0.0, 1.0),
            annealing_pair(ng_lambda, "ng_lambda", 0.0, float("inf")),
            annealing_pair(edge_age, "edge_age", 0.0, float("inf")),
            _check_int("anneal_steps", anneal_steps),
        )

    def at(self, done: Tensor | int, valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``ε``, ``λ`` and ``T`` ``(K,)`` of a batch after ``done`` samples (a long tensor or an int): the
        k-th sample where ``valid: (K,)`` holds is sample ``done + k`` of the schedule (the final values
        after ``steps``); the other samples get their neighbours' values and must be ignored."""
        t = (valid.long().cumsum(0) - 1).clamp(min=0) + done
        frac = (t.to(torch.float64) / self.steps).clamp(max=1.0)
        return anneal(self.eps, frac), anneal(self.lam, frac), anneal(self.age, frac)


@dataclass(frozen=True)
class GNGSettings:
    """Growing neural gas (SPEC §4.3 defaults): winner and neighbour step sizes ``eps_b``, ``eps_n``,
    maximum edge age ``age_max``, an insertion every ``insert_every`` samples, error reduction ``alpha``
    of the nodes an insertion splits and error ``decay`` per sample; ``checked`` validates."""

    eps_b: float = 0.2
    eps_n: float = 0.006
    age_max: int = 50
    insert_every: int = 100
    alpha: float = 0.5
    decay: float = 0.995

    @classmethod
    def checked(
        cls, eps_b: float, eps_n: float, age_max: int, insert_every: int, alpha: float, decay: float
    ) -> GNGSettings:
        """From the ``network.gng_*`` keys (``ValueError`` naming the key)."""
        checks = [
            ("gng_eps_b", eps_b, 0.0, 1.0, True),
            ("gng_eps_n", eps_n, 0.0, 1.0, False),
            ("gng_alpha", alpha, 0.0, 1.0, True),
            ("gng_decay", decay, 0.0, 1.0, True),
        ]
        for key, value, lo, hi, low_open in checks:
            v = float(value)
            if not math.isfinite(v) or (v <= lo if low_open else v < lo) or v > hi:
                raise ValueError(f"network.{key}={value} must be in {'(' if low_open else '['}{lo}, {hi}]")
        age_max, insert_every = _check_int("gng_age_max", age_max), _check_int("gng_insert_every", insert_every)
        return cls(float(eps_b), float(eps_n), age_max, insert_every, float(alpha), float(decay))


def squared_distances(x: Tensor, prototypes: Tensor) -> Tensor:
    """Squared distances of normalised ``x: (B, n)`` to every prototype ``(N, n)``: ``(B, N)`` (chunked)."""
    big_n, n = prototypes.shape
    chunk = max(1, 2_000_000 // max(1, big_n * n))
    if x.shape[0] <= chunk:
        return _squared_distances(x, prototypes)
    return torch.cat([_squared_distances(x[k : k + chunk], prototypes) for k in range(0, x.shape[0], chunk)])


def rank_weights(eps: Tensor, lam: Tensor, count: int) -> Tensor:
    """``ε_k exp(−r/λ_k)`` (the exponent floored at −700) for the ranks ``r = 0 … count−1``: ``(K, count)``."""
    ranks = torch.arange(count, dtype=eps.dtype, device=eps.device)
    return eps[:, None] * torch.exp(torch.clamp(ranks[None, :] * (-1.0 / lam[:, None]), min=-700.0))


def winner_only(prototypes: Tensor, x: Tensor, valid: Tensor, eps: Tensor, lam: Tensor) -> bool:
    """Whether no node but the winner can move in this batch (one host read).

    A node of rank ≥ 1 moves by at most ``g₁ = max_k ε_k e^{−1/λ_k}`` × ``COORD_BOUND`` per coordinate,
    which rounds away (``w + δ == w``) while ``|δ| < 2⁻⁵⁴ |w|``. With every coordinate of the prototypes
    and of the batch's samples positive and at least ``low``, every prototype stays at least ``low``
    during the batch (it moves to convex combinations), so ``g₁ · COORD_BOUND · 2⁵⁶ < low`` (a factor 4
    of margin) makes the other nodes' updates exact no-ops.
    """
    if prototypes.shape[0] < 2 or x.shape[0] == 0:
        return False
    g1 = torch.where(valid, eps * torch.exp(torch.clamp(-1.0 / lam, min=-700.0)), 0.0).max()
    low = torch.minimum(prototypes.min(), torch.where(valid[:, None], x, math.inf).min())
    return bool(g1 * (COORD_BOUND * 2.0**56) < low)


def neural_gas(w: Tensor, x: Tensor, valid: Tensor, eps: Tensor, lam: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Neural gas, in place on the prototypes ``w: (N, n)``, one sample of ``x: (K, n)`` after another.

    Sample k moves every node by ``ε_k exp(−rank/λ_k)`` towards it (``eps``, ``lam``: ``(K,)``; ranks
    by distance, ties by index); samples where ``valid`` is false move nothing. Returns, per sample,
    the squared distance to its winner just before its update, the winner and the runner-up
    (``(K,)`` each; for the edges, ``graph.connect_winners_batch``). Runs as ``winner_take_all`` when
    ``winner_only`` holds, else as a loop over the samples.
    """
    if winner_only(w, x, valid, eps, lam):
        return winner_take_all(w, x, valid, eps)
    big_n = w.shape[0]
    weights = (rank_weights(eps, lam, big_n) * valid[:, None].to(w.dtype)).unsqueeze(-1).unbind(0)
    h = torch.empty(big_n, 1, dtype=w.dtype, device=w.device)
    best, pairs = [], []
    for xk, gk in zip(x.unbind(0), weights):
        diff = xk - w
        d, order = torch.sort((diff * diff).sum(-1), stable=True)
        h.index_copy_(0, order, gk)  # node order[r] has rank r
        w.add_(h * diff)
        best.append(d[:1])
        pairs.append(order[:2])
    if not pairs:
        empty = torch.zeros(0, dtype=torch.long, device=w.device)
        return x.new_zeros(0), empty, empty
    s12 = torch.stack(pairs)
    return torch.cat(best), s12[:, 0], s12[:, 1]


def winner_take_all(w: Tensor, x: Tensor, valid: Tensor, eps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Online k-means, in place on ``w: (N, n)``: sample k in turn moves its winner by ``ε_k`` towards it.

    The result of the sample-by-sample loop, in vectorised rounds: guess every sample's winner from
    the prototypes at the start of the batch; replay each node's own updates in order (``_replay``:
    as many rounds as the busiest node has samples); recompute every sample's distances to the
    prototypes as they were just before it (``_distances_in_time``); repeat with the new winners
    until they stop changing. After a pass, the first sample whose winner was wrong is right (all
    before it are), so this ends, at the sequential result: each sample then sees exactly the
    prototypes the loop gives it. Returns what ``neural_gas`` does.
    """
    start = w.clone()
    step = torch.where(valid, eps, torch.zeros_like(eps))  # ignored samples move nothing (w + 0 = w)
    d = squared_distances(x, start)
    winner = d.argmin(-1)
    final = start
    for _ in range(x.shape[0] + 1):
        after, final = _replay(start, x, step, winner)
        d = _distances_in_time(x, start, after, winner)
        new = d.argmin(-1)
        if torch.equal(torch.where(valid, new, 0), torch.where(valid, winner, 0)):  # one host read a pass
            break
        winner = new
    w.copy_(final)
    best = d.gather(1, winner[:, None]).squeeze(1)
    runner_up = d.scatter(1, winner[:, None], math.inf).argmin(-1)
    return best, winner, runner_up


def _replay(start: Tensor, x: Tensor, step: Tensor, winner: Tensor) -> tuple[Tensor, Tensor]:
    """Each sample's winner just after that sample's update ``(K, n)``, and the final prototypes
    ``(N, n)``: node ``i`` takes its updates ``w ← w + ε_k (x_k − w)`` in the order of its samples."""
    count = x.shape[0]
    order = torch.argsort(winner, stable=True)  # samples grouped by winner, in time order within a group
    grouped = winner[order]
    index = torch.arange(count, device=x.device)
    first = torch.ones(count, dtype=torch.bool, device=x.device)
    first[1:] = grouped[1:] != grouped[:-1]
    position = index - torch.where(first, index, 0).cummax(0).values  # 0 for a node's first sample, 1, ...
    by_round = order[torch.argsort(position, stable=True)]
    cur = start.clone()
    after = torch.empty_like(x)
    offset = 0
    for size in torch.bincount(position).tolist():  # one host read; every node at most once a round
        ks = by_round[offset : offset + size]
        offset += size
        nodes = winner[ks]
        before = cur.index_select(0, nodes)
        moved = before + step[ks, None] * (x.index_select(0, ks) - before)
        cur.index_copy_(0, nodes, moved)
        after.index_copy_(0, ks, moved)
    return after, cur


def _distances_in_time(x: Tensor, start: Tensor, after: Tensor, winner: Tensor) -> Tensor:
    """``‖x_k − w_i‖²`` with ``w_i`` the prototype as it is just before sample k (``winner[k']`` moved to
    ``after[k']`` at every k' < k): ``(K, N)``, coordinates summed in order as in ``neural_gas``."""
    count, big_n = x.shape[0], start.shape[0]
    times = torch.arange(count, device=x.device)
    hit = torch.full((count, big_n), -1, dtype=torch.long, device=x.device)
    hit.scatter_(1, winner[:, None], times[:, None])
    last = hit.cummax(0).values  # the last sample up to k that moved node i (-1: none)
    last = torch.cat((torch.full_like(last[:1], -1), last[:-1]))  # ... before k
    moved = last >= 0
    last = last.clamp(min=0)
    n = x.shape[1]
    if n > 4:  # sum the coordinates the way neural_gas's (diff * diff).sum(-1) does
        state = torch.where(moved[..., None], after[last], start[None])
        return (x[:, None, :] - state).pow(2).sum(-1)
    out = torch.zeros(count, big_n, dtype=x.dtype, device=x.device)
    for j in range(n):  # one coordinate after another: the order of that sum for n <= 4
        w_j = torch.where(moved, after[:, j][last], start[:, j][None, :])
        out += (x[:, j, None] - w_j).square_()
    return out


def growing_neural_gas(
    w: Tensor,
    adj: Tensor,
    age: Tensor,
    err: Tensor,
    xs: Tensor,
    steps: int,
    max_units: int,
    settings: GNGSettings,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, int, Tensor]:
    """Growing neural gas (Fritzke 1995, SPEC §4.3), one sample of ``xs: (K, n)`` after another.

    ``w: (N, n)`` prototypes, ``adj: (N, N)`` bool, ``age: (N, N)`` long, ``err: (N,)`` accumulated
    errors, ``steps`` samples seen so far. The winner moves by ``eps_b``, its neighbours by ``eps_n``;
    edges older than ``age_max`` die and a node that loses its last edge is removed (while at least
    two remain); every ``insert_every`` samples a node is inserted between the node of largest error
    and its worst neighbour, up to ``max_units``; errors decay by ``decay`` per sample (``settings``).
    The graph changes size, so each sample reads its winners back to the host.

    Returns the new ``(w, adj, age, err)``, ``origin: (N',)`` (the index each node had before this
    call, ``-1`` for an inserted one), the new ``steps`` and the sum of the quantisation errors.
    """
    eps_b, eps_n, age_max, insert_every, alpha, decay = (
        settings.eps_b,
        settings.eps_n,
        settings.age_max,
        settings.insert_every,
        settings.alpha,
        settings.decay,
    )
    w, adj, age, err = w.clone(), adj.clone(), age.clone(), err.clone()
    origin = torch.arange(w.shape[0], device=w.device)
    qerr = torch.zeros((), dtype=w.dtype, device=w.device)
    for xk in xs.unbind(0):
        diff = xk - w
        d = (diff * diff).sum(-1)
        best, pair = torch.topk(d, 2, largest=False)
        s1, s2 = pair.tolist()
        qerr = qerr + best[0]
        nb = adj[s1].clone()
        err[s1] += d[s1]
        w[s1] += eps_b * diff[s1]
        w += (eps_n * diff) * nb[:, None]  # the neighbours (w + 0 elsewhere)
        if connect_winners(adj, age, s1, s2, age_max):  # some edge died: remove the nodes left isolated
            isolated = ~adj.any(dim=1)
            alone = int(isolated.sum())
            if alone and w.shape[0] - alone >= 2:
                keep = ~isolated
                w, err, origin = w[keep], err[keep], origin[keep]
                adj, age = adj[keep][:, keep], age[keep][:, keep]
        steps += 1
        if steps % insert_every == 0 and w.shape[0] < max_units:
            qn = int(err.argmax())
            if bool(adj[qn].any()):
                fn = int(torch.where(adj[qn], err, -math.inf).argmax())
                r = w.shape[0]
                w = torch.cat((w, 0.5 * (w[qn] + w[fn])[None]))
                adj, age = _grown(adj), _grown(age)
                adj[qn, fn] = adj[fn, qn] = False
                adj[qn, r] = adj[r, qn] = adj[fn, r] = adj[r, fn] = True
                err[qn] *= alpha
                err[fn] *= alpha
                err = torch.cat((err, err[qn : qn + 1]))
                origin = torch.cat((origin, origin.new_full((1,), -1)))
        err *= decay
    return w, adj, age, err, origin, steps, qerr


def _grown(t: Tensor) -> Tensor:
    """An ``(N, N)`` tensor with a zero row and column appended: ``(N + 1, N + 1)``."""
    big_n = t.shape[0]
    out = t.new_zeros(big_n + 1, big_n + 1)
    out[:big_n, :big_n] = t
    return out
