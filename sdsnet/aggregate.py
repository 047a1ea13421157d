"""Results over seeds: mean, standard deviation and 95 % confidence interval of every number a set of
runs wrote.

    python scripts/aggregate.py DIR        (or ``sdsnet-aggregate DIR``)

reads every ``metrics.json`` under ``DIR`` (a multirun folder, e.g. from ``python scripts/train.py -m
seed=0,1,2,3,4``; any depth), and writes

* ``DIR/aggregate.json``: ``{"n": <runs>, "runs": [<metrics.json paths, relative>], "metrics":
  {"<dotted path>": {"mean", "std", "ci95", "n", "values"}}}`` — one entry per numeric leaf
  (dicts by key, lists by index: ``runs.learned_feedback.phase_end_error_pct.0.0``); ``values`` in
  the order of ``runs``, ``null`` where a run has no number there (a diverged run, a phase that did
  not settle, a key it lacks); ``mean``/``std``/``ci95`` over the finite values (``n`` of them);
  ``ci95`` is the half-width of the Student-t interval, ``t(0.975, n − 1) · std / √n`` (``null``
  for fewer than two values); booleans are not numbers here (``diverged`` counts are);
* ``DIR/aggregate.md``: the same as a table a person reads (mean ± ci95, std, n), filtered with
  ``--match`` substrings when given.

``--cases`` adds the tracking summary a paper's table needs, per group of runs (runs whose command-line
overrides differ only in ``seed`` or ``checkpoint``, read from each run's ``.hydra/overrides.yaml``):
for every case, whether it diverged (its mean: the share of seeds), the worst phase-end |e| over the
phases per state (%; a diverged run has none), the settle time of the first
state relative to the ``exact_feedback`` case's (the largest ratio over the phases), the control's total variation
``control_tv`` relative to ``exact_feedback``'s (summed over phases and controls) and, for online
learning runs, ``learning.network_error_rel``, ``sp_lambda_min``, ``wall_s``, ``control_steps`` — each as mean ± ci95
over the seeds, in ``aggregate.json["cases"]`` and as a table in ``aggregate.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Iterator
from pathlib import Path

from sdsnet.run.metrics import write_json

# two-sided 95 % Student-t quantiles t(0.975, ν) for ν = 1 … 30
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip
_Z975 = 1.959964


def t975(dof: int) -> float:
    """The 0.975 quantile of Student's t with ``dof`` degrees of freedom (exact to 4 decimals for
    ``dof ≤ 30``, the Cornish–Fisher expansion to 1e-4 beyond)."""
    if dof < 1:
        raise ValueError(f"t975: dof={dof} must be >= 1")
    if dof <= len(_T975):
        return _T975[dof - 1]
    z, v = _Z975, float(dof)
    return z + (z**3 + z) / (4 * v) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2)


def summary(values: list[float | None]) -> dict:
    """``{"mean", "std", "ci95", "n", "values"}`` of ``values`` (``None``/non-finite ones left out)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    n = len(finite)
    mean = statistics.fmean(finite) if n else None
    std = statistics.stdev(finite) if n > 1 else None
    ci95 = t975(n - 1) * std / math.sqrt(n) if std is not None else None
    return {"mean": mean, "std": std, "ci95": ci95, "n": n, "values": list(values)}


def mean_ci(values: list[float | None], digits: int = 4) -> str:
    """``"mean ± ci95"`` for a table (``± nan`` for one value, ``—`` for none)."""
    s = summary(values)
    if s["mean"] is None:
        return "—"
    ci = "nan" if s["ci95"] is None else f"{s['ci95']:.2g}"
    return f"{s['mean']:.{digits}g} ± {ci}"


def leaves(node: object, prefix: str = "") -> Iterator[tuple[str, float | None]]:
    """``(dotted path, value)`` of every numeric leaf of a JSON document (``None`` leaves too: a
    number that does not exist in this run); strings and booleans are skipped."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from leaves(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from leaves(value, f"{prefix}.{i}" if prefix else str(i))
    elif node is None:
        yield prefix, None
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield prefix, float(node)


def aggregate(folder: Path) -> dict:
    """The ``aggregate.json`` document of the runs under ``folder`` (``ValueError`` if there are none)."""
    folder = Path(folder)
    paths = sorted(p for p in folder.rglob("metrics.json") if p.is_file())
    if not paths:
        raise ValueError(f"aggregate: no metrics.json under {folder}")
    runs = []
    for path in paths:
        try:
            runs.append(dict(leaves(json.loads(path.read_text()))))
        except json.JSONDecodeError as exc:
            raise ValueError(f"aggregate: {path} is not JSON ({exc})") from exc
    keys: dict[str, None] = {}
    for run in runs:
        keys.update(dict.fromkeys(run))
    # a path that is null in every run carries no number (e.g. diverged_at_s of runs that never diverged)
    metrics = {k: summary([run.get(k) for run in runs]) for k in keys if any(run.get(k) is not None for run in runs)}
    return {"n": len(runs), "runs": [str(p.relative_to(folder)) for p in paths], "metrics": metrics}


# overrides that do not make another configuration: the seed, the switches Hydra's folder names leave out, and
# the checkpoint (an evaluation sweep over the seeds' checkpoints of one configuration is one group: sweep the
# checkpoints of different configurations into different folders)
_NOT_A_CONFIGURATION = (
    "seed=", "hydra", "output.", "threads=", "experiment.train.progress=", "sim.compile=", "checkpoint="
)  # fmt: skip


def group_of(run_dir: Path) -> str:
    """A run's command-line overrides without ``seed`` (``.hydra/overrides.yaml``; else the folder name),
    comma-joined: the runs of one configuration over several seeds share it."""
    overrides = run_dir / ".hydra" / "overrides.yaml"
    if overrides.is_file():
        items = [line[2:].strip() for line in overrides.read_text().splitlines() if line.startswith("- ")]
    else:
        items = run_dir.name.split(",")
    return ",".join(i for i in items if not i.startswith(_NOT_A_CONFIGURATION)) or "(defaults)"


def _worst(errors: list[list[float | None]] | None, state: int) -> float | None:
    values = [abs(p[state]) for p in errors or [] if p[state] is not None]
    return max(values) if values and len(values) == len(errors) else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


def case_rows(doc: dict) -> dict[str, float | None]:
    """The per-run numbers of ``--cases`` (dotted names) from one ``metrics.json`` document."""
    out: dict[str, float | None] = {}
    runs = doc.get("runs") or {}
    exact = runs.get("exact_feedback")
    for case, m in runs.items():
        errors = m.get("phase_end_error_pct")
        if not errors:
            continue
        for state in range(len(errors[0])):
            out[f"{case}.worst_abs_e{state + 1}_pct"] = _worst(errors, state)
        if m.get("diverged") is not None:
            out[f"{case}.diverged"] = float(m["diverged"])  # its mean over seeds: the share of runs that diverged
        if exact is not None and case != "exact_feedback":
            settles = [
                _ratio(p[0], e[0]) if p[0] is not None else None
                for p, e in zip(m.get("settle_time_s") or [], exact.get("settle_time_s") or [])
            ]
            out[f"{case}.settle_ratio"] = max(settles) if settles and None not in settles else None
            tv, tv_exact = m.get("control_tv"), exact.get("control_tv")
            if tv and tv_exact and None not in sum(tv, []) and None not in sum(tv_exact, []):
                out[f"{case}.tv_ratio"] = _ratio(sum(sum(tv, [])), sum(sum(tv_exact, [])))
    for key in ("network_error_rel", "sp_lambda_min", "wall_s", "control_steps"):
        if (doc.get("learning") or {}).get(key) is not None:
            out[f"learning.{key}"] = float(doc["learning"][key])
    return out


def cases(folder: Path) -> dict[str, dict]:
    """``{group: {"n", "runs", "metrics": {name: summary}}}`` of ``case_rows`` over each group's runs."""
    groups: dict[str, list[tuple[Path, dict]]] = {}
    for path in sorted(Path(folder).rglob("metrics.json")):
        groups.setdefault(group_of(path.parent), []).append((path, case_rows(json.loads(path.read_text()))))
    out = {}
    for group, rows in groups.items():
        names: dict[str, None] = {}
        for _, row in rows:
            names.update(dict.fromkeys(row))
        out[group] = {
            "n": len(rows),
            "runs": [str(p.relative_to(folder)) for p, _ in rows],
            "metrics": {k: summary([row.get(k) for _, row in rows]) for k in names},
        }
    return out


def cases_markdown(groups: dict[str, dict]) -> str:
    """One table per group: a row per case, mean ± ci95 over the seeds."""
    lines = []
    for group, g in groups.items():
        lines += [f"## {group} ({g['n']} runs)", ""]
        by_case: dict[str, dict[str, dict]] = {}
        for key, s in g["metrics"].items():
            case, name = key.rsplit(".", 1)
            by_case.setdefault(case, {})[name] = s
        columns = sorted({name for v in by_case.values() for name in v})
        lines += ["| case | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
        for case, values in by_case.items():
            cells = [mean_ci(values[c]["values"], 3) if c in values else "" for c in columns]
            lines.append(f"| {case} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def markdown(doc: dict, match: list[str] | None = None) -> str:
    """``aggregate.md``: one row per metric (those containing any of ``match``, if given)."""
    lines = [
        f"# {doc['n']} runs",
        "",
        "mean ± half-width of the 95 % Student-t interval; n: runs with a number there",
        "",
        "| metric | mean ± ci95 | std | n |",
        "|---|---|---|---|",
    ]
    for key, s in doc["metrics"].items():
        if match and not any(m in key for m in match):
            continue
        mean = "—" if s["mean"] is None else f"{s['mean']:.4g}"
        ci = "" if s["ci95"] is None else f" ± {s['ci95']:.2g}"
        std = "—" if s["std"] is None else f"{s['std']:.2g}"
        lines.append(f"| `{key}` | {mean}{ci} | {std} | {s['n']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="a multirun folder (every metrics.json under it is read)")
    parser.add_argument("--match", nargs="*", default=None, help="aggregate.md: only metrics containing these")
    parser.add_argument("--cases", action="store_true", help="add the per-case tracking summary per group of runs")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        raise SystemExit(f"error: {args.folder} is not a folder")
    try:
        doc = aggregate(args.folder)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    text = markdown(doc, args.match)
    if args.cases:
        doc["cases"] = cases(args.folder)
        text = cases_markdown(doc["cases"]) + "\n" + text
    write_json(args.folder / "aggregate.json", doc)
    (args.folder / "aggregate.md").write_text(text)
    print(f"{doc['n']} runs, {len(doc['metrics'])} metrics: {args.folder / 'aggregate.json'}, aggregate.md")


if __name__ == "__main__":
    main()
