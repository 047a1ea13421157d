"""Structured-config schemas of the experiments, registered in Hydra's ``ConfigStore``.

Each experiment class carries its schema (``Experiment.schema``, a dataclass) and the name it is
stored under (``Experiment.schema_name``); its YAML file names it first in its defaults list
(``- /schema/experiment@experiment: <schema_name>``), so a key the schema does not know, or a value
of the wrong type, fails when the config is composed — in a YAML file as well as on the command
line. Range checks stay in the constructors. A new experiment module is added to ``MODULES``.
"""

from __future__ import annotations

from importlib import import_module

from hydra.core.config_store import ConfigStore

MODULES = (
    "sdsnet.run.tracking",
    "sdsnet.run.online",
    "sdsnet.run.arm_grasp",
    "sdsnet.run.compare",
    "sdsnet.run.sp_arm",
    "sdsnet.run.gain_study",
    "sdsnet.run.uub",
    "sdsnet.run.noise_study",
    "sdsnet.run.pda_obstacles",
    "sdsnet.run.pda_bioreactor",
    "sdsnet.run.param_efficiency",
    "sdsnet.run.learn_compare",
    "sdsnet.run.learn_arm",
)

_registered = False


def experiment_classes() -> dict[str, type]:
    """Schema name -> experiment class, over the experiment modules of ``MODULES``."""
    from sdsnet.run.experiment import Experiment

    out: dict[str, type] = {}
    for name in MODULES:
        module = import_module(name)
        for obj in vars(module).values():
            if (
                isinstance(obj, type)
                and issubclass(obj, Experiment)
                and obj.__module__ == name
                and getattr(obj, "schema_name", None)
            ):
                out[obj.schema_name] = obj
    return out


def register() -> None:
    """Store every experiment schema as ``schema/experiment/<schema_name>`` (idempotent)."""
    global _registered
    if _registered:
        return
    _registered = True
    cs = ConfigStore.instance()
    for name, cls in experiment_classes().items():
        cs.store(group="schema/experiment", name=name, node=cls.schema)
