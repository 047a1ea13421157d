"""Results over seeds: ``python scripts/aggregate.py DIR`` (the same as ``sdsnet-aggregate``)."""

from sdsnet.aggregate import main

if __name__ == "__main__":
    main()
