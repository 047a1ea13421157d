"""When and how a rollout compiles its control interval (``sim.compile: auto | true | false``).

One control interval — measurement, controller step, the ``control_dt / dt`` substeps of the plant
and the rollout's bookkeeping (error, RMS sum, settle index, divergence mask) — is one function of
tensors (``sdsnet.sim.rollout.interval``) with no host synchronisation. ``torch.compile`` turns it into
one fused kernel per batch size (``dynamic=False``), paid once per process and shape; Inductor's FX
graph cache (on by default, ``TORCHINDUCTOR_CACHE_DIR``) makes a second process start faster.

``auto`` compiles only where the work pays for the compile: when the eager rollout is predicted to
take at least ``AUTO_MIN_EAGER_S`` seconds (a model with two constants measured with
``scripts/bench.py`` on the 2-core development machine: the per-interval dispatch cost at N = 1 and
the eager env-step rate at large N; for online learning a third, the update's cost per batch row).
The main job (64 plants, 1200 control intervals of learning) stays eager; a robustness sweep over
10⁶ plants, or learning with 1024 plants over 100 episodes, compiles.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

COMPILE_CHOICES = ("auto", True, False, "aot")

# measured with scripts/bench.py (2 cores, float64, fig3 bioreactor loop, eager path)
EAGER_INTERVAL_S = 1.5e-3  # one control interval at N = 1: per-op dispatch of ~50 substeps
EAGER_ENV_STEPS_PER_S = 1.1e8  # N = 16384: the memory-bound eager rate
AUTO_MIN_EAGER_S = 20.0  # compile when eager would take longer than a compile (~15-25 s cold, less warm)
# online learning: the network's update and the loop's bookkeeping per batch row and control interval
# (learnbench, eager, batch 1024: 6-20 ms a step for RBF, CMAC, LLM, the simulation excluded)
EAGER_LEARN_ROW_S = 1.0e-5

# the generated wrapper's per-call checks of every input's sizes and alignment are most of a call's
# cost at N = 1 (~1 µs per input, 20+ inputs); dynamo's guards already pin shapes and dtypes
INDUCTOR_OPTIONS = {"size_asserts": False, "alignment_asserts": False, "scalar_asserts": False}
RECOMPILE_LIMIT = 64  # shapes x controllers x plants a process may compile before falling back to eager


def check_compile(value: object) -> bool | str:
    """``sim.compile`` as ``"auto"``, ``True``, ``False`` or ``"aot"``; ``ValueError`` naming the allowed values.

    ``aot`` builds the rollout's control interval ahead of time (``sdsnet.sim.aot``: torch.export +
    AOTInductor, ~15 µs an interval at N = 1 instead of ~90 µs, for small batches and long runs); the online
    loop, whose networks change as they learn, treats it as ``true``.
    """
    if isinstance(value, str) and value.lower() in ("auto", "true", "false", "aot"):
        return {"auto": "auto", "true": True, "false": False, "aot": "aot"}[value.lower()]
    if value is None or isinstance(value, bool):
        return "auto" if value is None else value
    raise ValueError(f"sim.compile={value!r} is not known; allowed: auto, true, false, aot")


def predicted_eager_s(batch: int, intervals: int, substeps: int, learning: bool = False) -> float:
    """Seconds the eager rollout of ``batch`` episodes over ``intervals`` control intervals should take
    (``learning``: the online loop, a network's update after every interval)."""
    per_row = substeps / EAGER_ENV_STEPS_PER_S + (EAGER_LEARN_ROW_S if learning else 0.0)
    return intervals * EAGER_INTERVAL_S + batch * intervals * per_row


def use_compiled(
    choice: bool | str, controller: object, batch: int, intervals: int, substeps: int, learning: bool = False
) -> bool:
    """Whether a rollout compiles its interval; ``ValueError`` if ``true`` is asked of a controller that cannot be.

    A controller with ``compilable = False`` (one that learns or draws random numbers inside ``act``)
    runs eagerly under ``auto``.
    """
    choice = check_compile(choice)
    compilable = getattr(controller, "compilable", True)
    if choice in (True, "aot") and not compilable:
        raise ValueError(
            f"sim.compile={str(choice).lower()}: {type(controller).__name__} cannot be compiled (it learns or draws "
            "random numbers inside act); use sim.compile=auto or false"
        )
    if choice == "auto":
        return compilable and predicted_eager_s(batch, intervals, substeps, learning) >= AUTO_MIN_EAGER_S
    return bool(choice)


_COMPILED: dict[int, Callable] = {}


def compiled(fn: Callable) -> Callable:
    """``torch.compile(fn, dynamic=False)``, made once per function and kept for the process."""
    key = id(fn)
    if key not in _COMPILED:
        _COMPILED[key] = torch.compile(fn, dynamic=False, options=INDUCTOR_OPTIONS)
    return _COMPILED[key]


def compile_context():  # noqa: ANN201 - a context manager
    """Dynamo settings for a compiled rollout: room for one graph per batch size, plant and controller."""
    return torch._dynamo.config.patch(recompile_limit=RECOMPILE_LIMIT, accumulated_recompile_limit=4 * RECOMPILE_LIMIT)
