"""The PDA map (SPEC §3): diffusion field, obstacle inhibition, Hebbian CCs, read-outs, GDL, the experiment."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sdsnet.experiments.pda.obstacles import PdaObstacles, Settings
from sdsnet.models import base
from sdsnet.models.base import LearnedInverse
from sdsnet.models.pda import PDAMap, gdl, graph, native
from sdsnet.plants.rotation2d import Rotation2D
from sdsnet.run import evaluate, prepare, train
from sdsnet.run.checkpoint import read_checkpoint
from sdsnet.run.config import compose_config
from sdsnet.run.rebuild import rebuild_network

REPO = Path(__file__).resolve().parents[1]
F64 = torch.float64


def grid_graph(k: int, low: float = 0.1, high: float = 0.9) -> tuple[torch.Tensor, torch.Tensor]:
    """A ``k × k`` lattice of nodes over ``[low, high]²`` with 4-neighbour edges: nodes ``(k², 2)``, adjacency."""
    axis = torch.linspace(low, high, k, dtype=F64)
    yy, xx = torch.meshgrid(axis, axis, indexing="ij")
    nodes = torch.stack((xx.reshape(-1), yy.reshape(-1)), dim=-1)  # node r*k + c at (axis[c], axis[r])
    adj = torch.zeros(k * k, k * k, dtype=torch.bool)
    for r in range(k):
        for c in range(k):
            i = r * k + c
            if c + 1 < k:
                adj[i, i + 1] = adj[i + 1, i] = True
            if r + 1 < k:
                adj[i, i + k] = adj[i + k, i] = True
    return nodes, adj


def hand_map(nodes: torch.Tensor, adj: torch.Tensor, **kw) -> PDAMap:
    net = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=max(2, nodes.shape[0]), **kw)
    net.set_graph(nodes, adj)
    return net


def descend(net: PDAMap, field: torch.Tensor, start: int, target: int, usable: torch.Tensor) -> list[int]:
    """Steepest descent over usable edges from ``start`` until ``target`` or no lower neighbour."""
    path = [start]
    while path[-1] != target and len(path) <= net.num_nodes:
        i = path[-1]
        nb = usable[i].nonzero().squeeze(-1)
        if nb.numel() == 0 or bool((field[nb] >= field[i]).all()):
            break
        path.append(int(nb[field[nb].argmin()]))
    return path


# ------------------------------------------------------------------------------------ diffusion field
@pytest.mark.parametrize("start, target", [(0, 24), (6, 18), (12, 4)])
def test_diffusion_field_on_grid_is_harmonic_without_interior_minima(start, target):
    net = hand_map(*grid_graph(5))
    a = net.diffusion_field(start, target, method="solve")
    assert a.shape == (25,)
    assert float(a[start]) == 1.0 and float(a[target]) == 0.0
    assert int(a.argmax()) == start and int(a.argmin()) == target
    assert bool(((a >= 0) & (a <= 1)).all())
    adj = net.adjacency
    for i in range(25):
        if i in (start, target):
            continue
        nb = adj[i]
        # harmonic: the node's value is the mean of its neighbours' (tolerance 1e-12)
        assert abs(float(a[nb].mean() - a[i])) < 1e-12
        # no interior local minimum: a strictly lower neighbour — unless every neighbour equals the
        # node (a flat spot). Flat spots arise only by symmetry: a corner whose two neighbours mirror
        # each other about the start–target diagonal (node 0 for the plan 6 → 18). They are no trap:
        # the descent from the start never enters them (checked below).
        lower = bool((a[nb] < a[i] - 1e-12).any())
        flat = bool(((a[nb] - a[i]).abs() < 1e-12).all())
        assert lower or flat, (i, a[i], a[nb])
    path = descend(net, a, start, target, adj)
    assert path[-1] == target
    jac = net.diffusion_field(start, target, method="jacobi", tol=1e-13)
    torch.testing.assert_close(jac, a, atol=1e-6, rtol=0)
    # one batched call = the single plans
    both = net.diffusion_field(torch.tensor([start, target]), torch.tensor([target, start]))
    torch.testing.assert_close(both[0], a, atol=1e-12, rtol=0)
    torch.testing.assert_close(both[1], 1.0 - a, atol=1e-12, rtol=0)


def test_diffusion_field_disconnected_and_degenerate_cases_are_finite():
    nodes, adj = grid_graph(3)
    adj[4] = False
    adj[:, 4] = False  # node 4 isolated
    net = hand_map(nodes, adj)
    a = net.diffusion_field(0, 8)
    assert float(a[4]) == 0.0 and bool(torch.isfinite(a).all())
    # target unreachable: the start's component is a plateau at 1 (no downhill, the plan fails cleanly)
    b = net.diffusion_field(0, 4)
    assert bool(torch.isfinite(b).all()) and float(b[4]) == 0.0
    assert bool(((b[[0, 1, 2, 3, 5, 6, 7, 8]] - 1.0).abs() < 1e-12).all())
    c = net.diffusion_field(0, 0)
    assert bool((c == 0).all())
    u = net.plan_action(nodes[[0, 1]], b)
    assert bool((u == 0).all())  # no downhill edge: zero action, not NaN


# ------------------------------------------------------------------------------------ obstacles
WALL = [0.45, 0.55, -0.1, 0.7]


def test_inhibited_bridge_leaves_far_side_unreachable():
    # two 3×3 clusters, left x ∈ [0.1, 0.3], right x ∈ [0.7, 0.9], joined by one bridge edge across the wall
    left, ladj = grid_graph(3, 0.1, 0.3)
    right = left + torch.tensor([0.6, 0.0], dtype=F64)
    nodes = torch.cat((left, right))
    adj = torch.zeros(18, 18, dtype=torch.bool)
    adj[:9, :9] = ladj
    adj[9:, 9:] = ladj
    adj[5, 12] = adj[12, 5] = True  # (0.3, 0.2) — (0.7, 0.2) crosses the wall
    net = hand_map(nodes, adj)
    crossing = net.edges_crossing([WALL])
    assert crossing.sum() == 2 and bool(crossing[5, 12]) and bool(crossing[12, 5])
    # start on the left, target on the right: without inhibition the descent takes the bridge
    free = net.diffusion_field(0, 17)
    path = descend(net, free, 0, 17, net.adjacency)
    assert path[-1] == 17 and (5, 12) in zip(path, path[1:])
    # with the bridge inhibited the far side is cut off: it holds only the sink (constant 0) and the
    # start's side is a plateau at 1 — nothing is downhill, so the plant is never sent into the wall
    cut = net.diffusion_field(0, 17, inhibited=crossing)
    assert bool((cut[9:] == 0).all()) and bool(((cut[:9] - 1).abs() < 1e-12).all())
    usable = net.conductance(crossing)
    assert not bool(usable[5, 12]) and not bool(usable[12, 5])
    assert descend(net, cut, 0, 17, usable) == [0]
    u = net.plan_action(nodes[[0, 5]], cut, inhibited=crossing)
    assert bool((u == 0).all())


def test_inhibition_routes_the_descent_around_the_wall():
    # 6×6 lattice over [0, 1]²: the wall x ∈ [0.45, 0.55], y ≤ 0.7 cuts the edges x: 0.4 → 0.6 at y ≤ 0.6
    nodes, adj = grid_graph(6, 0.0, 1.0)
    net = hand_map(nodes, adj)
    crossing = net.edges_crossing([WALL])
    assert int(crossing.sum()) // 2 == 4
    start, target = 2, 3  # (0.4, 0) and (0.6, 0): neighbours through the wall
    plain = net.diffusion_field(start, target)
    assert descend(net, plain, start, target, net.adjacency) == [start, target]  # straight through
    field = net.diffusion_field(start, target, inhibited=crossing)
    usable = net.conductance(crossing)
    path = descend(net, field, start, target, usable)
    assert path[-1] == target
    assert not any(bool(crossing[i, j]) for i, j in zip(path, path[1:]))
    assert max(float(nodes[p, 1]) for p in path) >= 0.8  # it went over the top of the wall
    # the planner's interneurons see no current on inhibited edges
    e = net.interneurons(field, crossing)
    assert bool((e[crossing] == 0).all()) and bool((e >= 0).all())
    # node blocking (option): nodes whose cells meet the wall lose all their GCs
    blocked = net.nodes_covering([WALL])
    assert bool(blocked[[2, 3, 8, 9]].all()) and not bool(blocked[[0, 5, 30, 35]].any())


def test_edges_crossing_segment_geometry():
    nodes = torch.tensor([[0.1, 0.5], [0.9, 0.5], [0.1, 0.9], [0.9, 0.9], [0.5, 0.2], [0.5, 0.8]], dtype=F64)
    adj = torch.zeros(6, 6, dtype=torch.bool)
    for i, j in [(0, 1), (2, 3), (4, 5), (0, 2)]:
        adj[i, j] = adj[j, i] = True
    net = hand_map(nodes, adj)
    hit = net.edges_crossing([[0.4, 0.6, 0.3, 0.6]])
    # 0–1 passes through the box, 2–3 above it, 4–5 (vertical, parallel to x-faces) through it, 0–2 beside it
    assert bool(hit[0, 1]) and not bool(hit[2, 3]) and bool(hit[4, 5]) and not bool(hit[0, 2])
    assert torch.equal(hit, hit.T)
    assert not bool(net.edges_crossing([]).any())


# ------------------------------------------------------------------------------------ control connections
def _reference_attribution(nodes: torch.Tensor, adj: torch.Tensor, q: torch.Tensor, qdot: torch.Tensor):
    """Winner and best-cosine neighbour of each pair (a plain loop, independent of the map's code)."""
    out = []
    for b in range(q.shape[0]):
        i = int(((nodes - q[b]) ** 2).sum(-1).argmin())
        best, j = -2.0, -1
        for k in adj[i].nonzero().squeeze(-1).tolist():
            e = nodes[k] - nodes[i]
            c = float(e @ qdot[b]) / (float(e.norm()) * float(qdot[b].norm()))
            if c > best:
                best, j = c, k
        out.append((i, j if best > 0 else -1))
    return out


@pytest.mark.parametrize("kappa", [False, True])
def test_hebbian_control_connections_are_running_means(kappa):
    nodes, adj = grid_graph(3)
    net = hand_map(nodes, adj, kappa=kappa, edge_time=0.05)
    gen = torch.Generator().manual_seed(3)
    tau = 0.05
    sums: dict[tuple[int, int], torch.Tensor] = {}
    counts: dict[tuple[int, int], int] = {}
    for _ in range(3):  # three batches: η = 1/n_ij carries over between calls
        q = torch.rand(400, 2, generator=gen, dtype=F64)
        u = 2.0 * torch.rand(400, 2, generator=gen, dtype=F64) - 1.0
        q_to = q + tau * u  # the drift-free plant q̇ = u
        net.learn_controls(q, q_to, u, tau)
        qdot = (q_to - q) / tau
        for b, (i, j) in enumerate(_reference_attribution(nodes, adj, q, qdot)):
            if j < 0:
                continue
            scale = float((q_to[b] - q[b]) @ (nodes[j] - nodes[i])) / float((q_to[b] - q[b]).norm() ** 2)
            value = u[b] * (scale if kappa else 1.0)
            sums[(i, j)] = sums.get((i, j), torch.zeros(2, dtype=F64)) + value
            counts[(i, j)] = counts.get((i, j), 0) + 1
    assert len(counts) == int(adj.sum())  # every directed edge got data
    for (i, j), n_ij in counts.items():
        assert int(net.cc_count[i, j]) == n_ij
        # W_ij → the mean of the (κ-rescaled) actions attributed to i→j, tolerance 1e-6 (it is ~1e-15)
        torch.testing.assert_close(net.cc_action[i, j], sums[(i, j)] / n_ij, atol=1e-6, rtol=0)
    assert int(net.cc_count.sum()) == sum(counts.values())
    if kappa:
        # κ-rescaled: W_ij moves the plant q̇ = u along (about) the whole edge in edge_time
        for i, j in counts:
            along = float(net.cc_action[i, j] @ (nodes[j] - nodes[i])) * 0.05 / float((nodes[j] - nodes[i]).norm() ** 2)
            assert 0.5 < along < 1.0


def test_local_affine_readout_recovers_affine_inverse_with_drift():
    a_mat = torch.tensor([[1.5, 0.3], [-0.2, 0.8]], dtype=F64)
    drift = torch.tensor([0.3, -0.1], dtype=F64)
    nodes, adj = grid_graph(4)
    net = hand_map(nodes, adj, kappa=False, ridge=1e-9)
    gen = torch.Generator().manual_seed(5)
    q = torch.rand(6000, 2, generator=gen, dtype=F64)
    u = 2.0 * torch.rand(6000, 2, generator=gen, dtype=F64) - 1.0
    qdot = u @ a_mat.T + drift
    net.learn_controls(q, q + 0.05 * qdot, u, 0.05)
    q_test = torch.rand(200, 2, generator=gen, dtype=F64)
    v = torch.randn(200, 2, generator=gen, dtype=F64)
    expected = torch.linalg.solve(a_mat, (v - drift).T).T  # u = P v + s with P = A⁻¹, s = −A⁻¹ b
    # the edge means and node means lie exactly on the affine map; the ridge (1e-9) biases by ~1e-8
    torch.testing.assert_close(net(q_test, v), expected, atol=1e-5, rtol=0)
    cov = net.coverage(q_test)
    assert bool(((cov > 0) & (cov <= 1)).all())


# ------------------------------------------------------------------ read-outs on the bioreactor
BIO_LOW, BIO_HIGH, BIO_QDOT = [0.05, 0.55], [0.35, 0.95], 0.05


def _bioreactor_pairs(gen: torch.Generator, batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``q`` uniform over the bioreactor's operating region, ``q̇`` uniform in ±0.05, ``u`` its exact inverse."""
    from sdsnet.plants import Bioreactor

    low, high = torch.tensor(BIO_LOW, dtype=F64), torch.tensor(BIO_HIGH, dtype=F64)
    q = low + (high - low) * torch.rand(batch, 2, generator=gen, dtype=F64)
    qdot = BIO_QDOT * (2.0 * torch.rand(batch, 2, generator=gen, dtype=F64) - 1.0)
    return q, qdot, Bioreactor().inverse(q, qdot)


@pytest.fixture(scope="module")
def bioreactor_maps() -> dict[str, PDAMap]:
    """One 64-node map per local model, learnt from 150 × 256 pairs of the exact inverse (seeded)."""
    maps = {}
    for local_q in (False, True):
        net = PDAMap(2, 2, BIO_LOW, BIO_HIGH, units=64, anneal_steps=20000, fit="correlation", local_q=local_q)
        gen = torch.Generator().manual_seed(1)
        for _ in range(150):
            net.update(*_bioreactor_pairs(gen, 256))
        maps["local_q" if local_q else "affine_in_qdot"] = net
    return maps


def _relative_error(net: PDAMap) -> float:
    q, qdot, u = _bioreactor_pairs(torch.Generator().manual_seed(123), 4096)
    return float((net(q, qdot) - u).pow(2).mean().sqrt() / u.pow(2).mean().sqrt())


# (local model, read-out, blend) -> the relative RMS error bound against the exact inverse. Measured
# (64 nodes, seeded): affine in q̇ only 0.063 / 0.042 / 0.050 (nearest / blend 3 / smooth), with the
# state term (local_q) 0.018 / 0.016 / 0.020; the bounds leave a factor of 1.5-1.9.
READOUT_BOUNDS = {
    ("affine_in_qdot", "nearest", 1): 0.10,
    ("affine_in_qdot", "nearest", 3): 0.07,
    ("affine_in_qdot", "smooth", 1): 0.08,
    ("local_q", "nearest", 1): 0.03,
    ("local_q", "nearest", 3): 0.03,
    ("local_q", "smooth", 1): 0.03,
}


@pytest.mark.parametrize(("local", "readout", "blend"), list(READOUT_BOUNDS), ids=lambda v: str(v))
def test_each_readout_approximates_the_bioreactor_inverse(bioreactor_maps, local, readout, blend):
    net = bioreactor_maps[local]
    net.readout, net.blend = readout, blend
    try:
        error = _relative_error(net)
    finally:
        net.readout, net.blend = "nearest", 1
    assert error < READOUT_BOUNDS[(local, readout, blend)], f"{local}/{readout}/{blend}: {error:.4f}"


def test_smooth_readout_is_continuous_in_q_and_the_winner_take_all_one_is_not(bioreactor_maps):
    """Along a fine line through the map (crossing many cells), a step of h in q changes the smooth
    read-out by O(h) — at most 20 h ‖u‖_∞ (measured 2.1 h ‖u‖_∞) — while the winner's read-out jumps
    (measured 0.039, 540 h ‖u‖_∞) where the winner changes."""
    net = bioreactor_maps["local_q"]
    steps = 20001
    s = torch.linspace(0.0, 1.0, steps, dtype=F64).unsqueeze(-1)
    q = torch.tensor([0.08, 0.6], dtype=F64) + s * torch.tensor([0.24, 0.3], dtype=F64)
    qdot = torch.tensor([[0.01, -0.02]], dtype=F64).expand(steps, -1)
    h = float((q[1] - q[0]).norm() / torch.tensor([0.3, 0.4], dtype=F64).norm())  # a step in normalised units
    net.readout = "smooth"
    u_smooth = net(q, qdot)
    net.readout = "nearest"
    u_nearest = net(q, qdot)
    scale = float(u_smooth.abs().max())
    jump_smooth = float((u_smooth[1:] - u_smooth[:-1]).abs().max())
    jump_nearest = float((u_nearest[1:] - u_nearest[:-1]).abs().max())
    assert jump_smooth < 20 * h * scale, (jump_smooth, h, scale)
    assert jump_nearest > 1e-3 > jump_smooth
    # and it stays affine in q̇ (the SDS read-out's contract): p(q, a + b) − p(q, a) = p(q, b) − p(q, 0)
    net.readout = "smooth"
    a, b = torch.full((5, 2), 0.01, dtype=F64), torch.full((5, 2), -0.02, dtype=F64)
    zero = torch.zeros_like(a)
    torch.testing.assert_close(net(q[:5], a + b) - net(q[:5], a), net(q[:5], b) - net(q[:5], zero))
    net.readout = "nearest"


def test_local_q_needs_the_correlation_fit_and_legacy_readout_names_still_load():
    with pytest.raises(ValueError, match="network.local_q=true needs network.fit=correlation"):
        PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], fit="connections", local_q=True)
    with pytest.raises(ValueError, match="network.readout='fancy'"):
        PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], readout="fancy")
    legacy = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], readout="correlation")  # a checkpoint's config from before `fit`
    assert legacy.local_fit.fit == "correlation" and legacy.readout == "nearest"


# ------------------------------------------------------------------------------------ GDL
def test_neural_gas_spreads_nodes_and_connects_near_neighbours():
    units = 30
    net = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=units, anneal_steps=6000, seed=0)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(6000, 2, generator=gen, dtype=F64)
    test = torch.rand(20000, 2, generator=torch.Generator().manual_seed(99), dtype=F64)
    hexagonal = 2 * 0.0802 / units  # asymptotic optimum: hexagonal cells, E‖x − w‖² = 2 G / N
    before = float(net._sqdist(test).min(-1).values.mean())
    for k in range(0, 6000, 256):
        net.learn_geometry(x[k : k + 256])
    after = float(net._sqdist(test).min(-1).values.mean())
    assert before > 1.5 * hexagonal  # random initial prototypes
    assert after < 1.3 * hexagonal  # measured 1.10 × (border cells cost the rest)
    w = net.nodes_q()
    dist = torch.cdist(w, w) + 10 * torch.eye(units, dtype=F64)
    nearest = dist.min(dim=1).values.mean()
    ii, jj = torch.triu(net.adjacency, 1).nonzero(as_tuple=True)
    lengths = (w[ii] - w[jj]).norm(dim=-1)
    assert float(lengths.max()) < 2.2 * float(nearest)  # measured 1.8 ×: only near neighbours
    assert units - 1 <= net.num_edges() <= 3 * units - 6  # connected, and planar like a Delaunay graph
    assert net.components(net.adjacency).unique().numel() == 1


def test_gng_grows_to_units():
    net = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=20, gdl="gng", gng_insert_every=50)
    assert net.num_units() == 2
    x = torch.rand(3000, 2, generator=torch.Generator().manual_seed(1), dtype=F64)
    for k in range(0, 3000, 256):
        net.learn_geometry(x[k : k + 256])
    assert net.num_units() == 20
    assert net.adjacency.shape == (20, 20) and net.cc_action.shape == (20, 20, 2)
    assert float(net._sqdist(x).min(-1).values.mean()) < 2.0 * 2 * 0.0802 / 20


def _reference_edges(adj, age, winner, runner_up, max_age):
    """Competitive Hebbian learning one sample at a time, on Python lists (independent of ``graph``)."""
    adj, age = adj.tolist(), age.tolist()
    for a, b, t in zip(winner, runner_up, max_age):
        n = len(adj)
        for j in range(n):
            if adj[a][j]:
                age[a][j] += 1
        adj[a][b] = adj[b][a] = True
        age[a][b] = 0
        for j in range(n):
            if adj[a][j] and age[a][j] > t:
                adj[a][j] = adj[j][a] = False
            age[j][a] = age[a][j]
    return torch.tensor(adj), torch.tensor(age)


def test_batched_edges_are_the_sample_by_sample_result():
    gen = torch.Generator().manual_seed(4)
    deaths = 0
    for _ in range(150):
        n = int(torch.randint(3, 10, (1,), generator=gen))
        k = int(torch.randint(1, 50, (1,), generator=gen))
        adj = torch.rand(n, n, generator=gen) < 0.4
        adj = (adj | adj.T) & ~torch.eye(n, dtype=torch.bool)
        age = torch.triu(torch.randint(0, 5, (n, n), generator=gen), 1)
        age = (age + age.T) * adj
        winner = torch.randint(0, n, (k,), generator=gen)
        runner_up = (winner + torch.randint(1, n, (k,), generator=gen)) % n
        max_age = 0.5 + 5.0 * torch.rand(k, generator=gen, dtype=F64)  # short lives: edges die and come back
        valid = torch.rand(k, generator=gen) < 0.8
        ks = valid.nonzero().squeeze(-1)
        want_adj, want_age = _reference_edges(
            adj, age, winner[ks].tolist(), runner_up[ks].tolist(), max_age[ks].tolist()
        )
        got_adj, got_age = adj.clone(), age.clone()
        touched, alive = graph.connect_winners_batch(got_adj, got_age, winner, runner_up, max_age, valid)
        assert torch.equal(got_adj, want_adj) and torch.equal(got_age, want_age)
        assert torch.equal(got_adj.view(-1)[touched], alive)  # the edges it reports, in their new state
        assert bool((got_adj == adj).view(-1).index_fill(0, touched, True).all())  # and only those changed
        deaths += int((adj & ~got_adj).sum())
    assert deaths > 0


def _reference_neural_gas(w, x, eps, lam):
    """Neural gas one sample at a time (every node moves by ε exp(−rank/λ); ties ranked by index)."""
    w = w.clone()
    ranks = torch.arange(w.shape[0], dtype=F64)
    winners, best = [], []
    for xk, e, l in zip(x, eps.tolist(), lam.tolist()):
        diff = xk - w
        d, order = torch.sort((diff * diff).sum(-1), stable=True)
        h = torch.empty_like(ranks)
        h[order] = e * torch.exp(torch.clamp(ranks * (-1.0 / l), min=-700.0))
        w += h[:, None] * diff
        winners.append(order[:2])
        best.append(d[0])
    return w, torch.stack(winners), torch.stack(best)


@pytest.mark.parametrize("done", [0, 900, 1900, 5000])  # wide neighbourhood ... annealed to the winner alone
def test_neural_gas_is_the_sample_by_sample_result(done):
    schedule = gdl.NeuralGasSchedule.checked((0.5, 0.005), (10.0, 0.01), (20.0, 200.0), 2000)
    gen = torch.Generator().manual_seed(done)
    w0 = 0.1 + 0.8 * torch.rand(30, 2, generator=gen, dtype=F64)
    x = torch.rand(300, 2, generator=gen, dtype=F64)
    valid = torch.rand(300, generator=gen) < 0.9
    eps, lam, _ = schedule.at(done, valid)
    ks = valid.nonzero().squeeze(-1)
    want, pairs, want_best = _reference_neural_gas(w0, x[ks], eps[ks], lam[ks])
    w = w0.clone()
    best, winner, runner_up = gdl.neural_gas(w, x, valid, eps, lam)
    assert gdl.winner_only(w0, x, valid, eps, lam) == (done >= 1900)  # (the coordinates are >= 0.1)
    assert torch.equal(w, want)
    assert torch.equal(winner[ks], pairs[:, 0]) and torch.equal(runner_up[ks], pairs[:, 1])
    assert torch.equal(best[ks], want_best)
    if done >= 1900:  # the batched rounds and the loop give the same numbers
        looped = w0.clone()
        weights = gdl.rank_weights(eps, lam, 30) * valid[:, None].to(F64)
        for xk, gk in zip(x, weights):
            diff = xk - looped
            order = torch.sort((diff * diff).sum(-1), stable=True).indices
            looped += gk[torch.argsort(order)][:, None] * diff
        assert torch.equal(looped, w)


def test_neural_gas_near_zero_coordinates_fall_back_to_the_loop(monkeypatch):
    """Annealed, with prototypes on both sides of 0: the batched rounds hold while every coordinate a
    prototype takes stays clear of 0; a winner pulled next to 0 (where a rank-1 update would not round
    away) sends the batch through the loop instead, with the loop's numbers either way."""
    schedule = gdl.NeuralGasSchedule.checked((0.5, 0.005), (10.0, 0.01), (20.0, 200.0), 100)
    gen = torch.Generator().manual_seed(2)
    w0 = torch.rand(20, 2, generator=gen, dtype=F64) - 0.5
    x = torch.rand(200, 2, generator=gen, dtype=F64) - 0.5
    valid = torch.ones(200, dtype=torch.bool)
    eps, lam, _ = schedule.at(1000, valid)
    w0[3, 0] = 1e-20  # clear of the bound (~3e-28), but the first sample drags it to ~1e-30
    x[0] = w0[3]
    x[0, 0] = (1e-30 - w0[3, 0] * (1 - float(eps[0]))) / float(eps[0])
    took = []
    rounds, loop_weights = gdl.winner_take_all, gdl.rank_weights
    monkeypatch.setattr(gdl, "winner_take_all", lambda *a: took.append("rounds") or rounds(*a))
    monkeypatch.setattr(gdl, "rank_weights", lambda *a: took.append("loop") or loop_weights(*a))
    for case in ("near zero", "clear"):
        w = w0.clone()
        gdl.neural_gas(w, x, valid, eps, lam)
        assert torch.equal(w, _reference_neural_gas(w0, x, eps, lam)[0]), case
        x[0] = w0[0] + 0.01
    assert took == ["rounds", "loop", "rounds"]  # the first batch fell back to the loop


def test_an_update_keeps_only_what_it_changes(monkeypatch):
    """The guard keeps aside the rows a step touches, not the map: a batch of 16 on a 150-node map keeps
    well under a tenth of the state (the control connections alone are N² rows)."""
    net = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=150, anneal_steps=500, seed=0)
    gen = torch.Generator().manual_seed(1)
    q = torch.rand(600, 2, generator=gen, dtype=F64)
    u = 2 * torch.rand(600, 2, generator=gen, dtype=F64) - 1
    plant = Rotation2D()
    for k in range(0, 600, 200):
        net.update(q[k : k + 200], plant.f(q[k : k + 200], u[k : k + 200]), u[k : k + 200])
    kept = []
    keep = base.Journal.keep

    def counting(self, t, rows=None):  # noqa: ANN001
        keep(self, t, rows)
        kept.append(self.records[-1][2].numel())

    monkeypatch.setattr(base.Journal, "keep", counting)
    stats = net.update(q[:16], plant.f(q[:16], u[:16]), u[:16])
    assert stats["rejected"] == 0.0
    total = sum(t.numel() for t in net.state_dict().values())
    assert 0 < sum(kept) < 0.1 * total


def test_masked_pairs_are_left_out():
    net, kw = _trained("neural_gas")
    twin = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], **kw)
    twin.load_state_dict(net.state_dict())
    gen = torch.Generator().manual_seed(8)
    q = torch.rand(40, 2, generator=gen, dtype=F64)
    qdot = torch.randn(40, 2, generator=gen, dtype=F64)
    u = torch.randn(40, 2, generator=gen, dtype=F64)
    mask = torch.rand(40, generator=gen) < 0.5
    stats = net.update_tensors(q, qdot, u, mask=mask)
    assert all(isinstance(v, torch.Tensor) for k, v in stats.items() if k != "units")  # nothing read back
    twin.update(q[mask], qdot[mask], u[mask])
    for key, value in twin.state_dict().items():
        assert torch.equal(net.state_dict()[key], value), key
    assert net.update_tensors(q, qdot, u, mask=torch.zeros(40, dtype=torch.bool))["rejected"] == 0.0
    assert int(net.rejected) == 0 and int(net.updates) == int(twin.updates)  # an empty mask counts nothing


# ------------------------------------------------------------------------------------ contract
def _trained(gdl: str, seed: int = 0) -> tuple[PDAMap, dict]:
    kw = dict(units=25, gdl=gdl, anneal_steps=2000, seed=seed, gng_insert_every=40)
    net = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], **kw)
    gen = torch.Generator().manual_seed(seed)
    q = torch.rand(2000, 2, generator=gen, dtype=F64)
    u = 2 * torch.rand(2000, 2, generator=gen, dtype=F64) - 1
    plant = Rotation2D()
    for k in range(0, 2000, 250):
        net.update(q[k : k + 250], plant.f(q[k : k + 250], u[k : k + 250]), u[k : k + 250])
    return net, kw


@pytest.mark.parametrize("gdl", ["neural_gas", "gng"])
def test_save_restore_bit_identical(gdl, tmp_path):
    net, kw = _trained(gdl)
    path = tmp_path / "map.pt"
    torch.save(net.state_dict(), path)
    fresh = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], **{**kw, "seed": 7})
    fresh.load_state_dict(torch.load(path, weights_only=True))
    for key, value in net.state_dict().items():
        assert torch.equal(fresh.state_dict()[key], value), key
    gen = torch.Generator().manual_seed(11)
    q = torch.rand(64, 2, generator=gen, dtype=F64)
    v = torch.randn(64, 2, generator=gen, dtype=F64)
    assert torch.equal(fresh(q, v), net(q, v))
    assert torch.equal(fresh.diffusion_field(0, 5), net.diffusion_field(0, 5))
    # and both continue identically
    u = 2 * torch.rand(64, 2, generator=gen, dtype=F64) - 1
    net.update(q, v, u)
    fresh.update(q, v, u)
    for key, value in net.state_dict().items():
        assert torch.equal(fresh.state_dict()[key], value), key


def test_batch_independence_finite_far_outside_and_coverage():
    net, _ = _trained("neural_gas")
    assert isinstance(net, LearnedInverse) and net.num_units() == 25
    gen = torch.Generator().manual_seed(2)
    q = torch.rand(16, 2, generator=gen, dtype=F64)
    v = torch.randn(16, 2, generator=gen, dtype=F64)
    whole = net(q, v)
    rows = torch.cat([net(q[k : k + 1], v[k : k + 1]) for k in range(16)])
    torch.testing.assert_close(whole, rows, atol=1e-14, rtol=0)
    far = torch.tensor([[1e6, -1e6], [-1e9, 3.0], [0.5, 1e12]], dtype=F64)
    out = net(far, torch.full_like(far, 1e6))
    assert out.shape == (3, 2) and bool(torch.isfinite(out).all())
    assert bool((net.coverage(far) < 1e-6).all())
    cov = net.coverage(q)
    assert bool(((cov >= 0) & (cov <= 1)).all()) and float(cov.mean()) > 0.3
    blended = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=25, blend=3)
    blended.load_state_dict(net.state_dict())
    assert bool(torch.isfinite(blended(far, far)).all())
    # planner read-out is batched and finite too
    field = net.diffusion_field(torch.tensor([0, 3]), torch.tensor([7, 9]))
    for mode in ("action", "velocity"):
        u = net.plan_action(q[:2], field, mode=mode)
        assert u.shape == (2, 2) and bool(torch.isfinite(u).all())


@pytest.mark.parametrize("read_back", [True, False], ids=["cpu-read", "where"])
def test_update_guard_filters_and_restores(read_back, monkeypatch):
    monkeypatch.setattr(base.Journal, "read_back_on_cpu", read_back)  # False: the GPU's way (no host read)
    net, _ = _trained("neural_gas")
    before = {k: v.clone() for k, v in net.state_dict().items()}
    nan = torch.full((4, 2), float("nan"), dtype=F64)
    assert net.update(nan, nan, nan) == {"rejected": 1.0}
    assert int(net.rejected) == 1
    # two huge actions on the same edge overflow its running sum: the step is undone and counted
    q = torch.tensor([[0.5, 0.5], [0.5, 0.5]], dtype=F64)
    qdot = torch.tensor([[1.0, 0.0], [1.0, 0.0]], dtype=F64)
    u = torch.full((2, 2), 1e308, dtype=F64)
    assert net.update(q, qdot, u)["rejected"] == 1.0
    assert int(net.rejected) == 2
    for key, value in before.items():
        if key not in ("rejected",):
            assert torch.equal(net.state_dict()[key], value), key
    # rows with non-finite entries are dropped, the rest is learnt
    q3 = torch.tensor([[0.2, 0.2], [float("inf"), 0.1]], dtype=F64)
    stats = net.update(q3, torch.ones(2, 2, dtype=F64), torch.ones(2, 2, dtype=F64))
    assert stats["rejected"] == 0.0 and int(net.updates) == int(before["updates"]) + 1
    assert bool(torch.isfinite(net(q3[:1], q3[:1])).all())


BAD_HYPER = [
    ({"units": 1}, "network.units"),
    ({"gdl": "som"}, "network.gdl"),
    ({"ng_eps": [0.5, 0.0]}, "network.ng_eps"),
    ({"ng_lambda": [10.0]}, "network.ng_lambda"),
    ({"edge_age": [-1, 10]}, "network.edge_age"),
    ({"anneal_steps": 0}, "network.anneal_steps"),
    ({"gng_eps_b": 1.5}, "network.gng_eps_b"),
    ({"gng_age_max": 0}, "network.gng_age_max"),
    ({"ridge": -1.0}, "network.ridge"),
    ({"blend": 0}, "network.blend"),
    ({"edge_time": 0.0}, "network.edge_time"),
    ({"kappa": "yes"}, "network.kappa"),
    ({"coverage_width": -0.1}, "network.coverage_width"),
    ({"input": "generic"}, "network.input"),
]


@pytest.mark.parametrize("kw, key", BAD_HYPER, ids=[k for _, k in BAD_HYPER])
def test_bad_hyper_parameters_name_the_key(kw, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], **kw)


# ------------------------------------------------------------------------------------ plant
def test_rotation2d_dynamics_and_walls():
    plant = Rotation2D(walls=[[0.48, 0.52, 0.0, 0.7]])
    q = torch.tensor([[0.125, 0.4], [0.6, 0.9]], dtype=F64)
    theta = 0.8 * torch.sin(2 * math.pi * q[:, 0])
    c, s = torch.cos(theta), torch.sin(theta)
    d = 1 + 0.5 * q[:, 1]
    expected = torch.stack((torch.stack((c * d, -s), -1), torch.stack((s * d, c), -1)), -2)
    torch.testing.assert_close(plant.A(q), expected, atol=1e-15, rtol=0)
    u = torch.tensor([[0.3, -0.7], [1.0, 0.2]], dtype=F64)
    torch.testing.assert_close(plant.f(q, u), (expected @ u.unsqueeze(-1)).squeeze(-1), atol=1e-15, rtol=0)
    torch.testing.assert_close(plant.inverse(q, plant.f(q, u)), u, atol=1e-14, rtol=0)
    # freezing: moving right from x = 0.45 at y = 0.3 stops before the wall; above it (y = 0.8) it passes
    start = torch.tensor([[0.45, 0.3], [0.45, 0.8], [0.98, 0.5]], dtype=F64)
    push = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]], dtype=F64)
    push = plant.inverse(start, push)  # q̇ = (1, 0) at the start
    end, contact = plant.move(start, push, 0.2, substeps=40, return_contact=True)
    assert contact.tolist() == [True, False, True]
    assert 0.47 < float(end[0, 0]) < 0.48 and float(end[1, 0]) > 0.6
    assert float(end[2, 0]) < 1.0  # border
    assert not bool(plant.blocked(end).any())
    assert plant.blocked(torch.tensor([[0.5, 0.5], [0.5, 0.75], [1.2, 0.5]], dtype=F64)).tolist() == [True, False, True]
    with pytest.raises(ValueError, match="plant.walls"):
        Rotation2D(walls=[[0.5, 0.4, 0.0, 1.0]])
    copy = plant.with_params(rotation=0.0)
    assert copy.walls == plant.walls


# ------------------------------------------------------------------------------------ the experiment
def _compose(overrides: list[str], config_name: str = "train"):
    return compose_config(["experiment=pda_obstacles", "output.tensorboard=false", *overrides], config_name)


SMALL = ["network.units=40", "experiment.babbling_steps=10000", "experiment.pairs=40"]
TINY = ["network.units=20", "experiment.babbling_steps=2000", "experiment.pairs=10", "output.figure=false"]
PLANNING = (  # the metrics of the planning episodes (evaluate reports them too; learning keys only in a run)
    "success_rate",
    "success_rate_no_inhibition",
    "success_rate_new_obstacle",
    "success_rate_new_obstacle_unsignalled",
    "median_steps",
    "median_path_ratio",
    "median_steps_no_inhibition",
    "median_path_ratio_no_inhibition",
    "pairs",
    "pairs_crossing_wall",
    "pairs_new_obstacle",
    "success_rate_crossing_wall",
    "inhibited_edges",
    "blocked_nodes",
    "units",
    "edges",
)


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_pda_obstacles_end_to_end_learns_and_the_checkpoint_evaluates(tmp_path):
    run_dir = tmp_path / "run"
    metrics, objects = train(_compose(SMALL), run_dir)
    # 40 nodes, 10 000 babbling steps, seed 0: measured 0.875 with the wall's GCs inhibited (0.40 without).
    # Under-trained maps stay below the threshold (measured: 300 steps 0.575, 1000 steps 0.725, 3000 steps
    # 0.70; big cells make some pairs easy), so ≥ 0.8 means the map was learnt
    assert metrics["success_rate"] >= 0.8
    assert metrics["success_rate"] > metrics["success_rate_no_inhibition"]
    assert metrics["units"] == 40 and metrics["edges"] > 40 and metrics["babbling_steps"] == 10000
    for key in ("success_rate_new_obstacle", "median_steps", "median_path_ratio", "wall_s", "learn_s"):
        assert metrics[key] is None or math.isfinite(metrics[key])
    assert isinstance(objects["experiment"], PdaObstacles) and objects["network"] is objects["experiment"].network
    for name in ("metrics.json", "config.yaml", "checkpoint.pt", "pda_obstacles.png"):
        assert (run_dir / name).is_file(), name
    assert json.loads((run_dir / "metrics.json").read_text()) == metrics
    ckpt = read_checkpoint(run_dir / "checkpoint.pt")
    assert ckpt["model_class"].endswith(".PDAMap") and ckpt["controller_state"] == {}
    assert ckpt["network_region"] == [[0.0, 0.0], [1.0, 1.0]]
    assert ckpt["network_kwargs"] == {"anneal_steps": 10000}
    assert ckpt["config"]["experiment"]["_target_"] == "sdsnet.experiments.pda.obstacles.PdaObstacles"
    restored = PDAMap(2, 2, [0.0, 0.0], [1.0, 1.0], units=40)
    restored.load_state_dict(ckpt["model_state"])
    assert restored.num_edges() == metrics["edges"]
    rebuilt = rebuild_network(ckpt)  # what evaluate does: the class, sizes, region and anneal_steps from the file
    assert isinstance(rebuilt, PDAMap) and rebuilt.num_edges() == metrics["edges"]

    # evaluate: the saved map plans the same pairs (no babbling) to the same numbers
    cfg = _compose([*SMALL, f"checkpoint={run_dir / 'checkpoint.pt'}", "output.figure=false"], "evaluate")
    again, objects = evaluate(cfg, tmp_path / "eval")
    assert {k: again[k] for k in PLANNING} == {k: metrics[k] for k in PLANNING}
    assert "babbling_steps" not in again and again["checkpoint"] == str(run_dir / "checkpoint.pt")
    assert not (tmp_path / "eval" / "checkpoint.pt").exists()

    # the command line without experiment=: the checkpoint's own experiment, with the loaded map
    out = tmp_path / "cli"
    cmd = [sys.executable, "scripts/evaluate.py", f"checkpoint={run_dir / 'checkpoint.pt'}", f"hydra.run.dir={out}"]
    cmd += ["output.tensorboard=false", "output.figure=false"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    cli = json.loads((out / "metrics.json").read_text())
    assert cli["experiment"] == "pda_obstacles"
    assert {k: cli[k] for k in PLANNING} == {k: metrics[k] for k in PLANNING}


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_pda_obstacles_deterministic_and_validated(tmp_path):
    tiny = [*TINY, "output.checkpoint=false"]
    a, _ = train(_compose(tiny), tmp_path / "a")
    b, _ = train(_compose(tiny), tmp_path / "b")
    for key in a:
        if key not in ("wall_s", "learn_s"):
            assert a[key] == b[key], key
    for override, key in [
        ("experiment.babbling_steps=0", "experiment.babbling_steps"),
        ("experiment.inhibition=walls", "experiment.inhibition"),
        ("experiment.readout=field", "experiment.readout"),
        ("experiment.walls=[[0.5,0.4,0.0,0.7]]", "experiment.walls"),
        ("experiment.new_obstacle=[1.2,1.4,0.2,0.4]", r"experiment.new_obstacle\[0\]"),
        ("experiment.tau=-0.05", "experiment.tau"),
        ("experiment.margin=0.3", "experiment.margin"),
        ("network.units=1", "network.units"),
        ("plant=bioreactor", "plant="),
        ("network=rbf", "network="),
    ]:
        with pytest.raises(ValueError, match=key.replace(".", r"\.")):
            train(_compose([*tiny, override]), tmp_path / "bad")
    assert not (tmp_path / "bad").exists()  # refused before the run directory is made
    with pytest.raises(Exception, match="babbling_steps"):  # the schema: a wrong type fails at compose time
        _compose([*tiny, "experiment.babbling_steps=many"])
    with pytest.raises(Exception, match="wals"):  # ... and so does an unknown key
        _compose([*tiny, "experiment.wals=[]"])


def test_pda_obstacles_schema_and_smoke_budget(tmp_path):
    cfg = _compose(["debug=smoke", "network.units=20"])
    experiment = prepare(cfg)  # built and validated, nothing run
    assert isinstance(experiment, PdaObstacles) and isinstance(experiment.settings, Settings)
    s = experiment.settings
    assert (s.babbling_steps, s.pairs) == (2000, 10)  # experiment.smoke
    assert s.walls == [(0.48, 0.52, 0.0, 0.7)] and s.new_obstacle == [(0.64, 0.84, 0.25, 0.55)]
    assert experiment.network.num_nodes == 20 and not (tmp_path / "smoke").exists()
    metrics, _ = train(cfg, tmp_path / "smoke")
    assert metrics["pairs"] == 10 and metrics["babbling_steps"] == 2000
    assert sorted(p.name for p in (tmp_path / "smoke").iterdir()) == ["checkpoint.pt", "config.yaml", "metrics.json"]


def test_pda_obstacles_no_checkpoint_when_disabled(tmp_path):
    metrics, _ = train(_compose([*TINY, "output.checkpoint=false"]), tmp_path)
    assert metrics["units"] == 20
    assert (tmp_path / "metrics.json").is_file() and not (tmp_path / "checkpoint.pt").exists()
    assert not list(tmp_path.glob("*.pt")) and not list(tmp_path.glob(".checkpoint*"))


# ------------------------------------------------------------------ the native (C) kernels: the torch numbers
needs_native = pytest.mark.skipif(native.library() is None, reason="no C compiler: the torch paths run")


@needs_native
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_native_neural_gas_is_the_torch_loop(monkeypatch, n):
    """The C loop moves the prototypes and picks winners and runners-up bit for bit as the torch loop,
    with ties (samples on a node, nodes on each other), left-out samples, and small λ (where it ranks and
    moves only the nodes whose step does not round away)."""
    gen = torch.Generator().manual_seed(n)
    for big_n, count, lam in [(2, 30, 1.0), (9, 200, 3.0), (40, 300, 10.0), (150, 64, 0.05), (60, 400, 0.5)]:
        w0 = torch.rand(big_n, n, generator=gen, dtype=F64)
        w0[1] = w0[0]
        x = torch.rand(count, n, generator=gen, dtype=F64) * 1.4 - 0.2
        x[::7] = w0[0]
        w0[-1, 0] = 1e-30 * (lam < 1)  # near 0: a small step there still counts (only the top ranks are skipped)
        valid = torch.rand(count, generator=gen) > 0.1
        eps = 0.5 * torch.rand(count, generator=gen, dtype=F64)
        lam_k = torch.full((count,), lam, dtype=F64)
        out = []
        for enabled in (False, True):
            monkeypatch.setattr(native, "ENABLED", enabled)
            w = w0.clone()
            out.append((w, *gdl.neural_gas(w, x, valid, eps, lam_k)))
        for a, b in zip(*out):
            assert torch.equal(a, b), (big_n, count)


@needs_native
def test_native_edges_are_connect_winners_batch():
    """The C edges: the same adjacency and ages as ``connect_winners_batch``, the dead edges it reports,
    and what it keeps aside undoes it."""
    gen = torch.Generator().manual_seed(1)
    for _ in range(100):
        big_n, count = int(torch.randint(2, 30, (1,), generator=gen)), int(torch.randint(0, 150, (1,), generator=gen))
        adj = torch.rand(big_n, big_n, generator=gen) < 0.2
        adj = (adj | adj.T).fill_diagonal_(False)
        age = torch.triu(torch.randint(0, 30, (big_n, big_n), generator=gen), 1)
        age = age + age.T
        winner = torch.randint(0, big_n, (count,), generator=gen)
        runner_up = (winner + torch.randint(1, big_n, (count,), generator=gen)) % big_n
        max_age = 1 + 20 * torch.rand(count, generator=gen, dtype=F64)
        valid = torch.rand(count, generator=gen) > 0.1
        a1, g1, a2, g2 = adj.clone(), age.clone(), adj.clone(), age.clone()
        touched, alive = graph.connect_winners_batch(a1, g1, winner, runner_up, max_age, valid)
        dead, (index, adj0, age0) = native.connect_winners(a2, g2, winner, runner_up, max_age, valid)
        assert torch.equal(a1, a2) and torch.equal(g1, g2)
        assert sorted(dead.tolist()) == sorted(touched[~alive].tolist())
        a2.view(-1).index_copy_(0, index, adj0)
        g2.view(-1).index_copy_(0, index, age0)
        assert torch.equal(a2, adj) and torch.equal(g2, age)


@needs_native
def test_native_nearest_is_argmin():
    """Distances and the k nearest nodes as ``squared_distances`` and k ``argmin`` passes give them, also
    with ties and non-finite distances."""
    from sdsnet.models.base import squared_distances
    from sdsnet.models.pda import readout

    gen = torch.Generator().manual_seed(2)
    cases = [
        (torch.rand(300, n, generator=gen, dtype=F64), torch.rand(big_n, n, generator=gen, dtype=F64))
        for n, big_n in [(1, 2), (2, 150), (3, 7), (4, 20)]
    ]
    rows = [[3.0, math.nan, 1.0, math.nan], [2.0, 2.0, 1.0, 1.0], [math.inf, 1.0, math.inf], [math.inf] * 3]
    cases += [(torch.zeros(1, 1, dtype=F64), torch.tensor(r, dtype=F64).sqrt().unsqueeze(-1)) for r in rows]
    for x, w in cases:
        ref = squared_distances(x, w)
        for k in range(1, min(3, w.shape[0]) + 1):
            values, indices = readout._nearest_k(ref, k)
            d2, v, i = native.nearest(x, w, k)
            assert torch.equal(d2.nan_to_num(-1.0), ref.nan_to_num(-1.0))
            assert torch.equal(v.nan_to_num(-1.0), values.nan_to_num(-1.0)) and torch.equal(i, indices)


def _learn_main_job_map(steps: int = 6) -> tuple[PDAMap, list[torch.Tensor]]:
    """The main job's map (smooth read-out, correlation fit with the state) learning a few batches, read as
    the online loop reads it (twice at each state, then the loss of the pairs learnt there)."""
    net = PDAMap(
        2,
        2,
        [0.0, 0.0],
        [1.0, 1.0],
        units=60,
        anneal_steps=400,
        fit="correlation",
        local_q=True,
        readout="smooth",
        neighbour_weight=0.5,
        seed=3,
    )
    gen = torch.Generator().manual_seed(4)
    plant = Rotation2D()
    reads = []
    for _ in range(steps):
        q = torch.rand(64, 2, generator=gen, dtype=F64)
        u = 2 * torch.rand(64, 2, generator=gen, dtype=F64) - 1
        mask = torch.rand(64, generator=gen) > 0.2
        with torch.no_grad():
            reads += [net(q, u), net(q, 2 * u)]
        stats = net.update_tensors(q, plant.f(q, u), u, mask=mask)
        reads.append(stats["loss"])
    return net, reads


def test_the_native_kernels_and_the_blend_change_no_number(monkeypatch):
    """Learning and reading the map with the C kernels and the kept read-out blend gives the numbers of
    the torch paths with the blend made afresh at every read."""
    monkeypatch.setattr(native, "ENABLED", False)
    monkeypatch.setattr(PDAMap, "_smooth_blend", _fresh_blend)
    slow, slow_reads = _learn_main_job_map()
    monkeypatch.undo()
    fast, fast_reads = _learn_main_job_map()
    for key, value in slow.state_dict().items():
        assert torch.equal(fast.state_dict()[key], value), key
    assert all(torch.equal(a, b) for a, b in zip(slow_reads, fast_reads))


def _fresh_blend(self, q, x, theta, rows=None):  # noqa: ANN001, ANN202 - the blend as readout.smooth makes it
    from sdsnet.models.pda import readout

    return readout.smooth_blend(theta, self._sqdist(x), self.adjacency, self._width())


@needs_native
def test_native_best_edge_is_the_masked_max():
    """The winner's best-aligned edge as ``torch.where(adjacency[i], cos, −inf).max(-1)`` finds it: ties
    and NaN go to the first, a winner without edges gets ``(−inf, 0)``."""
    gen = torch.Generator().manual_seed(5)
    big_n, batch = 12, 400
    nodes = torch.rand(big_n, 2, generator=gen, dtype=F64)
    nodes[3] = nodes[2]  # an edge of length 0
    adj = torch.rand(big_n, big_n, generator=gen) < 0.3
    adj = (adj | adj.T).fill_diagonal_(False)
    adj[5] = adj[:, 5] = False
    i = torch.randint(0, big_n, (batch,), generator=gen)
    qdot = torch.randn(batch, 2, generator=gen, dtype=F64).round(decimals=1)  # ties in the cosines
    qdot[::9] = 0.0
    sq = (nodes * nodes).sum(-1)
    edge_len = (sq.unsqueeze(0) + sq.unsqueeze(1) - 2.0 * nodes @ nodes.T).clamp(min=0.0).sqrt()
    dot, own, speed = qdot @ nodes.T, (qdot * nodes[i]).sum(-1, keepdim=True), qdot.norm(dim=-1, keepdim=True)
    cos = (dot - own) / (edge_len[i] * speed).clamp(min=torch.finfo(F64).tiny)
    ref = torch.where(adj[i], cos, -math.inf).max(dim=-1)
    best, j = native.best_edge(dot, own, edge_len, speed, adj, i)
    assert torch.equal(best.nan_to_num(7.0), ref.values.nan_to_num(7.0)) and torch.equal(j, ref.indices)


@needs_native
def test_native_running_mean_is_the_torch_one(monkeypatch):
    """The C running means: the numbers of the batched torch ones (rows hit many times, left-out pairs)."""
    from sdsnet.models.pda import hebbian

    gen = torch.Generator().manual_seed(6)
    for rows, batch, mask in [(5, 300, True), (400, 64, False), (1, 7, True), (30, 0, False)]:
        mean_u, mean_xi = torch.randn(rows, 3, generator=gen, dtype=F64), torch.randn(rows, 2, generator=gen, dtype=F64)
        count = torch.randint(0, 5, (rows,), generator=gen)
        index = torch.randint(0, rows, (batch,), generator=gen)
        u, xi = torch.randn(batch, 3, generator=gen, dtype=F64), torch.randn(batch, 2, generator=gen, dtype=F64)
        keep = torch.rand(batch, generator=gen) > 0.3 if mask else None
        out = []
        for enabled in (False, True):
            monkeypatch.setattr(native, "ENABLED", enabled)
            state = (mean_u.clone(), mean_xi.clone(), count.clone())
            hebbian.running_mean(*state, index, u, xi, keep)
            out.append(state)
        assert all(torch.equal(a, b) for a, b in zip(*out))
