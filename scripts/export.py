"""``python scripts/export.py checkpoint=PATH [out=FILE.pt2]`` — the same as ``sdsnet-export`` (see sdsnet.cli)."""

from sdsnet.cli import export

if __name__ == "__main__":
    export()
