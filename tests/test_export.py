"""Controllers as modules and ``scripts/export.py``: ``SDSController.forward`` is ``act`` as a pure function;
the exported ``torch.export`` program of a main-job checkpoint reproduces the rollout's controls to
1e-12 (float64), runs without sdsnet importable, takes any batch size, and every shipped network
exports; bad input fails before anything is written."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch
from conftest import compose_cfg

from sdsnet.control import ProportionalField, SDSController, StaticController
from sdsnet.control.controllers import Controller
from sdsnet.models import AnalyticInverse
from sdsnet.plants import Bioreactor
from sdsnet.run import CheckpointError, export, train
from sdsnet.run.export import export_program
from sdsnet.run.rebuild import open_checkpoint
from sdsnet.sim import Protocol, rollout

F64 = torch.float64
TOL = 1e-12  # the bound in float64; the program runs the same aten ops, so the match is exact


@pytest.fixture(scope="module")
def main_job(tmp_path_factory):
    """A main-job checkpoint (PDA map, smoke budget) and its export with the default check."""
    run = tmp_path_factory.mktemp("main")
    train(compose_cfg(["debug=smoke", "output.checkpoint=true"], run), run)
    out = tmp_path_factory.mktemp("export")
    overrides = [f"checkpoint={run / 'checkpoint.pt'}", "check.episodes=16"]
    cfg = compose_cfg(overrides, out, config_name="export", outputs=True)
    metrics, objects = export(cfg, out)
    return run / "checkpoint.pt", out, metrics


def _replay(step, result, m: int) -> torch.Tensor:
    """The controls a program ``step(q, q_star, w, q_prev)`` gives along a recorded rollout: ``(K, B, m)``."""
    q0 = result.q[0]
    w = torch.zeros(q0.shape[0], m, dtype=q0.dtype)
    q_prev = torch.full_like(q0, math.nan)
    out = []
    for k in range(result.u.shape[0]):
        u, w = step(result.q[k], result.q_star[k], w, q_prev)
        out.append(u)
        q_prev = result.q[k]
    return torch.stack(out)


def _box(low: list[float], high: list[float], batch: int, gen: torch.Generator) -> torch.Tensor:
    lo, hi = torch.tensor(low, dtype=F64), torch.tensor(high, dtype=F64)
    return lo + (hi - lo) * torch.rand(batch, lo.numel(), generator=gen, dtype=F64)


def _episodes(batch: int, seed: int = 3) -> Protocol:
    gen = torch.Generator().manual_seed(seed)
    q0 = _box([0.07, 0.7], [0.25, 0.92], batch, gen)  # the main job's start box
    q_star = _box([0.1, 0.76], [0.2, 0.9], batch, gen)  # and set-point box
    return Protocol(q0=q0, setpoints=torch.stack((q_star, q_star.flip(0))), phase_s=10.0)


def test_controllers_are_modules_with_their_state_as_buffers():
    model = AnalyticInverse(Bioreactor())
    ctl = SDSController(model, ProportionalField(0.3), gain=1.0)
    assert isinstance(ctl, torch.nn.Module) and isinstance(ctl, Controller)
    ctl.reset(torch.full((3, 2), 0.1, dtype=F64))
    ctl.act(torch.full((3, 2), 0.1, dtype=F64), torch.full((3, 2), 0.12, dtype=F64))
    buffers = dict(ctl.named_buffers())
    assert {"gain", "w", "q_prev"} <= set(buffers) and buffers["w"].shape == (3, 2)
    assert {f"model.{k}" for k in ("beta", "gamma", "S")} <= set(ctl.state_dict())
    twin = SDSController(AnalyticInverse(Bioreactor()), ProportionalField(0.3), gain=1.0)
    twin.load_state_dict(ctl.state_dict())  # a mid-episode state dict restores into a fresh controller
    assert torch.equal(twin.w, ctl.w) and torch.equal(twin.q_prev, ctl.q_prev)
    assert set(ctl.episode_state()) == {"gain", "w", "q_prev"}


@pytest.mark.parametrize("case", ["sds", "static", "clip_anti_windup"])
def test_forward_is_act_as_a_pure_function(case):
    """Along a rollout of 6 episodes (γ × 1.13 plant), ``forward`` fed the measured states gives exactly
    the controls ``act`` gave, and leaves the module's state untouched."""
    model = AnalyticInverse(Bioreactor().with_params(gamma=0.48 / 1.13))
    field = ProportionalField(0.3)
    if case == "sds":
        ctl = SDSController(model, field, gain=1.0)
    elif case == "static":
        ctl = StaticController(model, field)
    else:  # saturating: the box cuts the controls of the first instants, anti-windup acts
        ctl = SDSController(model, field, gain=1.5, clip=True, anti_windup=True, u_low=[0.0, -0.05], u_high=[0.9, 0.05])
    plant = Bioreactor().with_params(gamma=0.48 * 1.13)
    result = rollout(plant, ctl, _episodes(6), record=True, compile=False)
    state = {k: v.clone() for k, v in ctl.episode_state().items()}
    replayed = _replay(ctl, result, 2)
    torch.testing.assert_close(replayed, result.u, rtol=0, atol=0)
    assert all(torch.equal(v, ctl.episode_state()[k]) for k, v in state.items())
    if case == "clip_anti_windup":
        assert bool((result.u[:, :, 1].abs() == 0.05).any())  # the box was active


def test_exported_main_job_program_reproduces_the_rollout(main_job):
    path, out, metrics = main_job
    assert metrics["check"]["passed"] and metrics["check"]["max_abs_du"] <= TOL
    assert metrics["check"]["episodes"] == 16 and metrics["check"]["steps"] == 40
    assert metrics["network"] == "PDAMap" and metrics["dtype"] == "float64"
    program = torch.export.load(out / "controller.pt2").module()
    ck = open_checkpoint(path)
    result = rollout(ck.plant, ck.controller, _episodes(5, seed=11), record=True, compile=False)
    ok = ~result.diverged  # the smoke budget's map loses some episodes; a frozen one's u is 0, not the controller's
    assert int(ok.sum()) >= 2
    torch.testing.assert_close(_replay(program, result, ck.m)[:, ok], result.u[:, ok], rtol=0, atol=TOL)
    for batch in (1, 2, 1000):  # a dynamic batch dimension: any size
        q = torch.full((batch, 2), 0.15, dtype=F64)
        u, w = program(q, q + 0.01, torch.zeros(batch, 2, dtype=F64), q - 0.002)
        assert u.shape == w.shape == (batch, 2) and bool(torch.isfinite(u).all())


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_exported_program_runs_without_sdsnet(main_job, tmp_path):
    """Deployment code: torch only (``import sdsnet`` made to fail), the same controls."""
    _, out, _ = main_job
    q = torch.tensor([[0.12, 0.85], [0.18, 0.8]], dtype=F64)
    args = (q, q + 0.01, torch.zeros(2, 2, dtype=F64), q - 0.003)
    expected = torch.export.load(out / "controller.pt2").module()(*args)[0]
    torch.save({"args": args, "expected": expected}, tmp_path / "io.pt")
    code = (
        "import sys; sys.modules['sdsnet'] = None\n"
        "import torch\n"
        f"io = torch.load({str(tmp_path / 'io.pt')!r}, weights_only=True)\n"
        f"step = torch.export.load({str(out / 'controller.pt2')!r}).module()\n"
        "u, w = step(*io['args'])\n"
        "assert torch.equal(u, io['expected']), (u, io['expected'])\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


def test_every_shipped_network_exports(learned_networks):
    """The SDS step around each learnt network (a few updates), exported: the same ``(u, w)`` as the
    module on batches of 1, 3 and 257, first instant (NaN ``q_prev``) and later ones."""
    gen = torch.Generator().manual_seed(5)
    for name, network in learned_networks.items():
        ctl = SDSController(network, ProportionalField(0.3), gain=1.0)
        program = export_program(ctl, 2, F64).module()
        for batch in (1, 3, 257):
            q = torch.tensor([0.1, 0.7], dtype=F64) + 0.2 * torch.rand(batch, 2, generator=gen, dtype=F64)
            q_prev = q - 0.01 * torch.randn(batch, 2, generator=gen, dtype=F64)
            q_prev[0] = math.nan
            args = (q, q + 0.02, 0.01 * torch.randn(batch, 2, generator=gen, dtype=F64), q_prev)
            with torch.no_grad():
                expected = ctl(*args)
            got = program(*args)
            for a, b in zip(got, expected):
                torch.testing.assert_close(a, b, rtol=0, atol=TOL, msg=f"{name} batch {batch}")
            assert torch.equal(got[1][0], args[2][0])  # first instant: w unchanged


@pytest.fixture(scope="module")
def learned_networks():
    from test_checkpoint import NETWORKS, _learned

    from sdsnet.models.pda.map import PDAMap

    nets = {name: _learned(name)[1].eval() for name in NETWORKS}
    pda = PDAMap(n=2, m=2, region_low=[0.05, 0.55], region_high=[0.35, 0.95], units=12, seed=0, qdot_scale=0.05,
                 fit="correlation", readout="smooth", local_q=True)  # fmt: skip
    gen = torch.Generator().manual_seed(2)
    q = _box([0.05, 0.55], [0.35, 0.95], 64, gen)
    qdot = 0.05 * torch.randn(64, 2, generator=gen, dtype=F64)
    pda.update(q, qdot, AnalyticInverse(Bioreactor())(q, qdot))
    nets["pda"] = pda.eval()
    return nets


def test_export_refuses_bad_input_and_writes_nothing(main_job, tmp_path):
    path, _, _ = main_job
    target = tmp_path / "never.pt2"
    with pytest.raises(ValueError, match=r"check.tol=-1.*nothing written"):
        overrides = [f"checkpoint={path}", f"out={target}", "check.tol=-1", "check.episodes=2", "check.seconds=1"]
        export(compose_cfg(overrides, tmp_path, config_name="export", outputs=True), tmp_path)
    assert not target.exists() and not list(tmp_path.glob(".never.pt2.*"))
    with pytest.raises(ValueError, match=r"check.episodes=0 must be an integer >= 1"):
        cfg = compose_cfg([f"checkpoint={path}", "check.episodes=0"], tmp_path, config_name="export", outputs=True)
        export(cfg, tmp_path)
    with pytest.raises(CheckpointError, match="checkpoint=PATH is required"):
        export(compose_cfg([], tmp_path, config_name="export", outputs=True), tmp_path)
    from sdsnet.control.baselines import PIController

    pi = PIController(AnalyticInverse(Bioreactor()), ProportionalField(0.3), gain=0.5)
    with pytest.raises(ValueError, match="only SDS and static controllers export"):
        export_program(pi, 2, F64)
