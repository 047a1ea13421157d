"""Keys added to a group whose option points at another node (issue 22, point 8).

``perturbation=task`` (the main job's) is ``perturbation: ${task.perturbation}``. On the command line
``+perturbation.plant_scale.beta=1.2`` replaces that interpolation with ``{plant_scale: {beta: 1.2}}``;
the kernel reads it as ``+task.perturbation.plant_scale.beta=1.2`` (merged into the node the option
points at), so the run uses the task's perturbation with β × 1.2 added — not a traceback.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf, open_dict

from sdsnet.run.builders import build_perturbation, build_plant, interpolated_options
from sdsnet.run.experiment import follow_interpolated_groups, make_experiment
from tests.conftest import REPO, compose_cfg

CPU = torch.device("cpu")


def resolved(cfg) -> dict:  # noqa: ANN001
    return OmegaConf.to_container(cfg, resolve=True)


def test_only_perturbation_task_points_at_another_node() -> None:
    """The groups that are instantiated, scanned for options whose whole node is an interpolation."""
    found = {group: interpolated_options(group) for group in ("plant", "network", "controller", "perturbation")}
    assert found == {"plant": {}, "network": {}, "controller": {}, "perturbation": {"task": "task.perturbation"}}


def test_plant_scale_added_to_the_task_perturbation() -> None:
    cfg = compose_cfg(["debug=smoke", "+perturbation.plant_scale.beta=1.2"])
    before = resolved(cfg)
    experiment = make_experiment(cfg)
    assert resolved(cfg) == before  # the caller's config is left as it was
    run_cfg = experiment.cfg
    assert OmegaConf.is_interpolation(run_cfg, "perturbation")  # it points at the task's node again
    assert resolved(run_cfg.perturbation)["plant_scale"] == {"gamma": 1.13, "beta": 1.2}
    nominal = build_plant(run_cfg, CPU, torch.float64)
    perturbation = build_perturbation(run_cfg, nominal)
    assert perturbation.plant_scale == {"gamma": 1.13, "beta": 1.2}
    true = perturbation.plant_params(nominal)
    assert float(true["beta"]) == pytest.approx(0.02 * 1.2) and float(true["gamma"]) == pytest.approx(0.48 * 1.13)


def test_same_config_as_setting_the_task_key() -> None:
    ours = follow_interpolated_groups(compose_cfg(["+perturbation.plant_scale.beta=1.2"]))
    theirs = compose_cfg(["+task.perturbation.plant_scale.beta=1.2"])
    assert resolved(ours) == resolved(theirs)
    assert OmegaConf.is_interpolation(ours, "perturbation") and OmegaConf.is_interpolation(theirs, "perturbation")


def test_model_scale_added_to_the_task_perturbation() -> None:
    cfg = follow_interpolated_groups(compose_cfg(["+perturbation.model_scale.gamma=0.9"]))
    nominal = build_plant(cfg, CPU, torch.float64)
    perturbation = build_perturbation(cfg, nominal)
    assert perturbation.plant_scale == {"gamma": 1.13} and perturbation.model_scale == {"gamma": 0.9}
    assert float(perturbation.model_plant(nominal).params["gamma"]) == pytest.approx(0.48 * 0.9)


UNKNOWN_ZETA = (
    "perturbation=task does not fit plant=bioreactor: perturbation.model_scale: unknown parameter(s) ['zeta'] "
    "for Bioreactor; allowed: ['S', 'beta', 'gamma']"
)


def test_unknown_parameter_fails_in_one_line() -> None:
    with pytest.raises(ValueError) as exc:
        make_experiment(compose_cfg(["debug=smoke", "+perturbation.model_scale.zeta=1.1"]))
    assert str(exc.value) == UNKNOWN_ZETA


def test_unknown_parameter_fails_before_any_work_on_the_command_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["debug=smoke", "+perturbation.model_scale.zeta=1.1", f"hydra.run.dir={out}", "output.tensorboard=false"]
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "train.py"), *args], capture_output=True, text=True, cwd=REPO
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == f"error: {UNKNOWN_ZETA}"
    assert "Traceback" not in proc.stderr
    assert not (out / "metrics.json").exists()


def test_a_chosen_option_with_its_own_target_is_not_merged() -> None:
    """``perturbation=mismatch`` is a node of its own: keys added to it stay in it."""
    cfg = follow_interpolated_groups(compose_cfg(["perturbation=mismatch", "+perturbation.plant_scale.beta=1.2"]))
    assert resolved(cfg.perturbation)["plant_scale"] == {"beta": 1.2}
    assert resolved(cfg.task.perturbation)["plant_scale"] == {"gamma": 1.13}


def test_a_key_the_task_node_has_is_replaced_with_two_plus() -> None:
    """Hydra's ``+`` sees ``task.perturbation``'s own keys through the interpolation (and names ``++``)."""
    cfg = follow_interpolated_groups(compose_cfg(["++perturbation.plant_scale.gamma=1.2"]))
    assert resolved(cfg.perturbation)["plant_scale"] == {"gamma": 1.2}
    cfg = follow_interpolated_groups(compose_cfg(["plant=arm", "network=rbf", "++perturbation.mass=1.0"]))
    node = resolved(cfg.perturbation)
    assert node["_target_"] == "sdsnet.perturbations.payload.PayloadPerturbation"
    assert (node["mass"], node["grasp_s"], node["release_s"]) == (1.0, 2.0, 4.0)


NO_TARGET = (
    "perturbation={'plant_scale': {'beta': 1.2}} has no _target_: choose one with "
    "perturbation=drift|mismatch|none|payload|task and set its keys (perturbation=task: +task.perturbation.KEY=...)"
)


def test_nothing_to_merge_into_fails_in_one_line() -> None:
    """Without a node to merge into (no ``task.perturbation``), the keys cannot be a perturbation."""
    cfg = compose_cfg(["+perturbation.plant_scale.beta=1.2"])
    with open_dict(cfg):
        del cfg.task["perturbation"]
    cfg = follow_interpolated_groups(cfg)
    with pytest.raises(ValueError) as exc:
        build_perturbation(cfg, build_plant(cfg, CPU, torch.float64))
    assert str(exc.value) == NO_TARGET
