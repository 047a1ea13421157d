"""Parameter efficiency: tracking error vs the number of units, with SDS and with the static controller.

The seed paper's claim: SDS "relaxes the number of parameters required to achieve a given
precision". Every network of the sweep learns online (the same budget for every size), then runs
the evaluation protocol with and without the dynamic feedback; the table holds the phase-end
errors per size and the ratio of units the static controller needs for the precision SDS reaches.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import DictConfig, OmegaConf, open_dict  # noqa: E402

from sdsnet.run.config import group_config  # noqa: E402
from sdsnet.run.logger import RunLogger  # noqa: E402
from sdsnet.run.metrics import case_metrics, write_json  # noqa: E402
from sdsnet.run.online import make_learner  # noqa: E402

log = logging.getLogger("sdsnet")

def network_config(name: str, key: str, value: object, overrides: dict | None = None) -> DictConfig:
    """``conf/network/<name>.yaml`` with ``key=value`` and ``overrides`` applied."""
    try:
        cfg = group_config("network", name)
    except ValueError as exc:
        raise ValueError(f"experiment.sweep.{name}: {exc}") from exc
    if key not in cfg:
        raise ValueError(f"experiment.sweep.{name}.key={key!r} is not a key of network={name}; keys: {sorted(cfg)}")
    cfg[key] = value
    for k, v in (overrides or {}).items():
        cfg[k] = v
    return cfg


def _max_abs(errors: list[list[float | None]]) -> float | None:
    values = [abs(x) for phase in errors for x in phase[:1] if x is not None]
    return max(values) if values and len(values) == len(errors) else None


def units_for(rows: list[dict], column: str, precision: float) -> int | None:
    """Smallest number of units whose ``column`` (max phase-end |e_c1| in %) is within ``precision``."""
    ok = [r["units"] for r in rows if r[column] is not None and r[column] <= precision]
    return min(ok) if ok else None


def precisions(cfg: DictConfig) -> list[float]:
    """``experiment.precision_pct``: one value or a list, each > 0."""
    raw = cfg.experiment.precision_pct
    values = list(raw) if OmegaConf.is_list(raw) else [raw]
    if not values or not all(isinstance(v, (int, float)) and v > 0 for v in values):
        raise ValueError(f"experiment.precision_pct={raw} must be a number > 0 or a list of them")
    return [float(v) for v in values]


def prepare(cfg: DictConfig) -> list[tuple[str, object, object]]:
    """Validate the sweep and build one learner per (network, size), before any learning."""
    sweep = OmegaConf.to_container(cfg.experiment.sweep, resolve=True)
    precisions(cfg)
    missing = sorted({"learned_feedback", "learned_no_feedback"} - set(cfg.experiment.cases))
    if missing:
        raise ValueError(f"experiment.cases: the sweep compares cases {missing}; they are missing")
    if not isinstance(sweep, dict) or not sweep:
        raise ValueError("experiment.sweep: needs {network: {key: ..., values: [...]}} entries")
    learners = []
    for name, spec in sweep.items():
        unknown = sorted(set(spec) - {"key", "values", "overrides"})
        if unknown:
            raise ValueError(f"experiment.sweep.{name}: unknown key(s) {unknown}; allowed: key, values, overrides")
        if not spec.get("values"):
            raise ValueError(f"experiment.sweep.{name}.values: needs at least one value")
        for value in spec["values"]:
            job_cfg = cfg.copy()
            with open_dict(job_cfg):
                job_cfg.network = network_config(name, spec.get("key", "units"), value, spec.get("overrides"))
                job_cfg.experiment.train.progress = False
            learners.append((name, value, make_learner(job_cfg)))
    return learners


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Sweep ``experiment.sweep`` (``{network: {key, values, overrides}}``); write table, plot, metrics."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    learners = prepare(cfg)  # a bad value fails here, before any learning
    sweep = OmegaConf.to_container(cfg.experiment.sweep, resolve=True)
    levels = precisions(cfg)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + OmegaConf.to_yaml(cfg, resolve=True) + "\n```")
    rows, runs = [], {}
    start = time.perf_counter()
    for name, value, learner in learners:
        t0 = time.perf_counter()
        while learner.episode < learner.s.episodes:
            learner.run_episode()
        result, setup = learner.evaluate()
        cases = case_metrics(result, [c.name for c in setup.cases])
        units = int(learner.network.num_units())
        probe = learner.probe.measure(learner.network)
        row = {
            "network": name,
            "value": value,
            "units": units,
            "sds_phase_end_error_pct": cases["learned_feedback"]["phase_end_error_pct"],
            "static_phase_end_error_pct": cases["learned_no_feedback"]["phase_end_error_pct"],
            "sds_max_abs_error_pct": _max_abs(cases["learned_feedback"]["phase_end_error_pct"]),
            "static_max_abs_error_pct": _max_abs(cases["learned_no_feedback"]["phase_end_error_pct"]),
            "diverged": {k: v["diverged"] for k, v in cases.items()},
            "network_error_rel": round(probe["network_error_rel"], 6),
            "control_steps": learner.control_steps,
            "wall_s": round(time.perf_counter() - t0, 3),
        }
        rows.append(row)
        for case, m in cases.items():
            runs[f"{name}@{units}/{case}"] = m
        for col in ("sds_max_abs_error_pct", "static_max_abs_error_pct"):
            if row[col] is not None:
                logger.record(f"sweep/{name}/{col}", row[col])
        logger.record(f"sweep/{name}/network_error_rel", row["network_error_rel"])
        logger.dump(units)
        log.info(
            "%-5s units=%5d  SDS max|e_c1|=%s  static max|e_c1|=%s  network error %.3f  (%.1f s)",
            name,
            units,
            row["sds_max_abs_error_pct"],
            row["static_max_abs_error_pct"],
            row["network_error_rel"],
            row["wall_s"],
        )

    ratios: dict[str, list[dict]] = {}
    for name in sweep:
        net_rows = [r for r in rows if r["network"] == name]
        largest = max(r["units"] for r in net_rows)
        ratios[name] = []
        for precision in levels:
            n_sds = units_for(net_rows, "sds_max_abs_error_pct", precision)
            n_static = units_for(net_rows, "static_max_abs_error_pct", precision)
            entry = {"precision_pct": precision, "units_sds": n_sds, "units_static": n_static, "ratio": None}
            if n_sds is not None and n_static is not None:
                entry["ratio"] = n_static / n_sds
            elif n_sds is not None:  # the static controller never got there: the ratio exceeds this bound
                entry["ratio_lower_bound"] = largest / n_sds
            ratios[name].append(entry)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, name in enumerate(sweep):
        net_rows = sorted((r for r in rows if r["network"] == name), key=lambda r: r["units"])
        for col, style, label in (
            ("sds_max_abs_error_pct", "-o", "SDS"),
            ("static_max_abs_error_pct", "--s", "static"),
        ):
            pts = [(r["units"], max(r[col], 1e-6)) for r in net_rows if r[col] is not None]
            if pts:
                ax.loglog(*zip(*pts), style, color=colors[i % len(colors)], label=f"{name} {label}")
    for precision in levels:
        ax.axhline(precision, color="0.5", lw=0.8, ls=":")
    ax.set_xlabel("units")
    ax.set_ylabel("max phase-end |error c1| (%)")
    ax.set_title("tracking error vs units: SDS (solid) and static (dashed)")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    logger.figure("figures/param_efficiency", fig)
    if bool(cfg.output.figure):
        fig.savefig(out_dir / "param_efficiency.png", dpi=110)
    plt.close(fig)
    logger.close()
    metrics = {
        "experiment": str(cfg.experiment.name),
        "runs": runs,
        "sweep": rows,
        "units_ratio": ratios,
        "wall_s": round(time.perf_counter() - start, 3),
    }
    write_json(out_dir / "metrics.json", metrics)
    lines = [f"{'network':<8}{'units':>7}{'SDS max|e1| %':>16}{'static max|e1| %':>19}{'net err':>9}"]
    for r in rows:
        sds = "—" if r["sds_max_abs_error_pct"] is None else f"{r['sds_max_abs_error_pct']:.4f}"
        sta = "—" if r["static_max_abs_error_pct"] is None else f"{r['static_max_abs_error_pct']:.3f}"
        lines.append(f"{r['network']:<8}{r['units']:>7}{sds:>16}{sta:>19}{r['network_error_rel']:>9.3f}")
    log.info("\n%s\nunits ratio (static/SDS): %s", "\n".join(lines), ratios)
    return metrics
