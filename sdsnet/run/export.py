"""``scripts/export.py checkpoint=PATH [out=FILE]``: a checkpoint's controller as a ``torch.export`` program.

The program is one SDS control step with the learnt network inside,
``(q, q_star, w, q_prev) -> (u, w_new)`` (``SDSController.forward``): ``q, q_star, q_prev: (B, n)``,
``w, u, w_new: (B, m)``, any batch size ``B``, the checkpoint's dtype (float64 for the shipped runs).
Deployment code needs only torch, not sdsnet::

    import torch
    step = torch.export.load("controller.pt2").module()
    w, q_prev = torch.zeros(B, m, dtype=torch.float64), torch.full((B, n), float("nan"), dtype=torch.float64)
    for each control instant:                         # every control_dt seconds (metrics.json: control_dt)
        u, w = step(q, q_star, w, q_prev)             # q: the measured state, q_star: the set-point
        q_prev = q                                    # NaN on the first instant: no velocity estimate yet

Before the file is written, the exported program is checked against the rollout: the checkpoint's
controller runs ``check.episodes`` closed-loop episodes on the saved nominal plant (starts and
set-points drawn from the run's boxes), and the program, fed the same measured states, must give the
same controls to ``check.tol`` (default 1e-12 in float64, 1e-5 in float32; the plant's actuator box
applied to both, as the rollout applies it). A failed check writes nothing.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from sdsnet.control.controllers import SDSController
from sdsnet.run.checkpoint import CheckpointError
from sdsnet.run.metrics import write_json
from sdsnet.run.rebuild import open_checkpoint
from sdsnet.sim import Protocol, rollout

log = logging.getLogger("sdsnet")

DEFAULT_TOL = {torch.float64: 1e-12, torch.float32: 1e-5}


def export_program(controller: SDSController, n: int, dtype: torch.dtype, device: torch.device | str = "cpu"):  # noqa: ANN201
    """``torch.export.ExportedProgram`` of ``controller.forward`` (on a copy, in ``dtype`` on ``device``)
    with a dynamic batch dimension; ``ValueError`` for a controller whose step is not a pure function."""
    if not (isinstance(controller, SDSController) and controller.exports_step):
        raise ValueError(
            f"checkpoint controller {type(controller).__name__}: only SDS and static controllers export "
            "(their control step is a pure function of (q, q_star, w, q_prev))"
        )
    if controller.gain.dim() != 0:
        gain = controller.gain.tolist()
        raise ValueError(f"controller.gain={gain}: a per-episode gain does not export (one scalar Λ)")
    controller = copy.deepcopy(controller).to(device)
    for module in controller.modules():  # compact storages: the .pt2 writer fails on an empty view of a
        for name, buf in module._buffers.items():  # larger storage (CMAC's keys (0, 2, 9)), and writes no slack
            if buf is not None:
                module._buffers[name] = buf.clone(memory_format=torch.contiguous_format)
        for param in module._parameters.values():
            if param is not None:
                param.data = param.data.clone(memory_format=torch.contiguous_format)
    controller.gain = controller.gain.to(device, dtype)  # as reset() does: the program computes in the plant's dtype
    for name in ("u_low", "u_high"):
        if getattr(controller, name) is not None:
            setattr(controller, name, getattr(controller, name).to(device, dtype))
    example_b = 8  # not 1: a size-1 example would fix the batch dimension
    # four distinct tensors: export would trace one tensor passed twice as one input
    q, q_star, q_prev = (torch.rand(example_b, n, dtype=dtype).to(device) for _ in range(3))
    w = torch.zeros(example_b, controller.model.m, dtype=dtype, device=device)
    batch = torch.export.Dim.DYNAMIC
    with torch.no_grad():
        controller(q, q_star, w, q_prev)  # once eagerly: a network's caches (the PDA map's local fits) are filled
        return torch.export.export(
            controller, (q, q_star, w, q_prev), dynamic_shapes=({0: batch}, {0: batch}, {0: batch}, {0: batch})
        )


def check_program(program_fn, controller: SDSController, plant, boxes: dict, episodes: int, seconds: float,  # noqa: ANN001, PLR0913
                  control_dt: float, dt: float, integrator: str, seed: int) -> tuple[float, int]:  # fmt: skip
    """Largest ``|u_program − u_rollout|`` over a closed-loop rollout of ``episodes`` episodes: ``(max, steps)``."""
    gen = torch.Generator().manual_seed(int(seed))
    dtype, device = plant.dtype, plant.device

    def draw(lo: list, hi: list) -> torch.Tensor:
        lo_t, hi_t = torch.as_tensor(lo, dtype=dtype), torch.as_tensor(hi, dtype=dtype)
        return (lo_t + (hi_t - lo_t) * torch.rand(episodes, lo_t.numel(), generator=gen, dtype=dtype)).to(device)

    q0 = draw(boxes["start_low"], boxes["start_high"])
    q_star = draw(boxes["setpoint_low"], boxes["setpoint_high"])
    protocol = Protocol(q0=q0, setpoints=q_star.unsqueeze(0), phase_s=seconds, dt=dt, control_dt=control_dt,
                        integrator=integrator)  # fmt: skip
    with torch.no_grad():
        result = rollout(plant, controller, protocol, record=True, compile=False)
        w = torch.zeros(episodes, controller.model.m, dtype=dtype, device=device)
        q_prev = torch.full_like(q0, math.nan)
        worst = 0.0
        for k in range(result.u.shape[0]):
            alive = ~result.diverged | (torch.as_tensor(k * control_dt) < result.diverged_at_s)
            q = result.q[k]
            u, w = program_fn(q, result.q_star[k], w, q_prev)
            du = (plant.clip(u) - result.u[k]).abs().amax(-1)
            worst = max(worst, float(torch.where(alive.to(device), du, torch.zeros_like(du)).max()))
            q_prev = q
    return worst, int(result.u.shape[0])


def _boxes(config: dict) -> dict:
    train = (config.get("experiment") or {}).get("train") or {}
    task = config.get("task") or {}
    keys = ("start_low", "start_high", "setpoint_low", "setpoint_high")
    out = {}
    for key in keys:
        value = train.get(key, task.get(key))
        if value is None:
            raise CheckpointError(f"the checkpoint's config has no {key} (experiment.train or task) to check on")
        out[key] = value
    return out


def _save_atomic(program, path: Path) -> None:  # noqa: ANN001
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.export.save(program, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def export(cfg: DictConfig, out_dir: Path | str) -> tuple[dict, dict[str, Any]]:
    """Export ``cfg.checkpoint``'s controller to ``cfg.out`` (default ``<out_dir>/controller.pt2``), check
    it against the rollout first, and write ``metrics.json`` to ``out_dir``. Returns ``(metrics, objects)``."""
    if OmegaConf.is_missing(cfg, "checkpoint") or not cfg.checkpoint:
        raise CheckpointError("checkpoint=PATH is required (a checkpoint.pt written by scripts/train.py)")
    check = cfg.check
    episodes, seconds = int(check.episodes), float(check.seconds)
    if episodes < 1:
        raise ValueError(f"check.episodes={episodes} must be an integer >= 1")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"check.seconds={seconds} must be a finite number > 0")
    device = torch.device(str(cfg.device))
    ckpt = open_checkpoint(cfg.checkpoint, device=device)
    if ckpt.controller is None:
        raise CheckpointError(f"checkpoint {cfg.checkpoint} has no controller config to export")
    sim = ckpt.config["sim"]
    control_dt = float(sim["control_dt"])
    seconds = round(seconds / control_dt) * control_dt or control_dt
    controller = ckpt.controller.to(device)
    dtype = ckpt.plant.dtype
    tol = float(check.tol) if check.get("tol") is not None else DEFAULT_TOL.get(dtype, 1e-5)
    program = export_program(controller, ckpt.n, dtype, device)

    out_dir = Path(out_dir)
    out = Path(cfg.out) if cfg.get("out") else out_dir / "controller.pt2"
    with tempfile.TemporaryDirectory() as tmp:  # check the program as deployment code will see it: saved, loaded
        staged = Path(tmp) / "controller.pt2"
        torch.export.save(program, staged)
        loaded = torch.export.load(staged).module()
        worst, steps = check_program(
            loaded, controller, ckpt.plant, _boxes(ckpt.config), episodes, seconds, control_dt,
            float(sim["dt"]), str(sim["integrator"]), int(check.seed),
        )  # fmt: skip
    if not worst <= tol:
        raise ValueError(
            f"the exported program differs from the rollout's controller by {worst:.3g} (check.tol={tol:g}); "
            "nothing written"
        )
    _save_atomic(program, out)
    metrics = {
        "checkpoint": str(Path(cfg.checkpoint).resolve()),
        "out": str(out.resolve()),
        "bytes": out.stat().st_size,
        "network": type(ckpt.network).__name__,
        "controller": type(controller).__name__,
        "signature": "(q (B, n), q_star (B, n), w (B, m), q_prev (B, n)) -> (u (B, m), w_new (B, m))",
        "n": ckpt.n,
        "m": ckpt.m,
        "dtype": str(dtype).removeprefix("torch."),
        "control_dt": control_dt,
        "gain": controller.gain.tolist(),
        "u_low": None if ckpt.plant.u_low is None else ckpt.plant.u_low.tolist(),
        "u_high": None if ckpt.plant.u_high is None else ckpt.plant.u_high.tolist(),
        "check": {"episodes": episodes, "steps": steps, "max_abs_du": worst, "tol": tol, "passed": True},
    }
    write_json(out_dir / "metrics.json", _finite(metrics))
    log.info("wrote %s (%d bytes): %s", out, metrics["bytes"], metrics["signature"])
    log.info("check: %d episodes x %d steps, max |u_program - u_rollout| = %.3g (tol %g)", episodes, steps, worst, tol)
    return metrics, {"program": program, "controller": controller, "checkpoint": ckpt}


def _finite(node: object) -> object:
    """``metrics`` with infinite box bounds as strings (JSON has no infinity)."""
    if isinstance(node, dict):
        return {k: _finite(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_finite(v) for v in node]
    if isinstance(node, float) and not math.isfinite(node):
        return str(node)
    return node
