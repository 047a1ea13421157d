"""The configs shipped with sdsnet (``pkg://sdsnet.conf``); importing it registers the experiment schemas."""

from sdsnet.run.schema import register as _register

_register()
