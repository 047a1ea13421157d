"""``python scripts/train.py [group=option] [key=value ...]`` — the same as ``sdsnet-train`` (see sdsnet.cli)."""

from sdsnet.cli import train

if __name__ == "__main__":
    train()
