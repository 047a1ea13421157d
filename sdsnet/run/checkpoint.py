"""Checkpoints: tensors and primitives only (``torch.load(..., weights_only=True)``), written atomically.

A checkpoint is data, never code. Reading one (``read_checkpoint``) loads it with
``weights_only=True``, upgrades older format versions (``UPGRADES``) and checks its config
(``check_config_safe``): every ``_target_`` must name a class of ``sdsnet.registry`` in the one
slot where a config may name a class, and no other Hydra key (``_args_``, ``_recursive_``, …) is
allowed. Networks and controllers are rebuilt from the registered classes and the config's plain
values (``rebuild_network``, ``open_checkpoint``), never by importing a name from the file.

Layout (format version 2), a dict of:

* ``format`` ``"sdsnet-checkpoint-v1"`` (the family tag, unchanged since version 1 so that older
  readers still find their keys), ``format_version`` 2, ``version`` and ``sdsnet_version`` (the
  writing sdsnet), ``torch_version``;
* ``config``: the run's resolved config as plain containers;
* ``model_class`` (informational), ``model_state``: the network's tensors (CPU), ``n``, ``m``;
* ``controller_state``: the controller's tensors (may be empty), ``plant_class``: the config's
  plant ``_target_``;
* optional: ``network_region`` (``[low, high]`` of a learned network), ``network_kwargs``
  (constructor arguments a runner passed beyond the config), ``train_state`` (online runs) and
  whatever else the runner adds (tensors and primitives).

Version 1 files are the same without ``format_version``, ``sdsnet_version``, ``torch_version``,
``n`` and ``m``; ``upgrade_v1_to_v2`` adds them on reading.
"""

from __future__ import annotations

import copy
import functools
import itertools
import os
import re
import tempfile
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

import sdsnet
from sdsnet import registry
from sdsnet.control.controllers import Controller
from sdsnet.models.base import InverseModel, LearnedInverse
from sdsnet.perturbations.mismatch import Perturbation
from sdsnet.plants.base import ControlAffinePlant, as_dtype

FORMAT = "sdsnet-checkpoint-v1"  # the family tag of every format version (see the module docstring)
FORMAT_VERSION = 2
REQUIRED = ("config", "model_state", "controller_state", "version")  # in every format version
REQUIRED_V2 = ("format_version", "sdsnet_version", "torch_version", "n", "m")

# config group -> the registry kind its top-level ``_target_`` must be
GROUP_KINDS = {"plant": "plant", "network": "network", "controller": "controller", "perturbation": "perturbation"}
# the only other places that may name a class (config path -> the kind it must be)
SLOT_KINDS = {
    ("experiment",): "experiment",  # the experiment class the kernel runs (optional: v1 configs have none)
    ("controller", "speed_field"): "speed_field",
    ("network", "optimizer"): "optimizer",
    ("task", "perturbation"): "perturbation",  # the plant's evaluation perturbation (conf/task/<plant>.yaml)
    ("experiment", "fel", "network"): "network",  # experiment=compare: the FEL network
    ("experiment", "fel", "network", "optimizer"): "optimizer",
}
PARTIAL_SLOTS = {("network", "optimizer"), ("experiment", "fel", "network", "optimizer")}  # `_partial_: true` ok
# experiment.runner: a function of an sdsnet.run module, ``sdsnet.run.<module>.<function>``
RUNNER = re.compile(r"^sdsnet\.run\.[A-Za-z][A-Za-z0-9_]*\.[A-Za-z][A-Za-z0-9_]*$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
PLAIN = (bool, int, float, str)


class CheckpointError(Exception):
    """A checkpoint that is missing, truncated, corrupted, unsafe or not an sdsnet checkpoint."""


# ------------------------------------------------------------------------------------------ helpers
def _one_line(exc: BaseException, limit: int = 300) -> str:
    """``exc``'s message on one line (its lines joined), at most ``limit`` characters."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    text = " ".join(lines) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _short(value: object, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _dotted(path: tuple) -> str:
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and _IDENT.match(part):
            out += ("." if out else "") + part
        else:
            out += f"[{part!r}]"
    return out or "<config>"


def _check_plain(obj: object, key: str) -> None:
    """Raise ``TypeError`` unless ``obj`` is tensors, primitives and containers of them only."""
    if obj is None or type(obj) in PLAIN or isinstance(obj, torch.Tensor):
        return
    if type(obj) in (list, tuple):
        for i, v in enumerate(obj):
            _check_plain(v, f"{key}[{i}]")
        return
    if type(obj) in (dict, OrderedDict):  # a state_dict is an OrderedDict (weights_only loads it)
        for k, v in obj.items():
            if type(k) not in (str, int):
                raise TypeError(f"checkpoint entry {key}: key {k!r} is not a string or an integer")
            _check_plain(v, f"{key}.{k}")
        return
    raise TypeError(
        f"checkpoint entry {key} is a {type(obj).__module__}.{type(obj).__qualname__}; "
        "a checkpoint holds only tensors, numbers, strings, None, lists and dicts"
    )


def _plain_config(cfg: object) -> dict:
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True)
    return copy.deepcopy(dict(cfg))


# ------------------------------------------------------------------------------------------ safety
def check_config_safe(config: object, source: object) -> None:
    """Refuse (``CheckpointError``, one line) a saved config that would name code.

    The groups ``plant``, ``network``, ``controller``, ``perturbation`` (where present) must have a
    top-level ``_target_`` naming a registered class of that kind (``sdsnet.registry``); a nested
    ``_target_`` is allowed only in the slots of ``SLOT_KINDS``: ``experiment`` (a registered
    experiment class), ``controller.speed_field`` (a registered speed field), ``network.optimizer``
    (a registered optimizer, with ``_partial_: true`` allowed), ``task.perturbation`` (a registered
    perturbation) and compare's ``experiment.fel.network``. Any other
    ``_target_``, ``_args_``, ``_recursive_``, ``_convert_``, ``_partial_`` or other ``_…_`` key, at
    any depth (also inside lists and in other groups), is refused, as is an ``experiment.runner``
    that is not ``sdsnet.run.<module>.<function>``. Nothing is imported or built.
    """
    if not isinstance(config, dict):
        raise CheckpointError(f"checkpoint {source}: the saved config is a {type(config).__name__}, not a mapping")
    for group in GROUP_KINDS:
        if group in config and not (isinstance(config[group], dict) and "_target_" in config[group]):
            raise CheckpointError(f"checkpoint {source}: the saved {group} config has no _target_")
    _walk(config, (), source)
    runner = config.get("experiment", {}).get("runner") if isinstance(config.get("experiment"), dict) else None
    if runner is not None and not (isinstance(runner, str) and RUNNER.match(runner)):
        raise CheckpointError(
            f"checkpoint {source}: experiment.runner={_short(runner)} is not allowed in a checkpoint "
            "(only sdsnet.run.<module>.<function>)"
        )


def _walk(node: object, path: tuple, source: object) -> None:
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(key, str) and len(key) >= 2 and key.startswith("_") and key.endswith("_"):
                _check_special(path, key, value, source)
            _walk(value, (*path, key), source)
    elif isinstance(node, (list, tuple)):
        for i, value in enumerate(node):
            _walk(value, (*path, i), source)


def _check_special(parent: tuple, key: str, value: object, source: object) -> None:
    where = _dotted((*parent, key))
    if key == "_target_":
        kind = (GROUP_KINDS.get(parent[0]) if len(parent) == 1 else None) or SLOT_KINDS.get(parent)
        if kind is None:
            slots = ", ".join([*GROUP_KINDS, *(".".join(s) for s in SLOT_KINDS if len(s) > 1)])
            raise CheckpointError(
                f"checkpoint {source}: {where}={_short(value)} is not allowed in a checkpoint "
                f"(a _target_ may only name a registered sdsnet class in: {slots})"
            )
        if registry.lookup(kind, value) is None:
            raise CheckpointError(
                f"checkpoint {source}: {where}={_short(value)} is not a registered sdsnet {kind} "
                f"(register it with sdsnet.registry.register({kind!r}, cls) to load this checkpoint)"
            )
        return
    if key == "_partial_" and parent in PARTIAL_SLOTS and value is True:
        return
    raise CheckpointError(
        f"checkpoint {source}: {where}={_short(value)} is not allowed in a checkpoint "
        "(a checkpoint is data, never code)"
    )


# ------------------------------------------------------------------------------------------ building
def _kwargs(node: dict) -> dict:
    """A config node's constructor arguments: its plain values (copied), without ``_target_`` / ``_partial_``."""
    return copy.deepcopy({k: v for k, v in node.items() if k not in ("_target_", "_partial_")})


def _construct(kind: str, node: object, key: str, **runtime: object) -> object:
    """The registered ``kind`` class named by ``node['_target_']``, built from ``node``'s plain values."""
    if not isinstance(node, dict):
        raise ValueError(f"{key}: no config")
    cls = registry.lookup(kind, node.get("_target_"))
    if cls is None:
        raise ValueError(f"{key}._target_={node.get('_target_')!r} is not a registered sdsnet {kind}")
    return cls(**{**_kwargs(node), **runtime})


def _optimizer_factory(node: dict) -> Callable:
    """``network.optimizer`` -> ``functools.partial(<registered optimizer>, **values)`` (params come later)."""
    cls = registry.lookup("optimizer", node.get("_target_"))
    if cls is None:
        raise ValueError(f"network.optimizer._target_={node.get('_target_')!r} is not a registered sdsnet optimizer")
    return functools.partial(cls, **_kwargs(node))


def _build_plant(config: dict, device: torch.device | str, dtype: torch.dtype) -> ControlAffinePlant:
    return _construct("plant", config.get("plant"), "plant", dtype=dtype, device=device)


def _build_perturbation(config: dict) -> Perturbation:
    if "perturbation" not in config:
        return Perturbation()
    return _construct("perturbation", config["perturbation"], "perturbation")


def _sizes(data: dict) -> tuple[int, int]:
    """``(n, m)`` of a checkpoint: its own, else those of the saved plant (built from the registry)."""
    if "n" in data and "m" in data:
        return int(data["n"]), int(data["m"])
    plant = _build_plant(data["config"], "cpu", torch.float64)
    return int(plant.n), int(plant.m)


def _region(ckpt: dict) -> tuple[list[float], list[float]]:
    region = ckpt.get("network_region")
    if region is not None:
        return [float(x) for x in region[0]], [float(x) for x in region[1]]
    state = ckpt["model_state"]
    if "region_low" in state and "region_high" in state:
        return state["region_low"].tolist(), state["region_high"].tolist()
    raise ValueError("a learned network needs its operating region (network_region or region_low/high tensors)")


def _dtype_of(config: dict, dtype: torch.dtype | str | None) -> torch.dtype:
    return as_dtype(dtype if dtype is not None else str(config.get("dtype", "float64")))


# ------------------------------------------------------------------------------------------ versions
def upgrade_v1_to_v2(data: dict) -> dict:
    """A format-version-1 checkpoint dict as version 2: ``format_version``, ``sdsnet_version``,
    ``torch_version`` (``None``: v1 did not record it) and ``n``, ``m`` (from the saved plant,
    built through the registry). The input is not changed."""
    out = dict(data)
    out["n"], out["m"] = _sizes(data)
    out["sdsnet_version"] = str(data["version"])
    out.setdefault("torch_version", None)
    out["format_version"] = 2
    return out


# format version k -> the function that turns a version-k dict into a version-(k + 1) dict
UPGRADES: dict[int, Callable[[dict], dict]] = {1: upgrade_v1_to_v2}


def migrate(data: dict, source: object = "<checkpoint>") -> dict:
    """Apply ``UPGRADES`` until ``data`` is at ``FORMAT_VERSION``; ``CheckpointError`` for a newer file."""
    version = data.get("format_version", 1)
    if type(version) is not int or version < 1:
        raise CheckpointError(f"checkpoint {source} has an invalid format_version {_short(version)}")
    if version > FORMAT_VERSION:
        writer = " ".join(str(data.get("sdsnet_version", data.get("version", "?"))).split())[:40]
        raise CheckpointError(
            f"checkpoint {source} has format version {version} (written by sdsnet {writer}); this sdsnet "
            f"{sdsnet.__version__} reads format versions up to {FORMAT_VERSION}: upgrade sdsnet"
        )
    while version < FORMAT_VERSION:
        try:
            data = UPGRADES[version](data)
        except CheckpointError:
            raise
        except Exception as exc:  # noqa: BLE001 - any failure of an upgrade is a bad file
            raise CheckpointError(
                f"checkpoint {source}: cannot upgrade from format version {version}: {_one_line(exc)}"
            ) from exc
        version = data["format_version"]
    return data


# ------------------------------------------------------------------------------------------ writing
def save_checkpoint(path: Path | str, payload: dict) -> Path:
    """Write ``payload`` (plus format, format version and package versions) to ``path`` atomically.

    ``payload`` must hold only tensors, containers and primitives (``TypeError`` naming the entry
    otherwise, before anything is written); the file appears complete or not at all (temp file in
    the same folder, fsync, rename), and a failure leaves no file behind.
    """
    path = Path(path)
    full = {"format": FORMAT, **payload}
    full.update(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        version=sdsnet.__version__,
        sdsnet_version=sdsnet.__version__,
        torch_version=str(torch.__version__),
    )
    for key, value in full.items():
        _check_plain(value, str(key))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(full, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_run_checkpoint(
    path: Path | str,
    cfg: object,
    network: InverseModel,
    controller_state: dict[str, torch.Tensor] | None = None,
    *,
    plant: ControlAffinePlant | None = None,
    network_region: tuple[list[float], list[float]] | list[list[float]] | None = None,
    network_kwargs: dict | None = None,
    **extra: object,
) -> Path:
    """Write a run's checkpoint: the resolved config, the network's class, tensors (on the CPU) and
    sizes, the controller's state, the plant class and any ``extra`` entries (tensors and primitives).

    ``plant`` (optional) is checked to have the network's sizes. ``network_region`` defaults to a
    learned network's own region. ``network_kwargs``: constructor arguments the runner passed
    beyond the config (plain values, e.g. a PDA map's ``anneal_steps``), used when rebuilding.
    """
    config = _plain_config(cfg)
    n, m = int(network.n), int(network.m)
    if plant is not None and (int(plant.n), int(plant.m)) != (n, m):
        raise ValueError(
            f"checkpoint: the network has n={n}, m={m} but the plant {type(plant).__name__} has "
            f"n={plant.n}, m={plant.m}"
        )
    if network_region is None and isinstance(network, LearnedInverse):
        network_region = (network.region_low.tolist(), network.region_high.tolist())
    plant_cfg = config.get("plant")
    payload: dict = {
        "config": config,
        "model_class": registry.canonical_name(type(network)),
        "model_state": {k: v.detach().cpu().clone() for k, v in network.state_dict().items()},
        "controller_state": {k: v.detach().cpu().clone() for k, v in (controller_state or {}).items()},
        "plant_class": plant_cfg.get("_target_") if isinstance(plant_cfg, dict) else None,
        "n": n,
        "m": m,
    }
    if network_region is not None:
        payload["network_region"] = [[float(x) for x in network_region[0]], [float(x) for x in network_region[1]]]
    if network_kwargs:
        payload["network_kwargs"] = copy.deepcopy(dict(network_kwargs))
    payload.update(extra)
    return save_checkpoint(path, payload)


run_checkpoint = write_run_checkpoint  # the name the runners call


# ------------------------------------------------------------------------------------------ reading
def read_checkpoint(path: Path | str) -> dict:
    """Load, upgrade and check a checkpoint file; ``CheckpointError`` with a one-line reason otherwise.

    ``weights_only=True`` (no code runs while loading); an older format version is upgraded to
    ``FORMAT_VERSION``, a newer one refused; the config must pass ``check_config_safe``. Returns the
    version-2 dict (module docstring) with ``source``, the path as a string, added.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for truncated / foreign files
        text = str(exc).strip()
        reason = text.splitlines()[0].split(". ")[0] if text else type(exc).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read (truncated, corrupted or not a torch file): {reason}"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not an sdsnet checkpoint (expected format {FORMAT!r})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} is incomplete: missing {missing}")
    for key in ("model_state", "controller_state"):
        state = data[key]
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise CheckpointError(f"checkpoint {path} is corrupted: {key} is not a mapping name -> tensor")
    check_config_safe(data["config"], path)  # before an upgrade builds anything from it
    data = migrate(data, path)
    check_config_safe(data["config"], path)
    if "n" not in data or "m" not in data:  # written by save_checkpoint without sizes
        try:
            data["n"], data["m"] = _sizes(data)
        except Exception as exc:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {path}: cannot tell n and m: {_one_line(exc)}") from exc
    missing = [k for k in REQUIRED_V2 if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} is incomplete: missing {missing}")
    data["source"] = str(path)  # not stored: where it was read from, for the messages of the rebuilders
    return data


load_checkpoint = read_checkpoint  # the dict reader under its old name (sdsnet.load_checkpoint is open_checkpoint)


def load_network_state(network: InverseModel, ckpt: dict, source: object | None = None) -> InverseModel:
    """Load ``ckpt["model_state"]`` into ``network`` (on the network's device; strict).

    Missing or unexpected tensors or wrong shapes: ``CheckpointError`` ``checkpoint <source>: model
    tensors do not fit the network: ...`` (one line; ``source`` defaults to ``ckpt["source"]``).
    Returns ``network``.
    """
    source = source if source is not None else ckpt.get("source", "<checkpoint>")
    state = ckpt.get("model_state")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"checkpoint {source}: model_state is not a mapping name -> tensor")
    ref = next(itertools.chain(network.parameters(), network.buffers()), None)
    device = ref.device if ref is not None else torch.device("cpu")
    try:
        network.load_state_dict({k: v.to(device) for k, v in state.items()})
    except Exception as exc:  # noqa: BLE001 - RuntimeError, KeyError or a model's own resize errors
        raise CheckpointError(f"checkpoint {source}: model tensors do not fit the network: {_one_line(exc)}") from exc
    return network


def rebuild_network(
    ckpt: dict,
    device: torch.device | str = "cpu",
    dtype: torch.dtype | str | None = None,
    *,
    source: object | None = None,
) -> InverseModel:
    """The checkpoint's network, rebuilt from the registry and its tensors loaded (in eval mode).

    A learned network is ``cls(n, m, region_low, region_high, **hyper-parameters)`` with the
    optimizer slot as a partial of the registered optimizer (plus the saved ``network_kwargs``);
    any other network (the analytic inverse) gets ``plant=`` the saved plant as the saved
    perturbation's model believes it. ``dtype`` ``None``: the run's ``config["dtype"]``. ``source``
    (for messages) defaults to ``ckpt["source"]`` (set by ``read_checkpoint``).
    """
    source = source if source is not None else ckpt.get("source", "<checkpoint>")
    config = ckpt.get("config")
    check_config_safe(config, source)  # also when ckpt did not come from read_checkpoint
    net_cfg = config.get("network")
    if not isinstance(net_cfg, dict):
        raise CheckpointError(f"checkpoint {source} has no network config")
    try:
        dtype_ = _dtype_of(config, dtype)
        device_ = torch.device(device)
        cls = registry.lookup("network", net_cfg["_target_"])
        hyper = _kwargs(net_cfg)
        if issubclass(cls, LearnedInverse):
            if isinstance(hyper.get("optimizer"), dict):
                hyper["optimizer"] = _optimizer_factory(net_cfg["optimizer"])
            hyper.update(copy.deepcopy(ckpt.get("network_kwargs") or {}))
            n, m = _sizes(ckpt)
            low, high = _region(ckpt)
            network = cls(n=n, m=m, region_low=low, region_high=high, **hyper)
        else:
            nominal = _build_plant(config, device_, dtype_)
            perturbation = _build_perturbation(config)
            perturbation.validate(nominal)
            hyper.update(copy.deepcopy(ckpt.get("network_kwargs") or {}))
            network = cls(plant=perturbation.model_plant(nominal), **hyper)
        network = network.to(device=device_, dtype=dtype_)
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - a constructor's ValueError / TypeError, a bad device
        raise CheckpointError(f"checkpoint {source}: the network cannot be rebuilt: {_one_line(exc)}") from exc
    load_network_state(network, ckpt, source)
    return network.eval()


def load_network(
    path: Path | str, device: torch.device | str = "cpu", dtype: torch.dtype | str | None = None
) -> InverseModel:
    """The network of the checkpoint at ``path``, ready to evaluate (``sdsnet.load_network``)."""
    return rebuild_network(read_checkpoint(path), device, dtype, source=path)


@dataclass
class Checkpoint:
    """A checkpoint's objects (``sdsnet.load_checkpoint``).

    ``network``: the rebuilt network (eval mode); ``controller``: the saved controller config built
    around it with ``config["sim"]["control_dt"]`` and the plant's actuator box (``None`` if the
    run had no controller config; call ``reset(q0)`` before ``act``); ``plant``: the nominal plant
    of the saved config; ``controller_state``: the controller's tensors at the end of the run.
    """

    path: Path
    config: dict
    network: InverseModel
    controller: Controller | None
    plant: ControlAffinePlant
    format_version: int
    sdsnet_version: str
    torch_version: str | None
    train_state: dict | None
    controller_state: dict
    n: int
    m: int
    network_region: list | None = None


def _build_controller(config: dict, network: InverseModel, plant: ControlAffinePlant) -> Controller | None:
    node = config.get("controller")
    if node is None:
        return None
    kwargs: dict = {}
    field = node.get("speed_field")
    if isinstance(field, dict):
        kwargs["speed_field"] = _construct("speed_field", field, "controller.speed_field")
    sim = config.get("sim")
    if not isinstance(sim, dict) or "control_dt" not in sim:
        raise ValueError("the saved config has no sim.control_dt")
    rest = {k: v for k, v in node.items() if k != "speed_field"}
    return _construct(
        "controller",
        rest,
        "controller",
        model=network,
        control_dt=float(sim["control_dt"]),
        u_low=plant.u_low,
        u_high=plant.u_high,
        **kwargs,
    )


def open_checkpoint(
    path: Path | str, device: torch.device | str = "cpu", dtype: torch.dtype | str | None = None
) -> Checkpoint:
    """Read the checkpoint at ``path`` and rebuild its network, controller and nominal plant
    (``sdsnet.load_checkpoint``); ``CheckpointError`` with a one-line reason otherwise."""
    data = read_checkpoint(path)
    network = rebuild_network(data, device, dtype, source=path)
    config = data["config"]
    try:
        plant = _build_plant(config, torch.device(device), _dtype_of(config, dtype))
        controller = _build_controller(config, network, plant)
    except Exception as exc:  # noqa: BLE001
        reason = _one_line(exc)
        raise CheckpointError(f"checkpoint {path}: the plant or controller cannot be rebuilt: {reason}") from exc
    return Checkpoint(
        path=Path(path),
        config=config,
        network=network,
        controller=controller,
        plant=plant,
        format_version=int(data["format_version"]),
        sdsnet_version=str(data["sdsnet_version"]),
        torch_version=None if data["torch_version"] is None else str(data["torch_version"]),
        train_state=data.get("train_state"),
        controller_state=data["controller_state"],
        n=int(data["n"]),
        m=int(data["m"]),
        network_region=data.get("network_region"),
    )


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "UPGRADES",
    "Checkpoint",
    "CheckpointError",
    "check_config_safe",
    "load_checkpoint",
    "load_network",
    "load_network_state",
    "migrate",
    "open_checkpoint",
    "read_checkpoint",
    "rebuild_network",
    "run_checkpoint",
    "save_checkpoint",
    "upgrade_v1_to_v2",
    "write_run_checkpoint",
]
