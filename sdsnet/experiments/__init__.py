"""sdsnet's own experiments, one module (or subpackage) each, found the way a plugin's are.

sdsnet's entry point in the group ``sdsnet.plugins`` names this package (``pyproject.toml``);
importing it imports every module below it, and each module registers its experiment classes with
``sdsnet.registry.register("experiment", ...)`` (which stores their config schemas). Adding an
experiment is adding a module here (or in a plugin package) and its YAML file in
``sdsnet/conf/experiment/``: no kernel file lists them. An experiment imports the kernel
(``sdsnet.run``) and the layers below it, never another experiment.
"""

from __future__ import annotations

import importlib
import pkgutil


def _import_all() -> list[str]:
    """Import every module of this package (subpackages included), in name order; their names."""
    names = sorted(m.name for m in pkgutil.walk_packages(__path__, prefix=f"{__name__}."))
    for name in names:
        importlib.import_module(name)
    return names


MODULES = tuple(_import_all())
