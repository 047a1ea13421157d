"""Inverse-dynamics models: analytic inverse, model mismatch as an additive perturbation, MixedInverse."""

from __future__ import annotations

import math

import pytest
import torch

from sdsnet.models import AnalyticInverse, InverseModel, MixedInverse
from sdsnet.plants import Bioreactor, ControlAffinePlant, LinearPlant

F64 = torch.float64

PLANTS = {
    "bioreactor": lambda: Bioreactor(),
    "bioreactor_batched_gamma": lambda: Bioreactor(params={"gamma": [0.4, 0.48, 0.5]}),
    "linear": lambda: LinearPlant(),
    "linear_redundant": lambda: LinearPlant(params={"A": [[1, 0, 1], [0, 1, 0]]}),
}


def _states(plant: ControlAffinePlant, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    batch = plant.batch_size or 6
    gen = torch.Generator().manual_seed(seed)
    r = torch.rand(batch, plant.n, generator=gen, dtype=F64)
    q = 0.05 + 0.9 * r if isinstance(plant, Bioreactor) else 4.0 * r - 2.0
    qdot = torch.randn(batch, plant.n, generator=gen, dtype=F64)
    return q, qdot


@pytest.mark.parametrize("name", list(PLANTS))
def test_analytic_round_trip(name):
    plant = PLANTS[name]()
    model = AnalyticInverse(plant)
    assert isinstance(model, InverseModel)
    assert (model.n, model.m) == (plant.n, plant.m)
    q, qdot = _states(plant)
    u = model(q, qdot)
    assert u.shape == (q.shape[0], plant.m)
    assert u.dtype == F64
    # the exact model inverts the plant: b + A p(q, q̇) = q̇ (tolerance 1e-10)
    torch.testing.assert_close(plant.f(q, u), qdot, atol=1e-10, rtol=0)


def test_mismatched_gamma_is_additive_perturbation():
    true = Bioreactor()
    model_plant = Bioreactor(params={"gamma": 0.48 / 1.13})
    model = AnalyticInverse(model_plant)
    q, qdot = _states(true, seed=1)
    err = true.b(q) + (true.A(q) @ model(q, qdot).unsqueeze(-1)).squeeze(-1) - qdot
    # A does not depend on γ, so D = I and the error is b_true − b_model (SPEC §1.2); tolerance 1e-12
    torch.testing.assert_close(err, true.b(q) - model_plant.b(q), atol=1e-12, rtol=0)
    assert err.abs().max().item() > 1e-2  # and the perturbation is not trivially zero


def test_model_does_not_alias_the_plant():
    plant = Bioreactor()
    model = AnalyticInverse(plant)
    plant.params["gamma"].fill_(0.3)  # mutating the plant after building the model
    assert model.gamma.item() == 0.48


def test_state_dict_holds_params_and_restores_exactly():
    source = AnalyticInverse(Bioreactor(params={"gamma": 0.48 / 1.13}))
    state = source.state_dict()
    assert set(state) == {"beta", "gamma", "S"}
    assert state["gamma"].item() == 0.48 / 1.13
    target = AnalyticInverse(Bioreactor(params={"gamma": 0.6}))
    q, qdot = _states(Bioreactor(), seed=2)
    assert not torch.equal(target(q, qdot), source(q, qdot))
    target.load_state_dict(state)
    assert torch.equal(target(q, qdot), source(q, qdot))  # bit-identical


def test_state_dict_linear_matrices():
    source = AnalyticInverse(LinearPlant(params={"A": [[2.0, 0.0], [0.0, 2.0]]}))
    assert set(source.state_dict()) == {"A", "B"}
    target = AnalyticInverse(LinearPlant())
    target.load_state_dict(source.state_dict())
    q, qdot = _states(LinearPlant(), seed=3)
    assert torch.equal(target(q, qdot), source(q, qdot))
    assert source.num_units() == 8


def test_mixed_inverse_picks_rows():
    exact = AnalyticInverse(Bioreactor())
    wrong = AnalyticInverse(Bioreactor(params={"gamma": 0.55}))
    choice = torch.tensor([0, 1, 1, 0, 1])
    mixed = MixedInverse([exact, wrong], choice)
    q, qdot = _states(Bioreactor(), seed=4)
    q, qdot = q[:5], qdot[:5]
    out = mixed(q, qdot)
    a, b = exact(q, qdot), wrong(q, qdot)
    for i, c in enumerate(choice.tolist()):
        assert torch.equal(out[i], (a if c == 0 else b)[i])
    # a single model: just that model
    assert torch.equal(MixedInverse([wrong], torch.zeros(5, dtype=torch.long))(q, qdot), b)
    # the sub-models' tensors are in the state dict, the choice is not
    assert set(mixed.state_dict()) == {f"models.{i}.{k}" for i in (0, 1) for k in ("beta", "gamma", "S")}


def test_mixed_inverse_validates():
    model = AnalyticInverse(Bioreactor())
    with pytest.raises(ValueError, match="at least one"):
        MixedInverse([], torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="choice"):
        MixedInverse([model], torch.tensor([0, 1]))


def test_singular_a_affects_only_its_row():
    # bioreactor at washout c1 = 0: det A = −c1 S = 0
    model = AnalyticInverse(Bioreactor())
    q = torch.tensor([[0.1, 0.8], [0.0, 0.8], [0.2, 0.5]], dtype=F64)
    qdot = torch.tensor([[0.01, -0.02], [0.01, -0.02], [0.03, 0.01]], dtype=F64)
    out = model(q, qdot)  # no exception
    assert not bool(torch.isfinite(out[1]).all())
    assert bool(torch.isfinite(out[[0, 2]]).all())
    clean = model(q[[0, 2]], qdot[[0, 2]])
    torch.testing.assert_close(out[[0, 2]], clean, atol=1e-15, rtol=1e-15)
    # the same through MixedInverse: the bad row of one model does not leak into rows of the other
    other = AnalyticInverse(Bioreactor(params={"gamma": 0.5}))
    mixed = MixedInverse([model, other], torch.tensor([0, 0, 1]))
    m = mixed(q, qdot)
    assert math.isfinite(m[0, 0].item()) and math.isfinite(m[2, 0].item())
    assert not bool(torch.isfinite(m[1]).all())
