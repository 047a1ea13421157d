"""The package's layout as rules over its source (read with ``ast``, nothing imported).

- no import cycle between sdsnet's modules, counting every import: at module level, inside
  functions and under ``TYPE_CHECKING``;
- no import of another module's private name (``from sdsnet.x import _y``);
- function-local imports only for optional dependencies (the extras' packages, and the sdsnet
  modules that need one at import);
- the layers: the kernel (``sdsnet.run``) and the layers below it never import an experiment; the
  layers below the kernel never import the kernel; an experiment imports the kernel and the layers
  below, never another experiment (a subpackage's own modules are one experiment);
- no file over 400 lines.
"""

from __future__ import annotations

import ast
import functools
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sdsnet"
MAX_LINES = 400
# packages of the extras (pyproject.toml) and the sdsnet modules that import one at module level
OPTIONAL = {"gymnasium", "torchrl", "tensordict", "control", "scipy", "submitit", "optuna", "ray", "mujoco"}
# torch's AOTInductor (sim.compile=aot only): its import pulls in the compiler stack, which a run without it never needs
OPTIONAL_PREFIXES = ("torch._inductor",)
OPTIONAL_SDSNET = {"sdsnet.envs", "sdsnet.envs.gym", "sdsnet.envs.torchrl", "sdsnet.interop.control"}
BELOW_KERNEL = (
    "sdsnet.plants", "sdsnet.models", "sdsnet.control", "sdsnet.perturbations", "sdsnet.sim", "sdsnet.analysis",
    "sdsnet.integrators", "sdsnet.geometry", "sdsnet.registry", "sdsnet.interop",
)  # fmt: skip (sdsnet.envs, the gymnasium/TorchRL adapters, sit above the kernel: they load checkpoints)


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The sdsnet module that ``name`` (a module or a name in one) lives in."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


@functools.cache
def _imports(module: str) -> list[tuple[str, str | None, bool, int]]:
    """``(imported module, imported name or None, inside a function, line)`` for each sdsnet import of
    ``module`` and each function-local import of anything."""
    path, is_package = MODULES[module]
    tree = ast.parse(path.read_text())
    package = module if is_package else module.rpartition(".")[0]
    out = []

    def visit(node: ast.AST, local: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    out.append((alias.name, None, inside, child.lineno))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    parts = parts[: len(parts) - (child.level - 1)]
                    base = ".".join([*parts, base] if base else parts)
                for alias in child.names:
                    out.append((base, alias.name, inside, child.lineno))
            visit(child, inside)

    visit(tree, False)
    return out


@functools.cache
def _edges() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for module in MODULES:
        for base, name, _, _ in _imports(module):
            if not base.startswith("sdsnet"):
                continue
            full = f"{base}.{name}" if name else base
            target = _resolve(full if full in MODULES else base)
            if target and target != module:
                graph[module].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return found


def test_the_checker_finds_a_cycle_and_the_modules():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert {"sdsnet.run.experiment", "sdsnet.experiments.learn", "sdsnet.registry"} <= set(MODULES)
    assert "sdsnet.registry" in _edges()["sdsnet.run.experiment"]


def test_no_import_cycles():
    assert _cycles(_edges()) == []


def test_no_private_names_imported_from_another_module():
    bad = [
        f"{module}:{line} imports {name} from {base}"
        for module in MODULES
        for base, name, _, line in _imports(module)
        if base.startswith("sdsnet") and name and name.startswith("_") and not name.startswith("__")
        and f"{base}.{name}" not in MODULES
    ]  # fmt: skip
    assert bad == []


def test_function_local_imports_are_optional_dependencies_only():
    bad = []
    for module in MODULES:
        for base, name, local, line in _imports(module):
            if not local:
                continue
            full = f"{base}.{name}" if name and f"{base}.{name}" in MODULES else base
            if base.split(".")[0] in OPTIONAL or base.startswith(OPTIONAL_PREFIXES) or OPTIONAL_SDSNET & {full, base}:
                continue
            bad.append(f"{module}:{line} imports {full} inside a function")
    assert bad == []


def _experiment_of(module: str) -> str | None:
    """``sdsnet.experiments.<name>`` for a module of that experiment (its subpackage's modules too)."""
    parts = module.split(".")
    return ".".join(parts[:3]) if parts[:2] == ["sdsnet", "experiments"] and len(parts) > 2 else None


def test_layers():
    bad = []
    for module, targets in _edges().items():
        mine = _experiment_of(module)
        for target in targets:
            theirs = _experiment_of(target)
            if theirs and theirs != mine:
                bad.append(f"{module} imports the experiment module {target}")
            if module.startswith(BELOW_KERNEL) and target.startswith(("sdsnet.run", "sdsnet.experiments")):
                bad.append(f"{module} (below the kernel) imports {target}")
    assert bad == []


def test_the_kernel_holds_no_experiment():
    """``sdsnet/run`` defines no registered experiment (``schema_name``) and lists no experiment module."""
    offenders = []
    for module, (path, _) in MODULES.items():
        if module.startswith("sdsnet.run"):
            text = path.read_text()
            if re.search(r'schema_name: ClassVar\[str\] = "[A-Za-z]', text) or "sdsnet.experiments." in "".join(
                line for line in text.splitlines() if line.lstrip().startswith(("from ", "import "))
            ):
                offenders.append(module)
    assert offenders == []


def test_no_file_over_400_lines():
    sizes = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    long = {path: n for path, n in sizes.items() if n > MAX_LINES}
    assert long == {}
