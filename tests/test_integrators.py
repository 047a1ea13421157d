"""Euler and RK4 on the linear plant against the matrix-exponential closed form; step validation."""

from __future__ import annotations

import math

import pytest
import torch

from sdsnet.integrators import INTEGRATORS, get_integrator, integrate, substeps
from sdsnet.plants import LinearPlant

F64 = torch.float64
T_END = 1.0


@pytest.fixture
def setup():
    plant = LinearPlant(params={"B": [[-1.0, 1.0], [0.0, -2.0]], "A": [[1.0, 0.5], [0.0, 1.0]]})
    q0 = torch.tensor([[1.0, -1.0], [0.3, 0.7]], dtype=F64)
    u = torch.tensor([[0.5, 0.2], [-1.0, 0.0]], dtype=F64)
    return plant, q0, u


def _error(plant, q0, u, dt: float, method: str) -> float:
    steps = round(T_END / dt)
    q = integrate(plant.f, q0, u, dt, steps, method)
    return (q - plant.exact_solution(q0, u, T_END)).abs().max().item()


def test_exact_solution_matches_independent_matrix_exp(setup):
    plant, q0, u = setup
    bm = plant.params["B"]
    am = plant.params["A"]
    e = torch.linalg.matrix_exp(bm * T_END)
    # q(t) = e^{Bt} q0 + B⁻¹ (e^{Bt} − I) A u   (B invertible here)
    expected = (e @ q0.T).T + (torch.linalg.solve(bm, e - torch.eye(2, dtype=F64)) @ (am @ u.T)).T
    torch.testing.assert_close(plant.exact_solution(q0, u, T_END), expected, atol=1e-13, rtol=1e-13)
    # and it is a solution: q(0) = q0 (tolerance 1e-15)
    torch.testing.assert_close(plant.exact_solution(q0, u, 0.0), q0, atol=1e-15, rtol=0)


def test_exact_solution_singular_b():
    # a pure integrator q̇ = u: q(t) = q0 + t u (tolerance 1e-13)
    plant = LinearPlant(params={"B": [[0.0, 0.0], [0.0, 0.0]]})
    q0 = torch.tensor([[1.0, 2.0]], dtype=F64)
    u = torch.tensor([[0.5, -1.0]], dtype=F64)
    torch.testing.assert_close(plant.exact_solution(q0, u, 2.0), q0 + 2.0 * u, atol=1e-13, rtol=0)


def _observed_order(plant, q0, u, dt: float, method: str) -> float:
    return math.log2(_error(plant, q0, u, dt, method) / _error(plant, q0, u, dt / 2, method))


@pytest.mark.parametrize("dt", [0.02, 0.01])
def test_euler_first_order(setup, dt):
    plant, q0, u = setup
    order = _observed_order(plant, q0, u, dt, "euler")
    assert 0.9 <= order <= 1.1, order  # error ratio ≈ 2 when halving dt


@pytest.mark.parametrize("dt", [0.1, 0.05])
def test_rk4_fourth_order(setup, dt):
    plant, q0, u = setup
    order = _observed_order(plant, q0, u, dt, "rk4")
    assert 3.8 <= order <= 4.2, order  # error ratio ≈ 16 when halving dt


def test_rk4_accuracy(setup):
    plant, q0, u = setup
    assert _error(plant, q0, u, 0.01, "rk4") < 1e-9  # RK4, dt = 0.01 over t = 1: global error O(dt⁴)


def test_euler_one_step_is_explicit_euler(setup):
    plant, q0, u = setup
    q1 = integrate(plant.f, q0, u, 0.1, 1, "euler")
    torch.testing.assert_close(q1, q0 + 0.1 * plant.f(q0, u), atol=0, rtol=0)


def test_zero_steps_is_identity(setup):
    plant, q0, u = setup
    assert torch.equal(integrate(plant.f, q0, u, 0.1, 0, "rk4"), q0)


def test_unknown_integrator():
    assert set(INTEGRATORS) == {"euler", "rk4"}
    with pytest.raises(ValueError, match="sim.integrator"):
        get_integrator("midpoint")


@pytest.mark.parametrize(
    "dt, control_dt, expected", [(0.01, 0.5, 50), (0.01, 0.1, 10), (0.1, 0.1, 1), (0.001, 0.01, 10)]
)
def test_substeps(dt, control_dt, expected):
    assert substeps(dt, control_dt) == expected


@pytest.mark.parametrize(
    "dt, control_dt, key",
    [
        (0.01, 0.505, "control_dt"),  # not an integer multiple
        (0.01, 0.005, "control_dt"),  # below one step
        (0.0, 0.5, "sim.dt"),
        (-0.01, 0.5, "sim.dt"),
        (0.01, 0.0, "control_dt"),
        (math.nan, 0.5, "sim.dt"),
    ],
)
def test_substeps_rejects(dt, control_dt, key):
    with pytest.raises(ValueError, match=key):
        substeps(dt, control_dt)
