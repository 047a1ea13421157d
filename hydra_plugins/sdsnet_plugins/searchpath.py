"""Puts the ``conf`` package of every installed sdsnet plugin (entry-point group ``sdsnet.plugins``) on
the config search path of sdsnet's Hydra apps, after sdsnet's own configs.

Hydra imports every module under ``hydra_plugins`` for every Hydra application in the environment,
so this module stays light: it does nothing for an app whose search path does not hold sdsnet's
configs (``pkg://sdsnet.conf``), and imports ``sdsnet.plugins`` only for sdsnet's apps.
"""

from __future__ import annotations

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

SDSNET_CONF = "pkg://sdsnet.conf"


class SdsnetPluginSearchPath(SearchPathPlugin):
    """Appends ``pkg://<plugin module>.conf`` for each installed sdsnet plugin that has one."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if not any(element.path == SDSNET_CONF for element in search_path.get_path()):
            return
        try:
            import sdsnet.plugins  # sdsnet's apps only (see the module docstring)
        except ImportError:  # an sdsnet from before plugins (another checkout on PYTHONPATH): nothing to add
            return
        for plugin in sdsnet.plugins.load():
            if plugin.conf is not None:
                search_path.append(provider=f"sdsnet-plugin:{plugin.name}", path=plugin.conf)
