"""``sim.compile=aot`` (``sdsnet.sim.aot``): when a built interval is reused, what a failed build leaves,
and (``-m slow``, ~20 s a build) that a reused or cached build gives the eager numbers.

Oracle: the eager rollout, to 1e-9 percentage points (as tests/test_compiled.py, which runs every
experiment both ways); a plant or controller whose values changed must be built again (its numbers
are then the eager ones for the new values, not the old build's).
"""

from __future__ import annotations

import sys

import pytest
import torch

from sdsnet.control import ProportionalField, SDSController
from sdsnet.control.noisy import NoisySDS
from sdsnet.models import AnalyticInverse
from sdsnet.plants import Bioreactor
from sdsnet.sim import Protocol, aot, rollout
from sdsnet.sim.aot import AotInterval, Fingerprint, cache_dir
from sdsnet.sim.compiled import check_compile

ROLLOUT = sys.modules["sdsnet.sim.rollout"]  # the module (``sdsnet.sim.rollout`` is also the function)
PCT_TOL = 1e-9


def _fig3_loop(batch: int, controller_cls=SDSController, gain: float = 1.0, mismatch: float = 1.13, **kwargs):  # noqa: ANN001, ANN202
    plant = Bioreactor()
    model = AnalyticInverse(plant.with_params(gamma=0.48 / mismatch))
    controller = controller_cls(model, ProportionalField(0.3), gain=gain, control_dt=0.5, **kwargs)
    q0 = torch.tensor([[0.0737, 0.8760]]).expand(batch, -1).double()
    setpoints = torch.tensor([[[0.1287, 0.8688]], [[0.1737, 0.7978]]]).double().expand(-1, batch, -1)
    return plant, controller, Protocol(q0, setpoints, phase_s=5.0)


@pytest.fixture
def fresh_aot(monkeypatch, tmp_path):  # noqa: ANN201
    """An empty in-process store and an empty disk cache for the rollout's ``aot`` kernels."""
    monkeypatch.setenv("SDSNET_AOT_CACHE", str(tmp_path / "aot"))
    aot = AotInterval(ROLLOUT.interval, n_tensors=12)
    monkeypatch.setattr(ROLLOUT, "_AOT", aot)
    return aot


@pytest.fixture
def exported_only(fresh_aot, monkeypatch):  # noqa: ANN001, ANN201
    """``fresh_aot`` with the AOTInductor build replaced by the exported graph itself (no compiler:
    the same inputs, outputs and baked-in constants as the library, in a second instead of ~20 s)."""

    def run_the_graph(program, metas):  # noqa: ANN001, ANN202
        module, no_noise = program.module(), metas[0][11] is None
        return lambda inputs: list(module(*inputs[:11], None, *inputs[11:]) if no_noise else module(*inputs))

    monkeypatch.setattr(aot, "_build", run_the_graph)
    return fresh_aot


def _both(plant, controller, protocol, **kwargs):  # noqa: ANN001, ANN202
    """The rollout under aot and eagerly (the controller reset by each)."""
    with torch.no_grad():
        fast = rollout(plant, controller, protocol, record=False, compile="aot", **kwargs)
        eager = rollout(plant, controller, protocol, record=False, compile=False, **kwargs)
    return fast, eager


def _same(fast, eager) -> None:  # noqa: ANN001
    assert torch.equal(fast.diverged, eager.diverged)
    fast_pct, eager_pct = fast.phase_end_error_pct, eager.phase_end_error_pct
    torch.testing.assert_close(fast_pct, eager_pct, rtol=0, atol=PCT_TOL, equal_nan=True)


def test_fingerprint_follows_values_not_objects():
    plant, controller, protocol = _fig3_loop(2)
    controller.reset(protocol.q0)
    lifted = {id(t) for t in (*controller.model._buffers.values(), *plant.params.values())}
    seen = Fingerprint(plant, controller, lifted)
    twin_plant, twin, _ = _fig3_loop(2)
    assert seen.matches(plant, controller) and seen.matches(twin_plant, twin)  # new objects built alike
    controller.w = controller.w + 1.0  # the episode's state (w, q_prev, and the gain Λ, one per
    controller.gain = torch.full((2,), 0.5)  # episode) are the kernel's inputs, not constants of it
    assert seen.matches(plant, controller)
    _, other_model, _ = _fig3_loop(2, mismatch=1.2)
    assert not seen.matches(plant, other_model)
    twin.model.gamma.mul_(1.1)  # changed in place
    assert not seen.matches(twin_plant, twin)
    twin.model.gamma.div_(1.1)
    assert seen.matches(twin_plant, twin)
    twin.control_dt = 0.25  # a Python number the graph bakes in
    assert not seen.matches(twin_plant, twin)
    assert not seen.matches(plant.with_params(gamma=0.5), controller)


class _Field(ProportionalField):  # a user's speed field: not an sdsnet class, not a module
    pass


def test_aot_rebuilds_for_a_user_class_with_other_values(exported_only):
    """A user's subclass is looked into like sdsnet's own: another field gain is another build (a
    reused one would give a bounded rollout where eager diverges)."""
    for gain, builds in ((0.3, 1), (0.3, 1), (3.0, 2)):
        plant, controller, protocol = _fig3_loop(2)
        controller.speed_field = _Field(gain)
        fast, eager = _both(plant, controller, protocol)
        assert exported_only.builds == builds
        _same(fast, eager)
    assert bool(eager.diverged.all())  # field gain 3 leaves the domain


def test_aot_follows_an_in_place_change_of_a_baked_constant(exported_only):
    plant, controller, protocol = _fig3_loop(2)
    fast, eager = _both(plant, controller, protocol)
    controller.model.gamma.mul_(1.1)  # the model's γ̃: a constant of the graph, changed in place
    again, eager_again = _both(plant, controller, protocol)
    assert exported_only.builds == 2
    _same(fast, eager), _same(again, eager_again)
    assert not torch.equal(again.phase_end_error_pct, fast.phase_end_error_pct)


def test_aot_runs_a_drifting_plant_eagerly_after_a_few_builds(exported_only, monkeypatch):
    monkeypatch.setattr(aot, "MAX_BUILDS_PER_ROLLOUT", 2)  # (4 by default: two exports saved here)
    plant, controller, protocol = _fig3_loop(2)
    schedule = lambda t: {"gamma": torch.tensor(0.48 + 1e-4 * t, dtype=torch.float64)}  # noqa: E731
    with pytest.warns(UserWarning, match=r"sim.compile=aot: this rollout's plant changed 2 times"):
        fast, eager = _both(plant, controller, protocol, plant_schedule=schedule)
    assert exported_only.builds == aot.MAX_BUILDS_PER_ROLLOUT
    _same(fast, eager)


class _LateState(SDSController):
    """An SDS that sets a second episode buffer only from its second act on (inside the traced interval)."""

    episode_keys = (*SDSController.episode_keys, "extra")

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.register_buffer("extra", None)

    def act(self, q, q_star, qdot=None, active=None):  # noqa: ANN001, ANN201
        if self.q_prev is not None:
            self.extra = q.clone()
        return super().act(q, q_star, qdot=qdot, active=active)


def test_aot_refuses_episode_state_set_inside_the_interval_and_leaks_nothing(exported_only):
    plant, controller, protocol = _fig3_loop(2, _LateState)
    with pytest.raises(RuntimeError, match=r"sim.compile=aot: .*_LateState sets its episode state \['extra'\]"):
        rollout(plant, controller, protocol, record=False, compile="aot")
    assert controller.extra is None and type(controller.w) is torch.Tensor  # no traced tensor left behind


def test_aot_choice_and_refusal():
    assert check_compile("aot") == "aot" and check_compile("AOT") == "aot"
    with pytest.raises(ValueError, match=r"sim.compile='maybe' is not known; allowed: auto, true, false, aot"):
        check_compile("maybe")
    plant, noisy, protocol = _fig3_loop(2, NoisySDS, input_noise=0.001)
    with pytest.raises(ValueError, match="sim.compile=aot: NoisySDS cannot be compiled"):
        rollout(plant, noisy, protocol, compile="aot")


def test_a_failed_build_says_so_and_leaves_nothing(fresh_aot, monkeypatch):
    def broken_build(program, package_path, inductor_configs):  # noqa: ANN001, ANN202
        with open(package_path, "wb") as half:
            half.write(b"half a library")
        raise OSError("the compiler ran out of disk")

    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", broken_build)
    plant, controller, protocol = _fig3_loop(1)
    with pytest.raises(
        RuntimeError, match=r"sim.compile=aot: .*Bioreactor.*SDSController.*out of disk.*sim.compile=true"
    ):
        rollout(plant, controller, protocol, record=False, compile="aot")
    assert list(cache_dir().iterdir()) == []  # neither the half-written file nor a final one


@pytest.mark.slow  # two AOTInductor builds (~20 s each with a cold cache)
def test_aot_reuses_a_build_only_for_the_same_values(fresh_aot):
    def run(gain: float, mismatch: float, compile: bool | str):  # noqa: ANN202
        plant, controller, protocol = _fig3_loop(3, gain=gain, mismatch=mismatch)
        with torch.no_grad():
            return rollout(plant, controller, protocol, record=False, compile=compile)

    cases = ((1.0, 1.13, 1), (1.0, 1.13, 1), (0.5, 1.13, 1), (1.0, 1.2, 2))  # (Λ, model mismatch, builds)
    for gain, mismatch, builds in cases:  # new objects alike, or another Λ (an input): reused
        fast, eager = run(gain, mismatch, "aot"), run(gain, mismatch, False)  # another model: built
        assert fast.compiled and fresh_aot.builds == builds
        torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=PCT_TOL)
    assert len(list(cache_dir().glob("*.pt2"))) == 2
    # a second process (a new store) loads the library from the disk: no new file, the same numbers;
    # a damaged file in the cache is built again
    ROLLOUT._AOT = second = AotInterval(ROLLOUT.interval, n_tensors=12)
    before = {p: p.stat().st_ino for p in cache_dir().glob("*.pt2")}  # a build would rename a new file in
    fast, eager = run(1.0, 1.2, "aot"), run(1.0, 1.2, False)
    assert second.builds == 1 and {p: p.stat().st_ino for p in cache_dir().glob("*.pt2")} == before
    torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=PCT_TOL)
    for path in before:
        path.write_bytes(b"not a library")
    ROLLOUT._AOT = third = AotInterval(ROLLOUT.interval, n_tensors=12)
    fast, eager = run(1.0, 1.13, "aot"), run(1.0, 1.13, False)
    assert third.builds == 1 and len(list(cache_dir().glob("*.pt2"))) == 2
    torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=PCT_TOL)


def test_the_disk_cache_keeps_the_most_recently_used(tmp_path, monkeypatch):
    import os

    monkeypatch.setattr(aot, "MAX_CACHED", 2)
    files = [tmp_path / f"{i}.pt2" for i in range(4)]
    for age, path in enumerate(reversed(files)):  # 0.pt2 the oldest
        path.write_bytes(b"x")
        os.utime(path, (1000.0 - age, 1000.0 - age))
    busy = tmp_path / "9.abc.tmp.pt2"  # another process's build in progress
    busy.write_bytes(b"x")
    aot._prune(tmp_path, keep=files[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0.pt2", "2.pt2", "3.pt2", "9.abc.tmp.pt2"]
