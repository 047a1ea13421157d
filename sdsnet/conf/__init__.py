"""The configs shipped with sdsnet (``pkg://sdsnet.conf``); importing it loads the installed plugins
(``sdsnet.plugins``: sdsnet's own experiments and other packages'), which store the experiment schemas."""

from sdsnet.plugins import load as _load_plugins

_load_plugins()
