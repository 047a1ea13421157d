"""``scripts/bench.py`` writes the issue's JSON: every rate finite and positive, every ratio against the
numpy loop of the same run. No speed threshold (the machines are shared)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest


def _bench(tmp_path, n: list[str], impls: list[str], env: dict | None = None) -> dict:  # noqa: ANN001
    """``sdsnet.bench`` on a tiny workload (1 s episodes, CMAC learning at batch 4): its JSON."""
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable, "-m", "sdsnet.bench", "--n", *n, "--dtype", "float64", "--impl", *impls,
        "--seconds", "1", "--repeats", "1", "--learning", "cmac", "--learning-batch", "4",
        "--learning-seconds", "0.05", "--vector-env", "--out", str(out),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600, env=env)
    return json.loads(out.read_text())


@pytest.mark.slow  # a subprocess that imports torch and runs the main job's warm-up: 10-20 s
def test_bench_json_has_every_section(tmp_path):
    data = _bench(tmp_path, ["1", "3"], ["eager"])
    assert set(data) >= {"baseline_env_steps_per_s", "results", "learning", "compile_s"}
    base = data["baseline_env_steps_per_s"]
    assert math.isfinite(base) and base > 0
    assert [(r["n"], r["dtype"], r["device"], r["impl"]) for r in data["results"]] == [
        (1, "float64", "cpu", "eager"),
        (3, "float64", "cpu", "eager"),
    ]
    for r in data["results"]:
        assert r["env_steps_per_s"] > 0 and r["ratio"] == r["env_steps_per_s"] / base
    (row,) = data["learning"]
    assert (row["network"], row["batch"], row["impl"]) == ("cmac", 4, "eager")
    assert math.isfinite(row["pairs_per_s"]) and row["pairs_per_s"] > 0
    assert data["compile_s"] == {}  # no compiled rollout asked: no compile probe


@pytest.mark.slow  # builds the aot interval three times (a warm-up and two probes with empty caches): ~1-2 min
def test_bench_aot_rows_and_compile_probes(tmp_path):
    data = _bench(tmp_path, ["2"], ["eager", "aot"], env={**os.environ, "SDSNET_AOT_CACHE": str(tmp_path / "aot")})
    assert [r["impl"] for r in data["results"]] == ["eager", "aot"]
    assert all(r["env_steps_per_s"] > 0 for r in data["results"])
    assert set(data["compile_s"]) == {"aot_cold", "aot_warm"}  # the compiled impl was not asked for
    assert all(math.isfinite(v) and v > 0 for v in data["compile_s"].values())
    assert [row["impl"] for row in data["learning"]] == ["eager"]  # the online loop runs aot as compiled
    assert len(list((tmp_path / "aot").glob("*.pt2"))) == 1  # the run's warm-up built it (the probes: their own)
