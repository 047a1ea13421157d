"""LWPR against its reference C library (Vijayakumar, D'Souza, Klanke & Schaal; ``ipab-slmc/lwpr``, LGPL): the
same training pairs learnt by the reference one pair at a time and by ``LWPRInverse`` at several batch sizes, in
one run on this machine, with the accuracy (nMSE on held-out points) and the pairs learnt per second.

    python -m sdsnet.lwprbench PATH [--problems cross arm7] [--batch 1 64 1024] [--settings ...] [--seconds 120]
    python scripts/bench.py --lwpr-reference PATH ...        (the rows go to bench.json's "lwpr_reference")

PATH is a checkout of the reference (``git clone https://github.com/ipab-slmc/lwpr``): its ``src/`` and
``include/`` are compiled here with the system's ``cc`` into a temporary shared library, with a small driver
of sdsnet's that runs the whole update loop in C (one ``lwpr_update`` per pair, timed with the monotonic clock)
and then ``lwpr_predict`` on the test points; nothing of the reference is shipped with sdsnet.

Problems:

- ``cross``: the LWPR papers' 2-D test, ``y = max{e^{−10 x1²}, e^{−50 x2²}, 1.25 e^{−5(x1²+x2²)}}`` on
  [−1, 1]², 20,000 training pairs with Gaussian noise σ = 0.1, nMSE on the 41 × 41 grid against the noise-free
  function; the reference's example settings (init_D = 50·I, init_alpha = 250, w_gen = 0.2, its defaults else).
- ``arm7`` (extra ``mujoco``): the inverse dynamics of ``plant=mujoco_arm7`` (the Panda model): the torques of
  its 7 actuators from MuJoCo's ``mj_inverse`` along rhythmic joint trajectories ``q_j = c_j + a_j sin(ω_j t + φ_j)``
  (centre and 0.45 × the half-width of the task's set-point box, 0.2–0.6 Hz, random phases; the kind of data of
  LWPR's 7-DoF benchmarks), 20,000 training pairs 10 ms apart and 2,000 test pairs at random instants between
  them, noise-free. The reference learns (q, q̇, q̈) (21 inputs, ``norm_in`` their amplitudes, init_D = 1·I in
  those units); ``LWPRInverse(input="generic")`` learns its plant form (x, ẋ) = ((q, q̇), (q̇, q̈)), 28 inputs.

sdsnet's rows: ``LWPRInverse(input="generic")`` with the reference's hyper-parameters mapped to its normalised
input and ``update="sequential"`` (``sequential``: the reference's algorithm one pair after another, in sdsnet's C
kernel; the mapping: a metric D in input units⁻² is D/s² over inputs scaled by s, the metric's step α likewise
α/s², the penalty s⁴·penalty; forgetting, w_gen, w_prune and add_threshold as given); the same with the default
batch step (``mapped``); the batch step with ``metric_rule="running"`` (``running``: the metric's error from
each field's running sums, and the reference's step safeguards); and with only D and w_gen mapped
(``defaults``: sdsnet's own defaults for the rest, the issue's first measurement). Each sdsnet row learns the
training pairs in batches of ``batch``, for at most ``--seconds`` of learn calls (a row that stops early has no
nMSE: it saw part of the pairs); pairs/s is the pairs learnt over the wall time of the learn calls (the median
of up to ``--repeat`` runs, ``measure``).
nMSE = mean squared error / variance of the test targets, averaged over the outputs.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sdsnet.models.lwpr import LWPRInverse
from sdsnet.run.builders import build_plant
from sdsnet.run.config import compose_config

SOURCES = ("lwpr.c", "lwpr_aux.c", "lwpr_math.c", "lwpr_mem.c")
GET = "git clone https://github.com/ipab-slmc/lwpr"
PROBLEMS = ("cross", "arm7")
SETTINGS = ("sequential", "mapped", "running", "defaults")  # sdsnet's rows per batch (module docstring)
N_TRAIN = 20_000
REPEAT_SECONDS = 20.0  # measure's repeats (its docstring)

# sdsnet's driver of the reference: the update loop and the predictions in C, so that no call overhead is timed
DRIVER = r"""
#include <lwpr.h>
#include <time.h>

int sdsnet_lwpr_run(int n_in, int n_out, int n, const double *x, const double *y, int m, const double *xt,
                    double *yt, const double *settings, const double *norm_in, double *seconds) {
    LWPR_Model model;
    struct timespec t0, t1;
    int i, fields = 0;
    if (!lwpr_init_model(&model, n_in, n_out, "sdsnet")) return -1;
    lwpr_set_init_D_spherical(&model, settings[0]);
    lwpr_set_init_alpha(&model, settings[1]);
    model.w_gen = settings[2];
    for (i = 0; i < n_in; i++) model.norm_in[i] = norm_in[i];
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; i++) lwpr_update(&model, x + (long) i * n_in, y + (long) i * n_out, NULL, NULL);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    *seconds = (double) (t1.tv_sec - t0.tv_sec) + 1e-9 * (double) (t1.tv_nsec - t0.tv_nsec);
    for (i = 0; i < m; i++) lwpr_predict(&model, xt + (long) i * n_in, 0.001, yt + (long) i * n_out, NULL, NULL);
    for (i = 0; i < n_out; i++) fields += model.sub[i].numRFS;
    lwpr_free_model(&model);
    return fields;
}
"""

# the reference's defaults (lwpr_init_model) that sdsnet's LWPR has a name for
REFERENCE_DEFAULTS = {"w_prune": 1.0, "init_lambda": 0.999, "final_lambda": 0.99999, "tau_lambda": 0.9999,
                      "add_threshold": 0.5, "penalty": 1e-6, "diag_only": True, "update_D": True}  # fmt: skip


def build_reference(path: Path | str) -> ctypes.CDLL:
    """The reference compiled from the checkout ``path`` (its ``src/`` and ``include/``) with sdsnet's driver.

    Args:
        path: The checkout (``git clone https://github.com/ipab-slmc/lwpr``).

    Raises:
        ValueError: ``path`` is not such a checkout, or ``cc`` cannot build it (the compiler's last line).
    """
    root = Path(path).expanduser()
    missing = [s for s in SOURCES if not (root / "src" / s).is_file()]
    if missing or not (root / "include" / "lwpr.h").is_file():
        what = f"src/{missing[0]}" if missing else "include/lwpr.h"
        raise ValueError(f"LWPR reference {path}: not a checkout of the library (no {what}); get it with: {GET}")
    build = Path(tempfile.mkdtemp(prefix="sdsnet-lwpr-ref-"))
    (build / "lwpr_config.h").write_text("#define NUM_THREADS 1\n#define LIBRARY_API\n")  # what cmake would write
    (build / "driver.c").write_text(DRIVER)
    lib = build / "liblwpr_reference.so"
    cmd = ["cc", "-O3", "-fPIC", "-shared", f"-I{build}", f"-I{root / 'include'}",
           *[str(root / "src" / s) for s in SOURCES], str(build / "driver.c"), "-lm", "-o", str(lib)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise ValueError(f"LWPR reference {path}: cc could not build it: {last}")
    ref = ctypes.CDLL(str(lib))
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.c_int
    ref.sdsnet_lwpr_run.argtypes = [ip, ip, ip, dp, dp, ip, dp, dp, dp, dp, dp]
    ref.sdsnet_lwpr_run.restype = ip
    return ref


def cross(x: np.ndarray) -> np.ndarray:
    """The 2-D cross function at ``x`` of shape (N, 2): (N, 1)."""
    a, b = np.exp(-10 * x[:, 0] ** 2), np.exp(-50 * x[:, 1] ** 2)
    c = 1.25 * np.exp(-5 * (x[:, 0] ** 2 + x[:, 1] ** 2))
    return np.maximum(np.maximum(a, b), c)[:, None]


def problem_cross(seed: int) -> dict:
    """The cross problem: training and test pairs, the input box, the reference's settings."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (N_TRAIN, 2))
    y = cross(x) + rng.normal(0.0, 0.1, (N_TRAIN, 1))
    g = np.linspace(-1.0, 1.0, 41)
    xt = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    # LWPRInverse's plant form with n = 1: q = x1 over [−1, 1], q̇ = x2 with qdot_scale 1 (both scaled by 1/2)
    return {"x": x, "y": y, "xt": xt, "yt": cross(xt), "ref_x": x, "ref_xt": xt, "norm_in": [1.0, 1.0],
            "low": [-1.0], "high": [1.0], "qdot_scale": 1.0, "rho": 0.5,
            "settings": {"init_D": 50.0, "init_alpha": 250.0, "w_gen": 0.2}}  # fmt: skip


def problem_arm7(seed: int) -> dict:
    """The 7-joint inverse-dynamics problem on ``plant=mujoco_arm7`` (MuJoCo's ``mj_inverse``): rhythmic joint
    trajectories, as in LWPR's 7-DoF benchmarks, sampled every 10 ms for training and between those samples
    for testing."""
    cfg = compose_config(["plant=mujoco_arm7", "dtype=float64"])
    plant = build_plant(cfg, torch.device("cpu"), torch.float64)
    low, high = (np.asarray(cfg.task[k], dtype=float)[:7] for k in ("setpoint_low", "setpoint_high"))
    rng = np.random.default_rng(seed)
    centre, amp = (low + high) / 2, 0.45 * (high - low)
    omega = 2 * np.pi * rng.uniform(0.2, 0.6, 7)  # one frequency per joint: the trajectory never repeats
    phase = rng.uniform(0, 2 * np.pi, 7)
    t = np.concatenate([np.arange(N_TRAIN) * 0.01, rng.uniform(0, N_TRAIN * 0.01, 2000)])
    arg = omega * t[:, None] + phase
    q, qv, qa = centre + amp * np.sin(arg), amp * omega * np.cos(arg), -amp * omega**2 * np.sin(arg)
    x, xdot = np.concatenate([q, qv], 1), np.concatenate([qv, qa], 1)
    u = plant.inverse(torch.from_numpy(x), torch.from_numpy(xdot)).numpy()
    vmax, amax = amp * omega, amp * omega**2
    tr, te = slice(0, N_TRAIN), slice(N_TRAIN, None)
    both = np.concatenate([x, xdot], 1)
    return {"x": both[tr], "y": u[tr], "xt": both[te], "yt": u[te],
            "ref_x": np.concatenate([q, qv, qa], 1)[tr], "ref_xt": np.concatenate([q, qv, qa], 1)[te],
            "norm_in": np.concatenate([amp, vmax, amax]).tolist(),
            "low": np.concatenate([centre - amp, -vmax]).tolist(),
            "high": np.concatenate([centre + amp, vmax]).tolist(),
            "qdot_scale": np.concatenate([vmax, amax]).tolist(), "rho": 0.5,
            "settings": {"init_D": 1.0, "init_alpha": 250.0, "w_gen": 0.2}}  # fmt: skip


def nmse(pred: np.ndarray, target: np.ndarray) -> float:
    """Mean squared error over the variance of the targets, averaged over the outputs."""
    return float(np.mean(np.mean((pred - target) ** 2, 0) / np.var(target, 0)))


def run_reference(ref: ctypes.CDLL, p: dict) -> dict:
    """The reference, one pair at a time, on problem ``p``."""
    x, y, xt = (np.ascontiguousarray(p[k], dtype=np.float64) for k in ("ref_x", "y", "ref_xt"))
    yt = np.zeros((xt.shape[0], y.shape[1]))
    s = p["settings"]
    settings = np.array([s["init_D"], s["init_alpha"], s["w_gen"]], dtype=np.float64)
    norm = np.asarray(p["norm_in"], dtype=np.float64)
    seconds = ctypes.c_double()

    def ptr(a: np.ndarray):  # noqa: ANN202
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    fields = ref.sdsnet_lwpr_run(x.shape[1], y.shape[1], x.shape[0], ptr(x), ptr(y), xt.shape[0], ptr(xt), ptr(yt),
                                 ptr(settings), ptr(norm), ctypes.byref(seconds))  # fmt: skip
    if fields < 0:
        raise RuntimeError("the reference LWPR could not allocate its model")
    return {"nmse": nmse(yt, p["yt"]), "units": int(fields), "pairs_per_s": x.shape[0] / seconds.value}


def sdsnet_kwargs(p: dict, kind: str) -> dict:
    """``LWPRInverse`` hyper-parameters for problem ``p`` and setting ``kind`` (``SETTINGS``): the reference's
    mapped to the normalised input, with the sequential algorithm (``sequential``), the batch step (``mapped``)
    or its running metric rule (``running``); or only its D and w_gen (``defaults``: sdsnet's own for the rest).

    The reference scales each input by ``1/norm_in``, sdsnet's by ``1/range`` (the region, ``2·qdot_scale``):
    sdsnet's input is ``ρ`` times the reference's (``p["rho"]``, ½ in both problems), so a metric D becomes
    D/ρ², the metric's step α (a step on M = D^½ against ∂J/∂M) becomes α/ρ² and the penalty on ΣD² becomes
    ρ⁴ · penalty."""
    s, rho = p["settings"], float(p["rho"])
    kwargs = {"init_D": s["init_D"] / rho**2, "w_gen": s["w_gen"]}
    if kind != "defaults":
        kwargs.update(REFERENCE_DEFAULTS, init_alpha=s["init_alpha"] / rho**2,
                      penalty=REFERENCE_DEFAULTS["penalty"] * rho**4)  # fmt: skip
    if kind == "running":
        kwargs["metric_rule"] = "running"
    if kind == "sequential":
        kwargs["update"] = "sequential"
    return kwargs


def run_sdsnet(p: dict, batch: int, kind: str, seconds: float | None = None) -> dict:
    """``LWPRInverse(input="generic")`` with setting ``kind`` on problem ``p`` in batches of ``batch``; with
    ``seconds``, it stops learning after that wall time (pairs/s measured, no nMSE: the model saw part of the
    pairs). A first learn call on a model of its own, not timed, builds the native kernel where there is one
    (as the reference is compiled before it is timed)."""
    n = len(p["low"])

    def network() -> LWPRInverse:
        return LWPRInverse(n, p["y"].shape[1], p["low"], p["high"], input="generic", qdot_scale=p["qdot_scale"],
                           max_units=2000, **sdsnet_kwargs(p, kind)).double()  # fmt: skip

    x, y = torch.from_numpy(p["x"]), torch.from_numpy(p["y"])
    learnt, spent = 0, 0.0
    with torch.no_grad():
        network().learn(x[:1, :n], x[:1, n:], y[:1])
        net = network()
        # the batches cut before the clock starts (the reference's driver is handed pointers into one array)
        batches = [(x[i : i + batch, :n], x[i : i + batch, n:], y[i : i + batch]) for i in range(0, x.shape[0], batch)]
        for q, qdot, u in batches:
            t0 = time.perf_counter()
            net.learn(q, qdot, u)
            spent += time.perf_counter() - t0
            learnt += q.shape[0]
            if seconds is not None and spent > seconds:
                break
        xt = torch.from_numpy(p["xt"])
        pred = net(xt[:, :n], xt[:, n:]).numpy()
    full = learnt == x.shape[0]
    return {"nmse": nmse(pred, p["yt"]) if full else None, "units": int(net.num_units()),
            "pairs_per_s": learnt / spent, "pairs": learnt}  # fmt: skip


def measure(
    path: Path | str,
    problems: list[str],
    batches: list[int],
    seed: int = 0,
    seconds: float = 120.0,
    say=print,  # noqa: ANN001 - a print-like callable
    settings: tuple[str, ...] = SETTINGS,
    repeat: int = 9,
) -> list[dict]:
    """Every row: ``{"problem", "impl", "batch", "nmse", "units", "pairs_per_s"}`` (and ``"pairs"`` learnt,
    ``"runs"``); ``say`` gets one line per measurement, before it starts and when it is done. A measurement is
    run again, afresh, up to ``repeat`` times while it has taken under ``REPEAT_SECONDS`` in all (the cross
    function's runs take 0.05–0.2 s each, and a process's first runs are up to 2× slower than its later ones):
    ``pairs_per_s`` is the median of the runs, the accuracy that of the first (every run learns the same)."""
    ref = build_reference(path)
    rows = []
    plan = [(name, impl, b) for name in problems for impl, b in
            [("reference", 1)] + [(f"sdsnet {k}", b) for b in batches for k in settings]]  # fmt: skip
    cache: dict[str, dict] = {}
    for k, (name, impl, b) in enumerate(plan):
        say(f"[lwpr {k + 1}/{len(plan)}] {name}: {impl}, batch {b} ...")
        p = cache.setdefault(name, problem_cross(seed) if name == "cross" else problem_arm7(seed))
        t0 = time.perf_counter()
        runs = []
        while not runs or (len(runs) < repeat and time.perf_counter() - t0 < REPEAT_SECONDS):
            runs.append(run_reference(ref, p) if impl == "reference" else run_sdsnet(p, b, impl.split()[-1], seconds))
        r = {**runs[0], "pairs_per_s": statistics.median(run["pairs_per_s"] for run in runs), "runs": len(runs)}
        rows.append({"problem": name, "impl": impl, "batch": b, **r})
        nm = "—" if r["nmse"] is None else f"{r['nmse']:.4f}"
        say(f"[lwpr {k + 1}/{len(plan)}] {name}: {impl}, batch {b}: nMSE {nm}, {r['units']} fields, "
            f"{r['pairs_per_s']:.3g} pairs/s ({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help=f"a checkout of the reference LWPR library ({GET})")
    parser.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=PROBLEMS)
    parser.add_argument("--batch", nargs="+", type=int, default=[1, 64, 1024], help="sdsnet's batch sizes")
    parser.add_argument("--seconds", type=float, default=120.0,
                        help="batch 1 learns for at most this long (no nMSE if it stops early)")  # fmt: skip
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=SETTINGS, help="sdsnet's rows")
    parser.add_argument("--repeat", type=int, default=9, help="runs of a measurement under 20 s (median pairs/s)")
    parser.add_argument("--out", default="lwpr_reference.json")
    args = parser.parse_args()
    if min(args.batch) < 1 or not args.seconds > 0 or args.repeat < 1:
        parser.error("every --batch must be >= 1, --seconds > 0 and --repeat >= 1")
    torch.set_num_threads(1)  # the reference runs on one thread
    try:
        rows = measure(args.path, args.problems, args.batch, seconds=args.seconds, settings=tuple(args.settings),
                       repeat=args.repeat)  # fmt: skip
    except ValueError as exc:
        parser.exit(2, f"error: {exc}\n")
    assert all(math.isfinite(r["pairs_per_s"]) for r in rows)
    Path(args.out).write_text(json.dumps({"lwpr_reference": rows}, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
