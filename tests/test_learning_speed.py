"""The learning benchmark (``sdsnet.learnbench``): it runs the real online loop and reports pairs/s.

No speed threshold here (the machines are shared); only that it measures what it says."""

from __future__ import annotations

import math

import pytest

from sdsnet.learnbench import NETWORKS, learning_throughput
from sdsnet.run.config import group_options


def test_every_benchmarked_network_is_a_shipped_option():
    assert set(NETWORKS) <= set(group_options("network"))


def test_throughput_of_the_online_loop():
    out = learning_throughput("cmac", 4, seconds=0.05)
    assert set(out) == {"network", "batch", "impl", "pairs_per_s", "active_fraction"}
    assert out["network"] == "cmac" and out["batch"] == 4 and out["impl"] == "eager"
    assert math.isfinite(out["pairs_per_s"]) and out["pairs_per_s"] > 0
    assert 0.0 < out["active_fraction"] <= 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"network": "som", "batch": 4}, "network"),
        ({"network": "rbf", "batch": 0}, "batch"),
        ({"network": "rbf", "batch": 4, "seconds": 0.0}, "seconds"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, match):
    with pytest.raises(ValueError, match=match):
        learning_throughput(**kwargs)
