"""Adapters to other libraries (optional extras): ``sdsnet.interop.control`` (python-control)."""
