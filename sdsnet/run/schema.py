"""Structured-config schemas of the experiments, registered in Hydra's ``ConfigStore``.

Each experiment class carries its schema (``Experiment.schema``, a dataclass) and the name it is
stored under (``Experiment.schema_name``); its YAML file names it first in its defaults list
(``- /schema/experiment@experiment: <schema_name>``), so a key the schema does not know, or a value
of the wrong type, fails when the config is composed — in a YAML file as well as on the command
line. Range checks stay in the constructors.

No list of experiments lives here: registering an experiment class (``sdsnet.registry.register(
"experiment", cls)``, which sdsnet's own experiments and a plugin's do on import) stores its schema
(``store``), and ``sdsnet.plugins.load`` imports them before a config is composed.
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore

from sdsnet import registry

GROUP = "schema/experiment"


def store(cls: type) -> None:
    """Store ``cls.schema`` as ``schema/experiment/<cls.schema_name>`` (a class without a schema name,
    such as a base other experiments extend, is registered without one). Two registered classes may
    not share a schema name (``ValueError`` naming both)."""
    name = getattr(cls, "schema_name", "")
    if not name:
        return
    for other in registry.classes("experiment"):
        if other is not cls and getattr(other, "schema_name", "") == name:
            raise ValueError(
                f"experiment {registry.canonical_name(cls)}: schema_name={name!r} is already "
                f"{registry.canonical_name(other)}'s"
            )
    schema = getattr(cls, "schema", None)
    if not isinstance(schema, type) or not hasattr(schema, "__dataclass_fields__"):
        raise TypeError(f"experiment {registry.canonical_name(cls)}: schema must be a dataclass, got {schema!r}")
    ConfigStore.instance().store(group=GROUP, name=name, node=schema)


def experiment_classes() -> dict[str, type]:
    """Schema name -> experiment class, over the registered experiment classes that have one."""
    return {cls.schema_name: cls for cls in registry.classes("experiment") if getattr(cls, "schema_name", "")}
