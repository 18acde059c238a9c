"""How many IR statements the first sample's kernels hand numba, by the source function they come from.

    NUMBA_CACHE_DIR=$(mktemp -d) python scripts/kernel_statements.py

numba's compile time grows with the statements of a kernel's typed IR (inlined helpers included), about
0.6 ms each on the 2-core VM (issue 19): this lists, for ``_fused_geo6d_mean`` and ``_box_and_count`` as the
README snippet's first ``geo6d.sample`` compiles them, the statements per source function and per kind
(numba's ``Del`` markers counted apart), so that a change meant to cut the first call's compile can be
checked statement by statement.  It needs an empty cache: a kernel loaded from the cache has no IR.
"""
from __future__ import annotations

import ast
import collections
import importlib
import os

import numpy as np
from numba.core import ir

import geo6d


def _function_spans(path: str) -> list[tuple[int, int, str]]:
    tree = ast.parse(open(path, encoding="utf-8").read())
    return [(n.lineno, n.end_lineno or n.lineno, n.name) for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]


def statements(kernel) -> tuple[collections.Counter, collections.Counter, int]:
    """(non-Del statements per "file:function", per kind, number of Dels) of a kernel's compiled IR."""
    cres = next(iter(kernel.overloads.values()))
    if cres.type_annotation is None:  # pragma: no cover - loaded from the cache
        raise SystemExit("the kernel came from numba's cache: run with NUMBA_CACHE_DIR=$(mktemp -d)")
    spans: dict[str, list[tuple[int, int, str]]] = {}
    per_function: collections.Counter = collections.Counter()
    kinds: collections.Counter = collections.Counter()
    dels = 0
    for block in cres.type_annotation.blocks.values():
        for st in block.body:
            if isinstance(st, ir.Del):
                dels += 1
                continue
            path = st.loc.filename
            if path not in spans:
                spans[path] = _function_spans(path) if os.path.exists(path) else []
            inner = [(a, name) for a, b, name in spans[path] if a <= st.loc.line <= b]
            where = max(inner)[1] if inner else "(outside a def: an inlined call's argument copies)"
            per_function[f"{os.path.basename(path)}:{where}"] += 1
            value = getattr(st, "value", None)
            kinds[f"expr.{value.op}" if isinstance(value, ir.Expr) else type(value or st).__name__] += 1
    return per_function, kinds, dels


def main() -> None:
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    depth = np.zeros((480, 640))
    depth[200:280, 280:360] = np.linspace(0.78, 0.82, 80)[:, None]
    geo6d.sample(depth, K, depth > 0, np.eye(3), np.array([0.0, 0.0, 0.8]))  # the README snippet's call
    module = importlib.import_module("geo6d.sample")  # geo6d.sample is also the function
    for kernel in (module._fused_geo6d_mean, module._box_and_count):
        per_function, kinds, dels = statements(kernel)
        print(f"{kernel.__name__}: {sum(per_function.values())} statements (+ {dels} Del)")
        for name, n in per_function.most_common():
            print(f"    {n:5d}  {name}")
        print("    kinds: " + ", ".join(f"{k} {n}" for k, n in kinds.most_common()))


if __name__ == "__main__":
    main()
