"""The theory as tools: sign-properness (D + Dᵀ), the gain study, the noise study and their experiments."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch
from conftest import REPO, assert_no_nan, compose_cfg, load_metrics
from hydra.errors import ConfigCompositionException

from sdsnet.analysis.gain import fit_loglog, gain_study, perturbation_matrix, sign_check
from sdsnet.analysis.sp import analysis_grid, perturbation_factor, reduced_factor, sp_report
from sdsnet.experiments.gain_study import GainStudy
from sdsnet.experiments.noise_study import NoiseStudy
from sdsnet.experiments.sp_arm import SpArm
from sdsnet.models.analytic import AnalyticInverse
from sdsnet.models.matrix import MatrixInverse
from sdsnet.plants.arm import TwoLinkArm
from sdsnet.plants.bioreactor import Bioreactor
from sdsnet.plants.linear import LinearPlant
from sdsnet.run import CheckpointError, analyze, evaluate, prepare, train
from sdsnet.run.checkpoint import write_run_checkpoint


def _arm_grid(arm: TwoLinkArm) -> torch.Tensor:
    return analysis_grid(arm, [0.0, -math.pi, 0.0, 0.0], [0.0, math.pi, 0.0, 0.0], [1, 721, 1, 1])


# --------------------------------------------------------------------------------------------- sp
def test_exact_model_gives_identity_and_two():
    for plant in (LinearPlant(), TwoLinkArm({"payload": 1.0})):
        q = analysis_grid(plant, [-0.5] * plant.n, [0.5] * plant.n, 3)
        d, p, _ = reduced_factor(AnalyticInverse(plant), plant, q, torch.zeros_like(q))
        assert torch.allclose(d, torch.eye(d.shape[-1]).expand_as(d), atol=1e-10)
        summary = sp_report(AnalyticInverse(plant), plant, q).summary()
        assert summary["lambda_min_euclidean"] == pytest.approx(2.0, abs=1e-9)
        assert summary["sign_proper"]


def test_linear_hand_computed_case():
    # true A = [[2, 1], [0, 1]], model A = I: P = I, D = A_true, D + Dᵀ = [[4, 1], [1, 2]], λ_min = 3 − √2
    true = LinearPlant({"A": [[2.0, 1.0], [0.0, 1.0]]})
    model = AnalyticInverse(LinearPlant())
    q = torch.tensor([[0.3, -0.2], [1.0, 2.0]])
    d = perturbation_factor(model, true, q, torch.zeros_like(q))
    assert torch.allclose(d, torch.tensor([[2.0, 1.0], [0.0, 1.0]]).expand(2, -1, -1), atol=1e-12)
    summary = sp_report(model, true, q).summary()
    assert summary["lambda_min_euclidean"] == pytest.approx(3 - math.sqrt(2), abs=1e-6)
    assert summary["lambda_min_weighted"] is None  # no model-inertia metric for a first-order plant
    # a rotation beyond 90° is not sign-proper
    rot = LinearPlant({"A": perturbation_matrix(100.0, [1.0, 2.0]).tolist()})
    report = sp_report(model, rot, q).summary()
    assert not report["sign_proper"] and report["fraction_not_sign_proper"] == 1.0


@pytest.mark.parametrize(
    "model_payload, plant_payload, expected",
    [(0.0, 0.5, -0.78), (0.0, 2.0, -1.84), (0.5, 0.0, -2.11), (0.0, 100.0, -2.39), (2.0, 0.0, -14.46)],
)
def test_arm_payload_sp_numbers(model_payload, plant_payload, expected):
    # SPEC §2.3: the Euclidean condition fails at the stretched arm, the model-inertia metric holds
    arm = TwoLinkArm()
    model = AnalyticInverse(arm.with_params(payload=model_payload))
    report = sp_report(model, arm.with_params(payload=plant_payload), _arm_grid(arm))
    s = report.summary()
    assert s["lambda_min_euclidean"] == pytest.approx(expected, abs=0.01)
    assert not s["sign_proper"]
    assert abs(s["worst_state"][1]) < 1e-9  # q2 = 0
    assert s["metric_spd"] and s["sign_proper_weighted"] and s["lambda_min_weighted"] > 0


def test_arm_weighted_eigenvalues_match_spec():
    # eigenvalues of M̂ M_true⁻¹ M̂ at the stretched arm: 0.035, 2.04 (0.5 kg), 0.014, 1.71 (2 kg)
    arm = TwoLinkArm()
    x = torch.zeros(1, 4)
    for mp, (lo, hi) in ((0.5, (0.035, 2.04)), (2.0, (0.0144, 1.71))):
        m_hat = arm.mass_matrix(x)
        m_true = arm.with_params(payload=mp).mass_matrix(x)
        ev = torch.linalg.eigvalsh(m_hat @ torch.linalg.solve(m_true, m_hat))[0]
        assert float(ev[0]) == pytest.approx(lo, rel=0.02) and float(ev[1]) == pytest.approx(hi, rel=0.01)
        s = sp_report(AnalyticInverse(arm), arm.with_params(payload=mp), x).summary()
        assert s["lambda_min_weighted"] == pytest.approx(2 * float(ev[0]), abs=2e-6)  # W D + (W D)ᵀ


@pytest.mark.parametrize(
    "low, high, points, match",
    [
        ([0, 0, 0], [1, 1, 1], 3, r"experiment\.grid\.low/high.*has 4 values \(q1, q2, q1dot, q2dot\)"),
        ([0, 0, 0, 0], [1, 1, 1, 200], 3, r"experiment\.grid: the box .* leaves the plant's domain"),
        ([1, 0, 0, 0], [0, 1, 1, 1], 3, r"experiment\.grid\.low=.* must not exceed"),
        ([0, 0, 0, 0], [1, 1, 1, 1], [3, 3], r"experiment\.grid\.points=\[3, 3\]: needs one integer >= 1 or 4"),
    ],
)
def test_analysis_grid_must_fit_the_plant(low, high, points, match):
    with pytest.raises(ValueError, match=match):
        analysis_grid(TwoLinkArm(), low, high, points)


def test_sp_runner_metrics_and_bad_grid(tmp_path):
    cfg = compose_cfg(["experiment=sp_arm", "experiment.grid.points=[1,73,1,1]"], tmp_path)
    metrics, _ = train(cfg, tmp_path)
    assert_no_nan(load_metrics(tmp_path / "metrics.json"))
    assert not (tmp_path / "checkpoint.pt").exists()  # nothing is learnt: no checkpoint
    sp = metrics["sp"]
    assert sp["grasp_0.5kg"]["lambda_min_euclidean"] == pytest.approx(-0.78, abs=0.01)
    assert sp["grasp_2kg"]["lambda_min_euclidean"] == pytest.approx(-1.84, abs=0.01)
    assert sp["release_0.5kg"]["lambda_min_euclidean"] == pytest.approx(-2.11, abs=0.01)
    for case, s in sp.items():
        assert {"lambda_min_euclidean", "lambda_min_weighted", "sign_proper"} <= set(s)
        assert s["lambda_min_weighted"] > 0, case
        assert s["sign_proper"] == (case == "exact")
    bad = compose_cfg(["experiment=sp_arm", "experiment.grid.low=[0,0]"], tmp_path / "bad")
    with pytest.raises(ValueError, match=r"experiment\.grid"):
        train(bad, tmp_path / "bad")
    assert not (tmp_path / "bad" / "metrics.json").exists()


def _arm_checkpoint(path, payload_kg: float = 2.0):
    """An arm_grasp run's checkpoint holding an analytic arm model that believes in a ``payload_kg`` payload."""
    arm = TwoLinkArm()
    model = AnalyticInverse(arm.with_params(payload=payload_kg))
    return write_run_checkpoint(path, compose_cfg(["experiment=arm_grasp"]), model, plant=arm)


def test_sp_from_checkpoint(tmp_path):
    # every case uses the checkpoint's model (rebuilt through the registry, its tensors loaded)
    ckpt = _arm_checkpoint(tmp_path / "checkpoint.pt")
    cfg = compose_cfg(
        [f"checkpoint={ckpt}", "experiment.grid.points=[1,73,1,1]"], tmp_path / "run", config_name="analyze"
    )
    metrics, objects = analyze(cfg, tmp_path / "run")
    assert metrics["model"] == str(ckpt)
    assert metrics["sp"]["exact"]["lambda_min_euclidean"] == pytest.approx(-14.46, abs=0.01)  # = release 2 kg
    assert metrics["sp"]["grasp_2kg"]["lambda_min_euclidean"] == pytest.approx(2.0, abs=1e-6)  # now exact
    assert all(model is objects["network"] for model, _ in objects["cases"].values())
    # the kernel's evaluate hands the same network to the experiment: the same numbers
    ev = compose_cfg(
        ["experiment=sp_arm", f"checkpoint={ckpt}", "experiment.grid.points=[1,73,1,1]"],
        tmp_path / "eval",
        config_name="evaluate",
    )
    evaluated, _ = evaluate(ev, tmp_path / "eval")
    assert evaluated["sp"] == metrics["sp"]


def test_sp_checkpoint_of_another_plant_is_refused(tmp_path):
    bio = Bioreactor()
    path = write_run_checkpoint(tmp_path / "fig3.pt", compose_cfg(["experiment=fig3"]), AnalyticInverse(bio), plant=bio)
    with pytest.raises(CheckpointError, match=r"made for plant .*Bioreactor.* pass the matching plant"):
        prepare(compose_cfg([f"checkpoint={path}"], config_name="analyze"))
    with pytest.raises(CheckpointError, match="does not exist"):
        prepare(compose_cfg([f"checkpoint={tmp_path / 'none.pt'}"], config_name="analyze"))


@pytest.mark.slow  # a subprocess (5 s); the analyses themselves are tested in-process
def test_analyze_cli(tmp_path):
    proc = subprocess.run(
        [sys.executable, "scripts/analyze.py", "experiment.grid.points=[1,37,1,1]", f"hydra.run.dir={tmp_path}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    metrics = load_metrics(tmp_path / "metrics.json")
    assert metrics["sp"]["grasp_2kg"]["sign_proper"] is False
    assert (tmp_path / "sp_arm.png").is_file() and (tmp_path / "config.yaml").is_file()
    assert any((tmp_path / "tensorboard").iterdir())


# --------------------------------------------------------------------------------------------- gain
def test_matrix_inverse_equals_analytic_inverse():
    plant = LinearPlant()
    d = perturbation_matrix(30.0, [0.5, 1.5])
    model_plant = plant.with_params(A=torch.linalg.inv(d))  # D = A_true P = P with A_true = I
    q, qd = torch.randn(5, 2), torch.randn(5, 2)
    assert torch.allclose(MatrixInverse.with_factor(plant, d)(q, qd), AnalyticInverse(model_plant)(q, qd), atol=1e-12)


def test_fit_loglog_exact_line():
    slope, intercept = fit_loglog([1.0, 10.0, 100.0], [3.0, 0.3, 0.03])
    assert slope == pytest.approx(-1.0) and math.exp(intercept) == pytest.approx(3.0)


def test_gain_slope_and_discrete_limit():
    study = gain_study(
        LinearPlant(), perturbation_matrix(45.0, 0.8), [4.0, 8.0, 16.0, 32.0, 100.0, 150.0, 175.0, 200.0]
    )
    assert abs(study.slope + 1.0) < 0.15  # theory: ultimate error ∝ 1/Λ
    assert study.fit_gains == [4.0, 8.0, 16.0, 32.0]
    assert study.diverged == [False] * 6 + [False, True]
    # the discrete loop breaks near its no-delay bound 2 Re μ/|μ|² = 1.77 and diverges at Λ·Δt_c = 2
    assert 1.25 < study.break_lambda_dt <= 2.0 and study.diverged_from_lambda_dt == pytest.approx(2.0)
    assert study.sp_lambda_min == pytest.approx(2 * 0.8 * math.cos(math.pi / 4))


def test_sign_proper_converges_invertive_diverges():
    out = sign_check(
        LinearPlant(),
        {"sign_proper": perturbation_matrix(45.0, 0.8), "invertive": perturbation_matrix(100.0, [1.0, 2.0])},
        gain=20.0,
        duration_s=20.0,
    )
    good, bad = out["sign_proper"], out["invertive"]
    assert good["sign_proper"] and good["diverged"] == 0 and good["final_error"] < 1e-3
    assert not bad["sign_proper"] and bad["sp_lambda_min"] < 0 and bad["diverged"] == 1
    assert bad["final_error"] is None and bad["diverged_at_s"] is not None


def test_gain_runner(tmp_path):
    metrics, _ = train(compose_cfg(["experiment=gain_study"], tmp_path), tmp_path)
    assert_no_nan(load_metrics(tmp_path / "metrics.json"))
    assert abs(metrics["gain_slope"] + 1.0) < 0.15
    assert metrics["gain_study"]["break_lambda_dt"] is not None
    assert metrics["sign_check"]["invertive"]["diverged"] == 1 and metrics["sign_check"]["sign_proper"]["diverged"] == 0


# --------------------------------------------------------------------------------------------- noise
@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_noise_inputs_compensated_integrator_destabilises(tmp_path):
    cfg = compose_cfg(["experiment=noise", "experiment.noise.amplitudes=[0.001,0.3,1.0]"], tmp_path)
    metrics, _ = train(cfg, tmp_path)
    assert_no_nan(load_metrics(tmp_path / "metrics.json"))
    rows = {(r["injection"], r["input_noise_equivalent"]): r for r in metrics["noise"]["rows"]}
    clean = rows[("none", None)]
    # SPEC §2.3: noise of 1e-3 rad(/s) on the measured state changes the final error by < 2e-4 rad at Λ = 50
    assert abs(rows[("input", 0.001)]["final_error"] - clean["final_error"]) < 2e-4
    # inputs: compensated — the error stays below the noise amplitude, nothing diverges
    for a in (0.001, 0.3, 1.0):
        assert rows[("input", a)]["diverged"] == 0 and rows[("input", a)]["max_error_last_s"] < a
    # integrator, same peak disturbance of ẇ: ≥ 10× the error, and the largest diverges
    for a in (0.001, 0.3):
        assert rows[("integrator", a)]["max_error_last_s"] > 10 * rows[("input", a)]["max_error_last_s"]
    assert rows[("integrator", 1.0)]["diverged"] == 1


# --------------------------------------------------------------------------------------------- kernel
@pytest.mark.parametrize("name, cls", [("sp_arm", SpArm), ("gain_study", GainStudy), ("noise", NoiseStudy)])
def test_analyses_are_experiments(name, cls):
    exp = prepare(compose_cfg([f"experiment={name}"], config_name="analyze"))
    assert type(exp) is cls and exp.cfg.experiment.name == name
    # the arm's simulation and controller settings come from conf/task/arm.yaml, the linear plant's
    # sign check runs at the experiment's own Λ and Δt_c
    cfg = exp.cfg
    if name == "gain_study":
        assert (cfg.controller.gain, cfg.sim.control_dt) == (20.0, 0.01)
        assert (cfg.experiment.sign_check.gain, cfg.experiment.study.control_dt) == (20.0, 0.01)
    else:
        assert (cfg.sim.dt, cfg.sim.control_dt, cfg.sim.integrator, cfg.controller.gain) == (0.001, 0.01, "rk4", 50.0)
        assert cfg.controller.speed_field._target_.endswith("SecondOrderField")
    if name == "noise":
        assert (exp.gain, exp.control_dt, exp.protocol.phase_s) == (50.0, 0.01, 3.0)


@pytest.mark.parametrize(
    "overrides",
    [
        ["experiment=sp_arm", "experiment.grid.pointz=3"],
        ["experiment=sp_arm", "experiment.sp_cases.exact.plnt={}"],
        ["experiment=gain_study", "experiment.study.gainz=[1,2]"],
        ["experiment=gain_study", "experiment.study.duration_s=long"],
        ["experiment=noise", "experiment.noise.amplitude=[0.1]"],
    ],
    ids=lambda o: o[-1],
)
def test_unknown_key_or_wrong_type_fails_at_compose(overrides):
    with pytest.raises(ConfigCompositionException):
        compose_cfg(overrides, config_name="analyze")


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["experiment=sp_arm", "experiment.grid.low=[0,0]"], r"experiment\.grid\.low/high"),
        (["experiment=sp_arm", "experiment.grid.samples=0"], r"experiment\.grid\.samples=0 must be"),
        (["experiment=sp_arm", "+experiment.sp_cases.exact.plant.mass=1"], r"experiment\.sp_cases\.exact: .*mass"),
        (["experiment=sp_arm", "+experiment.sp_cases.exact.plnt={}"], r"experiment\.sp_cases\.exact\.plnt"),
        (["experiment=sp_arm", "+experiment.grid.pointz=3"], r"experiment\.grid\.pointz"),
        (["experiment=gain_study", "+experiment.study.gainz=[1]"], r"experiment\.study\.gainz"),
        (["experiment=noise", "+experiment.noise.amplitude=1"], r"experiment\.noise\.amplitude"),
        (["experiment=gain_study", "experiment.study.gains=[8,4]"], r"experiment\.study\.gains=.* positive and"),
        (["experiment=gain_study", "experiment.study.omega=0"], r"experiment\.study\.omega=0.0 must be > 0"),
        (["experiment=gain_study", "experiment.study.duration_s=5"], r"experiment\.study\.duration_s=5.0 must exc"),
        (["experiment=gain_study", "experiment.study.scale=-1"], r"experiment\.study: scale"),
        (["experiment=gain_study", "experiment.study.gains=[100,200]"], r"the slope needs at least 2 gains"),
        (["experiment=gain_study", "plant=arm"], r"needs plant=linear with 2 states and 2 inputs"),
        (["experiment=noise", "experiment.noise.amplitudes=[]"], r"experiment\.noise\.amplitudes=\[\] must be"),
        (["experiment=noise", "experiment.noise.gain=-1"], r"experiment\.noise\.gain=-1.0 must be > 0"),
        (["experiment=noise", "experiment.noise.hold_steps=0"], r"noise\.hold_steps=0 must be an integer"),
        (["experiment=noise", "experiment.phase_s=0.015"], r"experiment\.phase_s=0.015 must be an integer"),
        (["experiment=noise", "perturbation=payload", "perturbation.mass=-1"], r"perturbation\.mass"),
    ],
    ids=lambda o: o[-1] if isinstance(o, list) else "",
)
def test_bad_values_fail_before_running(tmp_path, overrides, match):
    cfg = compose_cfg(overrides, tmp_path, config_name="analyze")
    with pytest.raises(ValueError, match=match):
        prepare(cfg)
    with pytest.raises(ValueError, match=match):
        analyze(cfg, tmp_path)
    assert not (tmp_path / "metrics.json").exists()


def test_sp_needs_a_case():
    cfg = compose_cfg(["experiment=sp_arm"], config_name="analyze")
    cfg.experiment.sp_cases = {}
    with pytest.raises(ValueError, match=r"experiment\.sp_cases: needs at least one case"):
        prepare(cfg)


@pytest.mark.parametrize("name", ["sp_arm", "gain_study", "noise"])
@pytest.mark.parametrize("checkpoint", [True, False])
def test_smoke_budget_and_no_checkpoint(tmp_path, name, checkpoint):
    cfg = compose_cfg([f"experiment={name}", "debug=smoke", f"output.checkpoint={checkpoint}"], tmp_path)
    metrics, _ = train(cfg, tmp_path)
    assert_no_nan(load_metrics(tmp_path / "metrics.json"))
    assert (tmp_path / "config.yaml").is_file() and not (tmp_path / "checkpoint.pt").exists()
    assert not list(tmp_path.glob("*.png")) and not (tmp_path / "tensorboard").exists()  # debug=smoke: no outputs
    if name == "sp_arm":
        assert metrics["states"] == 9
    elif name == "gain_study":
        assert [r["gain"] for r in metrics["gain_study"]["rows"]] == [4.0, 8.0, 16.0, 200.0]
    else:
        assert len(metrics["noise"]["rows"]) == 3


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_gain_and_noise_figures_and_tensorboard(tmp_path):
    for name in ("gain_study", "noise"):
        out = tmp_path / name
        train(
            compose_cfg([f"experiment={name}", "debug=smoke", "output.figure=true", "output.tensorboard=true"], out),
            out,
        )
        assert (out / f"{name}.png").is_file() and any((out / "tensorboard").iterdir())
