"""The package's layers, read from its imports: every import points down.

Each folder of ``cpsmc/`` is a layer with a rank (:data:`RANKS`); a module may
import its own layer and layers of a lower rank, never a higher one nor
another layer of the same rank. Imports inside functions count as much as
those at the top, and so do the ``"module:attr"`` targets of a registry's
lazy entries and of ``importlib.import_module``. No module takes part in an
import cycle; the science layers never import Hydra or OmegaConf; the report
reads files and imports no engine, config or study, not even through the
modules it imports.

Entry points (``pyproject.toml``) are not imports: they are how a registry
finds what registers with it, cpsmc's own studies and carts as a plug-in's,
the one way a lower layer reaches code above it.
"""

from __future__ import annotations

import ast
import collections
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "cpsmc"

#: layer (the folder under cpsmc/, or hal.can) → rank; imports go to a lower rank.
RANKS = {
    "common": 0, "numerics": 1, "core": 2, "controllers": 3, "plants": 3, "hal": 4, "hal.can": 5,
    "engine": 6, "io": 6, "config": 7, "analysis": 8, "studies": 9, "app": 10, "gym": 11, "tools": 11,
    "commands": 12,  # cpsmc/<command>.py: python -m cpsmc.report and the others
}
SCIENCE = ("common", "numerics", "core", "controllers", "plants")
#: what the report (analysis) must not import: it reads files.
NOT_FROM_ANALYSIS = ("engine", "config", "studies", "app", "hal", "hal.can", "plants")
#: ... and must not reach through the modules it imports: the engines and what builds them.
ENGINES = ("engine", "config", "studies", "app")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))
           if not {"conf", "cart"} & set(p.relative_to(PACKAGE).parts[:1])}


def layer(module: str) -> str:
    """The layer of a cpsmc module: its folder ("hal.can" for cpsmc/hal/can), "commands"
    for a module beside cpsmc/__init__.py, "root" for cpsmc itself (the lazy facade)."""
    parts = module.split(".")[1:]
    if not parts:
        return "root"
    if parts[:2] == ["hal", "can"]:
        return "hal.can"
    if len(parts) == 1 and MODULES[module].parent == PACKAGE and MODULES[module].name != "__init__.py":
        return "commands"
    return parts[0]


def _internal(target: str) -> str | None:
    """The cpsmc module that ``target`` (a dotted name) names, or None."""
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def imports(module: str) -> list[tuple[str, int, bool, str]]:
    """(imported cpsmc module, line, inside a function, the names taken) of one module."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    found = []
    for node in ast.walk(tree):
        inner = id(node) in in_function
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append((alias.name, node.lineno, inner, ""))
        elif isinstance(node, ast.ImportFrom) and node.level:
            found.append((f"relative import (level {node.level})", node.lineno, inner, ""))
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                found.append((full if full in MODULES else node.module, node.lineno, inner, alias.name))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("cpsmc."):
            target = node.value.split(":")[0]  # "cpsmc.hal.sim:SimCart" (a lazy registry entry)
            if ":" in node.value and target in MODULES:
                found.append((target, node.lineno, True, ""))
        elif (isinstance(node, ast.Call)
              and getattr(node.func, "attr", getattr(node.func, "id", "")) in ("import_module", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            found.append((node.args[0].value, node.lineno, True, ""))
    return [(m, line, inner, names) for name, line, inner, names in found
            if name.split(".")[0] in ("cpsmc", "hydra", "omegaconf") or name.startswith("relative")
            for m in [name if not name.startswith("cpsmc") else _internal(name)] if m and m != module]


@functools.cache
def graph() -> dict[str, list[tuple[str, int, bool, str]]]:
    """Every module's imports (:func:`imports`), parsed once, when a test first asks."""
    return {m: imports(m) for m in MODULES}


def test_the_map_of_layers_covers_every_folder():
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders <= set(RANKS), f"a folder without a rank: {sorted(folders - set(RANKS))}"
    for folder in folders | {"hal/can"}:
        init = PACKAGE / folder / "__init__.py"
        assert ast.get_docstring(ast.parse(init.read_text())), f"cpsmc/{folder}/__init__.py: says nothing of its layer"


def test_every_import_points_down():
    upward = []
    for module, found in graph().items():
        here = layer(module)
        for target, line, _inner, names in found:
            if target.split(".")[0] != "cpsmc":
                continue
            there = layer(target)
            if there == "root":
                if names != "__version__":
                    upward.append(f"{MODULES[module].relative_to(ROOT)}:{line}: imports {names} from cpsmc's facade")
                continue
            if here == "root" or there == here:
                continue
            if RANKS[there] >= RANKS[here]:
                upward.append(f"{MODULES[module].relative_to(ROOT)}:{line}: {here} imports {target} ({there})")
    assert not upward, "\n".join(upward)


def test_imports_are_absolute():
    relative = [f"{MODULES[m].relative_to(ROOT)}:{line}" for m, imps in graph().items()
                for t, line, *_ in imps if t.startswith("relative")]
    assert not relative, f"relative imports (the scan reads absolute ones): {relative}"


def test_the_facade_imports_nothing_when_imported():
    """cpsmc/__init__.py runs on every import of cpsmc: its names load on first
    use. Its one eager import is the guard of numba's cache directory, which
    must run before any of cpsmc's kernels is defined (cpsmc.common.numbacache)."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    eager = [ast.unparse(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert eager == ["from cpsmc.common import numbacache as _numbacache"], eager


def test_the_docs_list_the_layers_in_their_order():
    from cpsmc.tools.docsite import LAYER_ORDER

    layers = [name.replace("/", ".") for name in LAYER_ORDER]
    assert set(layers) == set(RANKS) - {"commands"}
    assert [RANKS[name] for name in layers] == sorted(RANKS[name] for name in layers)


def test_no_module_is_in_an_import_cycle():
    edges = {m: {t for t, *_ in found if t in MODULES and layer(t) != "root"} for m, found in graph().items()}
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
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
                cycles.append(sorted(component))

    for v in edges:
        if v not in index:
            visit(v)
    assert not cycles, cycles


@pytest.mark.parametrize("science", SCIENCE)
def test_the_science_never_imports_hydra_or_omegaconf(science):
    found = [f"{MODULES[m].relative_to(ROOT)}:{line}: {t}" for m, imps in graph().items() if layer(m) == science
             for t, line, *_ in imps if t.split(".")[0] in ("hydra", "omegaconf")]
    assert not found, found


def test_the_report_reads_files_and_imports_no_engine():
    found = [f"{MODULES[m].relative_to(ROOT)}:{line}: {t}" for m, imps in graph().items() if layer(m) == "analysis"
             for t, line, *_ in imps if t.startswith("cpsmc") and layer(t) in NOT_FROM_ANALYSIS]
    assert not found, found
    # nor through what it imports (the module and the chain that reaches an engine)
    seen, todo = {}, [(m, (m,)) for m in MODULES if layer(m) == "analysis"]
    while todo:
        module, chain = todo.pop()
        for target, *_ in graph()[module]:
            if target.startswith("cpsmc") and target in MODULES and target not in seen:
                seen[target] = chain + (target,)
                todo.append((target, seen[target]))
    reached = [" -> ".join(chain) for target, chain in seen.items() if layer(target) in ENGINES]
    assert not reached, reached


def test_the_checker_sees_a_planted_upward_import(tmp_path, monkeypatch):
    """The scan is not vacuous: an upward import inside a function is found."""
    planted = tmp_path / "cpsmc" / "core" / "planted.py"
    planted.parent.mkdir(parents=True)
    planted.write_text("def f():\n    from cpsmc.app.cli import main\n")
    monkeypatch.setitem(MODULES, "cpsmc.core.planted", planted)
    found = imports("cpsmc.core.planted")
    assert ("cpsmc.app.cli", 2, True, "main") in found
    assert RANKS[layer("cpsmc.app.cli")] > RANKS[layer("cpsmc.core.planted")]


def counts() -> dict:
    """The graph's numbers, for the note: modules, internal imports, function-level ones."""
    internal = [(m, t, inner) for m, imps in graph().items() for t, _l, inner, _n in imps if t.startswith("cpsmc")]
    by_layer = collections.Counter(layer(m) for m in MODULES)
    return {"modules": len(MODULES), "imports": len(internal), "in_functions": sum(1 for *_, i in internal if i),
            "layers": dict(by_layer)}


if __name__ == "__main__":
    print(counts())


def _cached_kernels(tree: ast.Module, module: str) -> list[str]:
    """The functions of a module that numba compiles and caches on disk:
    ``@njit(cache=True, ...)``, ``@kernels.jit`` and, in kernels.py, ``@jit``."""
    def cached(dec) -> bool:
        if isinstance(dec, ast.Call):
            name = dec.func.attr if isinstance(dec.func, ast.Attribute) else getattr(dec.func, "id", "")
            return name == "njit" and any(k.arg == "cache" and getattr(k.value, "value", False) for k in dec.keywords)
        if isinstance(dec, ast.Attribute):
            return dec.attr == "jit" and getattr(dec.value, "id", "") == "kernels"
        return isinstance(dec, ast.Name) and dec.id == "jit" and module == "cpsmc.numerics.kernels"

    return [node.name for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef) and any(cached(d) for d in node.decorator_list)]


def test_a_cached_kernel_calls_no_cached_kernel_of_another_file():
    """numba's disk cache sees only a change of the file that defines a kernel:
    a cached kernel compiled with another file's kernel would run that file's
    old code after an edit of it. So no module with cached kernels imports
    another module with cached kernels."""
    cached = {module for module, path in MODULES.items() if _cached_kernels(ast.parse(path.read_text()), module)}
    assert "cpsmc.numerics.kernels" in cached
    offenders = {module: sorted({m for m, *_ in imports(module)} & cached) for module in cached}
    assert {module: found for module, found in offenders.items() if found} == {}
    assert _cached_kernels(ast.parse("@njit(cache=True)\ndef f(): pass\n@kernels.jit\ndef g(): pass\n"), "x") == ["f", "g"]
