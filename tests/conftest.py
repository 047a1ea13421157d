"""Shared helpers: composing the Hydra configs in conf/, the list of config-group options, runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import DictConfig

from sdsnet.run.config import compose_config
from sdsnet.run.config import group_options as config_group_options

# The whole suite runs on one torch thread, set once and never raised: an explicit torch.set_num_threads(N)
# with N > 1 (a fixture restoring 2 threads after a 1-thread block) makes batched LU solves of large
# matrices race inside MKL (pytorch#142815) and hung the PDA planner's batched solve in the suite. One
# thread also keeps a shared 2-core machine's busy second core out of every OpenMP region; the batched
# solve gives the same bits on one thread as on torch's default two (checked on the planner's systems).
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
CONF_DIR = REPO / "sdsnet" / "conf"
GROUPS = ("plant", "network", "controller", "perturbation", "experiment", "task")


def group_options(group: str) -> list[str]:
    """The options of config group ``group``: the yaml files in ``conf/<group>/`` and those of the
    installed plugins (the example plugin's under ``.ci/run``), so every contract test covers them too."""
    return config_group_options(group)


# every (group, option) pair of conf/ and the plugins, discovered from the files (not hard-coded)
CONFIG_OPTIONS: list[tuple[str, str]] = [(g, o) for g in GROUPS for o in group_options(g)]
EXPERIMENTS: list[str] = group_options("experiment")

NO_OUTPUTS = ["output.tensorboard=false", "output.figure=false"]


def quiet(overrides: list[str], outputs: bool = False) -> list[str]:
    """``overrides`` plus ``output.tensorboard=false output.figure=false`` unless ``outputs``.

    An explicit ``output.tensorboard=...`` / ``output.figure=...`` in ``overrides`` wins.
    """
    if outputs:
        return list(overrides)
    given = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
    return list(overrides) + [o for o in NO_OUTPUTS if o.split("=", 1)[0] not in given]


def compose_cfg(
    overrides: list[str],
    tmp_path: Path | None = None,
    *,
    config_name: str = "train",
    outputs: bool = False,
) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with ``overrides`` exactly as the scripts would
    (``sdsnet.run.config.compose_config``: kept per process, a fresh copy for every call).

    TensorBoard and the PNG figure are switched off unless ``outputs=True`` (they cost time and are
    tested once). ``tmp_path`` names the output folder the test passes to ``train`` / ``evaluate``;
    the command line's ``hydra.run.dir`` is not part of the composed config, so it is not composed in.
    """
    return compose_config(quiet(overrides, outputs=outputs), config_name)


def load_metrics(path: Path) -> dict:
    """Parse metrics.json strictly: a NaN / Infinity literal anywhere fails the test."""

    def no_nan(token: str) -> float:
        raise AssertionError(f"{path} holds the non-JSON constant {token}")

    with open(path) as fh:
        return json.load(fh, parse_constant=no_nan)


def assert_no_nan(obj: object) -> None:
    """No float NaN/inf anywhere in a nested metrics structure (None marks missing values)."""
    if isinstance(obj, dict):
        for v in obj.values():
            assert_no_nan(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            assert_no_nan(v)
    elif isinstance(obj, float):
        assert math.isfinite(obj), obj


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """``group_option`` parametrizes over every option of every config group in conf/."""
    if "group_option" in metafunc.fixturenames:
        metafunc.parametrize("group_option", CONFIG_OPTIONS, ids=[f"{g}={o}" for g, o in CONFIG_OPTIONS])
    if "experiment_name" in metafunc.fixturenames:
        metafunc.parametrize("experiment_name", EXPERIMENTS)


@pytest.fixture
def compose():
    """The ``compose_cfg`` helper as a fixture."""
    return compose_cfg


@pytest.fixture(scope="module")
def one_thread():
    """torch on one thread for a module's tests (the tests of exact rounding orders that depend on it):
    the suite runs on one (above); this checks that nothing raised it."""
    assert torch.get_num_threads() == 1
    yield


@pytest.fixture(autouse=True)
def _float64_default():
    """Tests build tensors in float64 (the package default dtype); restore the global default after."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)
