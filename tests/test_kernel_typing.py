"""What makes geo6d's kernels slow to compile, checked without timing anything (issue 19).

numba types a bare ``0`` or ``False`` as a literal type; a loop-carried variable that starts as one
and becomes ``int64`` / ``bool`` in the loop makes type inference pass over the whole kernel once
more per loop level (``sample``'s kernel typed in four rounds, 0.2 s each of the first sample's
compile).  The policy (geo6d._numba): such variables start as ``np.int64(0)`` / ``np.bool_(False)``.

* A static check over the source of every kernel in the package (functions decorated with
  ``jit`` / ``jit_parallel``): no variable whose first assignment is an int or bool literal is
  assigned again where one of its assignments lies in a loop.  Its oracle is a hand-written
  kernel of each kind the rule must catch and must pass.
* A dynamic check: the first sample's two kernels, compiled afresh (no cache), reach their types in
  two rounds (one to type, one to find nothing changed), counted in numba's own inference.  This
  also catches a literal passed to an inlined helper's loop-carried argument, which the static check
  cannot see.  ``scripts/typing_rounds.py`` counts the rounds of every kernel a whole pytest run compiles.
"""
from __future__ import annotations

import ast
import importlib
import pathlib
import textwrap

import numpy as np
import pytest

import geo6d
from conftest import LINEMOD_K

PACKAGE = pathlib.Path(geo6d.__file__).parent
sample_module = importlib.import_module("geo6d.sample")  # geo6d.sample is also the function
KERNEL_DECORATORS = {"jit", "jit_parallel"}


def _is_kernel(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (f.id if isinstance(f, ast.Name) else getattr(f, "attr", "")) in KERNEL_DECORATORS:
            return True
    return False


def _is_literal(v: ast.AST | None) -> bool:
    if isinstance(v, ast.UnaryOp) and isinstance(v.op, ast.USub):
        v = v.operand
    return isinstance(v, ast.Constant) and type(v.value) in (int, bool)


def _names(target: ast.AST, value: ast.AST | None):
    """(name, assigned value or None) of an assignment target, tuples element by element."""
    if isinstance(target, ast.Name):
        yield target.id, value
    elif isinstance(target, ast.Tuple):
        values = value.elts if isinstance(value, ast.Tuple) and len(value.elts) == len(target.elts) else None
        for k, t in enumerate(target.elts):
            yield from _names(t, values[k] if values else None)


def literal_loop_carried(fn: ast.FunctionDef) -> list[tuple[int, str]]:
    """(line, name) of the variables of ``fn`` whose first assignment (in source order) is an int or
    bool literal and which are assigned again, with an assignment inside a ``for`` / ``while``."""
    first: dict[str, int | None] = {}
    count: dict[str, int] = {}
    in_loop: set[str] = set()

    def assigned(name: str, line: int | None, loop: bool) -> None:
        first.setdefault(name, line)
        count[name] = count.get(name, 0) + 1
        if loop:
            in_loop.add(name)

    def visit(node: ast.AST, loop: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.Lambda)):
                continue
            if isinstance(child, ast.Assign):
                for target in child.targets:
                    for name, value in _names(target, child.value):
                        assigned(name, child.lineno if _is_literal(value) else None, loop)
            elif isinstance(child, ast.AugAssign) and isinstance(child.target, ast.Name):
                assigned(child.target.id, None, loop)
            elif isinstance(child, ast.For):
                for name, _ in _names(child.target, None):
                    assigned(name, None, True)
            visit(child, loop or isinstance(child, (ast.For, ast.While)))

    visit(fn, False)
    return sorted((line, n) for n, line in first.items() if line and n in in_loop and count[n] > 1)


def _kernels():
    for path in sorted(PACKAGE.rglob("*.py")):
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(fn, ast.FunctionDef) and _is_kernel(fn):
                yield path.relative_to(PACKAGE.parent), fn


def _check(src: str) -> list[str]:
    fn = ast.parse(textwrap.dedent(src)).body[0]
    return [name for _, name in literal_loop_carried(fn)]


def test_the_rule_catches_each_kind_and_passes_the_fixes():
    assert _check("""
        def f(x):
            n = 0
            for i in range(x.size):
                n += 1
            return n""") == ["n"]
    assert _check("""
        def f(x):
            for v in range(3):
                acc = 0
                for j in range(4):
                    acc |= x[v, j]
            j0, j1 = 0, x.size
            while x[j0] == 0:
                j0 += 1
            return acc, j0, j1""") == ["acc", "j0"]
    assert _check("""
        def f(x):
            for _ in range(9):
                rotated = False
                for p in range(3):
                    if x[p] > 0:
                        rotated = True
                if not rotated:
                    break""") == ["rotated"]
    assert _check("""
        def f(x):
            n = np.int64(0)
            ok = np.bool_(True)
            k = 0  # assigned once: no loop-carried type to change
            for i in range(x.size):
                n += 1
                ok = False  # a literal after a non-literal start: unified in the same round
                m = 0  # a fresh local of each iteration, assigned once
            return n, ok, k, m""") == []


def test_no_kernel_starts_a_loop_carried_variable_as_a_literal():
    found = [f"{path}:{line} {fn.name}: {name}" for path, fn in _kernels() for line, name in literal_loop_carried(fn)]
    assert sum(1 for _ in _kernels()) > 40  # the scan sees the package's kernels
    assert not found, "write np.int64(0) / np.bool_(False) (see geo6d._numba): " + "; ".join(found)


@pytest.mark.skipif(geo6d._numba.flat is geo6d._numba._flat_naive, reason="needs the JIT")
def test_the_first_samples_kernels_type_in_two_rounds(monkeypatch):
    import numba
    from numba.core import typeinfer

    if not hasattr(typeinfer.ConstraintNetwork, "propagate"):
        pytest.skip("numba's type inference has no ConstraintNetwork.propagate in this version")
    depth = np.zeros((480, 640))
    depth[200:280, 280:360] = np.linspace(0.78, 0.82, 80)[:, None]
    geo6d.sample(depth, LINEMOD_K, depth > 0, np.eye(3), np.array([0.0, 0.0, 0.8]))  # the signatures
    rounds: dict[str, int] = {}
    original = typeinfer.ConstraintNetwork.propagate

    def counting(self, inferer):
        name = inferer.func_id.func_name
        rounds[name] = rounds.get(name, 0) + 1
        return original(self, inferer)

    monkeypatch.setattr(typeinfer.ConstraintNetwork, "propagate", counting)
    for disp in (sample_module._box_and_count, sample_module._fused_geo6d_mean):
        sig = disp.signatures[0]  # the call above's, or another test's in this process: any must take two
        fresh = numba.njit(nogil=True, error_model="numpy")(disp.py_func)  # no cache: compiled here
        fresh.compile(sig)
        assert rounds.get(disp.py_func.__name__) == 2, rounds


def _helper_of_two_statements(x):
    return x + 1.0


def test_kernel_statements_attributes_an_inlined_helper_to_its_source():
    # scripts/kernel_statements.py: each typed-IR statement counted under the function its source line is in,
    # an inlined helper's under the helper (its body: the add and the return), Dels apart.
    import numba

    from scripts.kernel_statements import statements

    if numba.config.DISABLE_JIT:
        pytest.skip("no IR without the JIT")
    helper = numba.njit(inline="always")(_helper_of_two_statements)

    def kernel(x):
        y = helper(x)
        return y * 2.0

    k = numba.njit(kernel)  # no cache: the IR exists only when compiled here
    assert k(1.5) == 5.0
    per_function, kinds, dels = statements(k)
    mine = {name.split(":", 1)[1]: n for name, n in per_function.items() if name.startswith("test_kernel_typing.py:")}
    assert set(mine) >= {"kernel", "_helper_of_two_statements"}
    assert mine["_helper_of_two_statements"] >= 2 and kinds["expr.binop"] == 2 and dels > 0
