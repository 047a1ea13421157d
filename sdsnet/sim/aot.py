"""The rollout's control interval compiled ahead of time (``sim.compile: aot``): torch.export + AOTInductor.

A ``torch.compile``-d interval costs ~90 µs a call at N = 1 on the 2-core development machine, ~60
of them dynamo's guards and the AOT-autograd and Inductor wrappers, whatever the batch. Here
``interval`` is exported once per plant, controller and input layout as a graph of tensors only (the
plant's and controller's tensors are constants of that graph, the controller's episode state an
input and an output), built into a shared library by AOTInductor and called through its C++ runner:
~15 µs an interval at N = 1, kernel included. The kernels are Inductor's, so large batches run as
fast as under ``torch.compile``.

Paid once: a build takes ~15-25 s; the library (~2 MB) is kept on disk (``$SDSNET_AOT_CACHE``,
default ``~/.cache/sdsnet/aot``, the ``MAX_CACHED`` most recently used) under a hash of the exported
graph, its constants, the torch version and the machine (CPU vector ISA, GPU), so a second process
only exports (~1-3 s) and loads it. In a process a built interval is reused for any plant and
controller that hold the same values (``Fingerprint``: the tensors the graph took as constants, and
every Python number, flag and string in them, compared once per rollout), the same objects or new
ones built alike. The controller's episode state — for SDS ``w``, ``q_prev``
and the gain Λ — is an input, so another Λ reuses the build; another plant or model parameter is
another graph and builds again, and a plant schedule that swaps the plant mid-rollout
(``plant_schedule``) builds one interval per plant it swaps in, up to ``MAX_BUILDS_PER_ROLLOUT``
(after that the rollout's remaining intervals run eagerly, with a warning).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import platform
import types
import uuid
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import torch
from torch import Tensor, nn

CACHE_ENV = "SDSNET_AOT_CACHE"
AOT_OPTIONS = {"aot_inductor.use_runtime_constant_folding": True}  # folding 0-d constants at build time fails in 2.13
_MAX_BUILT = 64  # intervals kept per process (plants x controllers x layouts)
MAX_CACHED = 128  # libraries kept on disk (~2 MB each), the least recently used removed first
MAX_BUILDS_PER_ROLLOUT = 4  # arm_grasp swaps in 3 plants; a drift would build at every instant


def cache_dir() -> Path:
    """Where built intervals are kept: ``$SDSNET_AOT_CACHE`` or ``~/.cache/sdsnet/aot``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "sdsnet" / "aot")


_SCALARS = (bool, int, float, complex, str, bytes, type(None), torch.dtype, torch.device)
_BY_IDENTITY = (type, types.ModuleType, types.FunctionType, types.MethodType, types.BuiltinFunctionType)
_BY_IDENTITY += (functools.partial,)


class _Same:
    """A leaf compared by identity (a function, a class, an object without attributes to look into)."""

    __slots__ = ("obj",)

    def __init__(self, obj: object) -> None:
        self.obj = obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Same) and other.obj is self.obj

    __hash__ = None


def _leaves(obj: object, seen: set[int], skip: frozenset[str] = frozenset()) -> Iterator[object]:
    """What an exported graph may bake in from ``obj``: its tensors (as themselves) and its Python
    values, recursively through every object's attributes and containers (what has no attributes to
    look into is a ``_Same``, compared by identity); ``skip``: ``obj``'s own buffers left out."""
    if isinstance(obj, (Tensor, *_SCALARS)):
        yield obj
        return
    if isinstance(obj, (set, frozenset)) and all(isinstance(x, _SCALARS) for x in obj):
        yield type(obj)
        yield tuple(sorted(obj, key=repr))
        return
    if isinstance(obj, _BY_IDENTITY) or not hasattr(obj, "__dict__") and not isinstance(obj, (list, tuple, dict)):
        yield _Same(obj)
        return
    if id(obj) in seen:
        yield _Same(obj)  # a second path to one object: the same object must be there again
        return
    seen.add(id(obj))
    yield type(obj)
    if isinstance(obj, (list, tuple)):
        yield len(obj)
        for item in obj:
            yield from _leaves(item, seen)
        return
    items = obj.items() if isinstance(obj, dict) else vars(obj).items()
    yield len(items)
    for key, value in sorted(items, key=lambda kv: str(kv[0])):
        if key not in skip:
            yield str(key)
            yield from _leaves(value, seen, skip if key == "_buffers" else frozenset())


def _same_value(a: object, b: object) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and a != a:  # NaN is NaN
        return b != b
    return bool(a == b)


def _same_tensor(a: Tensor, b: Tensor) -> bool:
    if a.dtype != b.dtype or a.device != b.device or a.shape != b.shape:
        return False
    if torch.equal(a, b):
        return True
    nan = a.is_floating_point() and torch.equal(a.isnan(), b.isnan())
    return nan and torch.equal(a.nan_to_num(0.0), b.nan_to_num(0.0))


class Fingerprint:
    """What a plant and a controller hold that an exported graph depends on, by value.

    The tensors the graph took as constants (``lifted``: their ids) are kept as copies and compared
    by value (NaN equal to NaN); every other tensor — caches, learning-only state — by dtype, device
    and shape; every Python number, flag and string by value; functions, classes and objects with no
    attributes by identity. ``matches(plant, controller)``: a graph exported from the ones
    fingerprinted gives the same numbers for these, the same objects or new ones built alike.
    """

    def __init__(self, plant: object, controller: nn.Module, lifted: set[int]) -> None:
        self.leaves = [
            (x.detach().clone() if id(x) in lifted else (x.dtype, x.device, x.shape)) if isinstance(x, Tensor) else x
            for x in self._collect(plant, controller)
        ]

    @staticmethod
    def _collect(plant: object, controller: nn.Module) -> list[object]:
        return [*_leaves(plant, set()), *_leaves(controller, set(), frozenset(controller.episode_keys))]

    def matches(self, plant: object, controller: nn.Module) -> bool:
        now = self._collect(plant, controller)
        if len(now) != len(self.leaves):
            return False
        for a, b in zip(now, self.leaves):
            if isinstance(a, Tensor):
                if isinstance(b, Tensor) and not _same_tensor(a, b):
                    return False
                if not isinstance(b, Tensor) and b != (a.dtype, a.device, a.shape):
                    return False
            elif isinstance(b, Tensor) or not _same_value(a, b):
                return False
        return True


class _Bound(nn.Module):
    """``fn(plant, controller, *tensors, *statics)`` as a module of tensors only: the controller's
    episode state (``keys``) is an input and an output, the plant and controller are not submodules
    (their tensors become constants of the exported graph)."""

    def __init__(self, fn: Callable, plant: object, controller: nn.Module, keys: tuple[str, ...], statics: tuple):
        super().__init__()
        self._fixed = (fn, plant, controller, keys, statics)

    def forward(self, *tensors: Tensor | None) -> tuple[Tensor, ...]:
        fn, plant, controller, keys, statics = self._fixed
        n_state = len(keys)
        loop, state = tensors[: len(tensors) - n_state], tensors[len(tensors) - n_state :]
        saved = {key: controller._buffers.get(key) for key in controller.episode_keys}
        try:
            for key, value in zip(keys, state):
                controller._buffers[key] = value
            out = fn(plant, controller, *loop, *statics)
            new_state = tuple(controller._buffers[key] for key in keys)
            late = [k for k in controller.episode_keys if k not in keys and controller._buffers.get(k) is not None]
        finally:
            controller._buffers.update(saved)  # every episode key, the unset ones too: nothing traced stays
        if late:
            raise ValueError(f"{type(controller).__name__} sets its episode state {late} inside the interval")
        return (*out, *new_state)


def _meta(x: Tensor | None) -> tuple:
    return None if x is None else (tuple(x.shape), x.stride(), str(x.dtype), str(x.device))


def _device_index(metas: tuple) -> int:
    """The CUDA device the inputs are on (-1: none, the CPU)."""
    devices = {m[3] for m in (*metas[0], *metas[2]) if m is not None and m[3].startswith("cuda")}
    return torch.device(min(devices)).index or 0 if devices else -1


def _machine(metas: tuple) -> str:
    """What a library is built for beyond the graph: the CPU's architecture and vector ISA, the GPU's."""
    from torch._inductor.cpu_vec_isa import pick_vec_isa

    index = _device_index(metas)
    gpu = f"cuda {torch.version.cuda} sm {torch.cuda.get_device_capability(index)}" if index >= 0 else "cpu"
    return f"{platform.machine()}|{pick_vec_isa()}|{gpu}"


def _package_key(program: torch.export.ExportedProgram, metas: tuple) -> str:
    digest = hashlib.sha256()
    named = [f"{x.__module__}.{x.__qualname__}" if callable(x) else x for x in metas[-1]]  # no addresses
    digest.update(f"{torch.__version__}|{_machine(metas)}|{sorted(AOT_OPTIONS.items())}|".encode())
    digest.update(f"{metas[:-1]}|{named}|".encode())
    digest.update(program.graph_module.code.encode())
    for name, value in sorted({**program.constants, **program.state_dict}.items()):
        if isinstance(value, Tensor):
            flat = value.detach().to("cpu").contiguous().reshape(-1)
            digest.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
            digest.update(flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b"")
    return digest.hexdigest()[:40]


def _build(program: torch.export.ExportedProgram, metas: tuple) -> Callable[[list[Tensor]], list[Tensor]]:
    """The runner of ``program``'s AOTInductor library, from the disk cache or built into it."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{_package_key(program, metas)}.pt2"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch 2.13's own pytree deprecation, once per load
        return _build_or_load(program, path, _device_index(metas))


def _prune(folder: Path, keep: Path) -> None:
    """Remove the least recently used libraries beyond ``MAX_CACHED`` (never ``keep``)."""
    built = sorted(folder.glob("*.pt2"), key=lambda p: p.stat().st_mtime if p.exists() else 0.0, reverse=True)
    for old in [p for p in built if not p.name.endswith(".tmp.pt2")][MAX_CACHED:]:
        if old != keep:
            old.unlink(missing_ok=True)


def _build_or_load(program: torch.export.ExportedProgram, path: Path, device: int) -> Callable[[list], list]:
    if path.exists():
        try:
            run = torch._inductor.aoti_load_package(str(path), device_index=device).loader.run
            os.utime(path)  # recently used: the last to be pruned
            return run
        except Exception:  # noqa: BLE001 - a damaged or foreign file in the cache: built again below
            path.unlink(missing_ok=True)
    folder = path.parent
    if not path.exists():
        tmp = folder / f"{path.stem}.{uuid.uuid4().hex}.tmp.pt2"  # one per builder (a sweep's jobs may race)
        try:
            options = dict(AOT_OPTIONS)  # a copy: the build adds to the dict it is given
            torch._inductor.aoti_compile_and_package(program, package_path=str(tmp), inductor_configs=options)
            os.replace(tmp, path)  # whole or not at all: a failed build leaves nothing under the final name
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        _prune(folder, keep=path)
    return torch._inductor.aoti_load_package(str(path), device_index=device).loader.run


@dataclasses.dataclass(eq=False)
class _Built:
    """One built interval: the plant and controller it last ran for (in rollout ``rollout``), what it
    was built for (``metas``: input layouts, episode keys, static arguments; ``fingerprint``), and its runner."""

    plant: object
    controller: nn.Module
    metas: tuple
    keys: tuple[str, ...]
    fingerprint: Fingerprint
    run: Callable[[list[Tensor]], list[Tensor]]
    rollout: int


class AotInterval:
    """A drop-in for ``sdsnet.sim.rollout.interval`` that runs it as an AOTInductor-built kernel.

    ``fn`` is the interval function (``plant, controller, *tensors, *statics``; the first
    ``n_tensors`` positional arguments after the plant and controller are tensors or ``None``, the
    rest Python values). Call it with the same arguments: it exports and builds on the first call for
    each plant/controller/layout (the controller's episode state must be set by then: the rollout's
    first interval runs eagerly) and writes the controller's new episode state back after each call.

    A built kernel assumes the shapes, strides and dtypes it was built for, so they are compared on
    the first two calls after ``start()`` (a rollout) and ``new_phase()`` (new set-point tensors) and
    whenever the plant or controller object changes; between those the loop feeds the kernel its own
    outputs. A kernel built for other plant and controller objects is reused where they hold the same
    values (``Fingerprint``, compared once per rollout and object pair). A rollout that would build
    more than ``MAX_BUILDS_PER_ROLLOUT`` kernels (a plant schedule that changes a parameter at every
    instant, such as a drift) runs its remaining intervals eagerly, with a warning.
    """

    def __init__(self, fn: Callable, n_tensors: int) -> None:
        self.fn, self.n_tensors = fn, n_tensors
        self._built: list[_Built] = []
        self._last: _Built | None = None
        self._rollout, self._check = 0, 2
        self.builds = 0  # intervals exported and then built, or loaded from the disk cache
        self._rollout_builds, self._eager_rest = 0, False

    def start(self) -> None:
        """A new rollout: the plant's and controller's contents are compared again before use."""
        self._rollout += 1
        self._check, self._last = 2, None
        self._rollout_builds, self._eager_rest = 0, False

    def new_phase(self) -> None:
        """New input tensors (set-point, scale, counters): their layout is compared again."""
        self._check = 2

    def _lookup(self, plant: object, controller: nn.Module, loop: tuple, statics: tuple) -> _Built | None:
        keys = tuple(k for k in controller.episode_keys if controller._buffers.get(k) is not None)
        state = tuple(_meta(controller._buffers[k]) for k in keys)
        metas = (tuple(_meta(x) for x in loop), keys, state, statics)
        for built in self._built:
            if built.metas != metas:
                continue
            if built.plant is plant and built.controller is controller and built.rollout == self._rollout:
                return built
            if built.fingerprint.matches(plant, controller):
                built.plant, built.controller, built.rollout = plant, controller, self._rollout
                return built
        if self._rollout_builds >= MAX_BUILDS_PER_ROLLOUT:
            warnings.warn(
                f"sim.compile=aot: this rollout's plant changed {MAX_BUILDS_PER_ROLLOUT} times (a build each); "
                "its remaining intervals run eagerly (sim.compile=true follows changing parameters without rebuilds)",
                stacklevel=3,
            )
            return None
        self._rollout_builds += 1
        example = (*loop, *(controller._buffers[k] for k in keys))
        bound = _Bound(self.fn, plant, controller, keys, statics)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # export's notes on lifted constants and deprecations
                program = torch.export.export(bound, example, strict=False)
            run = _build(program, metas)
        except Exception as error:  # noqa: BLE001 - any failure to export or build is the user's to know
            raise RuntimeError(
                f"sim.compile=aot: the control interval of {type(plant).__name__} under "
                f"{type(controller).__name__} could not be exported and built ({type(error).__name__}: {error}); "
                "use sim.compile=true (torch.compile) or false"
            ) from error
        self.builds += 1
        lifted = {id(t) for t in (*program.constants.values(), *program.state_dict.values()) if isinstance(t, Tensor)}
        built = _Built(plant, controller, metas, keys, Fingerprint(plant, controller, lifted), run, self._rollout)
        self._built = [*self._built[-(_MAX_BUILT - 1) :], built]
        return built

    def __call__(self, plant: object, controller: nn.Module, *args: object) -> tuple[Tensor, ...]:
        if self._eager_rest:
            return self.fn(plant, controller, *args)
        loop, statics = args[: self.n_tensors], args[self.n_tensors :]
        last = self._last
        if self._check or last is None or last.plant is not plant or last.controller is not controller:
            last = self._last = self._lookup(plant, controller, loop, statics)
            self._check = max(0, self._check - 1)
            if last is None:
                self._eager_rest = True
                return self.fn(plant, controller, *args)
        keys, run = last.keys, last.run
        buffers = controller._buffers
        inputs = [x for x in loop if x is not None] if loop[-1] is None else list(loop)  # a None: no noise
        inputs += [buffers[k] for k in keys]
        out = run(inputs)
        n_out = len(out) - len(keys)
        for key, value in zip(keys, out[n_out:]):
            buffers[key] = value
        return tuple(out[:n_out])
