"""The configs: sdsnet's (``sdsnet/conf``, found through the installed package, never the source tree) and
those of the installed plugins (``sdsnet.plugins``), composed as the command line would compose them."""

from __future__ import annotations

import copy
from importlib import resources

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

from sdsnet import plugins

CONFIG_MODULE = "sdsnet.conf"
CONFIG_PATH = "pkg://" + CONFIG_MODULE


def compose_config(overrides: list[str], config_name: str = "train") -> DictConfig:
    """Compose ``config_name`` with ``overrides`` as the command line would (inside a running Hydra
    app, through its own config search path; otherwise through the installed package).

    Outside a Hydra app the composed configs are kept for the process (a compose costs ~0.3 s and a
    comparison composes each of its benchmarks; a caller may change what it gets: each call returns
    its own copy)."""
    plugins.load()  # their schemas and configs are part of what composes
    if GlobalHydra.instance().is_initialized():
        return compose(config_name=config_name, overrides=list(overrides))
    key = (config_name, tuple(overrides))
    if key not in _COMPOSED:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            _COMPOSED[key] = compose(config_name=config_name, overrides=list(overrides))
    return copy.deepcopy(_COMPOSED[key])


_COMPOSED: dict[tuple[str, tuple[str, ...]], DictConfig] = {}  # compose_config's, outside a Hydra app


def _providers() -> list[str]:
    """The config packages in search-path order: sdsnet's, then each loaded plugin's ``conf``."""
    return [CONFIG_MODULE, *(p.conf.removeprefix("pkg://") for p in plugins.load() if p.conf is not None)]


def group_options(group: str) -> list[str]:
    """The options of config group ``group``: sdsnet's (``sdsnet/conf/<group>/*.yaml``), then those the
    installed plugins add (an option sdsnet ships is sdsnet's), in name order."""
    return sorted({name for module in _providers() for name in plugins.yaml_options(module, group)})


def group_config(group: str, name: str) -> DictConfig:
    """``<group>/<name>.yaml`` as a config node (sdsnet's, else the first plugin's that has it, as Hydra
    would choose it); ``ValueError`` naming the options otherwise."""
    for module in _providers():
        if name in plugins.yaml_options(module, group):
            node = OmegaConf.create(resources.files(module).joinpath(group, f"{name}.yaml").read_text())
            assert isinstance(node, DictConfig)
            return node
    raise ValueError(f"{group}={name!r} is not a config option; allowed: {group_options(group)}")
