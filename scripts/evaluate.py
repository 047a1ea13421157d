"""``python scripts/evaluate.py [group=option] [key=value ...]`` — the same as ``sdsnet-evaluate`` (see sdsnet.cli)."""

from sdsnet.cli import evaluate

if __name__ == "__main__":
    evaluate()
