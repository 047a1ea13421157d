"""``experiment=compare``'s outputs: the columns, the markdown table, the rows' model text, the FEL gain
sweep's summary and the figure (``sdsnet.experiments.compare`` runs the benchmarks)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sdsnet.plants.mechanical import MechanicalPlant  # noqa: E402
from sdsnet.run.experiment import Experiment  # noqa: E402

_EPS = 1e-9

COLUMNS = {
    "phase_end_error": "max |error| over the components at the end of each phase (% of the set-point "
    "for fig3, rad for arm_grasp)",
    "settle_time_s": "per phase, from the phase start: |error| stays below the benchmark's threshold "
    "(fig3: 2 % per component; arm: 0.02 rad max over joints); null = not settled",
    "peak_deviation": "max over time of the deviation from the exact-model twin (fig3: whole run, %; "
    "arm: while holding, rad)",
    "peak_deviation_after_release": "arm: max deviation after the release (rad)",
}


def format_table(rows: list[dict]) -> str:
    """Markdown table of the comparison (one row per benchmark and controller)."""

    def cell(v: float | None, fmt: str = ".4g") -> str:
        return "—" if v is None else format(v, fmt)

    head = (
        "| benchmark | controller | model | phase-end error | settle time (s) | peak deviation | after release "
        "| diverged |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pe = " / ".join(cell(v) for v in r["phase_end_error"])
        st = " / ".join(cell(v, ".2f") for v in r["settle_time_s"])
        lines.append(
            f"| {r['benchmark']} | {r['controller']} | {r.get('model', '')} | {pe} {r['unit']} | {st} "
            f"| {cell(r['peak_deviation'])} {r['unit']} | {cell(r['peak_deviation_after_release'])} | {r['diverged']} |"
        )
    return "\n".join(lines)


def model_text(experiment: Experiment) -> str:
    """What a benchmark's rows control with: the analytic model of the nominal plant and its mismatch."""
    setup = getattr(experiment, "setup", None)
    perturbation = getattr(setup, "perturbation", None)
    text = perturbation.describe() if perturbation is not None else "see the benchmark's config"
    return f"analytic ({text})"


def fel_sweep(rows: list[dict], learners: dict[str, tuple[Experiment, float | None]]) -> dict:
    """The FEL rows by feedback gain and the best: the smallest worst phase-end error, diverged rows last."""
    entries = []
    for row in rows:
        k = learners[row["controller"]][1]
        if k is None:
            continue
        errs = row["phase_end_error"]
        worst = None if row["diverged"] or any(e is None for e in errs) else max(errs)
        entries.append({"feedback_gain": k, "controller": row["controller"], "worst_phase_end_error": worst,
                        "diverged": row["diverged"]})  # fmt: skip
    ok = [e for e in entries if e["worst_phase_end_error"] is not None]
    best = min(ok, key=lambda e: e["worst_phase_end_error"]) if ok else None
    return {"gains": entries, "best": None if best is None else best["controller"],
            "best_feedback_gain": None if best is None else best["feedback_gain"]}  # fmt: skip


def compare_figure(curves: dict[str, dict[str, tuple]], plants: dict[str, object]) -> plt.Figure:
    """Per benchmark: one state under each controller (solid) and with the exact model (dashed) — the
    first state of a first-order plant (c1 for the bioreactor, as in the paper's Fig. 3), the joint
    angle where the first controller deviates most from its reference on a mechanical plant."""
    fig, axes = plt.subplots(1, len(curves), figsize=(6.4 * len(curves), 4.2), squeeze=False)
    for ax, (name, runs) in zip(axes[0], curves.items()):
        r0, i0, ref0 = next(iter(runs.values()))
        t = r0.t.cpu().numpy()
        plant = plants[name]
        j = 0
        if isinstance(plant, MechanicalPlant) and not bool(r0.diverged[i0]):
            k = plant.n - len(plant.free_index)
            j = int((r0.q[:, i0, :k] - r0.q[:, ref0, :k]).abs().amax(0).argmax())
        ax.plot(t, r0.q[:, ref0, j].cpu().numpy(), "k--", lw=1.0, label="exact model")
        for label, (r, i, _) in runs.items():
            dead = bool(r.diverged[i])
            end = int((r.t <= float(r.diverged_at_s[i]) + _EPS).sum()) if dead else t.shape[0]
            ax.plot(t[:end], r.q[:end, i, j].cpu().numpy(), lw=1.0, label=label + (" (diverged)" if dead else ""))
        ax.set_title(f"{name} ({type(plant).__name__})")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(plant.state_names[j])
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
