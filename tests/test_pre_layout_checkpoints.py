"""Checkpoints written before the experiments moved from ``sdsnet/run/`` to ``sdsnet/experiments/`` (at
commit 4119b0f) still load, evaluate and resume: their ``experiment._target_`` (``sdsnet.run.online.Learn``,
``sdsnet.run.tracking.Tracking``) resolves through the registry's aliases, and the results are the ones
that layout gave (``tests/data/pre_layout/*.json``, written by it from the same files).

The files were made with (at 4119b0f)::

    python scripts/train.py experiment=learn plant=linear network=llm debug=smoke experiment.train.batch=2 \\
        output.tensorboard=false output.figure=false                     # learn_linear_llm.pt
    python scripts/train.py experiment=fig3 experiment.phase_s=5 output.tensorboard=false output.figure=false  # fig3.pt
    python scripts/evaluate.py checkpoint=<file> output.tensorboard=false output.figure=false   # *.evaluate.json
    python scripts/train.py resume=learn_linear_llm.pt experiment.train.episodes=3 ...          # *.resume3.json
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf, open_dict

import sdsnet
from sdsnet import registry
from sdsnet.experiments.learn import Learn
from sdsnet.experiments.tracking import Tracking
from sdsnet.run import evaluate, train
from sdsnet.run.config import compose_config
from sdsnet.run.experiment import PROTOCOL_GROUPS

DATA = Path(__file__).parent / "data" / "pre_layout"
OUTPUTS = ["output.tensorboard=false", "output.figure=false"]


def _close(a: object, b: object, path: str = "") -> list[str]:
    """Where two metrics trees differ (numbers to 1e-9 relative: the same arithmetic, and the LLM's BLAS
    products may round in another order on another CPU; the files' numbers have 6 significant digits)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _close(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: lengths {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _close(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
        return [] if math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _numbers(metrics: dict) -> dict:
    out = {k: metrics[k] for k in ("runs", "table", "summary")}
    if "learning" in metrics:
        out["learning"] = {k: v for k, v in metrics["learning"].items() if k != "wall_s"}
    return out


def test_the_old_names_resolve_to_the_moved_classes():
    assert registry.lookup("experiment", "sdsnet.run.online.Learn") is Learn
    assert registry.lookup("experiment", "sdsnet.run.tracking.Tracking") is Tracking
    saved = torch.load(DATA / "learn_linear_llm.pt", weights_only=True)["config"]["experiment"]["_target_"]
    assert saved == "sdsnet.run.online.Learn"


@pytest.mark.parametrize("name", ["learn_linear_llm", "fig3"])
def test_a_pre_layout_checkpoint_evaluates_to_its_old_numbers(name, tmp_path):
    ckpt = sdsnet.load_checkpoint(DATA / f"{name}.pt")
    assert ckpt.network is not None and ckpt.plant is not None
    cfg = compose_config(["experiment=fig3", *OUTPUTS, f"checkpoint={DATA / f'{name}.pt'}"], config_name="evaluate")
    with open_dict(cfg):  # the checkpoint's protocol, as sdsnet-evaluate without experiment= takes it
        for group in PROTOCOL_GROUPS:
            cfg[group] = OmegaConf.create(ckpt.config[group])
    metrics, objects = evaluate(cfg, tmp_path)
    assert type(objects["experiment"]) is (Learn if name.startswith("learn") else Tracking)
    old = json.loads((DATA / f"{name}.evaluate.json").read_text())
    assert _close(_numbers(metrics), _numbers(old)) == []


def test_a_pre_layout_checkpoint_resumes_to_its_old_numbers(tmp_path):
    resume = [f"resume={DATA / 'learn_linear_llm.pt'}", "experiment.train.episodes=3", "plant=linear", "network=llm"]
    cfg = compose_config([*resume, *OUTPUTS])
    metrics, objects = train(cfg, tmp_path)
    assert type(objects["experiment"]) is Learn and objects["learner"].episode == 3
    old = json.loads((DATA / "learn_linear_llm.resume3.json").read_text())
    assert _close(_numbers(metrics), _numbers(old)) == []
