"""Checkpoints: safe loading, exact re-evaluation, clear errors for bad files."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from conftest import REPO, compose_cfg

import sdsnet
from sdsnet.run import CheckpointError, evaluate, load_checkpoint, train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    metrics = train(compose_cfg(["experiment=fig3"], out), out)
    return out, metrics


def _eval_cfg(checkpoint, extra: list[str] | None = None):
    extra = list(extra or [])
    if not any(o.startswith("experiment=") for o in extra):
        extra.append("experiment=fig3")  # the experiment the checkpoint was trained on
    return compose_cfg([f"checkpoint={checkpoint}", *extra], config_name="evaluate")


def test_checkpoint_loads_with_weights_only(trained):
    out, _ = trained
    data = torch.load(out / "checkpoint.pt", weights_only=True)
    assert {"config", "model_state", "controller_state", "version"} <= set(data)
    assert data["version"] == sdsnet.__version__
    assert data["config"]["experiment"]["name"] == "fig3"
    # the approximate model's belief γ̃ = γ/1.13 is in the model tensors (tolerance 1e-12)
    assert data["model_state"]["gamma"].item() == pytest.approx(0.48 / 1.13, abs=1e-12)
    assert all(isinstance(v, torch.Tensor) for v in data["model_state"].values())
    assert all(isinstance(v, torch.Tensor) for v in data["controller_state"].values())
    assert load_checkpoint(out / "checkpoint.pt")["version"] == sdsnet.__version__


def test_evaluate_reproduces_training(trained, tmp_path):
    out, train_metrics = trained
    metrics = evaluate(_eval_cfg(out / "checkpoint.pt"), tmp_path)
    assert metrics["runs"] == train_metrics["runs"]  # bit-identical numbers (same rounding)
    assert metrics["checkpoint"] == str(out / "checkpoint.pt")
    assert (tmp_path / "metrics.json").is_file()


def test_evaluate_perturbed_plant_changes_result(trained, tmp_path):
    out, train_metrics = trained
    cfg = _eval_cfg(out / "checkpoint.pt", ["experiment=fig3", "+perturbation.plant_scale.gamma=1.05"])
    metrics = evaluate(cfg, tmp_path)
    runs, base = metrics["runs"], train_metrics["runs"]
    assert set(runs) == set(base)
    # the perturbed episodes change, the unperturbed perfect-model episode does not
    assert (
        runs["approximate_no_feedback"]["phase_end_error_pct"] != base["approximate_no_feedback"]["phase_end_error_pct"]
    )
    assert runs["approximate_feedback"]["rms_error_pct"] != base["approximate_feedback"]["rms_error_pct"]
    assert runs["perfect_feedback"] == base["perfect_feedback"]
    # SDS still removes the steady-state error on the changed plant (bound 0.1 %)
    assert all(abs(x) < 0.1 for p in runs["approximate_feedback"]["phase_end_error_pct"] for x in p)


def _truncated(trained, tmp_path):
    data = (trained[0] / "checkpoint.pt").read_bytes()
    path = tmp_path / "truncated.pt"
    path.write_bytes(data[: len(data) // 2])
    return path


def _foreign_dict(trained, tmp_path):
    path = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3), "note": "not sdsnet"}, path)
    return path


def _text_file(trained, tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("this is not a checkpoint\nsecond line\n")
    return path


def _missing(trained, tmp_path):
    return tmp_path / "does_not_exist.pt"


def _directory(trained, tmp_path):
    return tmp_path


BAD_FILES = {
    "truncated": _truncated,
    "foreign_dict": _foreign_dict,
    "text_file": _text_file,
    "missing": _missing,
    "directory": _directory,
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_bad_checkpoint_raises_checkpoint_error(trained, tmp_path, kind):
    path = BAD_FILES[kind](trained, tmp_path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert message and "\n" not in message  # one line
    assert str(path) in message
    out = tmp_path / "eval_out"
    with pytest.raises(CheckpointError):
        evaluate(_eval_cfg(path), out)
    assert not (out / "checkpoint.pt").exists()


def test_checkpoint_for_other_plant_rejected(trained, tmp_path):
    out, _ = trained
    cfg = _eval_cfg(out / "checkpoint.pt", ["experiment=linear_step"])
    with pytest.raises(CheckpointError, match="plant"):
        evaluate(cfg, tmp_path)


def test_failed_build_leaves_no_checkpoint(tmp_path):
    cfg = compose_cfg(["experiment=fig3", "sim.dt=-0.01"], tmp_path)
    with pytest.raises(ValueError, match="sim.dt"):
        train(cfg, tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()
    assert not (tmp_path / "metrics.json").exists()


def test_cli_evaluate_truncated_checkpoint(trained, tmp_path):
    path = _truncated(trained, tmp_path)
    proc = subprocess.run(
        [sys.executable, "scripts/evaluate.py", f"checkpoint={path}", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "checkpoint" in lines[0] and str(path) in lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_evaluate_without_experiment_reevaluates_the_checkpoints_run(trained, tmp_path):
    """`evaluate.py checkpoint=X` alone runs the checkpoint's own experiment, perturbation and plant
    (the default experiment of the config is the learning run), and reproduces it bit for bit."""
    out, train_metrics = trained
    proc = subprocess.run(
        [
            sys.executable,
            "scripts/evaluate.py",
            f"checkpoint={out / 'checkpoint.pt'}",
            f"hydra.run.dir={tmp_path}",
            "output.tensorboard=false",
            "output.figure=false",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    import json

    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["experiment"] == "fig3"
    assert metrics["runs"] == train_metrics["runs"]
