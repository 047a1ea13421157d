"""``experiment=pda_bioreactor``: the PDA map learnt online on the bioreactor controls it through its own
diffusion field (planner velocity and CC action, SDS with a second copy), around a forbidden region."""

from __future__ import annotations

import pytest
import torch
from conftest import assert_no_nan, compose_cfg, load_metrics
from omegaconf import OmegaConf

from sdsnet.geometry import grow_boxes, points_in_boxes, segments_meet_boxes
from sdsnet.models.pda import PDAMap, planner
from sdsnet.run import evaluate, prepare, train

SUMMARY_KEYS = {"success_rate", "success_rate_crossing", "forbidden_entries", "median_time_to_target_s"}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A small map learnt online on the bioreactor (3 episodes × 16 plants × 25 s, 40 nodes) and its run."""
    out = tmp_path_factory.mktemp("pda_bioreactor_small")
    cfg = compose_cfg(
        [
            "experiment=pda_bioreactor",
            "experiment.train.episodes=3",
            "experiment.train.batch=16",
            "experiment.train.episode_s=25",
            "experiment.train.progress=false",
            "experiment.train.grid_points=3",
            "network.units=40",
            "experiment.pairs=8",
            "experiment.time_limit_s=40",
            "output.checkpoint=false",
        ],
        out,
    )
    metrics, objects = train(cfg, out)
    return metrics, objects


def test_smoke_run_writes_every_key_and_its_checkpoint_evaluates(tmp_path):
    cfg = compose_cfg(["experiment=pda_bioreactor", "debug=smoke"], tmp_path)
    metrics, objects = train(cfg, tmp_path)
    saved = load_metrics(tmp_path / "metrics.json")  # strict: no NaN literal
    assert_no_nan(saved)
    assert SUMMARY_KEYS <= set(saved)
    assert SUMMARY_KEYS <= set(saved["proportional"])
    assert set(saved["planner"]) == {"action", "velocity"}
    for mode in ("action", "velocity"):
        assert SUMMARY_KEYS <= set(saved["planner"][mode])
    assert saved["success_rate"] == saved["planner"][saved["readout"]]["success_rate"]
    for key in ("pairs", "pairs_crossing", "inhibited_edges", "units", "edges", "learning", "wall_s", "true_plant"):
        assert key in saved
    assert saved["pairs"] == 4 and saved["learning"]["episodes"] == 2
    assert (tmp_path / "checkpoint.pt").is_file()
    again = compose_cfg(
        ["experiment=pda_bioreactor", "debug=smoke", f"checkpoint={tmp_path / 'checkpoint.pt'}"],
        config_name="evaluate",
    )
    evaluated, _ = evaluate(again, tmp_path / "eval")
    for key in SUMMARY_KEYS:  # the same map and the same pairs: the same numbers
        assert evaluated[key] == metrics[key]
    assert evaluated["proportional"] == metrics["proportional"]


def test_the_train_block_and_the_map_are_the_main_jobs(tmp_path):
    """``experiment.train`` is the main job's, so the same seed learns the same map (smoke budgets)."""
    ours = compose_cfg(["experiment=pda_bioreactor"])
    main = compose_cfg(["experiment=learn_bioreactor"])
    assert OmegaConf.to_container(ours.experiment.train, resolve=True) == OmegaConf.to_container(
        main.experiment.train, resolve=True
    )
    flags = ["debug=smoke", "output.checkpoint=false"]
    _, a = train(compose_cfg(["experiment=pda_bioreactor", *flags], tmp_path / "a"), tmp_path / "a")
    _, b = train(compose_cfg(["experiment=learn_bioreactor", *flags], tmp_path / "b"), tmp_path / "b")
    sa, sb = a["network"].state_dict(), b["network"].state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key


def test_planner_field_on_the_bioreactor_map_has_no_interior_minimum(small_run):
    """Per plan: a = 1 at the source (the maximum), 0 at the sink (the minimum), harmonic at every other
    node of the sink's component, hence no interior local minimum (discrete maximum principle)."""
    metrics, objects = small_run
    network: PDAMap = objects["network"]
    settings = objects["settings"]
    assert metrics["inhibited_edges"] > 0
    region = grow_boxes(torch.tensor([settings.region]), settings.inhibit_margin)
    inhibited = network.edges_crossing(region)
    gen = torch.Generator().manual_seed(0)
    lo, hi = torch.tensor(settings.pair_low), torch.tensor(settings.pair_high)
    start = lo + (hi - lo) * torch.rand(12, 2, generator=gen)
    target = lo + (hi - lo) * torch.rand(12, 2, generator=gen)
    plan = network.make_plan(start, target, inhibited)
    g = plan.g.to(torch.float64)
    tol = 1e-9
    for p in range(start.shape[0]):
        a, src, snk, member = plan.field[p], int(plan.source[p]), int(plan.sink[p]), plan.members[p]
        assert bool(member[src]) and bool(member[snk])
        if src == snk:
            continue
        assert a[src] == 1.0 and a[snk] == 0.0
        assert float(a[member].max()) == 1.0 and float(a[member].min()) == 0.0
        free = member.clone()
        free[src] = free[snk] = False
        deg = g.sum(1)
        mean = (g @ a) / deg.clamp(min=1.0)
        assert torch.allclose(a[free], mean[free], atol=1e-9)  # harmonic
        nbr_min = torch.where(plan.g, a.unsqueeze(0), torch.full_like(g, 2.0)).min(dim=1).values
        strict_min = free & (nbr_min > a + tol)
        assert not bool(strict_min.any()), f"plan {p}: interior local minimum at {strict_min.nonzero().tolist()}"
        assert not bool((plan.g & ~member.unsqueeze(0) & member.unsqueeze(1)).any())  # the component is closed


def test_planned_velocity_follows_the_downhill_edges_and_the_set_point_in_the_sink_cell():
    nodes = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    g = torch.tensor([[0, 1, 1, 0], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]], dtype=torch.bool)
    field = torch.tensor([[1.0, 0.75, 0.25, 0.0]] * 3, dtype=torch.float64)
    winner = torch.tensor([0, 1, 3])
    e = planner.downhill(field, winner, g)
    assert torch.allclose(e[0], torch.tensor([0.0, 0.25, 0.75, 0.0], dtype=torch.float64))
    q = torch.tensor([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9]], dtype=torch.float64)
    q_star = torch.tensor([[1.0, 1.0]] * 3, dtype=torch.float64)
    v = planner.planned_velocity(e, winner, winner == 3, nodes, q, q_star, 2.0)
    assert torch.allclose(v[0], 2.0 * torch.tensor([0.25, 0.75], dtype=torch.float64))  # mean downhill edge
    assert torch.allclose(v[1], 2.0 * torch.tensor([0.0, 1.0], dtype=torch.float64))
    assert torch.allclose(v[2], 2.0 * (q_star[2] - q[2]))  # in the sink's cell: λ (q* − q)
    count = torch.zeros(4, 4, dtype=torch.long)
    count[0, 1] = count[0, 2] = 1
    actions = torch.zeros(4, 4, 2, dtype=torch.float64)
    actions[0, 1], actions[0, 2] = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    u, has = planner.planned_action(e, winner, count, actions)
    assert torch.allclose(u[0], torch.tensor([0.25, 0.75], dtype=torch.float64))  # Σ e_ij W_ij / Σ e_ij
    assert has.tolist() == [True, False, False] and bool((u[1:] == 0).all())


def test_the_region_geometry_is_shared():
    box = torch.tensor([[0.1, 0.2, 0.5, 0.6]], dtype=torch.float64)
    q = torch.tensor([[0.15, 0.55], [0.2, 0.6], [0.21, 0.55]], dtype=torch.float64)
    assert points_in_boxes(q, box).tolist() == [True, True, False]
    assert points_in_boxes(q, grow_boxes(box, 0.02)).tolist() == [True, True, True]
    p0 = torch.tensor([[0.0, 0.55], [0.0, 0.0]], dtype=torch.float64)
    p1 = torch.tensor([[1.0, 0.55], [1.0, 0.0]], dtype=torch.float64)
    assert segments_meet_boxes(p0, p1, box).tolist() == [True, False]


def test_small_map_steers_around_the_region_more_often_than_the_straight_field(small_run):
    metrics, _ = small_run
    assert metrics["pairs"] == 8 and metrics["learning"]["episodes"] == 3
    assert metrics["proportional"]["forbidden_entries"] >= 1  # the straight field crosses the region
    assert metrics["planner"]["velocity"]["forbidden_entries"] <= metrics["proportional"]["forbidden_entries"]


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("experiment.region=[0.2,0.1,0.8,0.86]", "experiment.region"),
        ("experiment.region=[0.1,0.2,0.8]", "experiment.region"),
        ("experiment.pairs=0", "experiment.pairs"),
        ("experiment.time_limit_s=-1", "experiment.time_limit_s"),
        ("experiment.readout=nearest", "experiment.readout"),
        ("experiment.reach_pct=0", "experiment.reach_pct"),
        ("experiment.field_gain=-1", "experiment.field_gain"),
        ("experiment.margin=-0.1", "experiment.margin"),
        ("experiment.pair_low=[0.1,1.5]", "experiment.pair_low"),
        ("experiment.train.batch=0", "experiment.train.batch"),
        ("network=rbf", "network="),
        ("sim.measurement_noise=0.01", "sim.measurement_noise"),
    ],
)
def test_a_bad_value_names_the_key(override, key):
    with pytest.raises(ValueError, match=key.replace("[", r"\[")):
        prepare(compose_cfg(["experiment=pda_bioreactor", override]))


def test_a_region_that_leaves_no_room_for_pairs_is_refused_before_learning():
    cfg = compose_cfg(["experiment=pda_bioreactor", "experiment.region=[0.05,0.3,0.6,0.94]"])
    with pytest.raises(ValueError, match="experiment.region"):
        prepare(cfg)
