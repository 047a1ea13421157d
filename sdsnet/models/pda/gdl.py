"""GDL: the nodes of the PDA map, self-organised from visited states (SPEC §3.1, §4.3).

Neural gas (Martinetz et al.; step size and neighbourhood range annealed) or growing neural gas
(Fritzke 1995; nodes inserted where the accumulated error is largest, removed when isolated). Both
run sample after sample and connect winner and runner-up by competitive Hebbian learning
(``graph.connect_winners``). Prototypes are in region-normalised coordinates ``[0, 1]ⁿ``.

The per-sample loops run in NumPy on the CPU: they are dispatch-bound (about 15 tiny operations
per sample on ``N`` rows), and NumPy's per-operation cost is several times below torch's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sdsnet.models.pda.graph import connect_winners

GDL_KINDS = ("neural_gas", "gng")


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

    def at(self, done: int, count: int) -> tuple[list[float], list[float], list[float]]:
        """``ε``, ``λ`` and ``T`` of the next ``count`` samples after ``done`` (the final values after ``steps``)."""
        t = done + torch.arange(count, dtype=torch.float64)
        frac = (t / self.steps).clamp(max=1.0)
        return anneal(self.eps, frac).tolist(), anneal(self.lam, frac).tolist(), anneal(self.age, frac).tolist()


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
    parts = [((x[k : k + chunk, None, :] - prototypes) ** 2).sum(-1) for k in range(0, x.shape[0], chunk)]
    return torch.cat(parts) if parts else x.new_zeros(0, big_n)


def neural_gas(
    w: np.ndarray,
    adj: np.ndarray,
    age: np.ndarray,
    xs: np.ndarray,
    eps: Sequence[float],
    lam: Sequence[float],
    t_max: Sequence[float],
) -> float:
    """Neural gas with competitive Hebbian edges (TRN), in place, one sample of ``xs: (K, n)`` after another.

    ``w: (N, n)`` prototypes, ``adj: (N, N)`` bool, ``age: (N, N)`` int; sample k moves every node by
    ``ε_k exp(−rank/λ_k)`` towards it and connects winner and runner-up (edges older than ``T_k`` die).
    Returns the mean squared distance of each sample to its winner just before its update.
    """
    ranks = np.arange(w.shape[0], dtype=w.dtype)
    qerr = 0.0
    with np.errstate(under="ignore"):
        for k in range(xs.shape[0]):
            diff = xs[k] - w
            d = np.einsum("ij,ij->i", diff, diff)
            order = np.argsort(d, kind="stable")
            qerr += float(d[order[0]])
            h = np.empty_like(ranks)
            h[order] = eps[k] * np.exp(np.maximum(ranks * (-1.0 / lam[k]), -700.0))
            w += h[:, None] * diff
            connect_winners(adj, age, int(order[0]), int(order[1]), t_max[k])
    return qerr / xs.shape[0]


def growing_neural_gas(
    w: np.ndarray,
    adj: np.ndarray,
    age: np.ndarray,
    err: np.ndarray,
    xs: np.ndarray,
    steps: int,
    max_units: int,
    settings: GNGSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Growing neural gas (Fritzke 1995, SPEC §4.3), one sample of ``xs: (K, n)`` after another.

    ``w: (N, n)`` prototypes, ``adj: (N, N)`` bool, ``age: (N, N)`` int, ``err: (N,)`` accumulated
    errors, ``steps`` samples seen so far. The winner moves by ``eps_b``, its neighbours by ``eps_n``;
    edges older than ``age_max`` die and a node that loses its last edge is removed (while at least
    two remain); every ``insert_every`` samples a node is inserted between the node of largest error
    and its worst neighbour, up to ``max_units``; errors decay by ``decay`` per sample (``settings``).

    Returns the new ``(w, adj, age, err)``, ``origin: (N',)`` (the index each node had before this
    call, ``-1`` for an inserted one), the new ``steps`` and the mean quantisation error.
    """
    eps_b, eps_n, age_max, insert_every, alpha, decay = (
        settings.eps_b,
        settings.eps_n,
        settings.age_max,
        settings.insert_every,
        settings.alpha,
        settings.decay,
    )
    origin = np.arange(w.shape[0])
    qerr = 0.0
    for k in range(xs.shape[0]):
        diff = xs[k] - w
        d = np.einsum("ij,ij->i", diff, diff)
        s1, s2 = (int(v) for v in np.argpartition(d, 1)[:2])
        if d[s2] < d[s1]:
            s1, s2 = s2, s1
        qerr += float(d[s1])
        nb = adj[s1].copy()
        err[s1] += d[s1]
        w[s1] += eps_b * diff[s1]
        w[nb] += eps_n * diff[nb]
        if connect_winners(adj, age, s1, s2, age_max):  # some edge died: remove the nodes left isolated
            isolated = ~adj.any(axis=1)
            if isolated.any() and w.shape[0] - int(isolated.sum()) >= 2:
                keep = ~isolated
                w, err, origin = w[keep], err[keep], origin[keep]
                adj, age = adj[keep][:, keep], age[keep][:, keep]
        steps += 1
        if steps % insert_every == 0 and w.shape[0] < max_units:
            qn = int(np.argmax(err))
            if adj[qn].any():
                fn = int(np.argmax(np.where(adj[qn], err, -np.inf)))
                r = w.shape[0]
                w = np.concatenate((w, 0.5 * (w[qn] + w[fn])[None]))
                adj = np.pad(adj, ((0, 1), (0, 1)))
                age = np.pad(age, ((0, 1), (0, 1)))
                adj[qn, fn] = adj[fn, qn] = False
                adj[qn, r] = adj[r, qn] = adj[fn, r] = adj[r, fn] = True
                err[qn] *= alpha
                err[fn] *= alpha
                err = np.concatenate((err, err[qn : qn + 1]))
                origin = np.concatenate((origin, [-1]))
        err *= decay
    return w, adj, age, err, origin, steps, qerr / xs.shape[0]
