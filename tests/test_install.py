"""A non-editable install runs from an unrelated directory (the configs ship inside the package)."""

from __future__ import annotations

import subprocess
import venv

import pytest
from conftest import REPO, load_metrics


@pytest.mark.slow
def test_non_editable_install_runs_from_an_empty_directory(tmp_path):
    """``pip install .`` into a fresh virtual environment (the dependencies come from this one),
    then ``sdsnet-train experiment=fig3`` and ``sdsnet-evaluate checkpoint=...`` from an empty folder."""
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    py = env_dir / "bin" / "python"
    subprocess.run(
        [py, "-m", "pip", "install", "--quiet", "--no-deps", str(REPO)],
        check=True, capture_output=True, timeout=600,
    )  # fmt: skip
    work = tmp_path / "empty"
    work.mkdir()
    where = subprocess.run([py, "-c", "import sdsnet; print(sdsnet.__file__)"], cwd=work, capture_output=True,
                           text=True, check=True).stdout  # fmt: skip
    assert str(env_dir) in where, where  # the installed copy, not the source tree
    run = subprocess.run([env_dir / "bin" / "sdsnet-train", "experiment=fig3", "hydra.run.dir=fig3"], cwd=work,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    metrics = load_metrics(work / "fig3" / "metrics.json")
    assert abs(metrics["runs"]["approximate_no_feedback"]["phase_end_error_pct"][0][0] + 47.13) < 0.01
    ev = subprocess.run([env_dir / "bin" / "sdsnet-evaluate", "checkpoint=fig3/checkpoint.pt", "hydra.run.dir=ev"],
                        cwd=work, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert ev.returncode == 0, ev.stderr[-2000:]
    assert load_metrics(work / "ev" / "metrics.json")["runs"] == metrics["runs"]
