"""Plants: bioreactor equilibria / eigenvalues / Hopf point vs SPEC §1.2–§1.4, and the plant contract."""

from __future__ import annotations

import math

import pytest
import torch

from sdsnet.plants import Bioreactor, ControlAffinePlant, LinearPlant

F64 = torch.float64


def t(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=F64)


# ----------------------------------------------------------------------------- SPEC §1.3 equilibria

EQUILIBRIA = [
    # (u, v) -> (c1, c2), eigenvalues of the Jacobian there (SPEC §1.3 table)
    ((0.8012, 0.0004), (0.128698, 0.868820), complex(-0.0267, 1.7579)),
    ((1.0652, 0.0004), (0.173704, 0.797817), complex(0.1632, 1.6017)),
]


@pytest.mark.parametrize("u, q_expected, eig_expected", EQUILIBRIA)
def test_equilibrium_and_eigenvalues(u, q_expected, eig_expected):
    plant = Bioreactor()
    uu = t(u)
    q = plant.equilibrium(uu)
    # SPEC gives 6 digits: tolerance 1e-4 as specified (the computed values agree to ~5e-7)
    torch.testing.assert_close(q, t(q_expected), atol=1e-4, rtol=0)
    torch.testing.assert_close(q, t(q_expected), atol=1e-6, rtol=0)
    # f vanishes at the equilibrium (tolerance 1e-12, bisection to machine precision)
    assert plant.f(q, uu).abs().max().item() < 1e-12
    eig = torch.linalg.eigvals(plant.jacobian(q, uu)[0])
    eig = sorted(eig.tolist(), key=lambda z: z.imag)
    # SPEC gives 4 digits: tolerance 1e-4
    assert abs(eig[1] - eig_expected) < 1e-4
    assert abs(eig[0] - eig_expected.conjugate()) < 1e-4


CONTROLS = [
    # set-point -> (u*, v*), tolerance (SPEC §1.3: 6 digits for the targets, 4 digits for the start state)
    ((0.1287, 0.8688), (0.801221, 0.000470), 1e-6),
    ((0.1737, 0.7978), (1.065184, 0.000466), 1e-6),
    ((0.0737, 0.8760), (0.4969, 0.2722), 1e-4),
]


@pytest.mark.parametrize("q_star, u_expected, tol", CONTROLS)
def test_equilibrium_controls(q_star, u_expected, tol):
    plant = Bioreactor()
    qs = t(q_star)
    u = plant.equilibrium_controls(qs)
    torch.testing.assert_close(u, t(u_expected), atol=tol, rtol=0)
    # and q* is an equilibrium under them (tolerance 1e-12)
    assert plant.f(qs, u).abs().max().item() < 1e-12
    # round trip: the equilibrium for those controls is q* again (tolerance 1e-10)
    torch.testing.assert_close(plant.equilibrium(u), qs, atol=1e-10, rtol=0)


def analytic_jacobian(plant: Bioreactor, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """SPEC §1.2: J = [[−(u+v) + G1, G2], [G1 k, −(u+v) + G2 k + G k']]."""
    beta = plant.params["beta"].item()
    gamma = plant.params["gamma"].item()
    c1, c2 = q[:, 0], q[:, 1]
    flow = u[:, 0] + u[:, 1]
    e = torch.exp(c2 / gamma)
    g1 = (1 - c2) * e
    g2 = c1 * e * (-1 + (1 - c2) / gamma)
    g = c1 * g1
    k = (1 + beta) / (1 + beta - c2)
    dk = (1 + beta) / (1 + beta - c2) ** 2
    row1 = torch.stack((-flow + g1, g2), dim=-1)
    row2 = torch.stack((g1 * k, -flow + g2 * k + g * dk), dim=-1)
    return torch.stack((row1, row2), dim=-2)


def test_jacobian_matches_analytic_formula():
    plant = Bioreactor()
    gen = torch.Generator().manual_seed(1)
    q = 0.05 + 0.9 * torch.rand(8, 2, generator=gen, dtype=F64)
    u = torch.rand(8, 2, generator=gen, dtype=F64)
    # autograd vs closed form: tolerance 1e-12 (both exact up to rounding)
    torch.testing.assert_close(plant.jacobian(q, u), analytic_jacobian(plant, q, u), atol=1e-12, rtol=1e-12)


def test_jacobian_j11_vanishes_at_equilibrium():
    plant = Bioreactor()
    u = t((0.8012, 0.0004), (1.0652, 0.0004), (0.9, 0.01))
    q = plant.equilibrium(u)
    jac = analytic_jacobian(plant, q, u)
    assert jac[:, 0, 0].abs().max().item() < 1e-12  # u + v = G1 at any equilibrium with c1 > 0
    torch.testing.assert_close(plant.jacobian(q, u), jac, atol=1e-12, rtol=1e-12)


def test_jacobian_uses_each_elements_parameters():
    # a batched plant: row i of the Jacobian must be that of a plant with element i's parameters
    gammas = [0.4, 0.48]
    plant = Bioreactor(params={"gamma": gammas})
    q = t((0.13, 0.86), (0.13, 0.86))
    u = t((0.8, 0.0004), (0.8, 0.0004))
    jac = plant.jacobian(q, u)
    for i, g in enumerate(gammas):
        alone = Bioreactor(params={"gamma": g}).jacobian(q[i : i + 1], u[i : i + 1])[0]
        torch.testing.assert_close(jac[i], alone, atol=1e-12, rtol=1e-12)


# ----------------------------------------------------------------------------- SPEC §1.4 Hopf point


def _max_real_eig(plant: Bioreactor, u: float, v: float = 0.0004) -> float:
    uu = t((u, v))
    q = plant.equilibrium(uu)
    return torch.linalg.eigvals(plant.jacobian(q, uu)[0]).real.max().item()


def test_hopf_sign_change():
    plant = Bioreactor()
    assert _max_real_eig(plant, 0.828) < 0
    assert _max_real_eig(plant, 0.830) > 0


def test_hopf_point_by_bisection():
    plant = Bioreactor()
    lo, hi = 0.828, 0.830
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _max_real_eig(plant, mid) < 0 else (lo, mid)
    u_h = 0.5 * (lo + hi)
    assert abs(u_h - 0.82893) < 1e-4  # SPEC §1.4, 5 digits: tolerance 1e-4
    # the equilibrium there and the frequency (SPEC §1.4: (0.13312, 0.86248), ω = 1.7538; 5 digits)
    uu = t((u_h, 0.0004))
    q = plant.equilibrium(uu)
    torch.testing.assert_close(q, t((0.13312, 0.86248)), atol=1e-4, rtol=0)
    omega = torch.linalg.eigvals(plant.jacobian(q, uu)[0]).imag.abs().max().item()
    assert abs(omega - 1.7538) < 1e-3


# ----------------------------------------------------------------------------- the plant contract

PLANTS = {
    "bioreactor": lambda: Bioreactor(),
    "bioreactor_batched_gamma": lambda: Bioreactor(params={"gamma": [0.4, 0.48, 0.5]}),
    "linear": lambda: LinearPlant(),
    "linear_redundant": lambda: LinearPlant(params={"A": [[1, 0, 1], [0, 1, 0]]}),  # m = 3 > n = 2
}


@pytest.fixture(params=list(PLANTS), ids=list(PLANTS))
def plant(request) -> ControlAffinePlant:
    return PLANTS[request.param]()


def _batch(plant: ControlAffinePlant) -> int:
    return plant.batch_size or 5


def random_state(plant: ControlAffinePlant, batch: int, seed: int = 0) -> torch.Tensor:
    """Random in-domain states: bioreactor c in (0.05, 0.95), linear plant in (-2, 2)."""
    gen = torch.Generator().manual_seed(seed)
    r = torch.rand(batch, plant.n, generator=gen, dtype=F64)
    if isinstance(plant, Bioreactor):
        return 0.05 + 0.9 * r
    return 4.0 * r - 2.0


def random_like(batch: int, dim: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, dim, generator=gen, dtype=F64)


def _element(plant: ControlAffinePlant, i: int) -> ControlAffinePlant:
    """Plant i of a batched plant (or the plant itself if its parameters are shared)."""
    if plant.batch_size is None:
        return plant
    return plant.with_params(
        **{k: (v[i] if v.dim() > len(plant.param_shape(k)) else v) for k, v in plant.params.items()}
    )


def test_shapes_and_dtype(plant):
    batch = _batch(plant)
    q = random_state(plant, batch)
    u = random_like(batch, plant.m, 1)
    b, a, f = plant.b(q), plant.A(q), plant.f(q, u)
    assert b.shape == (batch, plant.n)
    assert a.dim() == 3 and a.shape[0] in (1, batch) and a.shape[1:] == (plant.n, plant.m)
    assert f.shape == (batch, plant.n)
    for x in (b, a, f):
        assert x.dtype == F64
    # f = b + A u (a fused f must agree with the definition; tolerance 1e-13)
    torch.testing.assert_close(f, b + (a @ u.unsqueeze(-1)).squeeze(-1), atol=1e-13, rtol=1e-13)


def test_inverse_round_trip(plant):
    batch = _batch(plant)
    q = random_state(plant, batch)
    qdot = random_like(batch, plant.n, 2)
    p = plant.inverse(q, qdot)
    assert p.shape == (batch, plant.m)
    # b + A p(q, q̇) = q̇: tolerance 1e-10 (c1 >= 0.05 amplifies rounding by at most ~20)
    torch.testing.assert_close(plant.f(q, p), qdot, atol=1e-10, rtol=0)
    if plant.m > plant.n:
        # the least-norm right inverse: p lies in the row space of A, p = Aᵀ y
        a = plant.A(q).expand(batch, -1, -1)
        y = torch.linalg.lstsq(a.transpose(-1, -2), p.unsqueeze(-1)).solution
        torch.testing.assert_close((a.transpose(-1, -2) @ y).squeeze(-1), p, atol=1e-12, rtol=0)


def test_batch_independence(plant):
    batch = _batch(plant)
    q = random_state(plant, batch, seed=3)
    u = random_like(batch, plant.m, 4)
    qdot = random_like(batch, plant.n, 5)
    f, p = plant.f(q, u), plant.inverse(q, qdot)
    for i in range(batch):
        single = _element(plant, i)
        # same row alone: tolerance 1e-15 relative (bit-identical up to vectorised-vs-scalar libm)
        torch.testing.assert_close(single.f(q[i : i + 1], u[i : i + 1])[0], f[i], atol=1e-15, rtol=1e-15)
        torch.testing.assert_close(single.inverse(q[i : i + 1], qdot[i : i + 1])[0], p[i], atol=1e-14, rtol=1e-14)
    # changing one row leaves the others untouched
    q2 = q.clone()
    q2[0] = q2[0] * 0.5
    f2 = plant.f(q2, u)
    assert torch.equal(f2[1:], f[1:])


def test_finite_in_domain(plant):
    batch = _batch(plant)
    q = random_state(plant, batch, seed=7)
    u = random_like(batch, plant.m, 8)
    assert bool(plant.in_domain(q).all())
    for x in (plant.b(q), plant.A(q), plant.f(q, u), plant.inverse(q, u[:, : plant.n])):
        assert bool(torch.isfinite(x).all())


def test_in_domain_rejects_nan_and_outside(plant):
    batch = _batch(plant)
    q = random_state(plant, batch, seed=9)
    q[0, 0] = math.nan
    if batch > 1:
        q[1, 1] = plant.domain_high[1] + 1.0 if math.isfinite(plant.domain_high[1]) else math.inf
    if batch > 2:
        q[2, 0] = plant.domain_low[0] - 1.0 if math.isfinite(plant.domain_low[0]) else -math.inf
    inside = plant.in_domain(q)
    assert inside.shape == (batch,)
    assert inside.tolist() == [False] * min(batch, 3) + [True] * (batch - min(batch, 3))
    # the boundary itself is outside (open box)
    edge = random_state(plant, 1, seed=10)
    edge[0, 0] = plant.domain_low[0]
    assert not bool(plant.in_domain(edge)[0])


def test_clip(plant):
    boxed = plant.with_params()  # same parameters, no box
    u = t(*([[-1.0, 0.5, 2.0][: plant.m], [0.2, -0.1, -3.0][: plant.m]]))
    torch.testing.assert_close(boxed.clip(u), u, atol=0, rtol=0)  # no box: identity
    assert not boxed.has_box
    cls = type(plant)
    kwargs = {"params": dict(plant.params), "u_low": [0.0] * plant.m}
    clipped = cls(**kwargs)
    assert clipped.has_box
    expected = u.clamp(min=0.0)
    torch.testing.assert_close(clipped.clip(u), expected, atol=0, rtol=0)


def test_bioreactor_clip_u_low_zero():
    plant = Bioreactor(u_low=[0, 0])
    u = t((-1.0, 0.5), (0.2, -0.1), (0.3, 0.4))
    torch.testing.assert_close(plant.clip(u), t((0.0, 0.5), (0.2, 0.0), (0.3, 0.4)), atol=0, rtol=0)
    # the plant itself never clips inside f
    q = t((0.1, 0.8), (0.1, 0.8), (0.1, 0.8))
    torch.testing.assert_close(plant.f(q, u), Bioreactor().f(q, u), atol=0, rtol=0)


def test_per_element_parameters():
    batched = Bioreactor(params={"gamma": [0.4, 0.48]})
    assert batched.batch_size == 2
    scalar = Bioreactor(params={"gamma": 0.48})
    assert scalar.batch_size is None
    q = t((0.13, 0.86), (0.13, 0.86))
    u = t((0.8, 0.0004), (0.8, 0.0004))
    f = batched.f(q, u)
    torch.testing.assert_close(f[1], scalar.f(q[1:], u[1:])[0], atol=1e-15, rtol=1e-15)
    assert not torch.allclose(f[0], f[1])
    # equilibria per element (tolerance 1e-12)
    eq = batched.equilibrium(u)
    torch.testing.assert_close(eq[1], scalar.equilibrium(u[1:])[0], atol=1e-12, rtol=0)


def test_stacked_matches_explicit_batch():
    stacked = Bioreactor().stacked([{"gamma": 0.4}, {}])
    torch.testing.assert_close(stacked.params["gamma"], t(0.4, 0.48).reshape(-1), atol=0, rtol=0)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"params": {"gamma": 0.0}}, "gamma"),
        ({"params": {"gamma": -1.0}}, "gamma"),
        ({"params": {"gamma": [0.4, -0.1]}}, "gamma"),
        ({"params": {"gama": 0.48}}, "gama"),
        ({"params": {"gamma": math.nan}}, "gamma"),
        ({"u_low": [0.0]}, "u_low"),
        ({"u_high": [1.0, 1.0, 1.0]}, "u_high"),
        ({"u_low": [1.0, 0.0], "u_high": [0.5, 1.0]}, "u_low"),
    ],
)
def test_bioreactor_bad_params(kwargs, key):
    with pytest.raises(ValueError, match=key):
        Bioreactor(**kwargs)


@pytest.mark.parametrize(
    "params, key",
    [
        ({"A": [[1.0, 0.0], [2.0, 0.0]]}, "rank"),  # rank 1 < n
        ({"A": [[1.0], [0.0]]}, "plant.params.A"),  # m < n
        ({"B": [[1.0, 0.0]]}, "plant.params.B"),  # not square
        ({"C": 1.0}, "C"),
    ],
)
def test_linear_bad_params(params, key):
    with pytest.raises(ValueError, match=key):
        LinearPlant(params=params)
