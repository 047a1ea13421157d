"""Learning while controlling (SPEC §2.6): the online loop, its metrics, resume and errors."""

from __future__ import annotations

import json
import math

import pytest
import torch
from conftest import compose_cfg, load_metrics

from sdsnet.run import CheckpointError, prepare, train

SMALL = [
    "experiment=learn_bioreactor",
    "network=analytic",  # a config with only a _target_, replaced by the test model
    "network._target_=toy_models.PolyInverse",
    "experiment.train.episodes=4",
    "experiment.train.batch=16",
    "experiment.train.eval_every=2",
    "experiment.train.checkpoint_every=2",
    "experiment.train.progress=false",
]


def test_learning_loop_learns_and_sds_compensates(tmp_path):
    """After a short online run the learned model is far better than before (probe error), SDS
    with it reaches |e_c1| < 1 % at each phase end on the γ × 1.13 plant, static control does not."""
    cfg = compose_cfg(SMALL, tmp_path)
    before = prepare(cfg).learner
    err0 = before.probe.measure(before.network)["network_error_rel"]
    metrics, _ = train(cfg, tmp_path)
    assert err0 == pytest.approx(1.0, abs=1e-9)  # an untrained model predicts u = 0
    assert metrics["learning"]["network_error_rel"] < 0.6 * err0
    fb = metrics["runs"]["learned_feedback"]["phase_end_error_pct"]
    nofb = metrics["runs"]["learned_no_feedback"]["phase_end_error_pct"]
    assert all(abs(p[0]) < 1.0 for p in fb)
    assert all(abs(p[0]) > 5.0 for p in nofb)
    assert metrics["learning"]["control_steps"] > 0
    assert set(metrics["learning"]) >= {"control_steps", "wall_s", "units"}
    on_disk = load_metrics(tmp_path / "metrics.json")
    assert on_disk["runs"] == metrics["runs"]
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert ckpt["train_state"]["episode"] == 4


# a test model with the older learn(q, qdot, u) contract, and shipped networks learning with masks
NETWORK_VARIANTS = {
    "toy": SMALL[1:3],
    "pda": ["network=pda", "network.units=40", "network.anneal_steps=3000"],  # annealed within the run
    "llm": ["network=llm"],
}


# what metrics.json measures of the machine rather than of the run: the only keys a resumed run may change
TIMING_KEYS = (("learning", "wall_s"), ("env_steps_per_s",))


def _without_timing(metrics: dict) -> dict:
    metrics = json.loads(json.dumps(metrics))
    for path in TIMING_KEYS:
        node = metrics
        for key in path[:-1]:
            node = node[key]
        assert path[-1] in node, path  # (a renamed timing key shows here, not as a spurious difference)
        del node[path[-1]]
    return metrics


@pytest.mark.parametrize(
    "variant", [pytest.param(v, marks=[pytest.mark.slow] if v != "toy" else []) for v in NETWORK_VARIANTS]
)  # the LLM's and the PDA map's resume (6-9 s each) run with -m slow; the toy model's by default
def test_resume_gives_the_uninterrupted_result(tmp_path, variant):
    """``resume=`` continues a run as if it had not stopped: metrics.json (but its timings), every
    statistic of the learning episodes and every network tensor, bit for bit, on any CPU.

    It is the same sequence of operations on the same operands, provided the restored network holds
    its tensors in the layouts they were saved in, which is checked first: ``load_state_dict`` copies
    a saved tensor into the network's own buffer, and a product with a matrix laid out otherwise may
    take another BLAS kernel and round otherwise. (The toy model once replaced its weight by
    ``torch.linalg.solve``'s column-major result; restored row-major, the resumed run differed in the
    last bits on an AMD EPYC under MKL, and agreed only with MKL_CBWR=COMPATIBLE.)"""
    from sdsnet.experiments.learn import Learn
    from sdsnet.run.checkpoint import read_checkpoint

    small = [SMALL[0], *NETWORK_VARIANTS[variant], *SMALL[3:]]
    if variant == "toy":  # shorter episodes and evaluation phases: resuming does not depend on the length
        small += ["experiment.train.episode_s=20", "experiment.phase_s=10"]
    full, _ = train(compose_cfg(small, tmp_path / "full"), tmp_path / "full")
    part_cfg = compose_cfg([*small, "experiment.train.episodes=2"], tmp_path / "part")
    train(part_cfg, tmp_path / "part")
    saved = tmp_path / "part" / "checkpoint.pt"
    resume_cfg = compose_cfg([*small, f"resume={saved}"], tmp_path / "res")
    ckpt = read_checkpoint(saved)
    restored = prepare(Learn.resume_config(resume_cfg, ckpt)).network.state_dict()
    for k, v in ckpt["model_state"].items():  # the premise: each tensor restored as it was saved
        assert (restored[k].dtype, restored[k].stride()) == (v.dtype, v.stride()), k
        assert torch.equal(restored[k], v), k
    resumed, _ = train(resume_cfg, tmp_path / "res")
    assert resumed["runs"] == full["runs"]
    for key in ("control_steps", "network_error_rel", "sp_lambda_min", "units"):
        assert resumed["learning"][key] == full["learning"][key]
    on_disk = {run: load_metrics(tmp_path / run / "metrics.json") for run in ("full", "res")}
    assert _without_timing(on_disk["res"]) == _without_timing(on_disk["full"])
    a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "res" / "checkpoint.pt", weights_only=True)
    assert a["model_state"].keys() == b["model_state"].keys()
    for k, v in a["model_state"].items():  # bit for bit: the same operations, not the same up to rounding
        assert v.dtype == b["model_state"][k].dtype and torch.equal(v, b["model_state"][k]), k
    ha, hb = a["train_state"]["history"], b["train_state"]["history"]
    learnt = {k for k in ha if k.startswith(("learn/", "track/"))}
    assert learnt == {k for k in hb if k.startswith(("learn/", "track/"))} and "learn/rejected_updates" in learnt
    for key in learnt:  # every statistic of the learning episodes, bit for bit (NaN included)
        assert json.dumps(ha[key]) == json.dumps(hb[key]), key


def test_episode_statistics_are_the_means_of_the_accepted_updates(tmp_path):
    """``run_episode`` sums every statistic on the device and reads it back once: the row holds each
    one's mean over the updates that learnt something (an element still running) and were kept."""
    cfg = compose_cfg(
        [
            "experiment=learn_bioreactor",
            "network=cmac",
            "experiment.train.batch=8",
            "experiment.train.episode_s=10",
            "experiment.train.progress=false",
        ],
        tmp_path,
    )
    learner = prepare(cfg).learner
    network = learner.network
    seen = []
    update = network.update_tensors

    def recording(q, qdot, u, mask=None):  # noqa: ANN001
        stats = update(q, qdot, u, mask)
        seen.append(({k: float(v) for k, v in stats.items()}, bool(mask.any())))
        return stats

    network.update_tensors = recording
    for _ in range(2):  # babbling (pairs leave the region), then SDS
        seen.clear()
        row = learner.run_episode()
        kept = [stats for stats, learnt in seen if learnt and stats["rejected"] == 0.0]
        assert kept and row["learn/rejected_updates"] == sum(s["rejected"] for s, _ in seen)
        for key in ("loss", "outside"):
            values = [s[key] for s in kept if math.isfinite(s[key])]
            assert row[f"learn/{key}"] == pytest.approx(sum(values) / len(values), rel=1e-12)
    assert row["learn/control_steps"] == learner.control_steps > 0


def test_episode_statistics_edge_cases_against_the_means_by_hand():
    """_EpisodeStats: rejected and empty steps count for nothing, NaN is left out, a statistic may first
    appear late or come as a Python number, and a tensor changed after ``add`` keeps the value it had."""
    from sdsnet.run.learning import _EpisodeStats

    t = torch.tensor
    yes, no = t(True), t(False)
    buffer = t(5.0, dtype=torch.float64)  # a network returning a view of a buffer it changes later
    steps = [
        ({"loss": t(1.0, dtype=torch.float64), "eps": 0.5, "rejected": t(0.0, dtype=torch.float64)}, yes),
        ({"loss": t(3.0, dtype=torch.float32), "eps": 0.25, "rejected": t(1.0, dtype=torch.float64)}, yes),
        ({"loss": t(math.nan, dtype=torch.float64), "eps": 0.125, "rejected": t(0.0)}, yes),
        ({"loss": t(7.0, dtype=torch.float64), "late": buffer, "rejected": t(0.0)}, no),  # nothing learnt
        ({"rejected": 1.0}, yes),  # the whole-state guard's rejection, as a Python number
        ({"loss": t(0.1, dtype=torch.float64), "late": buffer.view(()), "eps": math.inf, "rejected": 0.0}, yes),
        ({"late": t(2, dtype=torch.long), "rejected": t(0.0)}, yes),
    ]
    stats = _EpisodeStats()
    for row, learnt in steps:
        stats.add(row, learnt)
    buffer.add_(100.0)
    means, rejected = stats.means()
    assert rejected == 2.0
    # accepted: steps 0, 2, 5, 6; finite values only
    assert list(means) == ["loss", "eps", "late"]
    assert means["loss"] == (1.0 + 0.1) / 2 and means["eps"] == (0.5 + 0.125) / 2 and means["late"] == 3.5
    assert _EpisodeStats().means() == ({}, 0.0)


def test_resume_from_another_network_or_a_tracking_run_is_a_clear_error(tmp_path):
    train(compose_cfg([*SMALL, "experiment.train.episodes=1"], tmp_path / "a"), tmp_path / "a")
    ckpt = tmp_path / "a" / "checkpoint.pt"
    other = compose_cfg([*SMALL, "network._target_=sdsnet.models.AnalyticInverse", f"resume={ckpt}"], tmp_path)
    with pytest.raises(CheckpointError, match="network"):
        train(other, tmp_path / "b")
    train(compose_cfg(["experiment=fig3"], tmp_path / "fig3"), tmp_path / "fig3")
    with pytest.raises(CheckpointError, match="not from an online"):
        train(compose_cfg([*SMALL, f"resume={tmp_path / 'fig3' / 'checkpoint.pt'}"], tmp_path), tmp_path / "c")


@pytest.mark.parametrize(
    "override, key",
    [
        ("experiment.train.episodes=0", "experiment.train.episodes"),
        ("experiment.train.batch=-1", "experiment.train.batch"),
        ("experiment.train.exploration_noise=-0.1", "experiment.train.exploration_noise"),
        ("experiment.train.pair_state=later", "experiment.train.pair_state"),
        ("experiment.train.setpoint_low=[1.5,0.8]", "experiment.train.setpoint_low"),
        ("experiment.train.babble_u_low=[0.1]", "experiment.train.babble_u_low"),
        ("experiment.train.episode_s=0.5", "experiment.train.episode_s"),
    ],
)
def test_bad_training_values_fail_before_learning(tmp_path, override, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        train(compose_cfg([*SMALL, override], tmp_path), tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_a_model_with_nothing_to_learn_is_refused(tmp_path):
    cfg = compose_cfg(["experiment=learn_bioreactor", "network=analytic"], tmp_path)
    with pytest.raises(ValueError, match="nothing to learn"):
        train(cfg, tmp_path)


def test_pda_anneals_over_the_runs_budget_and_the_checkpoint_keeps_it(tmp_path):
    """``network.anneal_steps: null`` is the run's learning budget, episodes × batch × episode_s / Δt_c
    (2 × 4 × 2 s / 0.5 s = 32 pairs with debug=smoke); the checkpoint records it (``network_kwargs``), an
    explicit value wins, and a resumed run that extends the episodes keeps the schedule it started with."""
    cfg = compose_cfg(["network=pda", "debug=smoke"], tmp_path / "a")
    learn = prepare(cfg)
    assert learn.network.ng.steps == 2 * 4 * 4
    train(cfg, tmp_path / "a")
    ckpt = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    assert ckpt["network_kwargs"] == {"anneal_steps": 32}
    assert prepare(compose_cfg(["network=pda", "debug=smoke", "network.anneal_steps=500"])).network.ng.steps == 500
    resumed = prepare(
        compose_cfg(["network=pda", f"resume={tmp_path / 'a' / 'checkpoint.pt'}", "experiment.train.episodes=6"])
    )
    assert resumed.network.ng.steps == 32  # not 6 × 4 × 4
