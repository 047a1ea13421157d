"""Mean ± 95 % CI over the runs of a multirun folder (one run per seed).

    python scripts/seed_stats.py multirun/learn/<date> [--cases learned_feedback learned_no_feedback]

For each case: the worst |phase-end error| of each state over the phases (%, ``runs.<case>``),
and the online-learning figures (``learning.network_error_rel``, ``learning.sp_lambda_min``);
the CI is Student's t over the runs (``n − 1`` degrees of freedom). A diverged run counts as
diverged, not as a number. ``scripts/aggregate.py`` does the same for every number of the runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sdsnet.aggregate import mean_ci


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    parser.add_argument("--cases", nargs="*", default=None)
    args = parser.parse_args()
    runs = [json.loads(p.read_text()) for p in sorted(args.folder.glob("*/metrics.json"))]
    if not runs:
        raise SystemExit(f"no */metrics.json under {args.folder}")
    print(f"{len(runs)} runs under {args.folder}")
    for case in args.cases or list(runs[0]["runs"]):
        rows = [r["runs"][case] for r in runs]
        diverged = sum(1 for r in rows if r["diverged"])
        ok = [r for r in rows if not r["diverged"]]
        n_states = len(ok[0]["phase_end_error_pct"][0]) if ok else 0
        worst = [mean_ci([max(abs(p[j]) for p in r["phase_end_error_pct"]) for r in ok]) for j in range(n_states)]
        print(f"  {case}: worst |phase-end e| per state (%): {' / '.join(worst)}; diverged {diverged}/{len(rows)}")
    for key in ("network_error_rel", "sp_lambda_min", "wall_s"):
        values = [r["learning"][key] for r in runs if r.get("learning", {}).get(key) is not None]
        if values:
            print(f"  learning.{key}: {mean_ci(values)}")


if __name__ == "__main__":
    main()
