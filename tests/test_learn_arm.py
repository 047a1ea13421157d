"""``experiment=learn_arm``: the arm learnt online under SDS, then the grasp protocol with the learnt network."""

from __future__ import annotations

import pytest
from conftest import assert_no_nan, compose_cfg, load_metrics

from sdsnet.models.rbf import RBFInverse
from sdsnet.run import prepare, train

TINY = [  # a budget for the default suite: 2 episodes of 4 arms x 0.3 s, a 1.2 s grasp episode
    "experiment.learn_overrides=['experiment.train.episodes=2','experiment.train.batch=4',"
    "'experiment.train.episode_s=0.3','experiment.train.eval_every=0','experiment.train.checkpoint_every=0',"
    "'experiment.train.grid_points=2','experiment.train.progress=false']",
    "experiment.grasp_overrides=['experiment.phase_s=0.6','perturbation.grasp_s=0.3','perturbation.release_s=0.9']",
]


def test_learn_arm_learns_then_grasps_with_the_learnt_network(tmp_path):
    cfg = compose_cfg(["experiment=learn_arm", *TINY, "output.checkpoint=true"], tmp_path)
    metrics, objects = train(cfg, tmp_path)
    assert load_metrics(tmp_path / "metrics.json") == metrics
    assert_no_nan(metrics)
    learning = metrics["learning"]
    assert learning["network"] == "RBFInverse" and learning["episodes"] == 2 and learning["batch"] == 4
    assert learning["control_steps"] > 0 and learning["network_error_rel"] is not None
    assert metrics["gains"] == [25.0, 50.0, 100.0]
    assert set(metrics["runs"]) == {"static", "sds_gain_25", "sds_gain_50", "sds_gain_100"}
    for run in metrics["runs"].values():
        assert {"max_dev_holding_rad", "max_dev_after_release_rad", "phase_end_error_rad"} <= set(run)
    # the grasp ran with the very network the learner trained (not a fresh one)
    assert objects["grasp"].network is objects["learn"].network and isinstance(objects["network"], RBFInverse)
    assert objects["network"].updates > 0
    assert (tmp_path / "checkpoint.pt").is_file()


@pytest.mark.parametrize(
    "override, match",
    [
        ("experiment.gains=[25.0,-1.0]", r"experiment\.gains=\[25\.0, -1\.0\]: distinct finite gains > 0"),
        ("experiment.gains=[50.0,50.0]", r"experiment\.gains=\[50\.0, 50\.0\]: distinct"),
        ("network=analytic", r"learns a network: network=sdsnet\.models\.AnalyticInverse has nothing to learn"),
    ],
)
def test_learn_arm_bad_config_fails_before_learning(override, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        prepare(compose_cfg(["experiment=learn_arm", override], tmp_path))
    assert not (tmp_path / "metrics.json").exists()
