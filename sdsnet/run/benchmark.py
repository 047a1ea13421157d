"""Several controllers in one batched rollout of an experiment's protocol (``experiment=compare``).

An experiment that can benchmark controllers has a ``benchmark(contenders, reference=None)`` method
(``Tracking``, ``ArmGrasp``): it builds and validates one rollout in which every contender runs on the
experiment's model beside its reference — by default the same controller on the exact model (its
twin), else one shared ``reference`` controller on the exact model — and returns a
``PreparedBenchmark``; ``run(generator)`` simulates it once (``sdsnet.run.builders.simulate``: the
run's measurement noise and the perturbation's events apply) and gives the table rows and curves.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from torch import Tensor

from sdsnet.control.controllers import Controller
from sdsnet.models.base import InverseModel
from sdsnet.plants.base import ControlAffinePlant
from sdsnet.run.builders import Setup, build_controller, simulate
from sdsnet.run.config import compose_config, group_config
from sdsnet.sim.rollout import RolloutResult


@dataclass
class Contender:
    """One row of a benchmark: its label, its resolved controller config (``conf/controller/<name>.yaml``
    with the benchmark's speed field and Λ) and, optionally, its own model (default: the experiment's)."""

    label: str
    controller: DictConfig
    model: InverseModel | None = None


def controller_config(bench: DictConfig, name: str, keys: dict | None = None) -> DictConfig:
    """``conf/controller/<name>.yaml`` (plus ``keys``) resolved inside the benchmark's config: its
    ``${task.gain}`` is the benchmark's Λ, its speed field the benchmark's (``conf/task/<plant>.yaml``)."""
    node = OmegaConf.merge(group_config("controller", name), keys or {})
    if "speed_field" in bench.controller:
        node = OmegaConf.merge(node, {"speed_field": bench.controller.speed_field})
    tree = bench.copy()
    with open_dict(tree):
        tree.controller = node
    return OmegaConf.create(OmegaConf.to_container(tree.controller, resolve=True))


class RowModel(InverseModel):
    """Rows ``rows`` of a batched model (whose per-element parameters or state belong to a batch of
    ``batch``): the sub-batch is placed into a full batch (other rows: copies of its first row)."""

    def __init__(self, model: InverseModel, rows: list[int], batch: int) -> None:
        super().__init__()
        self.model = model
        self.n, self.m = model.n, model.m
        self.rows = list(rows)
        self.batch = int(batch)

    def forward(self, q: Tensor, qdot: Tensor) -> Tensor:
        idx = torch.tensor(self.rows, device=q.device)
        full_q = q[:1].expand(self.batch, -1).clone().index_copy_(0, idx, q)
        full_v = qdot[:1].expand(self.batch, -1).clone().index_copy_(0, idx, qdot)
        return self.model(full_q, full_v).index_select(0, idx)


class ControllerBank(Controller):
    """Several controllers in one batched rollout: controller ``i`` acts on the rows ``rows[i]``."""

    def __init__(self, controllers: list[Controller], rows: list[list[int]]) -> None:
        super().__init__()
        self.controllers = torch.nn.ModuleList(controllers)
        self.rows = [list(r) for r in rows]
        self.needs_velocity = any(c.needs_velocity for c in controllers)

    def reset(self, q0: Tensor) -> None:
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


def _controller(node: DictConfig, model: InverseModel, rows: list[int], control_dt: float, plant) -> Controller:  # noqa: ANN001
    gains = [float(node.gain)] * len(rows) if "gain" in node else None
    return build_controller(node, model, control_dt, plant, gains)


def controller_bank(
    contenders: list[Contender],
    model: InverseModel,
    control_dt: float,
    plant: ControlAffinePlant,
    reference: DictConfig | None = None,
) -> tuple[ControllerBank, dict[str, Controller]]:
    """The bank of a batch laid out as ``[contenders, twins]`` (``reference`` ``None``) or
    ``[contenders, reference]``; ``model`` is the batch's model (the experiment's model on the
    contenders' rows, the exact model on the others). A contender with its own model acts on its row
    with it (its twin, if any, is a second instance on the exact model)."""
    k = len(contenders)
    batch = 2 * k if reference is None else k + 1
    subs, rows, by_label = [], [], {}
    for i, c in enumerate(contenders):
        if c.model is None and reference is None:
            groups = [([i, k + i], RowModel(model, [i, k + i], batch))]
        else:
            groups = [([i], c.model if c.model is not None else RowModel(model, [i], batch))]
            if reference is None:
                groups.append(([k + i], RowModel(model, [k + i], batch)))
        for n, (r, m) in enumerate(groups):
            subs.append(_controller(c.controller, m, r, control_dt, plant))
            rows.append(r)
            if n == 0:
                by_label[c.label] = subs[-1]
    if reference is not None:
        subs.append(_controller(reference, RowModel(model, [k], batch), [k], control_dt, plant))
        rows.append([k])
    return ControllerBank(subs, rows), by_label


def pairs(k: int, shared_reference: bool) -> list[tuple[int, int]]:
    """``(row, reference row)`` of each of ``k`` contenders in the layouts of ``controller_bank``."""
    return [(i, k if shared_reference else k + i) for i in range(k)]


@dataclass
class BenchmarkRun:
    """What a benchmark gives: table rows, the curves ``label -> (result, row, reference row)``, the plant."""

    rows: list[dict]
    curves: dict[str, tuple[RolloutResult, int, int]]
    plant: ControlAffinePlant


@dataclass
class PreparedBenchmark:
    """A built and validated benchmark rollout (``setup`` holds the bank); ``run`` simulates it once."""

    cfg: DictConfig
    setup: Setup
    labels: list[str]
    pairs: list[tuple[int, int]]
    table: Callable[[RolloutResult], list[dict]]
    controllers: dict[str, Controller] = field(default_factory=dict)

    def run(self, generator: torch.Generator | None = None) -> BenchmarkRun:
        result = simulate(self.cfg, self.setup, record=True, generator=generator)
        curves = {label: (result, i, r) for label, (i, r) in zip(self.labels, self.pairs)}
        return BenchmarkRun(self.table(result), curves, self.setup.nominal)


def with_bank(setup: Setup, bank: ControllerBank) -> Setup:
    """``setup`` with ``bank`` as its controller."""
    return replace(setup, controller=bank)


# ------------------------------------------------------------------------------------------ rows
def clean(x: float | None) -> float | None:
    return round(float(x), 6) if x is not None and math.isfinite(float(x)) else None


def max_abs(values: list) -> float | None:
    vals = [abs(v) for v in values if v is not None]
    return max(vals) if vals and len(vals) == len(values) else None


def _max_or_none(values: list) -> float | None:
    return None if any(v is None for v in values) else max(values)


def tracking_row(result: RolloutResult, i: int, ref: int, name: str, label: str, unit: str = "%") -> dict:
    """A table row for batch element ``i`` of a tracking rollout with its exact-model reference ``ref``."""
    dead = bool(result.diverged[i])
    pe = result.phase_end_error_pct[:, i]
    st = result.settle_time_s[:, i]
    dev = (result.error_pct[:, i] - result.error_pct[:, ref]).abs().amax(-1)
    return {
        "benchmark": name,
        "controller": label,
        "unit": unit,
        "phase_end_error": [None if dead else max_abs([clean(e) for e in pe[p]]) for p in range(pe.shape[0])],
        "settle_time_s": [None if dead else _max_or_none([clean(s) for s in st[p]]) for p in range(st.shape[0])],
        "peak_deviation": None if dead or bool(result.diverged[ref]) else clean(dev.max()),
        "peak_deviation_after_release": None,
        "diverged": int(dead),
    }


def grasp_row(name: str, label: str, run: dict) -> dict:
    """A table row from one case's ``arm_grasp`` metrics (``sdsnet.experiments.arm_grasp.grasp_metrics``)."""
    return {
        "benchmark": name,
        "controller": label,
        "unit": "rad",
        "phase_end_error": [max_abs(p) for p in run["phase_end_error_rad"]],
        "settle_time_s": run["settle_time_s"],
        "peak_deviation": run["max_dev_holding_rad"],
        "peak_deviation_after_release": run["max_dev_after_release_rad"],
        "diverged": run["diverged"],
    }


def compose_benchmark(cfg: DictConfig, name: str, overrides: list[str]) -> DictConfig:
    """The shipped ``experiment=<name>`` config with the run's device, dtype, seed, smoke and
    measurement noise, then ``overrides``; its own outputs off (the comparison writes them)."""
    ov = [f"experiment={name}", f"device={cfg.device}", f"dtype={cfg.dtype}", f"seed={cfg.seed}"]
    ov += [f"smoke={str(bool(cfg.get('smoke', False))).lower()}", f"sim.measurement_noise={cfg.sim.measurement_noise}"]
    ov += [*overrides, "output.tensorboard=false", "output.figure=false", "output.checkpoint=false"]
    return compose_config(ov)
