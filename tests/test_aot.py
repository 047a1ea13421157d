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
from sdsnet.sim import Protocol, rollout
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


def test_fingerprint_follows_values_not_objects():
    plant, controller, protocol = _fig3_loop(2)
    controller.reset(protocol.q0)
    seen = Fingerprint(plant, controller)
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
    before = {p: p.stat().st_mtime_ns for p in cache_dir().glob("*.pt2")}
    fast, eager = run(1.0, 1.2, "aot"), run(1.0, 1.2, False)
    assert second.builds == 1 and {p: p.stat().st_mtime_ns for p in cache_dir().glob("*.pt2")} == before
    torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=PCT_TOL)
    for path in before:
        path.write_bytes(b"not a library")
    ROLLOUT._AOT = third = AotInterval(ROLLOUT.interval, n_tensors=12)
    fast, eager = run(1.0, 1.13, "aot"), run(1.0, 1.13, False)
    assert third.builds == 1 and len(list(cache_dir().glob("*.pt2"))) == 2
    torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=PCT_TOL)


def test_the_disk_cache_keeps_the_most_recently_used(tmp_path, monkeypatch):
    import os

    from sdsnet.sim import aot

    monkeypatch.setattr(aot, "MAX_CACHED", 2)
    files = [tmp_path / f"{i}.pt2" for i in range(4)]
    for age, path in enumerate(reversed(files)):  # 0.pt2 the oldest
        path.write_bytes(b"x")
        os.utime(path, (1000.0 - age, 1000.0 - age))
    busy = tmp_path / "9.abc.tmp.pt2"  # another process's build in progress
    busy.write_bytes(b"x")
    aot._prune(tmp_path, keep=files[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0.pt2", "2.pt2", "3.pt2", "9.abc.tmp.pt2"]
