"""Benchmark: ``python scripts/bench.py [--n 1 1024 16384] ...`` (the same as ``sdsnet-bench``)."""

from sdsnet.bench import main

if __name__ == "__main__":
    main()
