"""The rows, table and figure of ``experiment=uub`` (``sdsnet.experiments.uub``): measured ultimate error and the
theorem's bound against Λ, per case."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from sdsnet.analysis.gain import fit_loglog  # noqa: E402
from sdsnet.analysis.uub import BoundRows  # noqa: E402


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(f"{x:.6g}")


def case_rows(case: str, result: BoundRows) -> list[dict]:
    """``metrics["rows"]`` of one case: one row per gain (6 significant digits; ``None`` where absent)."""
    holds = result.holds()
    return [
        {
            "case": case,
            "gain": round(g, 6),
            "lambda_dt": round(result.lambda_dt[i], 6),
            "sign_proper": None if result.delta[i] is None else bool(result.delta[i] > 0),
            "stable": result.stable[i],
            "delta": _num(result.delta[i]),
            "sup_r": _num(result.sup_r[i]),
            "bound": _num(result.bound[i]),
            "measured": _num(result.measured[i]),
            "holds": holds[i],
        }
        for i, g in enumerate(result.gains)
    ]


def fitted_slope(result: BoundRows) -> float | None:
    """The least-squares slope of log measured against log Λ over the stable gains (``None`` below 2)."""
    ok = [(g, m) for g, m in zip(result.gains, result.measured) if m is not None and m > 0]
    return round(fit_loglog(*zip(*ok))[0], 6) if len(ok) >= 2 else None


def _fmt(x: object) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def rows_table(rows: list[dict], slopes: dict[str, float | None]) -> str:
    """The rows as a markdown table, then the fitted slope of each case."""
    keys = ("case", "gain", "lambda_dt", "sign_proper", "stable", "delta", "sup_r", "bound", "measured", "holds")
    head = ["case", "Λ", "Λ·Δt_c", "sign-proper", "stable", "Δ", "sup ‖r‖", "bound", "measured", "holds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(_fmt(row[k]) for k in keys) + " |" for row in rows]
    lines.append("")
    fitted = ", ".join(f"{c} {_fmt(s)}" for c, s in slopes.items())
    lines.append(f"slope of log measured vs log Λ (theory −1): {fitted}")
    return "\n".join(lines)


def uub_figure(rows: list[dict], slopes: dict[str, float | None]) -> Figure:
    """One log–log panel per case: the measured ultimate error (dots) and the theorem's bound (dashed) vs Λ;
    diverged gains marked in red at the bottom."""
    cases = list(dict.fromkeys(r["case"] for r in rows))
    cols = min(3, len(cases))
    nrows = math.ceil(len(cases) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.6 * nrows), squeeze=False)
    for ax, case in zip(axes.flat, cases):
        mine = [r for r in rows if r["case"] == case]
        meas = [(r["gain"], r["measured"]) for r in mine if r["measured"] is not None]
        bound = [(r["gain"], r["bound"]) for r in mine if r["bound"] is not None]
        if meas:
            ax.loglog(*zip(*meas), "o-", label=f"measured sup ‖z‖ (slope {_fmt(slopes.get(case))})")
        if bound:
            ax.loglog(*zip(*bound), "k--", label="bound 2 sup‖r‖/(ΛΔ)")
        for r in mine:
            if not r["stable"]:
                ax.axvline(r["gain"], color="C3", alpha=0.4, lw=3)
        sp = {r["sign_proper"] for r in mine if r["sign_proper"] is not None}
        tag = "sign-proper" if sp == {True} else "not sign-proper" if sp == {False} else "mixed"
        ax.set_title(f"{case} ({tag})", fontsize=9)
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("Λ (1/s)")
        ax.set_ylabel("ultimate ‖q̇ − v(q, t)‖")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(cases) :]:
        ax.set_visible(False)
    fig.suptitle("Theorem 3.1: ultimate bound vs measured error (red: diverged)", fontsize=10)
    fig.tight_layout()
    return fig
