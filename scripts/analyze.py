"""``python scripts/analyze.py [group=option] [key=value ...]`` — the same as ``sdsnet-analyze`` (see sdsnet.cli)."""

from sdsnet.cli import analyze

if __name__ == "__main__":
    analyze()
