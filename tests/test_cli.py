"""The command-line scripts (a few subprocess runs; the science is tested through the functions)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import REPO, load_metrics


def _train(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "scripts/train.py", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_train_cli_writes_metrics(tmp_path):
    proc = _train("experiment=fig3", f"hydra.run.dir={tmp_path}", "output.tensorboard=false")
    assert proc.returncode == 0, proc.stderr
    metrics = load_metrics(tmp_path / "metrics.json")
    assert metrics["experiment"] == "fig3"
    # same reproduction number as the in-process run (SPEC §1.6: −47.1 %, tolerance 0.5 pp)
    assert abs(metrics["runs"]["approximate_no_feedback"]["phase_end_error_pct"][0][0] + 47.1) < 0.5
    assert (tmp_path / "checkpoint.pt").is_file()
    assert (tmp_path / "fig3.png").is_file()


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_train_cli_misspelled_key(tmp_path):
    proc = _train("sim.dtt=1", f"hydra.run.dir={tmp_path}")
    assert proc.returncode != 0
    assert "Could not override 'sim.dtt'" in proc.stderr
    assert not (tmp_path / "metrics.json").exists()


def test_train_cli_bad_value(tmp_path):
    proc = _train("sim.dt=-1", f"hydra.run.dir={tmp_path}")
    assert proc.returncode != 0
    assert "sim.dt" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "checkpoint.pt").exists()


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_command_line_wins_over_the_smoke_budget(tmp_path):
    proc = _train("experiment=fig3", "debug=smoke", "experiment.phase_s=10", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr
    from omegaconf import OmegaConf

    assert OmegaConf.load(tmp_path / "config.yaml").experiment.phase_s == 10.0  # not the smoke 5.0


@pytest.mark.slow  # two subprocesses (7 s)
def test_evaluate_refuses_a_variant_without_experiment(tmp_path):
    """Without ``experiment=`` an evaluation re-runs the checkpoint's own protocol: a ``variant=`` (which
    changes the plant or the protocol) would be silently dropped, so it is an error naming both."""
    proc = _train("experiment=fig3", "debug=smoke", f"hydra.run.dir={tmp_path / 'run'}", "output.tensorboard=false")
    assert proc.returncode == 0, proc.stderr
    ev = subprocess.run(
        [sys.executable, "scripts/evaluate.py", f"checkpoint={tmp_path / 'run' / 'checkpoint.pt'}",
         "variant=setpoints_a", f"hydra.run.dir={tmp_path / 'ev'}"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert ev.returncode == 2, ev.stderr
    assert "choosing variant=... for an evaluation needs experiment=... too" in ev.stderr
    assert "Traceback" not in ev.stderr
