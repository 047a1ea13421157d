"""``experiment=param_efficiency``: the network-size sweep on the main job's online learning (debug=smoke budgets)."""

from __future__ import annotations

import json

import pytest

from sdsnet.models.base import LearnedInverse
from sdsnet.run import prepare, train
from sdsnet.run.config import compose_config, group_config
from sdsnet.run.learning import OnlineLearner
from sdsnet.run.param_efficiency import ParamEfficiency, ParamEfficiencyConfig, unit_ratios

SMOKE_UNITS = {"rbf": [4, 9], "cmac": [144, 256], "llm": [4, 16], "pda": [9, 16]}  # sizes of experiment.smoke


def _compose(overrides: list[str]):
    return compose_config(["experiment=param_efficiency", "debug=smoke", *overrides])


def test_param_efficiency_smoke_sweep_without_checkpoint(tmp_path):
    cfg = _compose(["output.checkpoint=false", "output.figure=true"])
    metrics, objects = train(cfg, tmp_path)
    assert isinstance(objects["experiment"], ParamEfficiency)
    assert metrics["experiment"] == "param_efficiency" and set(metrics) == {
        "experiment",
        "runs",
        "sweep",
        "units_ratio",
        "wall_s",
    }
    rows = metrics["sweep"]
    assert {name: [r["units"] for r in rows if r["network"] == name] for name in SMOKE_UNITS} == SMOKE_UNITS
    for r in rows:
        assert len(r["sds_phase_end_error_pct"]) == len(r["static_phase_end_error_pct"]) == 2  # two phases
        assert r["sds_max_abs_error_pct"] == max(abs(p[0]) for p in r["sds_phase_end_error_pct"])
        assert r["control_steps"] == 4 * 20  # 1 episode of 4 plants × 10 s / 0.5 s
        assert 0 < r["network_error_rel"] < 10 and r["diverged"] == {
            "learned_feedback": 0,
            "learned_no_feedback": 0,
            "exact_feedback": 0,
        }
    assert len(metrics["runs"]) == 3 * len(rows)
    assert set(metrics["units_ratio"]) == set(SMOKE_UNITS)
    assert [e["precision_pct"] for e in metrics["units_ratio"]["rbf"]] == [1.0, 0.1]
    for name, _, learner in objects["learners"]:
        assert isinstance(learner, OnlineLearner) and learner.episode == 1 and learner.s.batch == 4
        assert isinstance(learner.network, LearnedInverse)
        assert type(learner.network).__module__.startswith(f"sdsnet.models.{name}")
    assert json.loads((tmp_path / "metrics.json").read_text()) == metrics
    assert (tmp_path / "param_efficiency.png").is_file() and (tmp_path / "config.yaml").is_file()
    assert not list(tmp_path.rglob("*.pt"))  # output.checkpoint=false: no checkpoint


def test_param_efficiency_schema_sizes_and_validation(tmp_path):
    cfg = _compose([])
    assert cfg.experiment._target_ == "sdsnet.run.param_efficiency.ParamEfficiency"
    assert cfg.experiment.train.exploration_noise == 0.01  # the main job's learning settings (learn_bioreactor)
    experiment = prepare(cfg)
    assert isinstance(experiment, ParamEfficiency) and isinstance(experiment.schema(), ParamEfficiencyConfig)
    assert experiment.cfg.experiment.train.episodes == 1  # experiment.smoke
    for job in experiment.jobs:  # each size: the shipped network config with its size key
        expected = group_config("network", job.network)
        key = cfg.experiment.sweep[job.network].key
        assert job.cfg.network._target_ == expected._target_ and job.cfg.network[key] == job.value
        assert job.setup.network is job.learner.network
        assert [c.name for c in job.setup.cases] == list(cfg.experiment.cases)
    for overrides, message in [
        (["experiment.precision_pct=-1"], r"experiment\.precision_pct"),
        (["experiment.precision_pct=[]"], r"experiment\.precision_pct"),
        (["smoke=false", "experiment.sweep.rbf.values=[]"], r"experiment\.sweep\.rbf\.values"),
        (["experiment.sweep.rbf.key=width"], r"experiment\.sweep\.rbf\.key='width'"),
        (["+experiment.sweep={nope: {values: [4]}}"], r"experiment\.sweep\.nope: network='nope'"),
        (["~experiment.cases.learned_no_feedback"], r"experiment\.cases.*learned_no_feedback"),
        (["experiment.train.babble_hold_steps=0"], r"experiment\.train\.babble_hold_steps"),
        (["+experiment.sweep.llm.overrides.units=0"], "units"),
    ]:
        with pytest.raises(ValueError, match=message):
            train(_compose(overrides), tmp_path / "bad")
    assert not (tmp_path / "bad").exists()  # refused before the run directory is made
    with pytest.raises(ValueError, match="does not evaluate a checkpoint"):
        ParamEfficiency(cfg, network=experiment.jobs[0].learner.network)


def test_unit_ratios():
    rows = [
        {"network": "a", "units": 4, "sds_max_abs_error_pct": 0.05, "static_max_abs_error_pct": 3.0},
        {"network": "a", "units": 16, "sds_max_abs_error_pct": 0.01, "static_max_abs_error_pct": 0.5},
        {"network": "a", "units": 64, "sds_max_abs_error_pct": None, "static_max_abs_error_pct": 0.2},
    ]
    r = unit_ratios(rows, ["a"], [1.0, 0.1])["a"]
    assert r[0] == {"precision_pct": 1.0, "units_sds": 4, "units_static": 16, "ratio": 4.0}
    assert r[1] == {
        "precision_pct": 0.1,
        "units_sds": 4,
        "units_static": None,
        "ratio": None,
        "ratio_lower_bound": 16.0,
    }
