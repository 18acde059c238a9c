"""The layering of the code, read from the imports (ast) of every module of geo6d and verification.

Layers, bottom to top (CONTRIBUTING.md, "Where things live"):

* core — ``geo6d/*.py`` and ``geo6d/metrics``: the numpy maths, kernels and metrics;
* readers — ``geo6d/readers``: the file readers (BOP, YCB-V, the results CSV, targets, images,
  symmetries) (uses core);
* sim — ``geo6d/sim``: simulation: the renderer, procedural objects, the synthetic and
  LM-O-like benchmarks (uses core and readers);
* verification — ``verification/``: the independent checks (uses core, readers, sim);
* nn — ``geo6d/nn``: the torch plug-in: functional twins, rotations, heads, the dense host,
  losses, PoseDataset, batches, the train loop, ddp (uses core, readers, sim);
* app — ``geo6d/app`` and the entry points ``geo6d/cli.py``, ``geo6d/__main__.py``: the
  application: the study and its statistics and curves, eval on frames, scoring, pictures,
  plots and every command line (uses them all).

Rules checked:

1. Directions: each layer imports only from the layers below it (:data:`FORBIDDEN`); nn and
   verification stand side by side and import nothing of each other.
   Function-level (lazy) imports count too, except in the dispatcher ``geo6d/cli.py``.
2. Private names: a module imports an underscore name (``from m import _x``) only from a
   private module (``_m.py``) of its own package or of a package above it; and a private
   module is imported only from inside the package that holds it.  The exceptions are
   :data:`ALLOWED`, each with its reason.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("geo6d", "verification")

#: (importing package, imported private module): why the import is right.
ALLOWED = {
    ("verification", "geo6d._numba"): "every kernel compiles under the one policy of geo6d._numba (CONTRIBUTING)",
    ("verification", "geo6d._validate"): "the one validation vocabulary (\"expected …, got …\"), not a second copy",
    ("verification", "geo6d._io"): "the one atomic-write helper (files are written atomically)",
    ("verification", "geo6d._progress"): "the one progress rule (off / on at a terminal / forced)",
}

#: Modules whose function-level imports are not checked for direction: the dispatcher
#: imports every command's module when (and only when) that command runs.
DISPATCHERS = {"geo6d.cli"}

#: What each layer may not import (its own floor and the floors above it).
FORBIDDEN = {
    "core": {"readers", "sim", "verification", "nn", "app"},
    "readers": {"sim", "verification", "nn", "app"},
    "sim": {"verification", "nn", "app"},
    "verification": {"nn", "app"},
    "nn": {"verification", "app"},
    "app": set(),
}


def layer(module: str) -> str | None:
    """The layer of a dotted module name of this repository (None: outside it)."""
    parts = module.split(".")
    if parts[0] == "verification":
        return "verification"
    if parts[0] != "geo6d":
        return None
    if len(parts) == 1:
        return "core"
    if parts[1] in ("readers", "sim", "nn", "app"):
        return parts[1]
    if parts[1] in ("cli", "__main__", "demo"):  # demo: the old name of geo6d.app.demo (a PEP 562 shim)
        return "app"
    return "core"  # geo6d/*.py, geo6d/metrics


def modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("").parts
            is_pkg = rel[-1] == "__init__"
            out[".".join(rel[:-1] if is_pkg else rel)] = (path, is_pkg)
    return out


MODULES = modules()


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def imports(module: str):
    """(imported module, imported name or None, line, lazy) for each import of ``module``;
    relative imports resolved; ``from pkg import sub`` yields the submodule ``pkg.sub`` too."""
    path, is_pkg = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    lazy_nodes = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            lazy_nodes.update(id(n) for n in ast.walk(fn) if n is not fn)
    for node in ast.walk(tree):
        lazy = id(node) in lazy_nodes
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, node.lineno, lazy
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                yield (sub, None, node.lineno, lazy) if sub in MODULES else (target, a.name, node.lineno, lazy)


def _owner(private_module: str) -> str:
    """The package a private module belongs to (``geo6d._io`` → ``geo6d``)."""
    return private_module.rsplit(".", 1)[0]


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _private_module(target: str) -> str | None:
    """The first private module on the dotted path of ``target`` (``geo6d._io`` → itself), or None."""
    parts = target.split(".")
    for i, p in enumerate(parts):
        if _private(p):
            return ".".join(parts[: i + 1])
    return None


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def violations() -> tuple[list[str], list[str]]:
    upward, private = [], []
    for mod in MODULES:
        mine = layer(mod)
        for target, name, line, lazy in imports(mod):
            where = f"{_rel(MODULES[mod][0])}:{line}"
            theirs = layer(target)
            if theirs in FORBIDDEN[mine] and not (lazy and mod in DISPATCHERS):
                upward.append(f"{where}: {mine} module {mod} imports {target} ({theirs})")
            if theirs is None:
                continue  # third-party and standard library
            pm = _private_module(target)
            if pm is not None and not _inside(mod, _owner(pm)) and (mod.split(".")[0], pm) not in ALLOWED:
                private.append(f"{where}: {mod} imports {pm}, private to {_owner(pm)}")
            if name is not None and _private(name) and pm is None:
                private.append(f"{where}: {mod} imports the private name {name} of the public module {target}")
    return upward, private


def test_layer_map_covers_every_module():
    assert len(MODULES) > 50
    assert all(layer(m) is not None for m in MODULES)
    assert layer("geo6d.metrics.errors") == layer("geo6d.sample") == "core"
    assert layer("geo6d.cli") == "app" and layer("geo6d.readers.bop") == "readers"
    assert layer("geo6d.sim.render") == "sim" and layer("geo6d.app.study") == layer("geo6d.app.train_cli") == "app"
    assert layer("geo6d.nn.train") == "nn"


def test_imports_go_down_the_layers():
    upward, _ = violations()
    assert not upward, "imports against the layering:\n" + "\n".join(upward)


def test_no_private_name_crosses_a_module_boundary():
    _, private = violations()
    assert not private, "private names imported across modules:\n" + "\n".join(private)


@pytest.mark.parametrize("source, expected", [
    ("from geo6d.camera import _valid\n", "private name _valid of the public module geo6d.camera"),
    ("from .camera import _valid\n", "private name _valid of the public module geo6d.camera"),
    ("def f():\n    from geo6d.app import study\n", "imports geo6d.app.study (app)"),
    ("def f():\n    from geo6d.sim import render\n", "imports geo6d.sim.render (sim)"),
])
def test_the_checker_catches(source, expected, tmp_path, monkeypatch):
    # a fake core module with each bad import
    path = tmp_path / "fake.py"
    path.write_text(source)
    monkeypatch.setitem(MODULES, "geo6d.fake", (path, False))
    upward, private = violations()
    assert any(expected in v for v in upward + private), (upward, private)


def cycles() -> list[list[str]]:
    """Import cycles among the modules (packages' ``__init__`` left out: they re-export), lazy imports
    included: each strongly connected component of more than one module (Tarjan)."""
    nodes = [m for m, (_, is_pkg) in MODULES.items() if not is_pkg]
    edges = {m: sorted({t for t, _, _, _ in imports(m) if t in MODULES and not MODULES[t][1] and t != m})
             for m in nodes}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert not cycles(), cycles()


#: Issue 21: no function's code (its docstring left out) runs over this many lines.
MAX_FUNCTION_LINES = 100


def test_no_function_is_longer_than_a_screenful():
    long = []
    for mod, (path, _) in MODULES.items():
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = fn.body[0]
                doc = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                start = first.end_lineno + 1 if doc and len(fn.body) > 1 else first.lineno
                if fn.end_lineno - start + 1 > MAX_FUNCTION_LINES:
                    long.append(f"{_rel(path)}:{fn.lineno} {fn.name}: {fn.end_lineno - start + 1} lines")
    assert not long, "functions over the limit:\n" + "\n".join(long)
