"""The shipped configs (``sdsnet/conf``, found through the installed package, never the source tree)."""

from __future__ import annotations

import copy
from importlib import resources

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

CONFIG_MODULE = "sdsnet.conf"
CONFIG_PATH = "pkg://" + CONFIG_MODULE


def compose_config(overrides: list[str], config_name: str = "train") -> DictConfig:
    """Compose ``config_name`` with ``overrides`` as the command line would (inside a running Hydra
    app, through its own config search path; otherwise through the installed package).

    Outside a Hydra app the composed configs are kept for the process (a compose costs ~0.3 s and a
    comparison composes each of its benchmarks; a caller may change what it gets: each call returns
    its own copy)."""
    if GlobalHydra.instance().is_initialized():
        return compose(config_name=config_name, overrides=list(overrides))
    key = (config_name, tuple(overrides))
    if key not in _COMPOSED:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            _COMPOSED[key] = compose(config_name=config_name, overrides=list(overrides))
    return copy.deepcopy(_COMPOSED[key])


_COMPOSED: dict[tuple[str, tuple[str, ...]], DictConfig] = {}  # compose_config's, outside a Hydra app


def group_options(group: str) -> list[str]:
    """The options of config group ``group`` shipped in the package (``sdsnet/conf/<group>/*.yaml``)."""
    folder = resources.files(CONFIG_MODULE).joinpath(group)
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def group_config(group: str, name: str) -> DictConfig:
    """The shipped ``<group>/<name>.yaml`` as a config node; ``ValueError`` naming the options otherwise."""
    options = group_options(group)
    if name not in options:
        raise ValueError(f"{group}={name!r} is not a shipped config; allowed: {options}")
    text = resources.files(CONFIG_MODULE).joinpath(group, f"{name}.yaml").read_text()
    node = OmegaConf.create(text)
    assert isinstance(node, DictConfig)
    return node
