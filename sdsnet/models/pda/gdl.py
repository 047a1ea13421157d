"""GDL: the nodes of the PDA map, self-organised from visited states (SPEC §3.1, §4.3).

Neural gas (Martinetz et al.; step size and neighbourhood range annealed) or growing neural gas
(Fritzke 1995; nodes inserted where the accumulated error is largest, removed when isolated). Both
run sample after sample; winner and runner-up of each sample are connected by competitive Hebbian
learning (``graph``). Prototypes are in region-normalised coordinates. All of it is torch, on the
prototypes' device.

Neural gas moves every node by ``ε exp(−rank/λ)`` towards each sample. Once λ is annealed so far that
``ε e^{−1/λ}`` cannot change any prototype at double precision (``rank_one_bound``), only the winner
moves, and a batch runs as online k-means in a few vectorised rounds instead of one sample at a time
(``winner_take_all``: the numbers of the sample-by-sample loop, bit for bit). On the CPU the loop runs
in C (``native``, the same numbers; the torch loop elsewhere).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sdsnet.models.base import squared_distances as _squared_distances
from sdsnet.models.pda import native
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
    """Squared distances of normalised ``x: (B, n)`` to every prototype ``(N, n)``: ``(B, N)`` (chunked
    to bound memory; under ``torch.export`` in one piece, so the exported program takes any batch)."""
    big_n, n = prototypes.shape
    chunk = max(1, 2_000_000 // max(1, big_n * n))
    if torch.compiler.is_exporting() or x.shape[0] <= chunk:
        return _squared_distances(x, prototypes)
    return torch.cat([_squared_distances(x[k : k + chunk], prototypes) for k in range(0, x.shape[0], chunk)])


def rank_weights(eps: Tensor, lam: Tensor, count: int, valid: Tensor | None = None) -> Tensor:
    """``ε_k exp(−r/λ_k)`` (the exponent floored at −700) for the ranks ``r = 0 … count−1``: ``(K, count)``;
    0 for the samples where ``valid: (K,)`` is false (the weights times ``valid``: the same numbers)."""
    ranks = torch.arange(count, dtype=eps.dtype, device=eps.device)
    if valid is not None:  # exp(·) ε v = (ε exp(·)) v: a product of two factors, one of them 0 or 1
        eps = eps * valid.to(eps.dtype)
    out = torch.mul(ranks[None, :], (-1.0 / lam)[:, None])
    return out.clamp_(min=-700.0).exp_().mul_(eps[:, None])


def rank_one_bound(x: Tensor, valid: Tensor, eps: Tensor, lam: Tensor) -> Tensor:
    """``g₁ · COORD_BOUND · 2⁵⁶`` with ``g₁ = max_k ε_k e^{−1/λ_k}`` over the samples of ``valid``: a
    prototype coordinate above this in magnitude is left exactly as it is by any rank ≥ 1 update.

    Such an update moves a coordinate by ``|δ| ≤ g₁ · COORD_BOUND``, which rounds away (``w + δ == w``)
    while ``|δ| < 2⁻⁵⁴ |w|``; the bound keeps a factor 4 of margin. 0-dim tensor."""
    zero = torch.zeros((), dtype=eps.dtype, device=eps.device)
    g1 = torch.where(valid, eps * torch.exp(torch.clamp(-1.0 / lam, min=-700.0)), zero)
    return g1.max() * (COORD_BOUND * 2.0**56) if x.shape[0] else zero


def winner_only(prototypes: Tensor, x: Tensor, valid: Tensor, eps: Tensor, lam: Tensor) -> bool:
    """Whether only the winners can move in this batch, as far as the prototypes at its start tell
    (one host read): every coordinate above ``rank_one_bound``. ``neural_gas`` checks again, after the
    batch, the values the winners took on the way."""
    if prototypes.shape[0] < 2 or x.shape[0] == 0:
        return False
    return bool(rank_one_bound(x, valid, eps, lam) < prototypes.abs().min())


def neural_gas(w: Tensor, x: Tensor, valid: Tensor, eps: Tensor, lam: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Neural gas, in place on the prototypes ``w: (N, n)``, one sample of ``x: (K, n)`` after another.

    Sample k moves every node by ``ε_k exp(−rank/λ_k)`` towards it (``eps``, ``lam``: ``(K,)``; ranks
    by distance, ties by index); samples where ``valid`` is false move nothing. Returns, per sample,
    the squared distance to its winner just before its update, the winner and the runner-up
    (``(K,)`` each; for the edges, ``graph.connect_winners_batch``).

    Runs as ``winner_take_all`` when only the winners can move: every coordinate any prototype holds
    during the batch is above ``rank_one_bound`` (the start values, and the winners' values after
    their updates — with only winners moving there are no others; checked before and after, one host
    read each, and the loop runs instead if the second check fails). Else a loop over the samples.
    """
    if winner_only(w, x, valid, eps, lam):
        start = w.clone()
        best, winner, runner_up, after = winner_take_all(w, x, valid, eps)
        big = torch.full((), math.inf, dtype=w.dtype, device=w.device)
        if bool(rank_one_bound(x, valid, eps, lam) < torch.where(valid[:, None], after.abs(), big).min()):
            return best, winner, runner_up
        w.copy_(start)
    big_n = w.shape[0]
    weights = rank_weights(eps, lam, big_n, valid).to(w.dtype)
    if x.shape[0] and native.available(w, x):  # the same loop in C (bit for bit, 10-30× faster)
        return native.neural_gas(w, x, weights)
    weights = weights.unsqueeze(-1).unbind(0)
    h = torch.empty(big_n, 1, dtype=w.dtype, device=w.device)
    best, ranked = [], []
    for xk, gk in zip(x.unbind(0), weights):
        diff = xk - w
        d, order = torch.sort(torch.linalg.vecdot(diff, diff), stable=True)  # = (diff * diff).sum(-1)
        h.index_copy_(0, order, gk)  # node order[r] has rank r
        w.add_(h * diff)
        best.append(d)
        ranked.append(order)
    if not ranked:
        empty = torch.zeros(0, dtype=torch.long, device=w.device)
        return x.new_zeros(0), empty, empty
    ranked = torch.stack(ranked)
    return torch.stack(best)[:, 0], ranked[:, 0], ranked[:, 1]


def winner_take_all(w: Tensor, x: Tensor, valid: Tensor, eps: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Online k-means, in place on ``w: (N, n)``: sample k in turn moves its winner by ``ε_k`` towards it.

    The result of the sample-by-sample loop, in vectorised passes: guess every sample's winner from
    the prototypes at the start of the batch; replay each node's own updates in order (``_replay``:
    as many rounds as the busiest node has samples); recompute every sample's winner from the
    prototypes as they were just before it; repeat until the winners stop changing. After a pass,
    the first sample whose winner was wrong is right (all before it are), so this ends, at the
    sequential result: each sample then sees exactly the prototypes the loop gives it.

    A sample's winner and runner-up are its two nearest nodes at the start of the batch for sure when
    every other node, even moved towards it by the farthest that node gets in the batch, stays
    farther than both: then only those two distances are computed exactly; for the other samples,
    all of them. Returns what ``neural_gas`` does, and each sample's winner just after its update ``(K, n)``.
    """
    start = w.clone()
    count, big_n = x.shape[0], w.shape[0]
    step = torch.where(valid, eps, torch.zeros_like(eps)).unsqueeze(-1)  # ignored samples move nothing
    d0 = squared_distances(x, start)
    root0 = d0.sqrt()
    pair = _nearest(d0, 2)  # (K, 2): the two nearest nodes at the start, ties by index
    winner = pair[:, 0]
    rows = torch.arange(count, device=x.device)
    nodes = torch.arange(big_n, device=x.device)
    for _ in range(count + 1):
        after, final, keys, order = _replay(start, x, step, winner)
        moved = (after - start[winner]).pow(2).sum(-1).sqrt()
        reach = torch.zeros(big_n, dtype=x.dtype, device=x.device).scatter_reduce(0, winner, moved, "amax")
        d_pair = _distances_at(x, start, after, keys, order, pair, rows)
        # every other node stays farther than both of the pair: they are winner and runner-up
        others = (root0 - reach).scatter(1, pair, math.inf).amin(-1)
        sure = others > d_pair.amax(-1).sqrt() * (1.0 + 1e-9)
        second = (d_pair[:, 1] < d_pair[:, 0]) | ((d_pair[:, 1] == d_pair[:, 0]) & (pair[:, 1] < pair[:, 0]))
        new = torch.where(second, pair[:, 1], pair[:, 0])
        unsure = (~sure & valid).nonzero().squeeze(-1)  # one host read a pass (its size)
        if unsure.numel():
            d_all = _distances_at(x[unsure], start, after, keys, order, nodes.expand(unsure.numel(), -1), unsure)
            new = new.index_copy(0, unsure, d_all.argmin(-1))
        if torch.equal(torch.where(valid, new, 0), torch.where(valid, winner, 0)):  # one host read a pass
            break
        winner = new
    w.copy_(final)
    best = torch.where(second, d_pair[:, 1], d_pair[:, 0])
    runner_up = torch.where(second, pair[:, 0], pair[:, 1])
    if unsure.numel():
        best = best.index_copy(0, unsure, d_all.gather(1, winner[unsure, None]).squeeze(1))
        rest = d_all.scatter(1, winner[unsure, None], math.inf)
        runner_up = runner_up.index_copy(0, unsure, rest.argmin(-1))
    return best, winner, runner_up, after


def _nearest(d: Tensor, k: int) -> Tensor:
    """The ``k`` smallest entries' indices of each row of ``d``, in order, ties by index: ``(K, k)``."""
    out = []
    for _ in range(k):
        i = d.argmin(-1, keepdim=True)
        out.append(i)
        d = d.scatter(1, i, math.inf)
    return torch.cat(out, dim=1)


def _replay(start: Tensor, x: Tensor, step: Tensor, winner: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Node ``i`` takes its updates ``w ← w + ε_k (x_k − w)`` in the order of its samples. Returns each
    sample's winner just after that sample's update ``(K, n)``, the final prototypes ``(N, n)``, and
    ``keys = winner·K + k`` sorted, with the sample ``k`` of each ``(K,)`` (to look up a node's state)."""
    count = x.shape[0]
    order = torch.argsort(winner, stable=True)  # samples grouped by winner, in time order within a group
    grouped = winner[order]
    index = torch.arange(count, device=x.device)
    first = torch.ones(count, dtype=torch.bool, device=x.device)
    first[1:] = grouped[1:] != grouped[:-1]
    position = index - torch.where(first, index, 0).cummax(0).values  # 0 for a node's first sample, 1, ...
    by_round = order[torch.argsort(position, stable=True)]
    sizes = torch.bincount(position).tolist()  # one host read; every node at most once a round
    cur = start.clone()
    moved_all = []
    for nodes, xs, steps in zip(*(t[by_round].split(sizes) for t in (winner, x, step))):
        before = cur.index_select(0, nodes)
        moved = before + steps * (xs - before)
        cur.index_copy_(0, nodes, moved)
        moved_all.append(moved)
    after = torch.empty_like(x).index_copy_(0, by_round, torch.cat(moved_all))
    return after, cur, grouped * count + order, order


def _distances_at(
    x: Tensor, start: Tensor, after: Tensor, keys: Tensor, order: Tensor, nodes: Tensor, times: Tensor
) -> Tensor:
    """``‖x_r − w_c‖²`` for the samples ``x: (R, n)`` at ``times: (R,)`` and the nodes ``nodes: (R, C)``,
    each node as it was just before that sample (``_replay``'s ``after``, ``keys``, ``order``): ``(R, C)``,
    the coordinates summed as in ``neural_gas``."""
    count = after.shape[0]
    query = nodes * count + times[:, None]
    pos = torch.searchsorted(keys, query) - 1  # the node's last sample before this one (if it is that node's)
    safe = pos.clamp(min=0)
    hit = (pos >= 0) & (keys[safe] // count == nodes)
    state = torch.where(hit[..., None], after[order[safe]], start[nodes])  # (R, C, n)
    n = x.shape[1]
    if n > 4:
        return (x[:, None, :] - state).pow(2).sum(-1)
    out = (x[:, None, 0] - state[..., 0]).square_()
    for j in range(1, n):  # one coordinate after another: the order of that sum for n <= 4
        out += (x[:, None, j] - state[..., j]).square_()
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
