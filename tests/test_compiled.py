"""The compiled rollout (``sim.compile``): the same numbers as eager for every plant and controller,
one kernel per control interval (no graph break), and the ``auto`` policy.

Oracle: the eager rollout. Tolerance: float64 errors in % within 1e-9 percentage points (the two
paths differ only by the order of floating-point operations inside a fused kernel), the same diverged
set and the same divergence instants (exact: multiples of Δt_c).
"""

from __future__ import annotations

import math

import pytest
import torch
from conftest import compose_cfg

from sdsnet.control import ProportionalField, SDSController, StaticController
from sdsnet.control.baselines import DisturbanceObserver, PIController, TimeDelayControl
from sdsnet.control.noisy import NoisySDS
from sdsnet.models import AnalyticInverse
from sdsnet.plants import Bioreactor
from sdsnet.run.builders import simulate
from sdsnet.run.experiment import make_experiment
from sdsnet.sim import Protocol, rollout
from sdsnet.sim.compiled import AUTO_MIN_EAGER_S, check_compile, predicted_eager_s, use_compiled

PCT_TOL = 1e-9


def _both_ways(*overrides: str, choices: tuple[bool | str, ...] = (False, True)):  # noqa: ANN202
    """The experiment's own rollout (its setup, noise and events), eager and compiled."""
    cfg = compose_cfg(list(overrides))
    experiment = make_experiment(cfg)
    setup = getattr(experiment, "twin_setup", None) or experiment.setup
    results = []
    for choice in choices:
        run_cfg = cfg.copy()
        run_cfg.sim.compile = choice
        results.append(simulate(run_cfg, setup, generator=torch.Generator().manual_seed(0)))
    return results


def _assert_same(eager, fast) -> None:  # noqa: ANN001
    assert not eager.compiled and fast.compiled
    assert torch.equal(eager.diverged, fast.diverged)
    torch.testing.assert_close(fast.diverged_at_s, eager.diverged_at_s, rtol=0, atol=0, equal_nan=True)
    for name in ("phase_end_error_pct", "rms_error_pct"):
        a, b = getattr(eager, name), getattr(fast, name)
        torch.testing.assert_close(b, a, rtol=0, atol=PCT_TOL, equal_nan=True, msg=name)
    torch.testing.assert_close(fast.settle_time_s, eager.settle_time_s, rtol=0, atol=1e-12, equal_nan=True)
    torch.testing.assert_close(fast.control_tv, eager.control_tv, rtol=1e-8, atol=1e-12, equal_nan=True)
    # the recorded trajectories of the episodes that stayed bounded (a diverging one amplifies the
    # last-bit differences on its way out: there only the instant it left is compared, above)
    kept = ~eager.diverged
    a, b = eager.error_pct[:, kept], fast.error_pct[:, kept]
    torch.testing.assert_close(b, a, rtol=0, atol=PCT_TOL, equal_nan=True, msg="error_pct")
    torch.testing.assert_close(fast.u[:, kept], eager.u[:, kept], rtol=1e-9, atol=1e-12, equal_nan=True)


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
@pytest.mark.parametrize("choice", [True, "aot"], ids=["compiled", "aot"])
def test_fig3_compiled_equals_eager(choice):
    eager, fast = _both_ways("experiment=fig3", choices=(False, choice))
    _assert_same(eager, fast)
    assert float(fast.phase_end_error_pct.abs().max()) > 1.0  # the static case's large error is there too


@pytest.mark.slow
@pytest.mark.parametrize(
    "overrides",
    [
        ["experiment=fig3_clipped"],
        ["experiment=gain_limit"],  # some gains diverge: same elements, same instants
        ["experiment=arm_grasp", "plant=arm"],  # payload events mid-episode, a second-order plant
        ["experiment=fig3", "sim.measurement_noise=0.001"],  # sensor noise: the same draws
        ["experiment=fig3", "dtype=float32"],
        ["experiment=fig3", "sim.integrator=rk4"],
    ],
    ids=["fig3_clipped", "gain_limit", "arm_grasp", "noisy", "float32", "rk4"],
)
@pytest.mark.parametrize("choice", [True, "aot"], ids=["compiled", "aot"])  # aot: ~20 s a build, cold
def test_compiled_equals_eager_everywhere(overrides, choice):
    eager, fast = _both_ways(*overrides, choices=(False, choice))
    if "dtype=float32" in overrides:  # float32 rounding: the same to single precision
        torch.testing.assert_close(fast.phase_end_error_pct, eager.phase_end_error_pct, rtol=0, atol=1e-3)
        assert torch.equal(eager.diverged, fast.diverged)
        return
    _assert_same(eager, fast)
    if "experiment=gain_limit" in overrides:
        assert bool(eager.diverged.any()) and not bool(eager.diverged.all())


@pytest.mark.parametrize(
    "choices", [(False,), pytest.param((False, True), marks=pytest.mark.slow)], ids=["eager", "eager_and_compiled"]
)  # the compiled kernel's control_tv with -m slow (it compiles: ~8 s); test_fig3_compiled_equals_eager too
def test_control_tv_is_the_recorded_controls_total_variation(choices):
    """``control_tv`` against its definition on the recorded controls: ``Σ |u_k − u_{k−1}|`` over the
    control instants of the last ``tv_window_s`` of each phase (40 instants of 0.5 s for 20 s)."""
    cfg = compose_cfg(["experiment=fig3"])
    eager, *compiled = _both_ways("experiment=fig3", choices=choices)
    n_phases = eager.phase_end_error_pct.shape[0]
    per_phase = eager.u.shape[0] // n_phases
    window = round(20.0 / float(cfg.sim.control_dt))
    assert window == 40 < per_phase
    for p in range(n_phases):
        seg = eager.u[(p + 1) * per_phase - window : (p + 1) * per_phase]  # (window, B, m)
        expected = seg.diff(dim=0).abs().sum(0)
        torch.testing.assert_close(eager.control_tv[p], expected, rtol=1e-12, atol=1e-15)
        for fast in compiled:
            torch.testing.assert_close(fast.control_tv[p], expected, rtol=1e-8, atol=1e-12)
    assert float(eager.control_tv.max()) > 0.0  # SDS is still adjusting u late in the first phase


def _fig3_loop(batch: int, controller_cls=SDSController, **kwargs):  # noqa: ANN001, ANN202
    plant = Bioreactor()
    model = AnalyticInverse(plant.with_params(gamma=0.48 / 1.13))
    controller = controller_cls(model, ProportionalField(0.3), gain=1.0, control_dt=0.5, **kwargs)
    q0 = torch.tensor([[0.0737, 0.8760]]).expand(batch, -1).double()
    setpoints = torch.tensor([[[0.1287, 0.8688]], [[0.1737, 0.7978]]]).double().expand(-1, batch, -1)
    return plant, controller, Protocol(q0, setpoints, phase_s=5.0)


@pytest.mark.slow  # one compile (true) or build (aot, ~20 s cold) per controller
@pytest.mark.parametrize("choice", [True, "aot"], ids=["compiled", "aot"])
@pytest.mark.parametrize("controller_cls", [StaticController, PIController, DisturbanceObserver, TimeDelayControl])
def test_every_compilable_controller_compiled_equals_eager(controller_cls, choice):
    """SDS's comparison controllers (their own episode state: xi, d_hat, u_prev) under both compiled paths."""
    gain = {} if controller_cls is StaticController else {"gain": 1.0}
    results = []
    for compile in (False, choice):
        plant = Bioreactor()
        model = AnalyticInverse(plant.with_params(gamma=0.48 / 1.13))
        controller = controller_cls(model, ProportionalField(0.3), control_dt=0.5, **gain)
        q0 = torch.tensor([[0.0737, 0.8760], [0.08, 0.86], [0.07, 0.88]]).double()
        setpoints = torch.tensor([[[0.1287, 0.8688]], [[0.1737, 0.7978]]]).double().expand(-1, 3, -1)
        with torch.no_grad():
            results.append(rollout(plant, controller, Protocol(q0, setpoints, phase_s=10.0), compile=compile))
    _assert_same(*results)


@pytest.mark.slow  # a cold Inductor cache (a fresh clone: CI) makes these 10-30 s each; runs with -m slow
@pytest.mark.parametrize("batch", [1, 3])
def test_interval_compiles_once_without_graph_break(batch):
    """The bioreactor's SDS interval (controller + 50 fused Euler substeps + metrics) is one graph,
    compiled once per batch size: a second rollout (new plant, model, controller objects) adds none
    (a stride that flipped between intervals would recompile every call and fall back to eager)."""
    counters = torch._dynamo.utils.counters
    counters.clear()
    for run in range(2):
        plant, controller, protocol = _fig3_loop(batch)
        with torch.no_grad():
            result = rollout(plant, controller, protocol, record=False, compile=True)
        assert result.compiled and not bool(result.diverged.any())
        if run == 0:
            graphs = counters["stats"]["unique_graphs"]
            assert graphs <= 1  # 0 when an earlier test compiled this shape already
    assert counters["stats"]["unique_graphs"] == graphs
    assert dict(counters["graph_break"]) == {}


def test_auto_policy_and_clear_errors():
    # auto: a main-job sized rollout stays eager; a 10^6-plant robustness sweep compiles
    assert predicted_eager_s(4, 200, 50) < AUTO_MIN_EAGER_S
    assert predicted_eager_s(1_000_000, 200, 50) > AUTO_MIN_EAGER_S
    plant, controller, _ = _fig3_loop(1)
    assert not use_compiled("auto", controller, 4, 200, 50)
    assert use_compiled("auto", controller, 1_000_000, 200, 50)
    assert use_compiled(True, controller, 1, 1, 1) and not use_compiled(False, controller, 10**6, 10**4, 50)
    # online learning: the main job (64 plants x 12 episodes x 100 steps) stays eager, 1024 plants x 100
    # episodes compile (the network's update costs more than the simulation there)
    assert not use_compiled("auto", controller, 64, 1200, 50, learning=True)
    assert not use_compiled("auto", controller, 1024, 10_000, 50) and use_compiled(
        "auto", controller, 1024, 10_000, 50, learning=True
    )
    # a controller that draws noise inside act runs eagerly under auto and is refused under true
    _, noisy, protocol = _fig3_loop(2, NoisySDS, input_noise=0.001)
    assert not use_compiled("auto", noisy, 1_000_000, 200, 50)
    with pytest.raises(ValueError, match="sim.compile=true: NoisySDS cannot be compiled"):
        rollout(plant, noisy, protocol, compile=True)
    assert check_compile("true") is True and check_compile("auto") == "auto" and check_compile(False) is False
    with pytest.raises(ValueError, match=r"sim.compile='maybe' is not known; allowed: auto, true, false, aot"):
        check_compile("maybe")


def test_bad_compile_value_fails_before_work(tmp_path):
    from sdsnet.run import train

    cfg = compose_cfg(["experiment=fig3", "sim.compile=sometimes"], tmp_path)
    with pytest.raises(ValueError, match="sim.compile='sometimes'"):
        train(cfg, tmp_path)
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_compiled_equals_eager_and_cpu():
    """On CUDA the compiled interval (no host round trip inside it) matches the eager CUDA rollout and the CPU one."""
    runs = {}
    for device, choice in (("cpu", False), ("cuda", False), ("cuda", True), ("cuda", "aot")):
        cfg = compose_cfg(["experiment=fig3", f"device={device}"])
        setup = make_experiment(cfg).setup
        run_cfg = cfg.copy()
        run_cfg.sim.compile = choice
        runs[device, choice] = simulate(run_cfg, setup, generator=torch.Generator().manual_seed(0))
    _assert_same(runs["cuda", False], runs["cuda", True])
    _assert_same(runs["cuda", False], runs["cuda", "aot"])
    cpu, cuda = runs["cpu", False].phase_end_error_pct, runs["cuda", True].phase_end_error_pct.cpu()
    torch.testing.assert_close(cuda, cpu, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_online_learning_compiled_equals_eager(tmp_path):
    """The online loop's simulation half compiled (sim.compile=true) learns the same network: the same
    pairs, and evaluation errors equal to rounding (the paths differ in the last bits of each step)."""
    from sdsnet.run import train

    metrics = {}
    for choice in ("false", "true"):
        overrides = ["experiment=learn", "network=rbf", "debug=smoke", f"sim.compile={choice}"]
        cfg = compose_cfg(overrides, tmp_path / choice)
        metrics[choice], _ = train(cfg, tmp_path / choice)
    eager, fast = metrics["false"], metrics["true"]
    assert fast["learning"]["control_steps"] == eager["learning"]["control_steps"]
    for name, run in eager["runs"].items():
        a = torch.tensor(run["phase_end_error_pct"], dtype=torch.float64)
        b = torch.tensor(fast["runs"][name]["phase_end_error_pct"], dtype=torch.float64)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-6)


def _learner(network: str, choice: str):  # noqa: ANN202
    from sdsnet.experiments.learn import Learn

    overrides = [
        "experiment=learn_bioreactor", f"network={network}", "experiment.train.batch=32",
        "experiment.train.episode_s=10", "experiment.train.progress=false", f"sim.compile={choice}",
    ]  # fmt: skip
    return Learn(compose_cfg(overrides)).learner


@pytest.mark.slow  # two compiles per network (10-30 s each with a cold Inductor cache)
@pytest.mark.parametrize("network", ["rbf", "cmac"])
def test_compiled_learning_step_equals_eager(network):
    """Under sim.compile=true the network's guarded update runs compiled too (``compilable_update``):
    the same pairs and the same learnt network as eager, to rounding (CMAC: bit for bit; the RBF's
    features are summed in another order inside the fused kernel)."""
    runs = {}
    for choice in ("false", "true"):
        learner = _learner(network, choice)
        assert learner.compiled == (choice == "true") and learner.network.compilable_update
        rows = [learner.run_episode() for _ in range(learner.s.babble_episodes + 2)]
        runs[choice] = (learner, rows)
    (eager, eager_rows), (fast, fast_rows) = runs["false"], runs["true"]
    assert fast.control_steps == eager.control_steps
    for key, value in eager.network.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(fast.network.state_dict()[key], value, rtol=1e-9, atol=1e-12, msg=key)
        else:
            assert torch.equal(fast.network.state_dict()[key], value), key
    for a, b in zip(eager_rows, fast_rows):
        assert a.keys() == b.keys()
        for key in a:
            assert b[key] == pytest.approx(a[key], rel=1e-7, abs=1e-12), key


def test_compilable_update_needs_learn_with_a_mask():
    """A network that may compile its update learns with ``mask`` (the compiled guard does not check)."""
    import inspect

    import sdsnet.models as models
    from sdsnet.models.base import LearnedInverse

    found = [c for c in vars(models).values() if isinstance(c, type) and issubclass(c, LearnedInverse)]
    assert {"RBFInverse", "CMACInverse"} <= {c.__name__ for c in found if c.compilable_update}
    for cls in found:
        if cls.compilable_update:
            assert "mask" in inspect.signature(cls.learn).parameters, cls.__name__


@pytest.mark.slow  # compiles the plant's substeps (10-30 s with a cold Inductor cache)
@pytest.mark.parametrize("network", ["lwpr", "pda"])
def test_growing_network_learns_compiled_without_rebuilding_graphs(network):
    """A growing network (``grows``) under sim.compile=true: its act and update run eagerly and only the
    plant's substeps compile, so growth rebuilds no graph (one graph per phase, not one per growth).
    LWPR learns the eager network to rounding; the PDA map's discrete choices (winners, insertions)
    amplify last-bit differences of the substeps, so only its pairs are counted alike."""
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    runs = {}
    for choice in ("false", "true"):
        learner = _learner(network, choice)
        assert learner.network.grows and learner.compiled == (choice == "true")
        rows = [learner.run_episode() for _ in range(learner.s.babble_episodes + 2)]
        runs[choice] = (learner, rows)
    (eager, _), (fast, fast_rows) = runs["false"], runs["true"]
    frames = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    assert 0 < frames <= 4, f"{frames} graphs compiled"
    assert all(math.isfinite(row["learn/network_error_rel"]) for row in fast_rows)
    if network == "lwpr":
        assert fast.control_steps == eager.control_steps
        for key, value in eager.network.state_dict().items():
            other = fast.network.state_dict()[key]
            assert other.shape == value.shape, key
            if value.is_floating_point():
                torch.testing.assert_close(other, value, rtol=1e-9, atol=1e-12, msg=key)
