"""``experiment=learn_compare``: learning under SDS vs static control (debug=smoke and tiny budgets)."""

from __future__ import annotations

import json

import hydra
import pytest
import torch
from conftest import assert_no_nan, compose_cfg, load_metrics
from omegaconf import OmegaConf

import sdsnet.experiments.learn_compare as lc
from sdsnet.experiments.learn_compare import ARMS, CURVES, LearnCompare, cell_config, learned_options
from sdsnet.run import prepare, train
from sdsnet.run.context import RunContext

# the main job's debug=smoke budget, spelled out (debug=smoke would also replace networks / seeds)
TINY = [
    "experiment.train.episodes=2",
    "experiment.train.batch=4",
    "experiment.train.episode_s=2.0",
    "experiment.train.grid_points=3",
    "experiment.train.progress=false",
    "experiment.phase_s=2.5",
]
FINAL_KEYS = {
    "worst_abs_e1_pct", "worst_abs_e2_pct", "settle_ratio", "diverged", "no_feedback_worst_abs_e1_pct",
    "no_feedback_worst_abs_e2_pct", "tracking_rms_pct", "learning_diverged", "network_error_rel", "sp_lambda_min",
    "control_steps", "wall_s",
}  # fmt: skip


def test_smoke_writes_every_key(tmp_path):
    cfg = compose_cfg(["experiment=learn_compare", "debug=smoke"], tmp_path)
    metrics, objects = train(cfg, tmp_path)
    assert isinstance(objects["experiment"], LearnCompare)
    assert load_metrics(tmp_path / "metrics.json") == metrics
    assert_no_nan(metrics)
    assert metrics["networks"] == ["pda", "rbf"] and metrics["seeds"] == [0, 1]
    assert set(metrics["curves"]) == set(metrics["final"]) == set(ARMS)
    for arm in ARMS:
        assert set(metrics["curves"][arm]) == set(metrics["final"][arm]) == {"pda", "rbf"}
        for name in ("pda", "rbf"):
            c = metrics["curves"][arm][name]
            assert c["control_steps"] == [16, 32]  # 4 plants × 2 s / 0.5 s per episode
            for key in CURVES:
                assert set(c[key]) == {"mean", "ci95", "n", "values"} and len(c[key]["mean"]) == 2
                assert all(len(v) == 2 for v in c[key]["values"])  # per episode, one value per seed
            f = metrics["final"][arm][name]
            assert set(f) == FINAL_KEYS
            assert all({"mean", "ci95", "n", "values"} <= set(s) and len(s["values"]) == 2 for s in f.values())
        rbf = metrics["final"][arm]["rbf"]
        for key in ("tracking_rms_pct", "worst_abs_e1_pct", "network_error_rel", "sp_lambda_min"):
            assert rbf[key]["n"] == 2 and rbf[key]["ci95"] is not None  # the RBF learns without diverging
    # the babbling episode does not use the controller: both arms see the same plants, actions and pairs
    for name in ("pda", "rbf"):
        sds, static = (metrics["curves"][arm][name] for arm in ARMS)
        for key in CURVES:
            assert sds[key]["values"][0] == static[key]["values"][0], (name, key)
    assert set(metrics["paired_difference"]) == {"pda", "rbf"}
    diff, final = metrics["paired_difference"]["rbf"]["network_error_rel"], metrics["final"]
    sds, static = (final[arm]["rbf"]["network_error_rel"]["values"] for arm in ARMS)
    assert diff["values"] == [a - b for a, b in zip(sds, static)] and diff["n"] == 2
    rbf_sds, rbf_static = (metrics["curves"][arm]["rbf"]["network_error_rel"]["values"][1] for arm in ARMS)
    assert rbf_sds != rbf_static  # then the controllers differ, and so do the pairs
    assert (tmp_path / "learn_compare.md").read_text().count("| `rbf` |") == 2
    assert not list(tmp_path.rglob("*.png"))  # debug=smoke: no figures
    assert not list(tmp_path.rglob("*.pt")) and not [p for p in tmp_path.iterdir() if p.is_dir()]  # cells write nothing


def _standalone(tmp_path, arm: str, network: str, seed: int):
    """``python scripts/train.py network=<network> seed=<seed> [controller=static]`` at the tiny budget,
    with its periodic evaluations and checkpoints on (they must not change what is learnt)."""
    ov = [f"network={network}", f"seed={seed}", *TINY, "experiment.train.eval_every=1"]
    ov += ["experiment.train.checkpoint_every=1"] + (["controller=static"] if arm == "static" else [])
    out = tmp_path / f"{arm}_{network}_{seed}"
    return train(compose_cfg(ov, out), out), ov


def _check_cell(tmp_path, cells: dict, network: str, seed: int) -> None:
    for arm in ARMS:
        cell = cells[(network, seed, arm)]
        (alone, objects), ov = _standalone(tmp_path, arm, network, seed)
        learn = objects["experiment"]
        history = learn.learner.history
        for key in ("track/rms_error_pct/c1", "learn/network_error_rel", "learn/sp_lambda_min"):
            ours = [r[key] for r in cell.rows]  # every learning episode, exactly (NaN: every plant diverged)
            assert json.dumps(ours) == json.dumps(history[key]), (arm, key)
        state = dict(learn.network.state_dict())
        for key, value in cell.model.state_dict().items():  # the learnt network, bit for bit
            assert torch.equal(value, state[key]), (arm, key)
        if arm == "static":  # the standalone static network, evaluated as the main job evaluates (with SDS)
            sds_cfg = compose_cfg([o for o in ov if o != "controller=static"] + ["output.checkpoint=false"])
            alone = learn.evaluate(RunContext(sds_cfg, tmp_path / "ev"))
        assert cell.final["runs"] == alone["runs"]
        for key in ("control_steps", "network_error_rel", "sp_lambda_min", "units"):
            assert cell.final["learning"][key] == alone["learning"][key], (arm, key)


def _compare(tmp_path, networks: list[str], seeds: list[int], *extra: str):
    ov = ["experiment=learn_compare", *TINY, f"experiment.networks=[{','.join(networks)}]", *extra]
    out = tmp_path / "compare"
    metrics, objects = train(compose_cfg([*ov, f"experiment.seeds=[{','.join(map(str, seeds))}]"], out), out)
    return metrics, {(c.network, c.seed, c.arm): c for c in objects["cells"]}


def test_a_cell_is_the_standalone_main_job(tmp_path):
    """The (rbf, seed 1) cells: the main job with network=rbf seed=1 (and controller=static) learns the
    same network, episode by episode; the final numbers are its evaluation's; the metrics hold them;
    one figure per network."""
    metrics, cells = _compare(tmp_path, ["rbf"], [1], "output.figure=true")
    assert (tmp_path / "compare" / "learn_compare_rbf.png").is_file()
    _check_cell(tmp_path, cells, "rbf", 1)
    for arm in ARMS:
        f, cell = metrics["final"][arm]["rbf"], cells[("rbf", 1, arm)]
        assert f["network_error_rel"]["values"] == [cell.final["learning"]["network_error_rel"]]
        assert f["network_error_rel"]["n"] == 1 and f["network_error_rel"]["ci95"] is None  # one seed: no interval
        errors = cell.final["runs"]["learned_feedback"]["phase_end_error_pct"]
        assert f["worst_abs_e1_pct"]["values"] == [max(abs(p[0]) for p in errors)]


@pytest.mark.slow  # every learned network, two seeds, both arms against their standalone runs (~60 s, 2 loaded cores)
def test_every_network_cell_is_the_standalone_main_job(tmp_path):
    names = learned_options()
    _, cells = _compare(tmp_path, names, [0, 2])
    for name in names:
        for seed in (0, 2):
            _check_cell(tmp_path / f"{name}{seed}", cells, name, seed)


def test_cell_configs_are_the_composed_ones():
    cfg = prepare(compose_cfg(["experiment=learn_compare", "experiment.networks=[rbf]"])).cfg
    for arm in ARMS:
        cell = cell_config(cfg, "llm", 3, arm)
        alone = compose_cfg(["network=llm", "seed=3"] + (["controller=static"] if arm == "static" else []))
        ours, theirs = (OmegaConf.to_container(c, resolve=True) for c in (cell, alone))
        for group in ("network", "controller", "plant", "sim", "task", "seed"):
            assert ours[group] == theirs[group], (arm, group)
        assert ours["experiment"]["train"] == {
            **theirs["experiment"]["train"],
            "eval_every": 0,
            "checkpoint_every": 0,
            "progress": False,
        }
        assert cell.experiment._target_ == "sdsnet.experiments.learn.Learn" and "networks" not in cell.experiment


BAD_VALUES = [
    (
        "networks",
        ["foo"],
        # sdsnet's learned networks, and those of an installed plugin (the example plugin's poly under .ci/run)
        r"experiment\.networks: unknown \['foo'\]; allowed: \['cmac', 'llm', 'lwpr', 'mlp', 'pda', "
        + ("'poly', " if "poly" in learned_options() else "")
        + r"'rbf'\]",
    ),
    ("networks", ["analytic"], r"experiment\.networks: unknown \['analytic'\]"),
    ("networks", [], r"experiment\.networks: empty"),
    ("networks", ["rbf", "rbf"], r"experiment\.networks: repeated"),
    ("seeds", [], r"experiment\.seeds=\[\]: needs at least one seed"),
    ("seeds", [-1], r"experiment\.seeds=\[-1\]"),
    ("seeds", [2, 2], r"experiment\.seeds=\[2, 2\]"),
    ("train.eval_every", 2, r"experiment\.train\.eval_every=2: .* must be 0"),
    ("train.babble_hold_steps", 0, r"experiment\.train\.babble_hold_steps"),
]


def test_bad_values_are_refused_before_any_learning():
    cfg = compose_cfg(["experiment=learn_compare"])
    for key, value, message in BAD_VALUES:
        bad = cfg.copy()
        OmegaConf.update(bad.experiment, key, value, merge=False)
        with pytest.raises(ValueError, match=message):
            prepare(bad)
    bad = cfg.copy()
    del bad.experiment.cases.exact_feedback
    with pytest.raises(ValueError, match=r"experiment\.cases: .*\['exact_feedback'\]"):
        prepare(bad)
    with pytest.raises(ValueError, match=r"controller\._target_=.*StaticController: .* need an SDS controller"):
        prepare(compose_cfg(["experiment=learn_compare", "controller=static"]))


def test_bad_keys_fail_at_compose_and_unused_groups_are_refused(monkeypatch):
    for override in ("experiment.netwroks=[rbf]", "experiment.seeds=[a]", "experiment.networks=rbf"):
        with pytest.raises(hydra.errors.ConfigCompositionException):
            compose_cfg(["experiment=learn_compare", override])
    cfg = compose_cfg(["experiment=learn_compare"])
    for given in ("network", "network.units", "seed"):  # given on a command line, they would be ignored silently
        monkeypatch.setattr(lc, "explicit_overrides", lambda given=given: {given})
        with pytest.raises(ValueError, match=rf"{given}=\.\.\.: experiment=learn_compare learns"):
            prepare(cfg)
    monkeypatch.setattr(lc, "explicit_overrides", lambda: None)
    with pytest.raises(ValueError, match="does not run a given network"):
        prepare(cfg, network=torch.nn.Linear(1, 1))


def test_the_table_says_how_many_seeds_have_a_number():
    from sdsnet.aggregate import summary

    assert lc._cell(summary([1.0, None, 3.0]), 3, 3) == "2 ± 13 (n=2)"  # one seed diverged
    assert lc._cell(summary([1.0, 2.0, 3.0]), 3, 3) == "2 ± 2.5" and lc._cell(summary([None]), 3, 1) == "—"
