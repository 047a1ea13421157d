"""perturbation=drift (a parameter of the true plant drifting during the episode, unknown to the model)
and experiment=robustness_drift.

Oracles: the drifted parameter the plant is given at every control instant against its closed form
p0 (1 + rate t) / p0 (1 + amplitude sin(2π t / period_s)), per element, to 1e-12 relative; the model's
parameter stays nominal; every bad value names its key; SDS with the exact nominal model keeps the
Fig. 3 phase-end error small under slow linear γ drifts while the static controller's grows with the
rate (measured numbers, 2 % relative tolerance: the float64 rollout is deterministic, the tolerance
leaves room for other BLAS builds), and the SDS lag halves when Λ doubles (the ultimate bound ∝ 1/Λ).
"""

from __future__ import annotations

import math

import pytest
import torch
from conftest import compose_cfg, load_metrics
from omegaconf import open_dict

from sdsnet.models.analytic import AnalyticInverse
from sdsnet.perturbations import DriftPerturbation
from sdsnet.perturbations.drift import DriftInformedInverse
from sdsnet.run import train
from sdsnet.run.builders import build, build_perturbation, build_plant, simulate

F64 = torch.float64
CPU = torch.device("cpu")
RATES = {"0": 0.0, "p0.1": 0.001, "m0.1": -0.001, "p0.2": 0.002, "m0.2": -0.002, "p0.4": 0.004, "m0.4": -0.004}


def _plant(name: str = "bioreactor", *extra: str):
    cfg = compose_cfg([f"plant={name}", "experiment=learn", *extra])
    return cfg, build_plant(cfg, CPU, F64)


def _recorded(setup):
    """The setup's schedule wrapped so that every value it hands the rollout is kept: ``[(t, {param: (B,)})]``."""
    seen: list[tuple[float, dict]] = []
    inner = setup.schedule

    def schedule(t: float):
        out = inner(t)
        seen.append((t, None if out is None else {k: v.clone() for k, v in out.items()}))
        return out

    setup.plant_schedule = lambda: schedule
    return seen


def _with_cases(overrides: list[str], cases: dict):
    """The composed config with ``experiment.cases`` replaced by ``cases`` (not merged into the shipped ones)."""
    cfg = compose_cfg(overrides)
    with open_dict(cfg):
        cfg.experiment.cases = cases
    return cfg


def _worst(metrics: dict) -> dict[str, list[float]]:
    return {row["case"]: row["max_abs_phase_end_error_pct"] for row in metrics["table"]}


# ------------------------------------------------------------------------------------------ the schedule
def test_the_plant_sees_the_closed_form_at_every_control_instant():
    """Through a real rollout of experiment=robustness_drift: at every control instant t_k = k Δt_c the
    true plant's γ is γ0 (1 + rate t_k) in the linear cases and γ0 (1 + 0.05 sin(2π t_k / 40)) in the
    sine cases, element by element; the model's γ never moves."""
    cfg = compose_cfg(["experiment=robustness_drift", "experiment.phase_s=10.0"])
    setup = build(cfg)
    seen = _recorded(setup)
    simulate(cfg, setup, record=False)
    gamma0 = 0.48
    rates = torch.tensor([RATES[c.name.split("_")[1]] if c.name.startswith("rate") else 0.0 for c in setup.cases])
    sine = torch.tensor([c.name.startswith("sine") for c in setup.cases])
    times = [t for t, _ in seen]
    assert times == pytest.approx([0.5 * k for k in range(40)], abs=1e-12)  # 2 phases × 10 s / 0.5 s
    current = torch.full((len(setup.cases),), gamma0, dtype=F64)
    for t, out in seen:
        if out is not None:
            current = out["gamma"]
        expect = torch.where(sine, gamma0 * (1 + 0.05 * torch.sin(torch.tensor(2 * math.pi * t / 40.0))),
                             gamma0 * (1 + rates * t))  # fmt: skip
        torch.testing.assert_close(current, expect.to(F64), rtol=1e-12, atol=0)
    names = [c.name for c in setup.cases]
    assert float(current[names.index("rate_p0.4_feedback")]) == pytest.approx(gamma0 * (1 + 0.004 * 19.5), rel=1e-12)
    # the model is not told: the network (the analytic nominal model) keeps γ = 0.48
    assert isinstance(setup.network, AnalyticInverse)
    assert float(setup.network.gamma) == gamma0
    assert float(setup.perturbation.model_plant(setup.nominal).params["gamma"]) == gamma0


def test_start_s_and_per_element_values_and_unperturbed_episodes():
    _, plant = _plant()
    pert = DriftPerturbation(param="gamma", shape=["linear", "sine", "linear"], rate=[0.01, 0.5, -0.002],
                             amplitude=[0.9, 0.2, 0.9], period_s=[1.0, 8.0, 1.0], start_s=[2.0, 1.0, 0.0])  # fmt: skip
    pert.validate(plant)
    stacked = plant.stacked([{"gamma": 0.4}, {}, {"gamma": 0.6}])
    pert.check_episode(stacked, 10.0, 3)
    schedule = pert.schedule(stacked, [True, True, False])
    for t in (0.0, 1.5, 2.0, 3.0, 7.25):
        schedule(t)
        expect = torch.tensor([
            0.4 * (1 + 0.01 * max(t - 2.0, 0.0)),
            0.48 * (1 + 0.2 * math.sin(2 * math.pi * max(t - 1.0, 0.0) / 8.0)),
            0.6,  # not perturbed: no drift
        ], dtype=F64)  # fmt: skip
        torch.testing.assert_close(schedule.current, expect, rtol=1e-12, atol=0)
    assert schedule(7.25) is None  # nothing changed since the last instant


@pytest.mark.parametrize(
    ("plant_name", "param", "base"),
    [("bioreactor", None, None), ("arm", None, 1.0), ("linear", "A", None), ("rotation2d", "rotation", None)],
)
def test_it_fits_every_plant_that_has_the_parameter(plant_name, param, base):
    """γ (default), the arm's payload (default; from base = 1 kg: the nominal payload is 0), the linear
    plant's input matrix (elementwise) and Rotation2D's rotation: the schedule gives p0 (1 + rate t)
    and the reference model is the analytic inverse of the plant with the drifted value."""
    base_value = "null" if base is None else base
    cfg, plant = _plant(plant_name, "perturbation=drift", f"perturbation.param={param or 'null'}",
                        f"perturbation.base={base_value}", "perturbation.rate=0.01")  # fmt: skip
    pert = build_perturbation(cfg, plant)
    name = pert.param_name(plant)
    assert name == (param or {"bioreactor": "gamma", "arm": "payload"}[plant_name])
    stacked = plant.stacked([pert.plant_params(plant), {}])
    pert.check_episode(stacked, 20.0, 2)
    schedule = pert.schedule(stacked, [True, False])
    out = schedule(3.0)
    shape = stacked.param_shape(name)
    p0 = stacked.params[name]
    p0 = p0.expand((2, *shape)) if p0.dim() == len(shape) else p0
    assert out is not None and out[name].shape == p0.shape
    torch.testing.assert_close(out[name][0], p0[0] * 1.03, rtol=1e-12, atol=0)
    torch.testing.assert_close(out[name][1], p0[1], rtol=0, atol=0)
    ref = pert.reference_model(stacked, schedule, 2)
    assert isinstance(ref, DriftInformedInverse)
    lo, hi = torch.tensor(list(cfg.task.region_low), dtype=F64), torch.tensor(list(cfg.task.region_high), dtype=F64)
    q = (lo + hi) / 2 + torch.zeros(2, plant.n, dtype=F64)
    qdot = torch.full_like(q, 0.01)
    with torch.no_grad():
        torch.testing.assert_close(ref(q, qdot), stacked.with_params(**out).inverse(q, qdot), rtol=1e-12, atol=1e-12)
    assert torch.equal(pert.model_plant(plant).params[name], plant.params[name])  # the model is not told


def test_the_default_parameter_comes_from_the_task_when_it_names_one():
    cfg, plant = _plant("rotation2d", "perturbation=drift", "task.drift_param=stretch")
    assert build_perturbation(cfg, plant).param_name(plant) == "stretch"


# ------------------------------------------------------------------------------------------ bad values
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"shape": "ramp"}, r"perturbation\.shape='ramp' is not known; allowed: \['linear', 'sine'\]"),
        ({"shape": ["linear", "cosine"]}, r"perturbation\.shape=.*cosine.*allowed"),
        ({"amplitude": 1.0}, r"perturbation\.amplitude=1\.0 is outside the allowed range \(-1, 1\)"),
        ({"amplitude": [0.1, -1.5]}, r"perturbation\.amplitude=\[0\.1, -1\.5\] is outside the allowed range"),
        ({"period_s": 0.0}, r"perturbation\.period_s=0\.0 is outside the allowed range \(0, inf\)"),
        ({"start_s": -1.0}, r"perturbation\.start_s=-1\.0 is outside the allowed range \[0, inf\)"),
        ({"rate": float("nan")}, r"perturbation\.rate=nan must be finite"),
        ({"rate": "fast"}, r"perturbation\.rate='fast' must be a number"),
        ({"rate": [[0.1]]}, r"perturbation\.rate=\[\[0\.1\]\] must be a number or one number per episode"),
        ({"base": "one"}, r"perturbation\.base='one' must be a finite number or null"),
        ({"param": 3}, r"perturbation\.param=3 must be the name of a plant parameter"),
    ],
)
def test_bad_values_name_their_key(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DriftPerturbation(**kwargs)


def test_a_parameter_the_plant_lacks_names_the_key_and_the_plant():
    _, plant = _plant()
    with pytest.raises(ValueError, match=r"perturbation\.param='payload': Bioreactor has no such parameter; "
                       r"allowed: \['S', 'beta', 'gamma'\]"):  # fmt: skip
        DriftPerturbation(param="payload").validate(plant)
    _, linear = _plant("linear")
    with pytest.raises(ValueError, match=r"perturbation\.param=null: LinearPlant has none of the default"):
        DriftPerturbation().validate(linear)
    cfg = compose_cfg(["experiment=learn", "plant=linear", "perturbation=drift", "perturbation.param=null"])
    with pytest.raises(ValueError, match=r"^perturbation=drift does not fit plant=linear: perturbation\.param=null"):
        build_perturbation(cfg, linear)
    # the shipped task names one (task.drift_param: A), so plant=linear perturbation=drift builds
    cfg = compose_cfg(["experiment=learn", "plant=linear", "perturbation=drift"])
    assert build_perturbation(cfg, linear).param_name(linear) == "A"


def test_a_zero_payload_or_a_bad_base_on_the_arm_names_base():
    _, arm = _plant("arm")
    with pytest.raises(ValueError, match=r"perturbation\.param=payload is 0 on TwoLinkArm.*perturbation\.base="):
        DriftPerturbation().validate(arm)
    with pytest.raises(ValueError, match=r"perturbation\.base=-1\.0: .*payload.*\[0, inf\)"):
        DriftPerturbation(base=-1.0).validate(arm)


def test_a_drift_that_leaves_the_physical_range_within_the_episode_is_refused():
    _, plant = _plant()
    # γ0 (1 − 0.02 · 100 s) = −γ0: through zero at 50 s
    with pytest.raises(ValueError, match=r"perturbation\.rate=-0\.02 takes gamma through zero within the episode "
                       r"of 100\.0 s .*rate > -0\.01 /s"):  # fmt: skip
        DriftPerturbation(rate=-0.02).check_episode(plant, 100.0, 4)
    DriftPerturbation(rate=-0.0099).check_episode(plant, 100.0, 4)  # γ0 · 0.01 at the end: allowed
    DriftPerturbation(rate=-0.02, start_s=60.0).check_episode(plant, 100.0, 4)  # 40 s of drift: 0.2 γ0
    _, rot = _plant("rotation2d")  # rotation ∈ (−10, 10): 0.8 (1 + 1.0 · 20) = 16.8
    with pytest.raises(ValueError, match=r"perturbation\.rate=1 takes rotation outside its allowed range within "
                       r"the episode of 20\.0 s: plant\.params\.rotation=.*\(-10\.0, 10\.0\)"):  # fmt: skip
        DriftPerturbation(param="rotation", rate=1.0).check_episode(rot, 20.0, 1)
    with pytest.raises(ValueError, match=r"perturbation\.start_s=\[0\.0, 100\.0\] is outside the episode"):
        DriftPerturbation(start_s=[0.0, 100.0]).check_episode(plant, 100.0, 2)
    with pytest.raises(ValueError, match=r"perturbation\.rate: has 3 values for a batch of 16 episodes"):
        build(compose_cfg(["experiment=robustness_drift", "perturbation.rate=[0.1,0.2,0.3]"]))
    with pytest.raises(ValueError, match=r"perturbation\.shape: has 2 values for a batch of 16 episodes"):
        build(compose_cfg(["experiment=robustness_drift", "perturbation.shape=[linear,sine]"]))
    with pytest.raises(ValueError, match=r"perturbation\.rate=.*takes gamma through zero"):
        build(compose_cfg(["experiment=robustness_drift", "perturbation.rate=-0.011"]))


# ------------------------------------------------------------------------------------------ the experiment
def test_robustness_drift_smoke_writes_every_key(tmp_path):
    cfg = compose_cfg(["experiment=robustness_drift", "debug=smoke", "output.checkpoint=false"], tmp_path)
    train(cfg, tmp_path)
    metrics = load_metrics(tmp_path / "metrics.json")
    cases = list(cfg.experiment.cases)
    assert len(cases) == 16 and set(metrics["runs"]) == set(cases)
    assert [row["case"] for row in metrics["table"]] == cases
    for row in metrics["table"]:
        assert set(row) >= {"case", "model", "feedback", "perturbed", "plant", "max_abs_phase_end_error_pct"}
        assert len(row["max_abs_phase_end_error_pct"]) == 2 and not row["diverged"]
    for m in metrics["runs"].values():
        assert {"phase_end_error_pct", "settle_time_s", "control_tv", "diverged"} <= set(m)
    assert set(metrics["summary"]) == {"worst_phase_end_abs_error_pct", "worst_rms_error_pct", "diverged"}


def test_sds_holds_a_slow_drift_the_static_controller_does_not(tmp_path):
    """The analytic nominal model (γ = 0.48 throughout) on the 100 s Fig. 3 protocol, γ drifting
    linearly (measured, Λ = 1, Δt_c = 0.5 s). Worst phase-end |e_c1| (%): SDS 0.43 / 0.71 / 1.05 at
    +0.1 / +0.2 / +0.4 %/s, static 33.8 / 46.4 / 57.3 (it grows with the rate). γ falling: SDS keeps
    both states within 3.2 % up to −0.2 %/s where the static c2 misses by 25 %; at −0.4 %/s
    (γ = 0.6 γ0 at the end) SDS's c2 lags 20 % too. Doubling Λ halves SDS's lag (ultimate bound ∝ 1/Λ)."""
    metrics, _ = train(compose_cfg(["experiment=robustness_drift", "output.checkpoint=false"], tmp_path), tmp_path)
    worst = _worst(metrics)
    assert max(worst["rate_0_feedback"]) < 1e-3 and max(worst["rate_0_static"]) < 1e-3
    sds = [worst[f"rate_{r}_feedback"][0] for r in ("p0.1", "p0.2", "p0.4")]
    static = [worst[f"rate_{r}_static"][0] for r in ("p0.1", "p0.2", "p0.4")]
    assert sds == pytest.approx([0.4255, 0.7070, 1.0535], rel=0.02)
    assert static == pytest.approx([33.75, 46.36, 57.31], rel=0.02)
    assert static[0] < static[1] < static[2] and all(s < t / 30 for s, t in zip(sds, static))
    for r in ("m0.1", "m0.2"):
        assert max(worst[f"rate_{r}_feedback"]) < 3.2 and worst[f"rate_{r}_static"][1] > 24.0
    assert worst["rate_m0.4_feedback"][1] == pytest.approx(20.39, rel=0.02)
    assert metrics["summary"]["diverged"] == 0
    # Λ = 2: the lag at +0.1 %/s halves (0.2125 %)
    cfg2 = _with_cases(
        ["experiment=robustness_drift", "controller.gain=2.0", "perturbation.shape=linear", "perturbation.rate=0.001"],
        {"rate_p0.1_feedback": {"model": "network", "feedback": True}},
    )
    setup = build(cfg2)
    result = simulate(cfg2, setup, record=False)
    lag2 = float(result.phase_end_error_pct[:, 0, 0].abs().max())
    assert lag2 / sds[0] == pytest.approx(0.5, abs=0.01)


def test_the_exact_model_follows_the_drift():
    """An ``exact`` case's model knows γ(t) at every control instant: with SDS it tracks a 0.4 %/s drift
    as if nothing drifted, with SDS and without (phase-end |e| 4e-5 %, below 1e-3 %), where the nominal
    model with SDS lags 1.05 %."""
    cfg = _with_cases(["experiment=robustness_drift", "perturbation.shape=linear", "perturbation.rate=0.004"], {
        "exact_feedback": {"model": "exact", "feedback": True},
        "exact_static": {"model": "exact", "feedback": False},
        "nominal_feedback": {"model": "network", "feedback": True},
    })  # fmt: skip
    setup = build(cfg)
    result = simulate(cfg, setup, record=False)
    worst = result.phase_end_error_pct.abs().amax(dim=(0, 2))
    assert float(worst[0]) < 1e-3 and float(worst[1]) < 1e-3 and float(worst[2]) > 0.5


def test_the_model_may_also_be_wrong_from_the_start():
    """``model_scale`` as in ParameterMismatch (experiment=fig3 perturbation=drift): the model's γ is
    scaled once and never follows the drift; a bad factor names its key."""
    _, plant = _plant()
    pert = DriftPerturbation(model_scale={"gamma": 0.5})
    pert.validate(plant)
    assert float(pert.model_plant(plant).params["gamma"]) == pytest.approx(0.24, rel=1e-12)
    with pytest.raises(ValueError, match=r"perturbation\.model_scale\.gamma=-1 must be a number > 0"):
        DriftPerturbation(model_scale={"gamma": -1})
    with pytest.raises(ValueError, match=r"perturbation\.model_scale: unknown parameter\(s\) \['mass'\]"):
        DriftPerturbation(model_scale={"mass": 2.0}).validate(plant)
