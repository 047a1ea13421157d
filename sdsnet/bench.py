"""Benchmark: closed-loop env-steps/s of the batched torch rollout vs a per-episode numpy loop.

    python scripts/bench.py [--n 1 1024 16384] [--seconds 100] [--repeats 3] [--device cpu] [--out bench.json]

Workload (SPEC §6): the Fig. 3 bioreactor closed loop — SDS (Λ = 1) with the mismatched analytic
model γ̃ = γ/1.13, Euler dt = 0.01 s, control every 0.5 s; one env-step = one Euler substep of one
plant. The baseline is the loop a user writes by hand: one episode at a time, numpy arrays, the
same controller. Reports medians of ``--repeats`` runs and the ratios measured in this one run.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from sdsnet.control import ProportionalField, SDSController
from sdsnet.models import AnalyticInverse
from sdsnet.plants import Bioreactor
from sdsnet.sim import Protocol, rollout

BETA, GAMMA, S = 0.02, 0.48, 1.0
GAMMA_MODEL = GAMMA / 1.13
Q0 = (0.0737, 0.8760)
SETPOINTS = ((0.1287, 0.8688), (0.1737, 0.7978))
DT, CONTROL_DT, FIELD_GAIN, GAIN = 0.01, 0.5, 0.3, 1.0


def numpy_episode(seconds: float) -> np.ndarray:
    """The user's baseline: one SDS-controlled bioreactor episode, numpy, per-step Python loop."""

    def b(c: np.ndarray, gamma: float) -> np.ndarray:
        g = c[0] * (1.0 - c[1]) * np.exp(c[1] / gamma)
        return np.array([g, g * (1.0 + BETA) / (1.0 + BETA - c[1])])

    def a_mat(c: np.ndarray) -> np.ndarray:
        return np.array([[-c[0], -c[0]], [-c[1], S - c[1]]])

    def p(c: np.ndarray, qdot: np.ndarray) -> np.ndarray:  # the (wrong) model's inverse dynamics
        return np.linalg.solve(a_mat(c), qdot - b(c, GAMMA_MODEL))

    c = np.array(Q0)
    w = np.zeros(2)
    c_prev = None
    n_sub = round(CONTROL_DT / DT)
    phase_steps = round(seconds / len(SETPOINTS) / CONTROL_DT)
    for target in SETPOINTS:
        c_star = np.array(target)
        for _ in range(phase_steps):
            u_ff = p(c, FIELD_GAIN * (c_star - c))
            if c_prev is not None:
                w = w + CONTROL_DT * GAIN * (u_ff - p(c, (c - c_prev) / CONTROL_DT))
            u = u_ff + w
            c_prev = c.copy()
            for _ in range(n_sub):
                c = c + DT * (b(c, GAMMA) + a_mat(c) @ u)
    return c


def torch_rollout(n: int, seconds: float, device: str, dtype: torch.dtype) -> tuple[float, float]:
    """One batched rollout of ``n`` episodes; returns (env-steps/s, final c1 of episode 0)."""
    plant = Bioreactor(dtype=dtype, device=device)
    model = AnalyticInverse(plant.with_params(gamma=GAMMA_MODEL)).to(device=device, dtype=dtype)
    controller = SDSController(model, ProportionalField(FIELD_GAIN), gain=GAIN, control_dt=CONTROL_DT)
    q0 = torch.tensor(Q0, dtype=dtype, device=device).expand(n, -1)
    setpoints = torch.tensor(SETPOINTS, dtype=dtype, device=device).unsqueeze(1).expand(-1, n, -1)
    protocol = Protocol(q0, setpoints, phase_s=seconds / len(SETPOINTS), dt=DT, control_dt=CONTROL_DT)
    with torch.no_grad():
        result = rollout(plant, controller, protocol, record=False)
    return result.env_steps_per_s, float(result.phase_end_error_pct[-1, 0, 0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, nargs="+", default=[1, 1024, 16384], help="batch sizes")
    parser.add_argument("--seconds", type=float, default=100.0, help="simulated seconds per episode")
    parser.add_argument("--repeats", type=int, default=3, help="repeats per measurement (median)")
    parser.add_argument("--device", default="cpu", help="cpu | cuda")
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    parser.add_argument("--out", default="bench.json", help="where to write the JSON results")
    args = parser.parse_args()
    if args.seconds <= 0 or args.repeats < 1 or min(args.n) < 1:
        parser.error("--seconds must be > 0, --repeats >= 1, every --n >= 1")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: CUDA is not available")
    dtype = getattr(torch, args.dtype)
    env_steps = round(args.seconds / DT)

    rates = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        numpy_episode(args.seconds)
        rates.append(env_steps / (time.perf_counter() - start))
    baseline = statistics.median(rates)

    torch_rollout(min(args.n), min(args.seconds, 2.0), args.device, dtype)  # warm-up
    results = []
    for n in args.n:
        values = [torch_rollout(n, args.seconds, args.device, dtype)[0] for _ in range(args.repeats)]
        rate = statistics.median(values)
        results.append(
            {"n": n, "dtype": args.dtype, "device": args.device, "env_steps_per_s": rate, "ratio": rate / baseline}
        )

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, episode = {env_steps} env-steps")
    print(f"{'method':<34} {'N':>7} {'env-steps/s':>12} {'ratio':>9}")
    print(f"{'per-episode numpy loop (baseline)':<34} {1:>7} {baseline:>12.3g} {1.0:>8.1f}x")
    for r in results:
        label = f"sdsnet batched, {r['dtype']}, {r['device']}"
        print(f"{label:<34} {r['n']:>7} {r['env_steps_per_s']:>12.3g} {r['ratio']:>8.1f}x")
    payload = {"baseline_env_steps_per_s": baseline, "results": results}
    assert all(math.isfinite(r["env_steps_per_s"]) for r in results)
    Path(args.out).write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
