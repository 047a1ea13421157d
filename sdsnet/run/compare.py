"""``experiment=compare``: SDS beside the controllers it is measured against (SPEC §2.5, §4.1, §4.7).

Same plant, same model, same speed field, same gain (Λ·Δt_c = 0.5): static inverse, SDS, PI on the
integrated speed-field error, a first-order disturbance observer, time-delay control — on the
bioreactor's Fig. 3 protocol (unconstrained, model γ/1.13) and on ``arm_grasp`` (2 kg payload the
model never knows). With a learned network (an RBF fitted offline to the approximate bioreactor
model), feedback-error learning beside SDS. Each benchmark is the shipped experiment config
(``experiment=fig3`` / ``experiment=arm_grasp``, composed with ``experiment.benchmarks.<name>.overrides``),
so the numbers are those of the same protocol. One table in ``metrics.json["table"]``.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf, open_dict  # noqa: E402

from sdsnet.control.baselines import FeedbackErrorLearning  # noqa: E402
from sdsnet.control.controllers import Controller  # noqa: E402
from sdsnet.models.analytic import AnalyticInverse  # noqa: E402
from sdsnet.models.base import InverseModel  # noqa: E402
from sdsnet.run.arm_grasp import build_grasp, grasp_metrics, simulate_grasp  # noqa: E402
from sdsnet.run.config import compose_config  # noqa: E402
from sdsnet.run.logger import RunLogger  # noqa: E402
from sdsnet.run.metrics import write_json  # noqa: E402
from sdsnet.run.setup import Case, Setup, build, instantiate_checked  # noqa: E402
from sdsnet.sim.rollout import RolloutResult, rollout  # noqa: E402

log = logging.getLogger("sdsnet")

CONTROLLERS = {
    "static": "sdsnet.control.StaticController",
    "sds": "sdsnet.control.SDSController",
    "pi": "sdsnet.control.baselines.PIController",
    "dob": "sdsnet.control.baselines.DisturbanceObserver",
    "tdc": "sdsnet.control.baselines.TimeDelayControl",
}
BENCHMARK_KEYS = {"overrides"}
FEL_KEYS = {
    "network",
    "feedback_gain",
    "learn_every",
    "pretrain_samples",
    "pretrain_qdot",
    "benchmark",
    "region_low",
    "region_high",
}
_EPS = 1e-9


def compose_benchmark(cfg: DictConfig, name: str, overrides: list[str]) -> DictConfig:
    """The shipped ``experiment=<name>`` config (with the run's device, dtype and seed and ``overrides``)."""
    ov = [f"experiment={name}", f"device={cfg.device}", f"dtype={cfg.dtype}", f"seed={cfg.seed}", *overrides]
    ov += ["output.tensorboard=false", "output.figure=false", "output.checkpoint=false"]
    return compose_config(ov)


def make(bench: DictConfig, kind: str, model: InverseModel, gains: list[float], plant) -> Controller:  # noqa: ANN001
    """Controller ``kind`` with the benchmark's controller settings (speed field, velocity, clip)."""
    node = OmegaConf.create(OmegaConf.to_container(bench.controller, resolve=True))
    node._target_ = CONTROLLERS[kind]
    if kind == "static":
        gains = [0.0] * len(gains)
        for key in ("velocity", "anti_windup"):
            node.pop(key, None)
    return instantiate_checked(
        node, "controller", model=model, gain=gains, control_dt=float(bench.sim.control_dt),
        u_low=plant.u_low, u_high=plant.u_high,
    )  # fmt: skip


def _clean(x: float) -> float | None:
    return round(float(x), 6) if x is not None and math.isfinite(float(x)) else None


def _max_abs(values: list) -> float | None:
    vals = [abs(v) for v in values if v is not None]
    return max(vals) if vals and len(vals) == len(values) else None


def _max_or_none(values: list) -> float | None:
    return None if any(v is None for v in values) else max(values)


# --------------------------------------------------------------------------------------------- batching
class RowModel(InverseModel):
    """Rows ``rows`` of a batched model (whose per-element parameters or state belong to a batch of
    ``batch``): the sub-batch is placed into a full batch (other rows: copies of its first row)."""

    def __init__(self, model: InverseModel, rows: list[int], batch: int) -> None:
        super().__init__()
        self.model = model
        self.n, self.m = model.n, model.m
        self.rows = list(rows)
        self.batch = int(batch)

    def forward(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        idx = torch.tensor(self.rows, device=q.device)
        full_q = q[:1].expand(self.batch, -1).clone().index_copy_(0, idx, q)
        full_v = qdot[:1].expand(self.batch, -1).clone().index_copy_(0, idx, qdot)
        return self.model(full_q, full_v).index_select(0, idx)


class ControllerBank(Controller):
    """Several controllers in one batched rollout: controller ``i`` acts on the rows ``rows[i]``."""

    def __init__(self, controllers: list[Controller], rows: list[list[int]]) -> None:
        self.controllers = controllers
        self.rows = [list(r) for r in rows]
        self.needs_velocity = any(c.needs_velocity for c in controllers)

    def reset(self, q0: torch.Tensor) -> None:
        for c, r in zip(self.controllers, self.rows):
            c.reset(q0[r])

    def act(self, q, q_star, qdot=None, active=None):  # noqa: ANN001, ANN201
        out = None
        for c, r in zip(self.controllers, self.rows):
            u = c.act(q[r], q_star[r], None if qdot is None else qdot[r], None if active is None else active[r])
            if out is None:
                out = torch.empty(q.shape[0], u.shape[-1], dtype=u.dtype, device=u.device)
            out[r] = u
        return out


def _element(plant, i: int):  # noqa: ANN001, ANN202
    """Batch element ``i`` of a batched plant (its own parameter values, batch of one)."""
    values = {k: (v[i : i + 1] if v.dim() > len(plant.param_shape(k)) else v) for k, v in plant.params.items()}
    return plant.with_params(**values)


# --------------------------------------------------------------------------------------------- fig3
def tracking_row(result: RolloutResult, i: int, ref: int, name: str, kind: str, unit: str = "%") -> dict:
    """A table row for batch element ``i`` with its exact-model reference ``ref``."""
    dead = bool(result.diverged[i])
    pe = result.phase_end_error_pct[:, i]
    st = result.settle_time_s[:, i]
    dev = (result.error_pct[:, i] - result.error_pct[:, ref]).abs().amax(-1)
    return {
        "benchmark": name,
        "controller": kind,
        "unit": unit,
        "phase_end_error": [None if dead else _max_abs([_clean(e) for e in pe[p]]) for p in range(pe.shape[0])],
        "settle_time_s": [None if dead else _max_or_none([_clean(s) for s in st[p]]) for p in range(st.shape[0])],
        "peak_deviation": None if dead or bool(result.diverged[ref]) else _clean(dev.max()),
        "peak_deviation_after_release": None,
        "diverged": int(dead),
    }


def _with_cases(bench: DictConfig, cases: dict) -> Setup:
    with open_dict(bench):
        bench.experiment.cases = cases
    return build(bench)


def run_tracking_benchmark(cfg: DictConfig, name: str, bench: DictConfig, kinds: list[str]) -> tuple[list, dict]:
    """Every controller on the approximate model and on the exact model (its reference), one rollout."""
    k = len(kinds)
    cases = {f"{kind}": {"model": "network"} for kind in kinds}
    cases.update({f"{kind}_exact": {"model": "exact"} for kind in kinds})
    setup = _with_cases(bench, cases)
    gain = float(bench.controller.gain)
    rows = [[i, k + i] for i in range(k)]
    bank = ControllerBank(
        [make(bench, kind, RowModel(setup.model, r, 2 * k), [gain, gain], setup.plant) for kind, r in zip(kinds, rows)],
        rows,
    )
    with torch.no_grad():
        result = rollout(setup.plant, bank, setup.protocol, record=True)
    table = [tracking_row(result, i, k + i, name, kind) for i, kind in enumerate(kinds)]
    return table, {kind: (result, i, k + i) for i, kind in enumerate(kinds)}


def fel_rows(cfg: DictConfig, name: str, bench: DictConfig, spec: dict) -> tuple[list, dict]:
    """SDS and FEL, each with its own copy of a learned network fitted offline to the approximate model,
    beside SDS with the exact model (the reference for the peak deviation), in one rollout."""
    setup = _with_cases(
        bench, {"sds_rbf": {"model": "network"}, "fel_rbf": {"model": "network"}, "exact": {"model": "exact"}}
    )
    nominal, pert = setup.nominal, setup.perturbation
    low = list(spec.get("region_low") or [max(a, 1e-3) for a in nominal.domain_low])
    high = list(spec.get("region_high") or nominal.domain_high)
    gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    lo = torch.as_tensor(low, dtype=setup.dtype)
    hi = torch.as_tensor(high, dtype=setup.dtype)
    q = lo + (hi - lo) * torch.rand(
        int(spec.get("pretrain_samples", 4000)), nominal.n, generator=gen, dtype=setup.dtype
    )
    qdot = float(spec.get("pretrain_qdot", 0.05)) * (2 * torch.rand(q.shape, generator=gen, dtype=setup.dtype) - 1)
    q, qdot = q.to(setup.device), qdot.to(setup.device)  # drawn on the CPU (the generator), used on the device
    with torch.no_grad():
        target = AnalyticInverse(pert.model_plant(nominal))(q, qdot)
    nets = []
    for _ in range(2):
        net = instantiate_checked(
            OmegaConf.create(spec["network"]), "experiment.fel.network", n=nominal.n, m=nominal.m,
            region_low=low, region_high=high,
        ).to(device=setup.device, dtype=setup.dtype)  # fmt: skip
        with torch.no_grad():
            net.update(q, qdot, target)
        nets.append(net)
    gain = float(bench.controller.gain)
    field = instantiate_checked(bench.controller.speed_field, "controller.speed_field")
    fel = FeedbackErrorLearning(
        nets[1], field, float(spec.get("feedback_gain", 0.3)), float(bench.sim.control_dt),
        learn_every=int(spec.get("learn_every", 1)),
    )  # fmt: skip
    bank = ControllerBank(
        [
            make(bench, "sds", nets[0], [gain], setup.plant),
            fel,
            make(bench, "sds", AnalyticInverse(_element(setup.plant, 2)), [gain], setup.plant),
        ],
        [[0], [1], [2]],
    )
    with torch.no_grad():
        result = rollout(setup.plant, bank, setup.protocol, record=True)
    rows = [tracking_row(result, 0, 2, name, "sds_learned_rbf"), tracking_row(result, 1, 2, name, "fel_learned_rbf")]
    rows[1]["u_fb_norm_end"] = _clean(fel.stats.get("u_fb_norm", math.nan))
    rows[1]["fel_updates"] = int(getattr(nets[1], "updates", torch.tensor(0)))
    return rows, {"sds_learned_rbf": (result, 0, 2), "fel_learned_rbf": (result, 1, 2)}


# --------------------------------------------------------------------------------------------- arm
def run_arm_benchmark(cfg: DictConfig, name: str, bench: DictConfig, kinds: list[str]) -> tuple[list, dict]:
    """Every controller on the grasp protocol (and its informed twin), one batched rollout."""
    gain = float(bench.controller.gain)
    k = len(kinds)
    gs = build_grasp(bench, cases=[Case(name=kind, model="network", gain=gain) for kind in kinds])
    rows = [[i, k + i] for i in range(k)]

    def factory(model: InverseModel) -> Controller:
        subs = [make(bench, kind, RowModel(model, r, 2 * k), [gain, gain], gs.plant) for kind, r in zip(kinds, rows)]
        return ControllerBank(subs, rows)

    result = simulate_grasp(bench, gs, factory)
    metrics = grasp_metrics(result, gs, float(bench.experiment.settle_threshold_pct) / 100.0)
    table = []
    for kind in kinds:
        m = metrics[kind]
        table.append(
            {
                "benchmark": name,
                "controller": kind,
                "unit": "rad",
                "phase_end_error": [_max_abs(p) for p in m["phase_end_error_rad"]],
                "settle_time_s": m["settle_time_s"],
                "peak_deviation": m["max_dev_holding_rad"],
                "peak_deviation_after_release": m["max_dev_after_release_rad"],
                "diverged": m["diverged"],
            }
        )
    return table, {kind: (result, i, k + i) for i, kind in enumerate(kinds)}


# --------------------------------------------------------------------------------------------- run
def format_table(rows: list[dict]) -> str:
    """Markdown table of the comparison (one row per benchmark and controller)."""

    def cell(v: float | None, fmt: str = ".4g") -> str:
        return "—" if v is None else format(v, fmt)

    head = "| benchmark | controller | phase-end error | settle time (s) | peak deviation | after release | diverged |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        pe = " / ".join(cell(v) for v in r["phase_end_error"])
        st = " / ".join(cell(v, ".2f") for v in r["settle_time_s"])
        lines.append(
            f"| {r['benchmark']} | {r['controller']} | {pe} {r['unit']} | {st} "
            f"| {cell(r['peak_deviation'])} {r['unit']} | {cell(r['peak_deviation_after_release'])} | {r['diverged']} |"
        )
    return "\n".join(lines)


@dataclass
class Comparison:
    """The validated comparison: controller kinds, each benchmark's composed config, the FEL settings."""

    kinds: list[str]
    composed: dict[str, DictConfig]
    fel: dict | None


def prepare(cfg: DictConfig) -> Comparison:
    """What ``sdsnet.run.prepare(cfg)`` calls for this runner: every benchmark composed and built
    (and so validated) with every controller, nothing run."""
    exp = cfg.experiment
    kinds = list(exp.controllers)
    unknown = sorted(set(kinds) - set(CONTROLLERS))
    if unknown or not kinds:
        raise ValueError(f"experiment.controllers: unknown {unknown}; allowed: {sorted(CONTROLLERS)} (at least one)")
    benches = OmegaConf.to_container(exp.benchmarks, resolve=True)
    composed = {}
    for name, spec in benches.items():
        spec = dict(spec or {})
        bad = sorted(set(spec) - BENCHMARK_KEYS)
        if bad:
            raise ValueError(f"experiment.benchmarks.{name}: unknown key(s) {bad}; allowed: {sorted(BENCHMARK_KEYS)}")
        if name not in ("fig3", "arm_grasp"):
            raise ValueError(f"experiment.benchmarks: {name!r} is not supported; allowed: fig3, arm_grasp")
        composed[name] = compose_benchmark(cfg, name, list(spec.get("overrides", [])))
        gain = float(composed[name].controller.gain)
        if name == "arm_grasp":
            gs = build_grasp(composed[name], cases=[Case(name=k, model="network", gain=gain) for k in kinds])
            _, model = gs.episode()
            for kind in kinds:
                make(composed[name], kind, model, gs.gains, gs.plant)
        else:
            setup = _with_cases(copy.deepcopy(composed[name]), {"check": {"model": "network"}})
            for kind in kinds:
                make(composed[name], kind, setup.model, [gain], setup.plant)
    fel = OmegaConf.to_container(exp.fel, resolve=True) if exp.get("fel") else None
    if fel is not None:
        bad = sorted(set(fel) - FEL_KEYS)
        if bad:
            raise ValueError(f"experiment.fel: unknown key(s) {bad}; allowed: {sorted(FEL_KEYS)}")
        if fel.get("benchmark", "fig3") != "fig3" or "fig3" not in composed:
            raise ValueError(
                f"experiment.fel.benchmark={fel.get('benchmark')!r}: allowed fig3 (in experiment.benchmarks)"
            )
        if "network" not in fel:
            raise ValueError("experiment.fel.network: needs a learned network config (_target_: ...)")
    return Comparison(kinds, composed, fel)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Run every benchmark with every controller; writes metrics.json (``table``), compare.png, compare.md,
    TensorBoard and config.yaml."""
    out_dir = Path(out_dir)
    exp = cfg.experiment
    comparison = prepare(cfg)  # compose, build and validate everything before anything runs
    kinds, composed, fel = comparison.kinds, comparison.composed, comparison.fel
    start = time.perf_counter()
    table, curves = [], {}
    for name, bench in composed.items():
        t0 = time.perf_counter()
        if name == "arm_grasp":
            rows, results = run_arm_benchmark(cfg, name, bench, kinds)
        else:
            rows, results = run_tracking_benchmark(cfg, name, bench, kinds)
        table += rows
        curves[name] = results
        log.info("benchmark %s: %.1f s", name, time.perf_counter() - t0)
    if fel is not None:
        name = fel.get("benchmark", "fig3")
        rows, results = fel_rows(cfg, name, copy.deepcopy(composed[name]), fel)
        table += rows
        curves[name].update(results)
    metrics = {
        "experiment": str(exp.name),
        "table": table,
        "columns": {
            "phase_end_error": "max |error| over the components at the end of each phase (% of the set-point "
            "for fig3, rad for arm_grasp)",
            "settle_time_s": "per phase, from the phase start: |error| stays below the benchmark's threshold "
            "(fig3: 2 % per component; arm: 0.02 rad max over joints); null = not settled",
            "peak_deviation": "max over time of the deviation from the exact-model twin (fig3: whole run, %; "
            "arm: while holding, rad)",
            "peak_deviation_after_release": "arm: max deviation after the release (rad)",
        },
        "wall_s": round(time.perf_counter() - start, 3),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    text = format_table(table)
    (out_dir / "compare.md").write_text(text + "\n")
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    logger = RunLogger(out_dir / "tensorboard", enabled=bool(cfg.output.tensorboard))
    logger.text("config", "```yaml\n" + OmegaConf.to_yaml(cfg, resolve=True) + "\n```")
    logger.text("compare/table", text)
    for r in table:
        tag = f"compare/{r['benchmark']}/{r['controller']}"
        for p, e in enumerate(r["phase_end_error"]):
            if e is not None:
                logger.record(f"{tag}/phase{p + 1}_end_error", e)
        if r["peak_deviation"] is not None:
            logger.record(f"{tag}/peak_deviation", r["peak_deviation"])
        logger.record(f"{tag}/diverged", r["diverged"])
    if bool(cfg.output.figure) or logger.enabled:
        fig = compare_figure(curves, composed)
        logger.figure("figures/compare", fig)
        if bool(cfg.output.figure):
            fig.savefig(out_dir / "compare.png", dpi=110)
        plt.close(fig)
    logger.dump(0)
    logger.close()
    write_json(out_dir / "metrics.json", metrics)
    log.info("\n%s", text)
    return metrics


def compare_figure(curves: dict[str, dict[str, tuple]], composed: dict[str, DictConfig]) -> plt.Figure:
    """Per benchmark: one state under each controller (solid) and with the exact model (dashed) — the
    first state of a first-order plant (c1 for the bioreactor, as in the paper's Fig. 3), the joint
    angle where the first controller deviates most from its reference on a mechanical plant."""
    fig, axes = plt.subplots(1, len(curves), figsize=(6.4 * len(curves), 4.2), squeeze=False)
    for ax, (name, runs) in zip(axes[0], curves.items()):
        r0, i0, ref0 = next(iter(runs.values()))
        t = r0.t.cpu().numpy()
        plant_obj = instantiate_checked(composed[name].plant, "plant")
        j = 0
        if getattr(plant_obj, "free_index", None) is not None and not bool(r0.diverged[i0]):
            k = plant_obj.n - len(plant_obj.free_index)
            j = int((r0.q[:, i0, :k] - r0.q[:, ref0, :k]).abs().amax(0).argmax())
        ax.plot(t, r0.q[:, ref0, j].cpu().numpy(), "k--", lw=1.0, label="exact model")
        for kind, (r, i, _) in runs.items():
            dead = bool(r.diverged[i])
            end = int((r.t <= float(r.diverged_at_s[i]) + _EPS).sum()) if dead else t.shape[0]
            ax.plot(t[:end], r.q[:end, i, j].cpu().numpy(), lw=1.0, label=kind + (" (diverged)" if dead else ""))
        plant = composed[name].plant._target_.rsplit(".", 1)[-1]
        names = plant_obj.state_names
        ax.set_title(f"{name} ({plant})")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(names[j])
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
