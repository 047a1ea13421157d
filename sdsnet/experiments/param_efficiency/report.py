"""The numbers of ``experiment=param_efficiency`` as pure functions: the moving reference, the tracking
scores of a recorded rollout, the per-unit data budget, the crossing of a precision on log units and
the units ratio over seeds; the markdown tables and the figure.

Crossing (``crossing``): on one seed's curve ``error(units)`` (sizes in increasing units), the first
size whose error is within the precision ``p``; the crossing is interpolated linearly in
``(log units, log error)`` between it and the size before (``units* = u₀ (u₁/u₀)^f``,
``f = (log e₀ − log p)/(log e₀ − log e₁)``). It does not exist when no size gets there (``never``)
or when the smallest size already does (``below_sweep``: the crossing lies below the sweep).

Ratio (``units_ratio``): the crossing is computed per seed for SDS and for static control, and the
ratio ``units_static / units_sds`` per seed; over the seeds the ratio is the geometric mean with a
95 % Student-t interval on ``log ratio`` (``[exp(m − h), exp(m + h)]``, ``h = t(0.975, n−1) s/√n``),
and ``units_sds`` / ``units_static`` are the geometric means of the crossings. It is given only when
every seed crosses on both sides; otherwise ``ratio`` is ``None`` and ``reason`` says which side
failed in how many seeds.
"""

from __future__ import annotations

import math
import statistics

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402
from torch import Tensor  # noqa: E402

from sdsnet.aggregate import mean_ci, summary, t975  # noqa: E402

CROSSED, NEVER, BELOW = "crossed", "never", "below_sweep"
SIDES = ("sds", "static")  # the learnt network with SDS feedback / with the static controller
PLANTS = ("task", "nominal")  # the evaluation plant (perturbation=task: γ × 1.13) / the plant it learnt on


def reference_path(
    centre: list[float], amplitude: list[float], phase_deg: list[float], period_s: float, t: Tensor
) -> tuple[Tensor, Tensor]:
    """``r(t) = centre + amplitude ⊙ sin(ωt + φ)`` and ``ṙ(t)`` (``ω = 2π/period_s``), each ``(K, n)``, ``t: (K,)``."""
    c, a = (torch.tensor(x, dtype=t.dtype, device=t.device) for x in (centre, amplitude))
    phase = torch.tensor([math.radians(p) for p in phase_deg], dtype=t.dtype, device=t.device)
    omega = 2.0 * math.pi / period_s
    arg = omega * t.unsqueeze(-1) + phase
    return c + a * torch.sin(arg), a * omega * torch.cos(arg)


def check_number(key: str, value: object, low: float = 0.0, strict: bool = True) -> float:
    """``value`` as a float; ``ValueError`` naming ``key`` unless it is a finite number ``> low`` (``>= low``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not (value > low if strict else value >= low):
        raise ValueError(f"{key}={value!r} must be a finite number {'>' if strict else '>='} {low:g}")
    return float(value)


def make_reference(ref: dict, plant, box: tuple[list[float], list[float]], control_dt: float,  # noqa: ANN001
                   field_gain: Tensor | None) -> dict:  # fmt: skip
    """``experiment.reference`` checked against the plant and the set-point ``box`` ``(low, high)``, and the
    arrays the rollout needs: ``r: (K+1, n)`` at the control instants, ``setpoints: (K, n)`` (``r + ṙ/λ`` with
    ``field_gain`` λ for the feed-forward, else ``r``), the first scored instant and the reference's summary."""
    n, names = plant.n, ", ".join(plant.state_names)
    centre = ref["centre"] if ref["centre"] is not None else [0.5 * (a + b) for a, b in zip(*box)]
    for k, value in (("centre", centre), ("amplitude", ref["amplitude"]), ("phase_deg", ref["phase_deg"])):
        if not isinstance(value, list) or len(value) != n:
            raise ValueError(f"experiment.reference.{k}={value!r}: needs {n} numbers ({names})")
        for i, x in enumerate(value):
            check_number(f"experiment.reference.{k}[{i}]", x, -math.inf)
    amplitude = [check_number(f"experiment.reference.amplitude[{i}]", a, strict=False)
                 for i, a in enumerate(ref["amplitude"])]  # fmt: skip
    for i, (c, a) in enumerate(zip(centre, amplitude)):
        lo, hi = box[0][i], box[1][i]
        if not (lo <= c - a and c + a <= hi):
            raise ValueError(f"experiment.reference: {plant.state_names[i]} spans [{c - a:.4g}, {c + a:.4g}] "
                             f"(centre ± amplitude), outside the set-point box [{lo}, {hi}]")  # fmt: skip
    period = check_number("experiment.reference.period_s", ref["period_s"])
    periods = check_number("experiment.reference.periods", ref["periods"])
    settle = check_number("experiment.reference.settle_s", ref["settle_s"], strict=False)
    if not isinstance(ref["feedforward"], bool):
        raise ValueError(f"experiment.reference.feedforward={ref['feedforward']!r} must be true or false")
    steps = round((settle + periods * period) / control_dt)
    k0 = math.ceil(settle / control_dt - 1e-9)
    if steps - k0 < 2:
        raise ValueError(f"experiment.reference: settle_s + periods × period_s = {settle + periods * period} s "
                         f"leaves fewer than 2 scored control intervals of {control_dt} s")  # fmt: skip
    t = torch.arange(steps + 1, dtype=torch.float64) * control_dt
    r, rdot = reference_path(centre, amplitude, [float(p) for p in ref["phase_deg"]], period, t)
    setpoints = r + rdot / field_gain.to(torch.float64) if ref["feedforward"] else r
    return {
        "centre": centre, "amplitude": amplitude, "phase_deg": ref["phase_deg"], "period_s": period,
        "periods": periods, "settle_s": settle, "feedforward": ref["feedforward"], "control_instants": steps,
        "scored_from_instant": k0, "rms_rdot": float(rdot[k0:].square().sum(-1).mean().sqrt()),
        "r": r, "setpoints": setpoints[:steps],
    }  # fmt: skip


def tracking_scores(
    q: Tensor, r: Tensor, q_star: Tensor, v: Tensor, scale: Tensor, control_dt: float, k0: int
) -> dict[str, Tensor]:
    """Scores of a recorded rollout over the control instants ``k >= k0``, each ``(B,)`` (or ``(B, n)``).

    ``q: (K+1, B, n)`` the states at the control instants, ``r: (K+1, n)`` the reference there,
    ``q_star: (K, B, n)`` the controller's set-points, ``v: (K, B, n)`` the speed field at
    ``(q_k, q*_k)``, ``scale: (K+1, n)`` the error's denominator (``plant.error_scale(r)``).
    ``rms_state_pct: (B, n)``: RMS of ``100 (q − r)/scale`` per state; ``rms_pct: (B,)`` the RMS over both
    the instants and the states; ``rms_speed_error: (B,)``: RMS over the intervals ``k0 … K−1`` of
    ``‖(q_{k+1} − q_k)/Δt_c − v(q_k)‖`` (the backward-difference velocity against the speed field)."""
    err = 100.0 * (q[k0:] - r[k0:].unsqueeze(1)) / scale[k0:].unsqueeze(1)
    rms_state = err.square().mean(0).sqrt()
    z = (q[k0 + 1 :] - q[k0:-1]) / control_dt - v[k0:]
    return {
        "rms_state_pct": rms_state,
        "rms_pct": err.square().mean((0, 2)).sqrt(),
        "rms_speed_error": z.square().sum(-1).mean(0).sqrt(),
    }


def budget_episodes(units: int, pairs_per_unit: float, min_episodes: int, pairs_per_episode: int) -> int:
    """Episodes of a size's budget: ``max(min_episodes, ⌈pairs_per_unit · units / pairs_per_episode⌉)``."""
    return max(int(min_episodes), math.ceil(pairs_per_unit * units / pairs_per_episode - 1e-9))


def crossing(units: list[float], errors: list[float | None], precision: float) -> tuple[float | None, str]:
    """Where ``errors`` (one per size, in increasing ``units``; ``None``: diverged) first get within
    ``precision``: ``(units*, "crossed")``, ``(None, "never")`` or ``(None, "below_sweep")``."""
    for i, e in enumerate(errors):
        if e is None or not math.isfinite(e) or e > precision:
            continue
        if i == 0:
            return None, BELOW
        e0, u0, u1 = errors[i - 1], units[i - 1], units[i]
        if e0 is None or not math.isfinite(e0) or e <= 0 or u1 <= u0:
            return float(u1), CROSSED  # nothing to interpolate from (the size before diverged)
        f = (math.log(e0) - math.log(precision)) / (math.log(e0) - math.log(e))
        return float(math.exp(math.log(u0) + f * (math.log(u1) - math.log(u0)))), CROSSED
    return None, NEVER


def _geomean(values: list[float]) -> float:
    return math.exp(statistics.fmean(math.log(v) for v in values))


def _g(x: float) -> str:
    return f"{x:.3g}"


def units_ratio(curves: dict[int, dict[str, list]], precision: float) -> dict:
    """The units ratio at ``precision`` from per-seed curves ``{seed: {"units": [...], "sds": [...],
    "static": [...]}}`` (sizes in increasing units): see the module docstring."""
    seeds = list(curves)
    n = len(seeds)
    found = {side: [crossing(curves[s]["units"], curves[s][side], precision) for s in seeds] for side in SIDES}
    crossed = {side: [u for u, status in found[side] if status == CROSSED] for side in SIDES}
    entry: dict = {
        "precision_pct": precision, "units_sds": None, "units_static": None, "ratio": None, "ci95": None,
        "reason": None, "ratio_lower_bound": None,
        "per_seed": [
            {"seed": s, "units_sds": found["sds"][i][0], "units_static": found["static"][i][0],
             "sds": found["sds"][i][1], "static": found["static"][i][1]}
            for i, s in enumerate(seeds)
        ],
    }  # fmt: skip
    for side in SIDES:
        if len(crossed[side]) == n:
            entry[f"units_{side}"] = _geomean(crossed[side])
    if all(len(crossed[side]) == n for side in SIDES):
        logs = [math.log(t / s) for s, t in zip(crossed["sds"], crossed["static"])]
        mean = statistics.fmean(logs)
        entry["ratio"] = math.exp(mean)
        if n > 1:
            h = t975(n - 1) * statistics.stdev(logs) / math.sqrt(n)
            entry["ci95"] = [math.exp(mean - h), math.exp(mean + h)]
        for i, row in enumerate(entry["per_seed"]):
            row["ratio"] = math.exp(logs[i])
        return entry
    reasons = []
    for side, name in (("sds", "SDS"), ("static", "static control")):
        below = sum(status == BELOW for _, status in found[side])
        never = sum(status == NEVER for _, status in found[side])
        if below:
            smallest = statistics.fmean(curves[s]["units"][0] for s in seeds)
            reasons.append(f"{name} is within {_g(precision)} % already at the smallest size ({_g(smallest)} "
                           f"units) in {below} of {n} seeds: its crossing lies below the sweep")  # fmt: skip
        if never:
            best = _best(curves, side)
            reasons.append(f"{name} never gets within {_g(precision)} % in {never} of {n} seeds (best mean "
                           f"{_g(best[0])} % at {_g(best[1])} units)")  # fmt: skip
    entry["reason"] = "; ".join(reasons)
    if len(crossed["sds"]) == n and all(status == NEVER for _, status in found["static"]):
        largest = [curves[s]["units"][-1] for s in seeds]
        entry["ratio_lower_bound"] = _geomean([big / u for big, u in zip(largest, crossed["sds"])])
    return entry


def _best(curves: dict[int, dict[str, list]], side: str) -> tuple[float, float]:
    """The smallest mean error over the sizes (mean over the seeds that did not diverge) and its mean units."""
    seeds = list(curves)
    best = (math.inf, math.nan)
    for i in range(len(curves[seeds[0]]["units"])):
        errs = [curves[s][side][i] for s in seeds if curves[s][side][i] is not None]
        if errs and statistics.fmean(errs) < best[0]:
            best = (statistics.fmean(errs), statistics.fmean(curves[s]["units"][i] for s in seeds))
    return best


def size_row(network: str, key: str, value: object, jobs: list[dict]) -> dict:
    """One size's row: mean ± 95 % CI over its seeds' ``jobs`` (``summary``: mean, std, ci95, n, values)."""
    first = jobs[0]["scores"]
    return {
        "network": network, "key": key, "value": value,
        "units": summary([j["units"] for j in jobs]),
        "episodes": summary([j["episodes"] for j in jobs]),
        "pairs": summary([j["pairs"] for j in jobs]),
        "scores": {plant: {side: {k: summary([j["scores"][plant][side][k] for j in jobs])
                                  for k in first[plant][side] if k != "diverged"}
                           for side in first[plant]} for plant in first},
        "diverged": {plant: {side: sum(j["scores"][plant][side]["diverged"] for j in jobs) for side in first[plant]}
                     for plant in first},
        "sp_lambda_min": summary([j["sp_lambda_min"] for j in jobs]),
        "network_error_rel": summary([j["network_error_rel"] for j in jobs]),
        "wall_s": round(sum(j["wall_s"] for j in jobs), 3),
    }  # fmt: skip


def ratios(per_seed: list[dict], seeds: list[int], precisions: dict[str, list[float]], plant: str) -> dict:
    """``{network: [units_ratio entry per precision]}`` on ``plant`` from the per-seed ``jobs`` rows (in size order)."""
    out = {}
    for name, levels in precisions.items():
        curves = {}
        for seed in seeds:
            jobs = [j for j in per_seed if j["network"] == name and j["seed"] == seed]
            curves[seed] = {"units": [j["units"] for j in jobs]}
            for side in SIDES:
                curves[seed][side] = [j["scores"][plant][side]["rms_pct"] for j in jobs]
        out[name] = [units_ratio(curves, p) for p in levels]
    return out


# ------------------------------------------------------------------------------------ tables and figure
def _cell(summary: dict, digits: int = 3) -> str:
    return mean_ci(summary["values"], digits) if summary["n"] else "—"


def sweep_table(rows: list[dict], n_seeds: int, score: str = "rms_pct") -> str:
    """Markdown: per network and size, units, pairs, the scores (mean ± 95 % CI over the seeds) and λ_min."""
    lines = [
        f"mean ± 95 % CI (Student t) over {n_seeds} seeds; RMS tracking error (c1, c2) in % on the moving "
        "reference; ‖q̇ − v‖ the RMS speed-field error (state units/s)",
        "",
        "| network | size | units | pairs | SDS, γ × 1.13 | static, γ × 1.13 | SDS, nominal | static, nominal | "
        "SDS ‖q̇ − v‖ | static ‖q̇ − v‖ | λ_min(D + Dᵀ) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["scores"]
        cells = [
            _cell(s["task"]["sds"][score]), _cell(s["task"]["static"][score]),
            _cell(s["nominal"]["sds"][score]), _cell(s["nominal"]["static"][score]),
            _cell(s["task"]["sds"]["rms_speed_error"], 2), _cell(s["task"]["static"]["rms_speed_error"], 2),
            _cell(r["sp_lambda_min"]),
        ]  # fmt: skip
        units = _g(r["units"]["mean"]) if r["units"]["mean"] is not None else "—"
        pairs = _g(r["pairs"]["mean"]) if r["pairs"]["mean"] is not None else "—"
        lines.append(f"| {r['network']} | {r['value']} | {units} | {pairs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratio_table(ratios: dict[str, dict[str, list[dict]]]) -> str:
    """Markdown: per plant, network and precision, the crossings, the ratio with its CI, or the reason."""
    lines = ["| plant | network | precision (%) | units SDS | units static | static / SDS [95 % CI] | reason |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for plant, per_net in ratios.items():
        for name, entries in per_net.items():
            for e in entries:
                ratio = "—"
                if e["ratio"] is not None:
                    ci = f" [{_g(e['ci95'][0])}, {_g(e['ci95'][1])}]" if e["ci95"] else ""
                    ratio = f"{_g(e['ratio'])}{ci}"
                elif e["ratio_lower_bound"] is not None:
                    ratio = f"> {_g(e['ratio_lower_bound'])}"
                us, ut = (("—" if e[k] is None else _g(e[k])) for k in ("units_sds", "units_static"))
                lines.append(f"| {plant} | {name} | {_g(e['precision_pct'])} | {us} | {ut} | {ratio} | "
                             f"{e['reason'] or ''} |")  # fmt: skip
    return "\n".join(lines)


def _band(ax, x: list[float], summaries: list[dict], color: str, style: str, label: str, log_y: bool) -> None:  # noqa: ANN001
    pts = [(xi, s["mean"], s["ci95"] or 0.0) for xi, s in zip(x, summaries) if s["mean"] is not None]
    if not pts:
        return
    xs, ms, cis = zip(*pts)
    lo = [m - c for m, c in zip(ms, cis)]
    if log_y:
        lo = [max(v, 0.2 * m) for v, m in zip(lo, ms)]
    ax.plot(xs, ms, style, color=color, ms=4, label=label)
    ax.fill_between(xs, lo, [m + c for m, c in zip(ms, cis)], color=color, alpha=0.2, lw=0)


def sweep_figure(
    rows: list[dict],
    networks: list[str],
    precisions: dict[str, list[float]],
    floors: dict,
    n_seeds: int,
    score: str = "rms_pct",
):  # noqa: ANN201 - Figure
    """One column per network: the RMS tracking error vs units (log–log; SDS and static on the γ × 1.13
    plant solid, on the nominal plant dashed; 95 % CI bands; the precisions dotted, the exact model's
    floors dash-dotted) and, below, λ_min(D + Dᵀ) vs units."""
    fig, axes = plt.subplots(2, len(networks), figsize=(3.6 * len(networks), 6.4), squeeze=False,
                             gridspec_kw={"height_ratios": [2, 1]})  # fmt: skip
    colors = {"sds": "C0", "static": "C1"}
    for j, name in enumerate(networks):
        net_rows = [r for r in rows if r["network"] == name]
        x = [r["units"]["mean"] for r in net_rows]
        ax = axes[0, j]
        for plant, style in (("task", "-o"), ("nominal", "--s")):
            for side in SIDES:
                label = f"{'SDS' if side == 'sds' else 'static'}, {'γ × 1.13' if plant == 'task' else 'nominal'}"
                _band(ax, x, [r["scores"][plant][side][score] for r in net_rows], colors[side], style, label, True)
        for p in precisions[name]:
            ax.axhline(p, color="0.5", lw=0.7, ls=":")
        for side in SIDES:
            floor = floors.get(side, {}).get(score)
            if floor:
                ax.axhline(floor, color=colors[side], lw=0.7, ls="-.")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("units")
        lam = axes[1, j]
        _band(lam, x, [r["sp_lambda_min"] for r in net_rows], "C2", "-o", "λ_min(D + Dᵀ)", False)
        lam.axhline(0.0, color="0.5", lw=0.7, ls=":")
        lam.set_xscale("log")
        lam.xaxis.set_minor_formatter(NullFormatter())
        lam.set_xlabel("units")
    axes[0, 0].set_ylabel("RMS tracking error, c1 and c2 (%)")
    axes[1, 0].set_ylabel("λ_min(D + Dᵀ) on the probe")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"tracking error on a moving reference vs units (mean ± 95 % CI, {n_seeds} seeds; dotted: the "
                 "precisions; dash-dotted: the exact model)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    return fig
