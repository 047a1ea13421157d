"""The plant contract check at build time (``ControlAffinePlant.check_contract``, issue 22 point 4).

A plant whose ``b``, ``A`` or ``f`` returns the wrong shape or dtype for a ``(B, n)`` state fails when
it is built, in one line naming the class, the method, what it returned and what was expected — not
with a broadcasting traceback from deep inside a rollout or the learning probe. Every shipped plant,
in every shipped experiment's config, passes it; it draws nothing from a random stream and is cheap.
"""

from __future__ import annotations

import time

import pytest
import torch
from omegaconf import DictConfig, open_dict
from torch import Tensor

from sdsnet.plants import Bioreactor, ControlAffinePlant
from sdsnet.run.builders import build_plant
from tests.conftest import EXPERIMENTS, compose_cfg, group_options

CPU = torch.device("cpu")


class ColumnDrift(Bioreactor):
    """``b`` built from ``self.scalar(...)``, a ``(B or 1, 1)`` column, and a ``(B, 1)`` slice: ``(B, 1)``."""

    def b(self, q: Tensor) -> Tensor:
        return self.scalar("gamma") * q[:, :1]


class RowDrift(Bioreactor):
    """The user's bug: a ``(1, 1)`` column against ``q[:, 0]``, a ``(B,)`` vector, broadcasts to ``(1, B)``."""

    def b(self, q: Tensor) -> Tensor:
        return self.scalar("gamma") * q[:, 0]


class FlatInput(Bioreactor):
    """``A`` without its control dimension: ``(B, n)`` instead of ``(B, n, m)``."""

    def A(self, q: Tensor) -> Tensor:
        return super().A(q)[..., 0]


class SingleDrift(Bioreactor):
    """``b`` in float32 on a float64 plant."""

    def b(self, q: Tensor) -> Tensor:
        return super().b(q).float()


class ShortField(Bioreactor):
    """A fused ``f`` that drops the second state: ``(B, 1)``."""

    def f(self, q: Tensor, u: Tensor) -> Tensor:
        return super().f(q, u)[:, :1]


class RaisingDrift(Bioreactor):
    """``b`` that reads a third state the plant does not have."""

    def b(self, q: Tensor) -> Tensor:
        return torch.stack((q[:, 0], q[:, 2]), dim=-1)


BROKEN = {
    ColumnDrift: "ColumnDrift.b returned shape (3, 1) for a (3, 2) state; expected (3, 2)",
    RowDrift: "RowDrift.b returned shape (1, 3) for a (3, 2) state; expected (3, 2)",
    FlatInput: "FlatInput.A returned shape (3, 2) for a (3, 2) state; expected (3, 2, 2) or (1, 2, 2)",
    SingleDrift: "SingleDrift.b returned dtype float32 for a (3, 2) state of a float64 plant; expected float64",
    ShortField: "ShortField.f returned shape (3, 1) for a (3, 2) state; expected (3, 2)",
}


def plant_cfg(cls: type[ControlAffinePlant]) -> DictConfig:
    """The main job's config with ``plant._target_`` set to ``cls`` (its own parameters kept)."""
    cfg = compose_cfg(["plant=bioreactor"])
    with open_dict(cfg):
        cfg.plant._target_ = f"{cls.__module__}.{cls.__qualname__}"
    return cfg


@pytest.mark.parametrize("cls", list(BROKEN), ids=lambda c: c.__name__)
def test_broken_plant_fails_in_one_line(cls: type[ControlAffinePlant]) -> None:
    with pytest.raises(ValueError) as direct:
        cls().check_contract()
    assert str(direct.value) == BROKEN[cls]
    with pytest.raises(ValueError) as built:
        build_plant(plant_cfg(cls), CPU, torch.float64)
    assert str(built.value) == BROKEN[cls]
    assert "\n" not in str(built.value)


def test_raising_method_is_named_in_one_line() -> None:
    with pytest.raises(ValueError) as built:
        build_plant(plant_cfg(RaisingDrift), CPU, torch.float64)
    message = str(built.value)
    assert message.startswith("RaisingDrift.b raised IndexError for a (3, 2) state: index 2 is out of bounds")
    assert "\n" not in message
    assert built.value.__cause__ is not None  # the original exception stays attached


def test_batch_avoids_the_state_and_control_sizes() -> None:
    """``batch`` equal to n (or m) would let a transposed ``(n, B)`` result pass: it is moved off them."""
    with pytest.raises(ValueError, match=r"^ColumnDrift.b returned shape \(3, 1\) for a \(3, 2\) state"):
        ColumnDrift().check_contract(batch=2)


def test_batched_plant_is_checked_at_its_own_batch() -> None:
    plant = Bioreactor(params={"gamma": [0.48, 0.5, 0.52, 0.54]})
    plant.check_contract()
    assert ColumnDrift(params={"gamma": [0.48, 0.5, 0.52, 0.54]}).batch_size == 4
    with pytest.raises(ValueError, match=r"^ColumnDrift.b returned shape \(4, 1\) for a \(4, 2\) state"):
        ColumnDrift(params={"gamma": [0.48, 0.5, 0.52, 0.54]}).check_contract()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=str)
@pytest.mark.parametrize("name", group_options("plant"))
def test_shipped_plants_pass(name: str, dtype: torch.dtype) -> None:
    plant = build_plant(compose_cfg([f"plant={name}"]), CPU, dtype)
    states = plant.contract_states(3)
    assert states.dtype == dtype and bool(plant.in_domain(states).all())
    rng = torch.get_rng_state()
    plant.check_contract()
    assert torch.equal(torch.get_rng_state(), rng)  # no random stream is consumed: a run's numbers are unchanged
    best = min(timed(plant.check_contract) for _ in range(5))
    assert best < 0.010, f"check_contract of plant={name} took {best * 1e3:.2f} ms"


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_plant_passes(experiment: str) -> None:
    cfg = compose_cfg([f"experiment={experiment}"])
    build_plant(cfg, CPU, torch.float64).check_contract()


@pytest.mark.parametrize("variant", group_options("variant"))
def test_every_variant_plant_passes(variant: str) -> None:
    build_plant(compose_cfg([f"variant={variant}"]), CPU, torch.float64).check_contract()


def timed(fn) -> float:  # noqa: ANN001
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start
