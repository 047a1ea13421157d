"""The PDA (Position-and-Direction-to-Action) map: a learnt graph over the state space (SPEC §3).

Four layers (SPEC §3.1):

* **GDL** — ``N`` nodes with prototypes ``w_i`` over ``q`` (stored in region-normalised coordinates
  ``[0, 1]ⁿ``), self-organised from visited states by neural gas or growing neural gas (SPEC §4.3);
* **GCs** — the geometrical connections, learnt by competitive Hebbian learning (winner and
  runner-up are connected, the winner's edges age, old edges die): the symmetric ``adjacency``;
* **INL** — one interneuron per directed edge ``i→j``: the diffusion current ``g_ij [a_i − a_j]₊``
  under a diffusion field ``a``, or during learning the projection of a response onto ``w_j − w_i``;
* **CL** — the control connections ``W_ij ∈ Rᵐ`` (running means of the actions whose responses went
  along ``i→j``, with the responses ``Ξ_ij`` beside them).

Two read-outs: ``forward(q, q̇)`` is a local affine inverse ``u = P_i q̇ + s_i`` (for SDS);
``diffusion_field`` + ``plan_action`` is the planner of SPEC §3.4–§3.5.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from sdsnet.models.base import LearnedInverse

GDL_KINDS = ("neural_gas", "gng")
FIELD_METHODS = ("solve", "jacobi")
PLAN_MODES = ("action", "velocity")

# per-node buffers and how many leading dimensions index nodes (resized when a GNG grows or shrinks)
NODE_BUFFERS = {
    "prototypes": 1,
    "adjacency": 2,
    "edge_age": 2,
    "error": 1,
    "cc_action": 2,
    "cc_response": 2,
    "cc_count": 2,
    "node_action": 1,
    "node_response": 1,
    "node_count": 1,
    "node_corr": 1,
    "node_cross": 1,
}
READOUTS = ("connections", "correlation")


def _pair(value: float | Sequence[float], key: str, low: float, high: float, low_open: bool = True) -> tuple:
    """Validate an (initial, final) annealing pair in ``(low, high]`` (or ``[low, high]``)."""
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


def _schedule(pair: tuple[float, float], frac: Tensor) -> Tensor:
    """Exponential annealing ``v_i (v_f / v_i)^frac`` (SPEC §4.3)."""
    return pair[0] * (pair[1] / pair[0]) ** frac


class PDAMap(LearnedInverse):
    """PDA map over an ``n``-dimensional state with ``m`` controls (SPEC §3).

    Hyper-parameters (all validated, ``ValueError`` naming ``network.<key>``):

    * ``units``: number of GDL nodes (neural gas), or the most a GNG grows to (default 150);
    * ``gdl``: ``"neural_gas"`` (Martinetz et al.; ``ng_eps``, ``ng_lambda`` annealed over
      ``anneal_steps`` samples) or ``"gng"`` (Fritzke; ``gng_*``, SPEC §4.3 defaults);
    * ``edge_age``: ``[T_i, T_f]``, the annealed maximum age of a neural-gas edge (TRN);
      a GNG uses ``gng_age_max``;
    * ``kappa``: rescale each associated action by ``κ = ⟨q̇, (w_j − w_i)/edge_time⟩/‖q̇‖²`` so that
      ``W_ij`` is the action that moves the plant along the whole edge in ``edge_time`` seconds
      (SPEC §3.6; consistent only for drift-free plants, where the response is linear in ``u``);
    * ``ridge``: relative ridge of the local affine fits; ``blend``: number of nearest nodes
      whose affine read-outs are blended (1: the winner only); ``coverage_width``: σ of
      ``coverage`` in normalised units (default: the cell size ``N^(−1/n)``).

    Tensors (buffers, in the state dict): ``prototypes (N, n)`` normalised ``w_i``,
    ``adjacency (N, N)`` bool, ``edge_age (N, N)``, ``error (N,)`` (GNG), ``cc_action (N, N, m)``
    ``= W_ij``, ``cc_response (N, N, n) = Ξ_ij``, ``cc_count (N, N) = n_ij``, the node's own running
    means ``node_action (N, m)``, ``node_response (N, n)``, ``node_count (N,)``, and ``gdl_steps``.
    Directions (edges, responses, κ) are measured in ``q`` units; node competition uses the
    normalised coordinates.
    """

    def __init__(
        self,
        n: int,
        m: int,
        region_low: list[float] | tuple[float, ...],
        region_high: list[float] | tuple[float, ...],
        input: str = "affine",
        seed: int = 0,
        units: int = 150,
        gdl: str = "neural_gas",
        ng_eps: Sequence[float] = (0.5, 0.005),
        ng_lambda: Sequence[float] = (10.0, 0.01),
        edge_age: Sequence[float] = (20.0, 200.0),
        anneal_steps: int | None = None,
        gng_eps_b: float = 0.2,
        gng_eps_n: float = 0.006,
        gng_age_max: int = 50,
        gng_insert_every: int = 100,
        gng_alpha: float = 0.5,
        gng_decay: float = 0.995,
        kappa: bool = False,
        edge_time: float = 0.05,
        ridge: float = 1e-6,
        blend: int = 1,
        coverage_width: float | None = None,
        neighbour_weight: float = 0.0,
        count_weighted: bool = False,
        readout: str = "connections",
    ) -> None:
        super().__init__(n, m, region_low, region_high, input=input, seed=seed)
        if input != "affine":
            raise ValueError(f"network.input={input!r}: PDAMap's read-out is affine in q̇; allowed: ['affine']")
        if isinstance(units, bool) or int(units) != units or units < 2:
            raise ValueError(f"network.units={units} must be an integer >= 2")
        if gdl not in GDL_KINDS:
            raise ValueError(f"network.gdl={gdl!r} is not known; allowed: {list(GDL_KINDS)}")
        self.units = int(units)
        self.gdl = gdl
        self.ng_eps = _pair(ng_eps, "ng_eps", 0.0, 1.0)
        self.ng_lambda = _pair(ng_lambda, "ng_lambda", 0.0, float("inf"))
        self.edge_age_limits = _pair(edge_age, "edge_age", 0.0, float("inf"))
        anneal_steps = 60000 if anneal_steps is None else anneal_steps
        if isinstance(anneal_steps, bool) or int(anneal_steps) != anneal_steps or anneal_steps < 1:
            raise ValueError(f"network.anneal_steps={anneal_steps} must be an integer >= 1")
        self.anneal_steps = int(anneal_steps)
        checks = [
            ("gng_eps_b", gng_eps_b, 0.0, 1.0, True),
            ("gng_eps_n", gng_eps_n, 0.0, 1.0, False),
            ("gng_alpha", gng_alpha, 0.0, 1.0, True),
            ("gng_decay", gng_decay, 0.0, 1.0, True),
        ]
        for key, value, lo, hi, low_open in checks:
            v = float(value)
            if not math.isfinite(v) or (v <= lo if low_open else v < lo) or v > hi:
                raise ValueError(f"network.{key}={value} must be in {'(' if low_open else '['}{lo}, {hi}]")
        for key, value in (("gng_age_max", gng_age_max), ("gng_insert_every", gng_insert_every)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"network.{key}={value} must be an integer >= 1")
        self.gng_eps_b, self.gng_eps_n = float(gng_eps_b), float(gng_eps_n)
        self.gng_age_max, self.gng_insert_every = int(gng_age_max), int(gng_insert_every)
        self.gng_alpha, self.gng_decay = float(gng_alpha), float(gng_decay)
        if not isinstance(kappa, bool):
            raise ValueError(f"network.kappa={kappa!r} must be true or false")
        self.kappa = kappa
        if not (math.isfinite(float(edge_time)) and edge_time > 0):
            raise ValueError(f"network.edge_time={edge_time} must be > 0 (seconds)")
        self.edge_time = float(edge_time)
        if not (math.isfinite(float(ridge)) and ridge >= 0):
            raise ValueError(f"network.ridge={ridge} must be >= 0")
        self.ridge = float(ridge)
        if isinstance(blend, bool) or int(blend) != blend or not 1 <= blend <= self.units:
            raise ValueError(f"network.blend={blend} must be an integer in [1, units={self.units}]")
        self.blend = int(blend)
        if coverage_width is not None and not (math.isfinite(float(coverage_width)) and coverage_width > 0):
            raise ValueError(f"network.coverage_width={coverage_width} must be > 0 (normalised units) or null")
        self.coverage_width = None if coverage_width is None else float(coverage_width)
        if not (math.isfinite(float(neighbour_weight)) and neighbour_weight >= 0):
            raise ValueError(f"network.neighbour_weight={neighbour_weight} must be >= 0")
        self.neighbour_weight = float(neighbour_weight)
        if not isinstance(count_weighted, bool):
            raise ValueError(f"network.count_weighted={count_weighted!r} must be true or false")
        self.count_weighted = count_weighted
        if readout not in READOUTS:
            raise ValueError(f"network.readout={readout!r} is not known; allowed: {list(READOUTS)}")
        self.readout = readout

        start = self.units if gdl == "neural_gas" else 2
        dtype = torch.float64
        self.register_buffer("prototypes", torch.rand(start, n, generator=self.generator, dtype=dtype))
        self.register_buffer("adjacency", torch.zeros(start, start, dtype=torch.bool))
        self.register_buffer("edge_age", torch.zeros(start, start, dtype=torch.long))
        self.register_buffer("error", torch.zeros(start, dtype=dtype))
        self.register_buffer("cc_action", torch.zeros(start, start, m, dtype=dtype))
        self.register_buffer("cc_response", torch.zeros(start, start, n, dtype=dtype))
        self.register_buffer("cc_count", torch.zeros(start, start, dtype=torch.long))
        self.register_buffer("node_action", torch.zeros(start, m, dtype=dtype))
        self.register_buffer("node_response", torch.zeros(start, n, dtype=dtype))
        self.register_buffer("node_count", torch.zeros(start, dtype=torch.long))
        self.register_buffer("node_corr", torch.zeros(start, n + 1, n + 1, dtype=dtype))
        self.register_buffer("node_cross", torch.zeros(start, n + 1, m, dtype=dtype))
        self.register_buffer("gdl_steps", torch.zeros((), dtype=torch.long))
        self._fit: tuple[Tensor, Tensor] | None = None

    # ------------------------------------------------------------------ geometry helpers
    @property
    def num_nodes(self) -> int:
        """Current number of GDL nodes ``N``."""
        return int(self.prototypes.shape[0])

    def num_units(self) -> int:
        return self.num_nodes

    def num_edges(self) -> int:
        """Number of (undirected) geometrical connections."""
        return int(self.adjacency.sum().item()) // 2

    def figure(self, state_names: Sequence[str] = ("q1", "q2")):  # noqa: ANN201 - a matplotlib Figure
        """The GDL nodes and geometrical connections over the first two state coordinates."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        w = self.nodes_q().detach().cpu().numpy()
        count = self.node_count.detach().cpu().numpy()
        fig, ax = plt.subplots(figsize=(5.5, 5))
        i, j = np.nonzero(np.triu(self.adjacency.detach().cpu().numpy()))
        for a, b in zip(i, j):
            ax.plot(w[[a, b], 0], w[[a, b], 1 if self.n > 1 else 0], color="0.7", lw=0.7)
        sc = ax.scatter(w[:, 0], w[:, 1 if self.n > 1 else 0], c=np.log1p(count), s=14, cmap="viridis", zorder=3)
        fig.colorbar(sc, ax=ax, label="log(1 + samples)")
        ax.set_xlabel(state_names[0])
        ax.set_ylabel(state_names[1] if len(state_names) > 1 else "")
        ax.set_title(f"PDA map: {self.num_nodes} GDL nodes, {self.num_edges()} GCs")
        fig.tight_layout()
        return fig

    def nodes_q(self) -> Tensor:
        """Prototypes ``w_i`` in ``q`` coordinates: ``(N, n)``."""
        low = self.region_low.to(self.prototypes.dtype)
        return low + self.prototypes * (self.region_high.to(self.prototypes.dtype) - low)

    def _x(self, q: Tensor) -> Tensor:
        """Normalised, clamped input (far-away states keep a well-defined nearest node)."""
        return self.normalise_q(q.to(self.prototypes.dtype)).clamp(-10.0, 11.0)

    def _sqdist(self, x: Tensor) -> Tensor:
        """Squared distances of normalised ``x: (B, n)`` to every prototype: ``(B, N)``."""
        chunk = max(1, 2_000_000 // max(1, self.num_nodes * self.n))
        parts = [((x[k : k + chunk, None, :] - self.prototypes) ** 2).sum(-1) for k in range(0, x.shape[0], chunk)]
        return torch.cat(parts) if parts else x.new_zeros(0, self.num_nodes)

    def winner(self, q: Tensor) -> Tensor:
        """Index of the nearest node (the GDL winner) for ``q: (B, n)``: ``(B,)`` long."""
        return self._sqdist(self._x(q)).argmin(dim=-1)

    def set_graph(self, nodes_q: Tensor, adjacency: Tensor) -> None:
        """Replace the GDL by given nodes ``(N, n)`` (``q`` units) and a symmetric ``(N, N)`` bool adjacency.

        All control connections are cleared. For tests and for maps built by hand.
        """
        nodes_q = torch.as_tensor(nodes_q, dtype=self.prototypes.dtype, device=self.prototypes.device)
        adjacency = torch.as_tensor(adjacency, dtype=torch.bool, device=self.prototypes.device)
        count = nodes_q.shape[0]
        if nodes_q.shape != (count, self.n) or adjacency.shape != (count, count) or count < 2:
            raise ValueError(f"set_graph: need nodes (N, {self.n}) with N >= 2 and adjacency (N, N)")
        if not torch.equal(adjacency, adjacency.T) or bool(adjacency.diagonal().any()):
            raise ValueError("set_graph: adjacency must be symmetric with an empty diagonal")
        self._resize(keep=torch.zeros(self.num_nodes, dtype=torch.bool, device=adjacency.device), add=count)
        low = self.region_low.to(nodes_q.dtype)
        self.prototypes.copy_((nodes_q - low) / (self.region_high.to(nodes_q.dtype) - low))
        self.adjacency.copy_(adjacency)
        self._fit = None

    def _resize(self, keep: Tensor | None = None, add: int = 0) -> None:
        """Keep the nodes in bool mask ``keep`` and append ``add`` zeroed nodes, in every per-node buffer."""
        for name, dims in NODE_BUFFERS.items():
            t = getattr(self, name)
            if keep is not None:
                idx = keep.nonzero().squeeze(-1)
                for d in range(dims):
                    t = t.index_select(d, idx)
            if add:
                for d in range(dims):
                    shape = list(t.shape)
                    shape[d] = add
                    t = torch.cat((t, t.new_zeros(shape)), dim=d)
            setattr(self, name, t.contiguous())
        self._fit = None

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        # a GNG's buffers change size: make ours the saved size first, then load as usual
        for name in NODE_BUFFERS:
            key = prefix + name
            ours = self._buffers.get(name)
            if key in state_dict and ours is not None and state_dict[key].shape != ours.shape:
                self._buffers[name] = torch.zeros(state_dict[key].shape, dtype=ours.dtype, device=ours.device)
        self._fit = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ learning
    def learn(self, q: Tensor, qdot: Tensor, u: Tensor) -> dict[str, float]:
        """One online step from pairs ``(q, q̇, u)``: GDL, GCs, then CCs (``q, qdot: (B, n)``, ``u: (B, m)``)."""
        stats = self.learn_geometry(q)
        stats.update(self._associate(q, qdot, u))
        return stats

    def learn_geometry(self, q: Tensor) -> dict[str, float]:
        """Adapt the GDL and its edges to visited states ``q: (B, n)`` (one sample after another).

        Returns ``quantisation_error`` (mean squared distance of each sample to its winner just
        before that sample's update, in normalised units), ``units`` and ``edges``.
        """
        x = self._x(q).detach()
        if x.shape[0] == 0:
            return {"quantisation_error": 0.0, "units": float(self.num_nodes), "edges": float(self.num_edges())}
        qerr = self._neural_gas(x) if self.gdl == "neural_gas" else self._gng(x)
        # control connections of edges that died are forgotten
        dead = ~self.adjacency & (self.cc_count > 0)
        if bool(dead.any()):
            self.cc_count.masked_fill_(dead, 0)
            self.cc_action.masked_fill_(dead.unsqueeze(-1), 0.0)
            self.cc_response.masked_fill_(dead.unsqueeze(-1), 0.0)
        self._fit = None
        return {"quantisation_error": qerr, "units": float(self.num_nodes), "edges": float(self.num_edges())}

    def _annealed(self, count: int) -> tuple[list[float], list[float], list[float]]:
        t = int(self.gdl_steps) + torch.arange(count, dtype=torch.float64)
        frac = (t / self.anneal_steps).clamp(max=1.0)
        eps = _schedule(self.ng_eps, frac)
        lam = _schedule(self.ng_lambda, frac)
        age = _schedule(self.edge_age_limits, frac)
        return eps.tolist(), lam.tolist(), age.tolist()

    def _neural_gas(self, x: Tensor) -> float:
        """Neural gas with competitive Hebbian edges (TRN), sequential over the batch (SPEC §4.3).

        The per-sample loop runs in NumPy on the CPU: it is dispatch-bound (about 15 tiny operations
        per sample on ``N`` rows), and NumPy's per-operation cost is several times below torch's.
        """
        w = self.prototypes.detach().cpu().numpy().copy()
        adj = self.adjacency.cpu().numpy().copy()
        age = self.edge_age.cpu().numpy().copy()
        xs = x.detach().cpu().numpy().astype(w.dtype, copy=False)
        ranks = np.arange(w.shape[0], dtype=w.dtype)
        eps, lam, t_max = self._annealed(xs.shape[0])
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
                i0, i1 = int(order[0]), int(order[1])
                # age the winner's edges, refresh (or create) winner–runner-up, remove edges older than T
                row = age[i0]
                row += adj[i0]
                row[i1] = 0
                adj[i0, i1] = True
                alive = adj[i0] & (row <= t_max[k])
                adj[i0] = alive
                adj[:, i0] = alive
                age[:, i0] = row
        self.prototypes.copy_(torch.from_numpy(w))
        self.adjacency.copy_(torch.from_numpy(adj))
        self.edge_age.copy_(torch.from_numpy(age))
        self.gdl_steps += xs.shape[0]
        return qerr / xs.shape[0]

    def _gng(self, x: Tensor) -> float:
        """Growing neural gas (Fritzke 1995, SPEC §4.3), sequential over the batch (in NumPy, see ``_neural_gas``).

        Nodes are inserted every ``gng_insert_every`` samples up to ``units`` and removed when they
        lose their last edge; the per-node buffers follow (control data of surviving nodes is kept).
        """
        w = self.prototypes.detach().cpu().numpy().copy()
        adj = self.adjacency.cpu().numpy().copy()
        age = self.edge_age.cpu().numpy().copy()
        err = self.error.detach().cpu().numpy().copy()
        origin = np.arange(w.shape[0])  # index of each current node in the buffers before this call (-1: new)
        xs = x.detach().cpu().numpy().astype(w.dtype, copy=False)
        steps = int(self.gdl_steps)
        qerr = 0.0
        for k in range(xs.shape[0]):
            diff = xs[k] - w
            d = np.einsum("ij,ij->i", diff, diff)
            s1, s2 = (int(v) for v in np.argpartition(d, 1)[:2])
            if d[s2] < d[s1]:
                s1, s2 = s2, s1
            qerr += float(d[s1])
            nb = adj[s1].copy()
            row = age[s1]
            row += nb
            err[s1] += d[s1]
            w[s1] += self.gng_eps_b * diff[s1]
            w[nb] += self.gng_eps_n * diff[nb]
            adj[s1, s2] = adj[s2, s1] = True
            row[s2] = 0
            old = adj[s1] & (row > self.gng_age_max)
            if old.any():
                adj[s1, old] = False
                adj[old, s1] = False
                isolated = ~adj.any(axis=1)
                if isolated.any() and w.shape[0] - int(isolated.sum()) >= 2:
                    keep = ~isolated
                    w, err, origin = w[keep], err[keep], origin[keep]
                    adj, age = adj[keep][:, keep], age[keep][:, keep]
                    s1 = int(np.count_nonzero(keep[:s1]))
            age[:, s1] = age[s1]
            steps += 1
            if steps % self.gng_insert_every == 0 and w.shape[0] < self.units:
                qn = int(np.argmax(err))
                if adj[qn].any():
                    fn = int(np.argmax(np.where(adj[qn], err, -np.inf)))
                    r = w.shape[0]
                    w = np.concatenate((w, 0.5 * (w[qn] + w[fn])[None]))
                    adj = np.pad(adj, ((0, 1), (0, 1)))
                    age = np.pad(age, ((0, 1), (0, 1)))
                    adj[qn, fn] = adj[fn, qn] = False
                    adj[qn, r] = adj[r, qn] = adj[fn, r] = adj[r, fn] = True
                    err[qn] *= self.gng_alpha
                    err[fn] *= self.gng_alpha
                    err = np.concatenate((err, err[qn : qn + 1]))
                    origin = np.concatenate((origin, [-1]))
            err *= self.gng_decay
        self._reindex(torch.from_numpy(origin).to(self.prototypes.device))
        dev = self.prototypes.device
        self.prototypes.copy_(torch.from_numpy(w).to(dev))
        self.adjacency.copy_(torch.from_numpy(adj).to(dev))
        self.edge_age.copy_(torch.from_numpy(age).to(dev))
        self.error.copy_(torch.from_numpy(err).to(dev))
        self.gdl_steps.fill_(steps)
        return qerr / xs.shape[0]

    def _reindex(self, origin: Tensor) -> None:
        """New per-node buffers: node ``k`` takes old node ``origin[k]``'s values (``-1``: zeros)."""
        valid = origin >= 0
        src = origin.clamp(min=0)
        for name, dims in NODE_BUFFERS.items():
            t = getattr(self, name)
            for d in range(dims):
                t = t.index_select(d, src)
                shape = [1] * t.dim()
                shape[d] = -1
                t = t * valid.view(shape).to(t.dtype) if t.dtype != torch.bool else t & valid.view(shape)
            setattr(self, name, t.contiguous())
        self._fit = None

    def learn_controls(self, q_from: Tensor, q_to: Tensor, u: Tensor, tau: float) -> dict[str, float]:
        """Motor babbling: ``u: (B, m)`` held for ``tau`` s moved the plant from ``q_from`` to ``q_to`` (``(B, n)``).

        The response ``(q_to − q_from)/tau`` is associated with ``u`` on the winner of ``q_from``.
        """
        if not tau > 0:
            raise ValueError(f"learn_controls: tau={tau} must be > 0")
        return self._associate(q_from, (q_to - q_from) / tau, u)

    def _associate(self, q: Tensor, qdot: Tensor, u: Tensor) -> dict[str, float]:
        """Hebbian association of actions with responses on the interneurons (SPEC §3.6).

        Each pair goes to its winner node ``i`` (running means of ``q̇`` and ``u`` there) and to the
        edge ``i→j`` whose direction best matches ``q̇`` if that cosine is positive: running means
        (``η = 1/n_ij``) of ``κ u`` into ``W_ij`` and of ``κ q̇`` into ``Ξ_ij``.
        """
        dtype = self.prototypes.dtype
        q, qdot, u = q.to(dtype), qdot.to(dtype), u.to(dtype)
        if q.shape[0] == 0:
            return {"associated": 0.0}
        big_n, n, m = self.num_nodes, self.n, self.m
        i = self.winner(q)
        # Hebbian correlations of the node's position code with [q̇, 1] and with the action (η = 1/n):
        # the sufficient statistics of the node's local affine inverse (readout="correlation")
        phi = torch.cat((qdot, torch.ones_like(qdot[:, :1])), dim=-1)
        _running_mean(
            self.node_corr.view(big_n, -1),
            self.node_cross.view(big_n, -1),
            self.node_count.clone(),
            i,
            (phi.unsqueeze(-1) * phi.unsqueeze(-2)).flatten(1),
            (phi.unsqueeze(-1) * u.unsqueeze(-2)).flatten(1),
        )
        _running_mean(self.node_action, self.node_response, self.node_count, i, u, qdot)

        wq = self.nodes_q()
        sq = (wq * wq).sum(-1)
        gram = wq @ wq.T
        edge_len = (sq.unsqueeze(0) + sq.unsqueeze(1) - 2.0 * gram).clamp(min=0.0).sqrt()  # (N, N)
        # ⟨q̇, w_j − w_i⟩ for every j: (B, N)
        dot = qdot @ wq.T - (qdot * wq[i]).sum(-1, keepdim=True)
        speed = qdot.norm(dim=-1, keepdim=True)
        cos = dot / (edge_len[i] * speed).clamp(min=torch.finfo(dtype).tiny)
        cos = torch.where(self.adjacency[i], cos, torch.full_like(cos, -float("inf")))
        best, j = cos.max(dim=-1)
        ok = best > 0
        if not bool(ok.any()):
            self._fit = None
            return {"associated": 0.0}
        i, j, qdot, u = i[ok], j[ok], qdot[ok], u[ok]
        if self.kappa:
            kappa = dot[ok].gather(1, j.unsqueeze(-1)) / (self.edge_time * speed[ok] ** 2)
            u, qdot = kappa * u, kappa * qdot
        flat = i * big_n + j
        _running_mean(
            self.cc_action.view(big_n * big_n, m),
            self.cc_response.view(big_n * big_n, n),
            self.cc_count.view(big_n * big_n),
            flat,
            u,
            qdot,
        )
        self._fit = None
        return {"associated": float(ok.to(dtype).mean())}

    # ------------------------------------------------------------------ read-out 1: local affine inverse
    def _fitted(self) -> tuple[Tensor, Tensor]:
        """``P (N, m, n)`` and ``s (N, m)`` of the local inverses ``u = P_i q̇ + s_i`` (cached until learning)."""
        p0 = self.prototypes
        if self._fit is not None and self._fit[0].dtype == p0.dtype and self._fit[0].device == p0.device:
            return self._fit
        big_n, n = self.num_nodes, self.n
        xi = torch.cat((self.cc_response, self.node_response.unsqueeze(1)), dim=1)  # (N, N+1, n)
        act = torch.cat((self.cc_action, self.node_action.unsqueeze(1)), dim=1)  # (N, N+1, m)
        if self.readout == "correlation":  # least squares over the node's samples, from its correlations
            count = self.node_count.to(p0.dtype).view(big_n, 1, 1)
            gram, rhs = self.node_corr * count, self.node_cross * count
        else:  # from the control connections' mean pairs (and the node's own)
            counts = torch.cat((self.cc_count, self.node_count.unsqueeze(1)), dim=1).to(p0.dtype)
            # each connection's mean pair weighs 1, or its number of samples
            weight = counts if self.count_weighted else (counts > 0).to(p0.dtype)
            phi = torch.cat((xi, torch.ones_like(xi[..., :1])), dim=-1)  # (N, N+1, n+1)
            gram = phi.transpose(1, 2) @ (phi * weight.unsqueeze(-1))
            rhs = phi.transpose(1, 2) @ (act * weight.unsqueeze(-1))
        if self.neighbour_weight > 0:  # neighbour training: the node's GC neighbours' connections join its fit
            adj = self.adjacency.to(p0.dtype)
            gram = gram + self.neighbour_weight * (adj @ gram.reshape(big_n, -1)).reshape(gram.shape)
            rhs = rhs + self.neighbour_weight * (adj @ rhs.reshape(big_n, -1)).reshape(rhs.shape)
        scale = gram.diagonal(dim1=1, dim2=2).sum(-1) / (n + 1)
        lam = self.ridge * scale + 1e-12
        eye = torch.eye(n + 1, dtype=p0.dtype, device=p0.device)
        theta = torch.linalg.solve(gram + lam.view(big_n, 1, 1) * eye, rhs)  # (N, n+1, m)
        self._fit = (theta[:, :n, :].transpose(1, 2).contiguous(), theta[:, n, :].contiguous())
        return self._fit

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        """``u = P_i q̇ + s_i`` of the winner (or blended over the ``blend`` nearest nodes): ``(B, m)``."""
        p_mat, s = self._fitted()
        qdot = qdot.to(p_mat.dtype)
        if self.blend == 1:
            i = self.winner(q)
            return (p_mat[i] @ qdot.unsqueeze(-1)).squeeze(-1) + s[i]
        d2 = self._sqdist(self._x(q))
        near = d2.topk(self.blend, dim=-1, largest=False)
        weights = torch.softmax(-near.values / self._width() ** 2, dim=-1)  # (B, k)
        local = (p_mat[near.indices] @ qdot.unsqueeze(1).unsqueeze(-1)).squeeze(-1) + s[near.indices]
        return (weights.unsqueeze(-1) * local).sum(1)

    def _width(self) -> float:
        return self.coverage_width if self.coverage_width is not None else self.num_nodes ** (-1.0 / self.n)

    def coverage(self, q: Tensor) -> Tensor:
        """``exp(−d²/σ²)`` of the distance ``d`` to the winner (normalised units), 0 where it has no data."""
        d2 = self._sqdist(self._x(q))
        best, i = d2.min(dim=-1)
        return torch.exp(-best / self._width() ** 2) * (self.node_count[i] > 0).to(best.dtype)

    # ------------------------------------------------------------------ read-out 2: the planner
    def conductance(self, inhibited: Tensor | None = None, blocked_nodes: Tensor | None = None) -> Tensor:
        """``(N, N)`` bool: the GCs that carry diffusion (``g_ij = 1``): neither inhibited nor of a blocked node."""
        g = self.adjacency.clone()
        if inhibited is not None:
            g &= ~inhibited.to(device=g.device, dtype=torch.bool)
        if blocked_nodes is not None:
            b = blocked_nodes.to(device=g.device, dtype=torch.bool)
            g &= ~(b.unsqueeze(0) | b.unsqueeze(1))
        return g

    def components(self, g: Tensor) -> Tensor:
        """Connected-component label (smallest node index) of each node of the graph ``g: (N, N)`` bool."""
        big_n = g.shape[0]
        lab = torch.arange(big_n, device=g.device)
        fill = torch.full((big_n, big_n), big_n, device=g.device, dtype=lab.dtype)
        for _ in range(big_n):
            new = torch.minimum(lab, torch.where(g, lab.unsqueeze(0), fill).min(dim=1).values)
            if torch.equal(new, lab):
                break
            lab = new
        return lab

    def diffusion_field(
        self,
        start: int | Tensor,
        target: int | Tensor,
        inhibited: Tensor | None = None,
        blocked_nodes: Tensor | None = None,
        method: str = "solve",
        tol: float = 1e-12,
        max_iter: int = 200_000,
    ) -> Tensor:
        """Steady-state diffusion field (SPEC §3.4): ``a_start = 1``, ``a_target = 0``, harmonic elsewhere.

        ``start``/``target``: node indices (ints -> ``(N,)``; ``(P,)`` tensors -> ``(P, N)``, one plan each).
        ``inhibited (N, N)`` bool: GCs with ``g_ij = 0``; ``blocked_nodes (N,)`` bool: nodes whose GCs all
        have ``g = 0``. ``method="solve"``: dense solve of the Laplace system with the Dirichlet rows
        replaced (computed once per plan); ``"jacobi"``: Jacobi relaxation until the largest change is
        below ``tol``. Nodes in a component holding neither the start nor the target get 0; in a
        component holding only the start every node gets 1 (no downhill anywhere, the plan fails).
        If start == target the field is 0 in its component.
        """
        if method not in FIELD_METHODS:
            raise ValueError(f"diffusion_field: method={method!r}; allowed: {list(FIELD_METHODS)}")
        single = not isinstance(start, Tensor) or start.dim() == 0
        dev = self.prototypes.device
        starts = torch.as_tensor(start, device=dev).reshape(-1).long()
        targets = torch.as_tensor(target, device=dev).reshape(-1).long()
        if starts.shape != targets.shape:
            raise ValueError(f"diffusion_field: {starts.numel()} starts but {targets.numel()} targets")
        big_n = self.num_nodes
        if bool(((starts < 0) | (starts >= big_n) | (targets < 0) | (targets >= big_n)).any()):
            raise ValueError(f"diffusion_field: node indices must be in [0, {big_n})")
        g = self.conductance(inhibited, blocked_nodes)
        gf = g.to(self.prototypes.dtype)
        deg = gf.sum(dim=1)
        lab = self.components(g)
        plans = starts.shape[0]
        rows = torch.arange(plans, device=dev)
        anchored = (lab.unsqueeze(0) == lab[starts].unsqueeze(1)) | (lab.unsqueeze(0) == lab[targets].unsqueeze(1))
        fixed = torch.zeros(plans, big_n, dtype=torch.bool, device=dev)
        value = torch.zeros(plans, big_n, dtype=gf.dtype, device=dev)
        fixed[rows, starts] = True
        value[rows, starts] = 1.0
        fixed[rows, targets] = True
        value[rows, targets] = 0.0
        free = anchored & ~fixed
        if method == "solve":
            lap = torch.diag(deg) - gf
            eye = torch.eye(big_n, dtype=gf.dtype, device=dev)
            out = []
            chunk = max(1, 4_000_000 // (big_n * big_n))
            for k in range(0, plans, chunk):
                fr = free[k : k + chunk]
                mat = torch.where(fr.unsqueeze(-1), lap.unsqueeze(0), eye.unsqueeze(0))
                out.append(torch.linalg.solve(mat, value[k : k + chunk].unsqueeze(-1)).squeeze(-1))
            a = torch.cat(out)
        else:
            inv_deg = torch.where(deg > 0, 1.0 / deg.clamp(min=1.0), torch.zeros_like(deg))
            a = value.clone()
            for _ in range(int(max_iter)):
                new = torch.where(free, (a @ gf) * inv_deg, value)
                change = float((new - a).abs().max())
                a = new
                if change < tol:
                    break
        a = torch.where(fixed, value, torch.where(free, a, torch.zeros_like(a))).clamp(0.0, 1.0)
        return a[0] if single else a

    def interneurons(
        self, field: Tensor, inhibited: Tensor | None = None, blocked_nodes: Tensor | None = None
    ) -> Tensor:
        """INL activities ``e_ij = g_ij [a_i − a_j]₊`` for a field ``(N,)`` or ``(P, N)``: ``(..., N, N)``."""
        g = self.conductance(inhibited, blocked_nodes).to(field.dtype)
        return (field.unsqueeze(-1) - field.unsqueeze(-2)).clamp(min=0.0) * g

    def plan_action(
        self,
        q: Tensor,
        field: Tensor,
        inhibited: Tensor | None = None,
        blocked_nodes: Tensor | None = None,
        mode: str = "action",
    ) -> Tensor:
        """The planner's action for states ``q: (B, n)`` under ``field`` (``(N,)`` shared or ``(B, N)``).

        ``i = winner(q)``; the interneurons ``e_ij = g_ij [a_i − a_j]₊`` of the GCs of ``i`` drive CL:

        * ``mode="action"`` (SPEC §3.5): ``u = Σ_j e_ij W_ij / Σ_j e_ij`` over the edges with data
          (a node whose downhill edges have none falls back to the velocity mode);
        * ``mode="velocity"``: the desired velocity along the field, ``v = Σ_j e_ij (w_j − w_i) /
          (edge_time Σ_j e_ij)``, through read-out 1: ``u = forward(q, v)``.

        Where no edge of ``i`` leads downhill (the target node, a plateau) ``u = 0``. ``(B, m)``.
        """
        if mode not in PLAN_MODES:
            raise ValueError(f"plan_action: mode={mode!r}; allowed: {list(PLAN_MODES)}")
        dtype = self.prototypes.dtype
        batch = q.shape[0]
        field = field.to(dtype)
        field = field.unsqueeze(0).expand(batch, -1) if field.dim() == 1 else field
        if field.shape != (batch, self.num_nodes):
            raise ValueError(f"plan_action: field must be (N,) or (B, N) = ({batch}, {self.num_nodes})")
        i = self.winner(q)
        g = self.conductance(inhibited, blocked_nodes)[i]
        e = (field.gather(1, i.unsqueeze(-1)) - field).clamp(min=0.0) * g.to(dtype)  # (B, N)
        total = e.sum(-1, keepdim=True)
        tiny = torch.finfo(dtype).tiny
        if mode == "action":
            e_data = e * (self.cc_count[i] > 0).to(dtype)
            total_data = e_data.sum(-1, keepdim=True)
            u = (e_data.unsqueeze(-1) * self.cc_action[i]).sum(1) / total_data.clamp(min=tiny)
            fallback = (total > 0) & (total_data <= 0)
            if not bool(fallback.any()):
                return torch.where(total > 0, u, torch.zeros_like(u))
        wq = self.nodes_q()
        v = (e.unsqueeze(-1) * (wq.unsqueeze(0) - wq[i].unsqueeze(1))).sum(1)
        u_vel = self.forward(q, v / (self.edge_time * total.clamp(min=tiny)))
        if mode == "action":
            u_vel = torch.where(fallback, u_vel, u)
        return torch.where(total > 0, u_vel, torch.zeros_like(u_vel))

    # ------------------------------------------------------------------ obstacles
    def edges_crossing(self, rects: Sequence[Sequence[float]] | Tensor) -> Tensor:
        """``(N, N)`` bool: GCs whose segment ``w_i w_j`` (``q`` units) meets a box.

        ``rects``: ``(K, 2n)`` boxes ``[lo_1, hi_1, lo_2, hi_2, ...]`` (2-D: ``[x0, x1, y0, y1]``).
        A new obstacle is signalled by inhibiting these edges; nothing is retrained.
        """
        dtype, dev = self.prototypes.dtype, self.prototypes.device
        boxes = torch.as_tensor(rects, dtype=dtype, device=dev).reshape(-1, 2 * self.n)
        out = torch.zeros_like(self.adjacency)
        ii, jj = torch.triu(self.adjacency, diagonal=1).nonzero(as_tuple=True)
        if boxes.shape[0] == 0 or ii.numel() == 0:
            return out
        wq = self.nodes_q()
        hit = segments_meet_boxes(wq[ii], wq[jj], boxes)
        out[ii[hit], jj[hit]] = True
        out[jj[hit], ii[hit]] = True
        return out

    def nodes_covering(self, rects: Sequence[Sequence[float]] | Tensor, resolution: float = 0.005) -> Tensor:
        """``(N,)`` bool: nodes "receiving obstacle input" — whose Voronoi cell meets a box (2-D boxes).

        Found by sampling each box on a grid of ``resolution`` (normalised units, at most 400 points per side).
        """
        dtype, dev = self.prototypes.dtype, self.prototypes.device
        boxes = torch.as_tensor(rects, dtype=dtype, device=dev).reshape(-1, 2 * self.n)
        hit = torch.zeros(self.num_nodes, dtype=torch.bool, device=dev)
        span = self.region_high.to(dtype) - self.region_low.to(dtype)
        for box in boxes:
            axes = []
            for k in range(self.n):
                lo, hi = float(box[2 * k]), float(box[2 * k + 1])
                count = int(min(400, max(2, math.ceil((hi - lo) / (resolution * float(span[k]))) + 1)))
                axes.append(torch.linspace(lo, hi, count, dtype=dtype, device=dev))
            points = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, self.n)
            hit[self.winner(points)] = True
        return hit


def segments_meet_boxes(p0: Tensor, p1: Tensor, boxes: Tensor) -> Tensor:
    """``(E,)`` bool: segment ``p0[e] p1[e]`` (``(E, n)`` each) meets one of the closed ``boxes (K, 2n)``.

    Boxes are ``[lo_1, hi_1, lo_2, hi_2, ...]``; the slab method, exact for axis-aligned boxes.
    """
    if boxes.shape[0] == 0 or p0.shape[0] == 0:
        return torch.zeros(p0.shape[0], dtype=torch.bool, device=p0.device)
    p = p0.unsqueeze(1)  # (E, 1, n)
    d = (p1 - p0).unsqueeze(1)
    lo, hi = boxes[:, 0::2].unsqueeze(0), boxes[:, 1::2].unsqueeze(0)  # (1, K, n)
    parallel = d == 0
    safe = torch.where(parallel, torch.ones_like(d), d)
    t1, t2 = (lo - p) / safe, (hi - p) / safe
    inf = torch.full_like(t1, float("inf"))
    t_in = torch.where(parallel, -inf, torch.minimum(t1, t2)).max(dim=-1).values.clamp(min=0.0)
    t_out = torch.where(parallel, inf, torch.maximum(t1, t2)).min(dim=-1).values.clamp(max=1.0)
    slab = (~parallel | ((p >= lo) & (p <= hi))).all(dim=-1)
    return ((t_in <= t_out) & slab).any(dim=-1)


def _running_mean(mean_u: Tensor, mean_xi: Tensor, count: Tensor, index: Tensor, u: Tensor, xi: Tensor) -> None:
    """In place: running means with ``η = 1/n`` of ``u`` and ``xi`` into rows ``index`` (batched, exact)."""
    rows = mean_u.shape[0]
    add = torch.bincount(index, minlength=rows)
    sum_u = torch.zeros_like(mean_u).index_add_(0, index, u)
    sum_xi = torch.zeros_like(mean_xi).index_add_(0, index, xi)
    hit = add > 0
    total = (count + add).to(mean_u.dtype).clamp(min=1.0).unsqueeze(-1)
    addf = add.to(mean_u.dtype).unsqueeze(-1)
    new_u = mean_u + (sum_u - addf * mean_u) / total
    new_xi = mean_xi + (sum_xi - addf * mean_xi) / total
    mean_u.copy_(torch.where(hit.unsqueeze(-1), new_u, mean_u))
    mean_xi.copy_(torch.where(hit.unsqueeze(-1), new_xi, mean_xi))
    count.add_(add)
