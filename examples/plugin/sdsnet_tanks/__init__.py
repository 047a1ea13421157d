"""sdsnet-tanks: an example sdsnet plugin (``examples/plugin`` in sdsnet's repository).

sdsnet imports this module through the entry point ``tanks`` of the group ``sdsnet.plugins``
(``pyproject.toml``); importing it registers the plugin's classes with sdsnet's registry, so that
configs may name them and checkpoints that name them load. Its ``conf`` package holds the config
files (``plant/tanks.yaml``, ``task/tanks.yaml``, ``network/poly.yaml``,
``experiment/tanks_pumps.yaml``, ``protocol/tanks_levels.yaml``), chosen like sdsnet's own.
"""

from sdsnet.registry import register
from sdsnet_tanks.experiment import PumpSweep
from sdsnet_tanks.network import PolyInverse
from sdsnet_tanks.plant import TwoTanks

register("plant", TwoTanks)
register("network", PolyInverse)
register("experiment", PumpSweep)

__all__ = ["PolyInverse", "PumpSweep", "TwoTanks"]
