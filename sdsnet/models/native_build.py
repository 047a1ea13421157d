"""Building sdsnet's native (C) kernels: a C source compiled once with the system's C compiler (``$CC`` or ``cc``)
into a shared library in a cache folder (``$SDSNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/sdsnet`` or
``~/.cache/sdsnet``; the system's temporary folder if that cannot be written) and loaded with ``ctypes``.

The library's name carries a hash of the source, the compiler, the machine and the flags, so a changed kernel is
built afresh and a cache folder may be shared between machines; it is written under a temporary name and renamed
into place (a concurrent process sees all of it or nothing). Callers keep a torch path for where ``build`` gives
``None`` (no compiler, Windows, a failed build).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# the kernels promise torch's float64 operations in torch's order: no FMA contraction, no reassociation
FLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math")


def cache_dir() -> Path:
    """The folder the compiled kernels are kept in (module docstring)."""
    if os.environ.get("SDSNET_CACHE_DIR"):
        return Path(os.environ["SDSNET_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sdsnet"


def build(source: str, stem: str, flags: tuple[str, ...] = FLAGS) -> ctypes.CDLL | None:
    """The shared library compiled from ``source`` (built on first use, then taken from the cache), named
    ``<stem>_<hash>.so``; ``None`` if it cannot be had."""
    compiler = os.environ.get("CC") or "cc"
    if sys.platform == "win32" or shutil.which(compiler) is None:
        return None
    machine = f"{sys.platform}-{platform.machine()}"
    tag = hashlib.sha256(("\0".join([source, compiler, machine, *flags])).encode()).hexdigest()[:16]
    for folder in (cache_dir(), Path(tempfile.gettempdir()) / "sdsnet"):
        path = folder / f"{stem}_{tag}.so"
        try:
            if not path.exists():
                folder.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=folder) as work:
                    src, out = Path(work) / "kernel.c", Path(work) / "kernel.so"
                    src.write_text(source)
                    command = [compiler, *flags, "-o", str(out), str(src), "-lm"]
                    subprocess.run(command, check=True, capture_output=True, timeout=120)
                    os.replace(out, path)
            return ctypes.CDLL(str(path))
        except (OSError, subprocess.SubprocessError):
            continue
    return None
