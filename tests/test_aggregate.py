"""``scripts/aggregate.py``: results over seeds, against a hand-made folder with a known mean and CI."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from sdsnet.aggregate import aggregate, main, markdown, summary, t975

ROOT = Path(__file__).resolve().parents[1]


def _runs(folder: Path) -> None:
    """Five runs ``seed=0..4`` in a multirun's layout, with values ``k + 1`` at one leaf."""
    for k in range(5):
        run = folder / f"seed={k}"
        run.mkdir(parents=True)
        doc = {
            "experiment": "learn_bioreactor",  # a string: not a number
            "runs": {
                "learned_feedback": {
                    "phase_end_error_pct": [[float(k + 1), -2.0 * (k + 1)], [0.5, 0.25]],
                    "settle_time_s": [[None if k == 4 else 10.0 + k, 3.0], [1.0, 1.0]],  # seed 4: not settled
                    "diverged": 0,
                    "diverged_at_s": None,
                },
            },
            "ok": True,  # a bool: not a number
        }
        if k == 0:
            doc["only_here"] = 7.0
        (run / "metrics.json").write_text(json.dumps(doc))


def test_t_quantiles():
    assert t975(4) == pytest.approx(2.7764, abs=1e-4)
    assert t975(30) == pytest.approx(2.0423, abs=1e-4)
    assert t975(60) == pytest.approx(2.0003, abs=2e-4)  # tables: 2.0003
    assert t975(1000) == pytest.approx(1.9623, abs=2e-4)  # tables: 1.9623
    with pytest.raises(ValueError, match="dof=0"):
        t975(0)


def test_aggregate_known_mean_and_ci(tmp_path):
    _runs(tmp_path)
    doc = aggregate(tmp_path)
    assert doc["n"] == 5 and doc["runs"][0] == "seed=0/metrics.json"
    m = doc["metrics"]
    e = m["runs.learned_feedback.phase_end_error_pct.0.0"]
    # values 1..5: mean 3, sample std √2.5, half-width t(0.975, 4) · std / √5 = 2.7764 · 1.5811 / 2.2361
    assert e["values"] == [1.0, 2.0, 3.0, 4.0, 5.0] and e["n"] == 5
    assert e["mean"] == pytest.approx(3.0, abs=1e-12)
    assert e["std"] == pytest.approx(math.sqrt(2.5), abs=1e-12)
    assert e["ci95"] == pytest.approx(1.96318, abs=1e-4)
    assert m["runs.learned_feedback.phase_end_error_pct.0.1"]["mean"] == pytest.approx(-6.0)
    const = m["runs.learned_feedback.phase_end_error_pct.1.0"]
    assert const["mean"] == 0.5 and const["std"] == 0.0 and const["ci95"] == 0.0
    settle = m["runs.learned_feedback.settle_time_s.0.0"]  # the run that did not settle is left out
    assert settle["values"][4] is None and settle["n"] == 4 and settle["mean"] == pytest.approx(11.5)
    assert m["runs.learned_feedback.diverged"]["mean"] == 0.0  # counts are numbers
    assert m["only_here"]["n"] == 1 and m["only_here"]["ci95"] is None  # one value: no interval
    assert "runs.learned_feedback.diverged_at_s" not in m  # null in every run: no number at all
    assert "ok" not in m and "experiment" not in m


def test_summary_of_nothing_and_markdown(tmp_path):
    assert summary([None, math.nan]) == {"mean": None, "std": None, "ci95": None, "n": 0, "values": [None, math.nan]}
    _runs(tmp_path)
    text = markdown(aggregate(tmp_path), match=["phase_end"])
    assert "| `runs.learned_feedback.phase_end_error_pct.0.0` | 3 ± 2 | 1.6 | 5 |" in text
    assert "settle_time_s" not in text


@pytest.mark.slow  # default-suite budget (5 min on 2 cores); runs with -m slow
def test_script_writes_json_and_table(tmp_path):
    _runs(tmp_path / "multirun")
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "aggregate.py"), str(tmp_path / "multirun")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "5 runs" in out.stdout
    doc = json.loads((tmp_path / "multirun" / "aggregate.json").read_text())
    assert doc["metrics"]["runs.learned_feedback.phase_end_error_pct.0.0"]["mean"] == pytest.approx(3.0)
    assert (tmp_path / "multirun" / "aggregate.md").read_text().startswith("# 5 runs")
    # a second run reads the same metrics.json files only (its own aggregate.json is not one)
    main([str(tmp_path / "multirun")])
    assert json.loads((tmp_path / "multirun" / "aggregate.json").read_text())["n"] == 5
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no metrics.json"):
        main([str(tmp_path / "empty")])
    with pytest.raises(SystemExit, match="is not a folder"):
        main([str(tmp_path / "nothing")])


def test_cases_summary_per_configuration(tmp_path):
    """``--cases``: runs grouped by their overrides without ``seed``; worst |e| over phases, settle and
    total-variation ratios against ``exact_feedback``, each as mean ± CI over the group's seeds."""
    from sdsnet.aggregate import cases

    for network in ("pda", "rbf"):
        for k in range(3):
            run = tmp_path / f"network={network},seed={k}"
            (run / ".hydra").mkdir(parents=True)
            (run / ".hydra" / "overrides.yaml").write_text(f"- seed={k}\n- network={network}\n- threads=1\n")
            scale = 1.0 if network == "pda" else 10.0
            doc = {
                "runs": {
                    "learned_feedback": {
                        "phase_end_error_pct": [[0.1 * scale * (k + 1), -0.5], [-0.3 * scale, 0.2]],
                        "settle_time_s": [[20.0, 1.0], [10.0 + k, 2.0]],
                        "control_tv": [[0.2, 0.1], [0.1, 0.0]],
                    },
                    "exact_feedback": {
                        "phase_end_error_pct": [[0.0, 0.0], [0.0, 0.0]],
                        "settle_time_s": [[10.0, 1.0], [10.0, 1.0]],
                        "control_tv": [[0.1, 0.1], [0.1, 0.1]],
                    },
                },
                "learning": {"network_error_rel": 0.05 * (k + 1), "sp_lambda_min": -1.0},
            }
            (run / "metrics.json").write_text(json.dumps(doc))
    groups = cases(tmp_path)
    assert set(groups) == {"network=pda", "network=rbf"}  # seed and threads do not make a configuration
    pda = groups["network=pda"]["metrics"]
    assert groups["network=pda"]["n"] == 3
    # worst |e_c1| over the phases: max(0.1 (k + 1), 0.3) = 0.3, 0.3, 0.3
    assert pda["learned_feedback.worst_abs_e1_pct"]["mean"] == pytest.approx(0.3)
    assert pda["learned_feedback.worst_abs_e2_pct"]["mean"] == pytest.approx(0.5)
    assert pda["learned_feedback.settle_ratio"]["values"] == [2.0, 2.0, 2.0]  # 20 / 10 beats (10 + k) / 10
    assert pda["learned_feedback.tv_ratio"]["mean"] == pytest.approx(0.4 / 0.4)
    assert pda["learning.network_error_rel"]["mean"] == pytest.approx(0.1)
    assert pda["learning.network_error_rel"]["ci95"] == pytest.approx(t975(2) * 0.05 / math.sqrt(3))
    assert groups["network=rbf"]["metrics"]["learned_feedback.worst_abs_e1_pct"]["values"] == pytest.approx(
        [3.0, 3.0, 3.0]
    )
    assert "exact_feedback.settle_ratio" not in pda  # the reference itself
