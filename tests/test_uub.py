"""``experiment=uub``: Theorem 3.1's ultimate bound (SPEC §0.3) against measured runs."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from conftest import assert_no_nan, compose_cfg, load_metrics
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf, open_dict

from sdsnet.analysis.gain import perturbation_matrix
from sdsnet.analysis.uub import perturbation_term, resample, ultimate_bound
from sdsnet.control.speed_field import ProportionalField
from sdsnet.models.matrix import MatrixInverse
from sdsnet.plants.linear import LinearPlant
from sdsnet.run import CheckpointError, analyze, prepare, train

ROW_KEYS = {"case", "gain", "lambda_dt", "sign_proper", "stable", "delta", "sup_r", "bound", "measured", "holds"}
CASES = ["linear", "linear_skew", "bioreactor", "rbf", "pda"]

# LinearPlant q̇ = B q + A u (B = [[-1, 1], [0, -2]], A = I), model P = A⁻¹ D with the true drift, D = diag(2, 1.25),
# v = λ (q* − q) with λ = 1. With p(q, v) = P (v − B q): b̂ + Â p = B q + D (v − B q), Â constant, so
#   r = d/dt[B q + D (v − B q) − v] = (B − D B − λ (D − I)) q̇ + λ (D − I) q̇* = M q̇ + diag(1, 0.25) q̇*,
#   M = [[-1, 1], [0, -2]] − [[-2, 2], [0, -2.5]] − diag(1, 0.25) = [[0, -1], [0, 0.25]];
# D + Dᵀ = diag(4, 2.5): Δ = 2.5.
D = torch.diag(torch.tensor([2.0, 1.25], dtype=torch.float64))
M = torch.tensor([[0.0, -1.0], [0.0, 0.25]], dtype=torch.float64)
DQS = torch.diag(torch.tensor([1.0, 0.25], dtype=torch.float64))


def _linear():
    plant = LinearPlant()
    return plant, MatrixInverse.with_factor(plant, D), ProportionalField(1.0)


def test_perturbation_term_is_the_hand_derived_one():
    plant, model, field = _linear()
    gen = torch.Generator().manual_seed(0)
    q, qs, qsd, u = (torch.randn(64, 2, generator=gen, dtype=torch.float64) for _ in range(4))
    w = u - model(q, field(q, qs))
    qdot = plant.f(q, u)
    r = perturbation_term(plant, model, field, q, qs, qsd, w, qdot)
    expected = qdot @ M.T + qsd @ DQS.T
    assert torch.allclose(r, expected, rtol=1e-7, atol=1e-8)  # central differences of a linear map: rounding only


def test_bound_of_one_interval_by_hand():
    # one interval of Δt_c = dt = 0.01 from q = 0 with u = (1, 2) and q* = 0 at rest: the recorded points are
    # q = (0, 0), q̇ = (1, 2) and q = (0.01, 0.02), q̇ = B q + u = (1.01, 1.96); r = M q̇ = (−2, 0.5), (−1.96, 0.49);
    # z = q̇ − v = (1, 2), (1.02, 1.98). So sup ‖r‖ = √4.25, measured = √5, Δ = 2.5, bound = 2√4.25 / (Λ 2.5).
    plant, model, field = _linear()
    q = torch.tensor([[[0.0, 0.0]], [[0.01, 0.02]]], dtype=torch.float64)  # (K+1, B, n)
    u = torch.tensor([[[1.0, 2.0]]], dtype=torch.float64)  # (K, B, m)
    q_star = torch.zeros(1, 1, 2, dtype=torch.float64)
    run = resample(plant, model, field, q, u, q_star, control_dt=0.01, dt=0.01)
    assert torch.allclose(run.q[0, 1, 0], q[1, 0], atol=1e-15)  # the re-integrated end is the recorded state

    def at_rest(t):
        zeros = torch.zeros(*t.shape, 2, dtype=t.dtype)
        return zeros, zeros

    rows = ultimate_bound(plant, model, field, at_rest, run, [4.0], 0.01, tail_s=0.01, diverged=[False])
    assert rows.stable == [True]
    assert rows.delta[0] == pytest.approx(2.5, abs=1e-12)
    assert rows.sup_r[0] == pytest.approx(math.sqrt(4.25), rel=1e-9)
    assert rows.measured[0] == pytest.approx(math.sqrt(5.0), rel=1e-12)
    assert rows.bound[0] == pytest.approx(2 * math.sqrt(4.25) / (4.0 * 2.5), rel=1e-9)
    assert rows.holds() == [False]  # one interval is no ultimate state: the numbers, not the theorem
    # not sign-proper (D + Dᵀ indefinite): no bound, holds is None; a diverged run has no numbers
    skew = MatrixInverse.with_factor(plant, perturbation_matrix(60.0, [1.0, 4.0]))
    two = [x.expand(-1, 2, -1) for x in (q, u, q_star)]  # two episodes (gains)
    run = resample(plant, skew, field, *two, control_dt=0.01, dt=0.01)
    rows = ultimate_bound(plant, skew, field, at_rest, run, [4.0, 8.0], 0.01, 0.01, diverged=[False, True])
    assert rows.delta == pytest.approx([-0.5, -0.5], abs=1e-9)  # λ(D + Dᵀ) = (5 ± 6)/2
    assert rows.bound == [None, None] and rows.holds() == [None, None]
    assert rows.stable == [True, False] and rows.measured[1] is None and rows.sup_r[1] is None


# the shipped linear and bioreactor cases, shortened: a faster set-point (period 6.3 s), 4 gains
SHORT = [
    "experiment=uub",
    "~experiment.cases.linear_skew",
    "~experiment.cases.rbf",
    "~experiment.cases.pda",
    "experiment.checkpoints={}",
    "experiment.points=4",
    "experiment.cases.linear.omega=1.0",
    "experiment.cases.linear.settle_s=2.0",
    "experiment.cases.linear.lambda_dt=[0.02,0.2]",
    "experiment.cases.bioreactor.omega=1.0",
    "experiment.cases.bioreactor.settle_s=2.0",
    "experiment.cases.bioreactor.lambda_dt=[0.01,0.02]",
]


def test_bound_holds_on_measured_runs_and_the_slope_is_minus_one(tmp_path):
    metrics, _ = analyze(compose_cfg(SHORT, tmp_path, config_name="analyze"), tmp_path)
    rows = metrics["rows"]
    assert {r["case"] for r in rows} == {"linear", "bioreactor"} and len(rows) == 8
    for r in rows:
        assert r["stable"] and r["sign_proper"] and r["holds"], r
        assert 0 < r["measured"] <= r["bound"]
    lin = [r for r in rows if r["case"] == "linear"]
    bio = [r for r in rows if r["case"] == "bioreactor"]
    assert all(r["delta"] == pytest.approx(2.5, abs=1e-9) for r in lin)  # D = diag(2, 1.25), constant
    assert all(r["delta"] == pytest.approx(2.0, abs=1e-9) for r in bio)  # γ enters only b: D = I
    # D = I makes the bound sharp: the measured error comes within 25 % of it (the reference's filtering,
    # |Λ/(Λ + iω)| with ω/Λ ≤ 1 here, keeps it below); D = diag(2, 1.25) leaves room (≈ 0.5 of the bound)
    assert all(r["measured"] > 0.75 * r["bound"] for r in bio)
    assert all(0.4 * r["bound"] < r["measured"] < 0.7 * r["bound"] for r in lin)
    # theory −1 over the decade Λ = 2 … 20: the reference's filtering at the low end (ω/(Λ D) ≤ 0.4,
    # |ΛD/(ΛD + iω)| ≥ 0.93) and the sampled loop's growing share at the top (Λ·Δt_c ≤ 0.2: measured/bound
    # 0.52 → 0.58) each flatten the slope by a few hundredths: −1 ± 0.1
    assert metrics["slopes"]["linear"] == pytest.approx(-1.0, abs=0.1)
    assert set(metrics["slopes"]) == {"linear", "bioreactor"}
    assert (tmp_path / "uub.md").is_file()


def test_smoke_writes_every_key(tmp_path):
    cfg = compose_cfg(["experiment=uub", "debug=smoke"], tmp_path, config_name="analyze")
    metrics, _ = analyze(cfg, tmp_path)
    assert load_metrics(tmp_path / "metrics.json") == metrics
    assert_no_nan(metrics)
    assert {"experiment", "rows", "slopes", "cases", "skipped", "learning", "wall_s"} <= set(metrics)
    assert [r["case"] for r in metrics["rows"]] == [c for c in CASES for _ in range(3)]  # smoke: 3 gains
    assert all(set(r) == ROW_KEYS for r in metrics["rows"])
    assert set(metrics["slopes"]) == set(metrics["cases"]) == set(CASES) and metrics["skipped"] == {}
    assert {r["sign_proper"] for r in metrics["rows"] if r["case"] == "linear_skew"} == {False}
    assert all(r["bound"] is None and r["holds"] is None for r in metrics["rows"] if r["case"] == "linear_skew")
    for name in ("rbf", "pda"):  # learnt here (smoke budget), placed where most sign-proper
        assert metrics["learning"][name]["source"].startswith("learnt in-process")
        assert metrics["cases"][name]["probe_lambda_min_on_ellipse"] is not None
    assert not list(tmp_path.glob("*.png")) and not (tmp_path / "checkpoint.pt").exists()


@pytest.fixture(scope="module")
def base_cfg():
    """The shipped config with experiment.learn.enabled=false (nothing learnt), composed once."""
    return compose_cfg(["experiment=uub", "experiment.learn.enabled=false"], config_name="analyze")


def _with(cfg, key: str, value: object):
    cfg = copy.deepcopy(cfg)
    with open_dict(cfg):
        OmegaConf.update(cfg, key, value, force_add=True)
    return cfg


def test_without_checkpoints_and_learning_the_learnt_cases_are_skipped(base_cfg):
    exp = prepare(base_cfg)
    assert set(exp.cases) == {"linear", "linear_skew", "bioreactor"} and not exp.learners
    for name in ("rbf", "pda"):
        assert "experiment.checkpoints" in exp.skipped[name] and "learn.enabled=false" in exp.skipped[name]


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("experiment.points", 1, r"experiment\.points=1 must be an integer >= 2"),
        ("experiment.cases.linear.lambda_dt", [0.1, 0.01], r"cases\.linear\.lambda_dt=\[0\.1, 0\.01\] needs 0 < low"),
        ("experiment.cases.linear.lambda_dt", [0.1], r"cases\.linear\.lambda_dt=\[0\.1\] must be a list of 2"),
        ("experiment.cases.bioreactor.omega", 0.0, r"cases\.bioreactor\.omega=0\.0 must be a number in \(0, inf\]"),
        ("experiment.cases.bioreactor.settle_s", -1.0, r"cases\.bioreactor\.settle_s=-1\.0 must be a number >= 0"),
        ("experiment.cases.bioreactor.control_dt", 0.015, r"cases\.bioreactor: control_dt=0\.015 must be an integer"),
        ("experiment.cases.bioreactor.center", [0.5, 0.99], r"cases\.bioreactor\.center ± amplitude=.* outside"),
        ("experiment.cases.bioreactor.center", None, r"cases\.bioreactor\.center=null .* learnt models only"),
        ("experiment.cases.linear.model", "foo", r"cases\.linear\.model='foo': not \['analytic', 'factor'\]"),
        ("experiment.cases.bioreactor.model", "factor", r"cases\.bioreactor\.model=factor needs plant=linear"),
        ("experiment.cases.linear.model", "rbf", r"cases\.linear: a learnt model \(rbf\) learns on the run's plant"),
        ("experiment.cases.bioreactor.plant_scale", {"beta": -1.0}, r"cases\.bioreactor: plant_scale\.beta=-1\.0 must"),
        ("experiment.cases.linear.omegaa", 1.0, r"experiment\.cases\.linear.*omegaa"),
        ("experiment.checkpoints.cmac", "/x.pt", r"experiment\.checkpoints\.cmac: no case has model=cmac"),
        ("dtype", "float32", r"dtype=float32: experiment=uub needs float64"),
        ("checkpoint", "/x.pt", r"checkpoint=/x\.pt: experiment=uub takes its learnt models from experiment\.che"),
    ],
    ids=lambda v: v if isinstance(v, str) and not v.startswith(("r", "/")) else "",
)
def test_bad_values_fail_before_running(base_cfg, key, value, match):
    with pytest.raises(ValueError, match=match):
        prepare(_with(base_cfg, key, value))


def test_a_bad_checkpoint_is_one_line_and_a_misspelled_key_fails_at_compose(base_cfg):
    with pytest.raises(CheckpointError, match=r"/nonexistent\.pt"):
        prepare(_with(base_cfg, "experiment.checkpoints.rbf", "/nonexistent.pt"))
    with pytest.raises(ConfigCompositionException):
        compose_cfg(["experiment=uub", "experiment.cases.linear.omegaa=1"], config_name="analyze")
    with pytest.raises(ValueError, match=r"controller\._target_=.*: the theorem is SDS's"):
        prepare(compose_cfg(["experiment=uub", "controller=pi", "experiment.learn.enabled=false"]))


@pytest.mark.slow
def test_a_checkpoint_gives_the_rows_of_the_same_network_learnt_here(tmp_path):
    """The main job's checkpoint (``train.py network=rbf``) and the in-process learning with the same budget
    and seed are the same network: the same rows."""
    budget = ["episodes=2", "batch=8", "episode_s=10.0", "progress=false"]
    job = compose_cfg(["network=rbf", *(f"experiment.train.{b}" for b in budget)], tmp_path / "job")
    train(job, tmp_path / "job")
    common = [
        "experiment=uub", *(f"~experiment.cases.{c}" for c in ("linear", "linear_skew", "bioreactor", "pda")),
        "experiment.points=2", "experiment.cases.rbf.omega=1.0", "experiment.cases.rbf.settle_s=2.0",
        *(f"experiment.learn.train.{b}" for b in budget),
    ]  # fmt: skip
    here, _ = analyze(compose_cfg([*common, "experiment.checkpoints={}"], tmp_path / "a", config_name="analyze"),
                      tmp_path / "a")  # fmt: skip
    ckpt = f"experiment.checkpoints={{rbf: {tmp_path / 'job' / 'checkpoint.pt'}}}"
    saved, _ = analyze(compose_cfg([*common, ckpt], tmp_path / "b", config_name="analyze"), tmp_path / "b")
    assert saved["learning"]["rbf"]["source"].startswith("checkpoint ")
    assert here["learning"]["rbf"]["source"].startswith("learnt in-process")
    assert saved["rows"] == here["rows"] and saved["cases"]["rbf"]["center"] == here["cases"]["rbf"]["center"]
