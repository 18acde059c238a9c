"""Mutation testing of the modules whose slips matter most (``make mutate``; docs/mutation.md).

A small driver of our own rather than mutmut: the package's numba kernels are compiled and cached
next to their source, and the suite runs from the repository root (``pythonpath = .``), so each
mutant is run in a scratch copy of the repository, where its kernels compile afresh and nothing of
the working tree is touched.

Mutants are one-line slips of the kinds a developer makes, found in each module's syntax tree:
a comparison flipped at its boundary (``<`` ↔ ``<=``, ``>`` ↔ ``>=``, ``==`` ↔ ``!=``), an
arithmetic operator swapped (``+`` ↔ ``-``, ``*`` ↔ ``/``), ``and`` ↔ ``or``, a ``not``
dropped, an integer constant off by one, a float constant scaled by 1.5.  Per module a fixed
number are drawn with a fixed seed (the same mutants every run); each runs the test files that
cover its module (``TARGETS``) and is *killed* when they fail (or time out), *survives* when they
pass.  Survivors are listed with the line and the change; one that no test can tell apart from
the original (an equivalent mutant) is to be named so, with the reason, in docs/mutation.md.

    python scripts/mutate.py [--per-module 12] [--only geo6d/robust.py] [--retest] [--out docs/mutation.json]
    python scripts/mutate.py --render docs/mutation.md    # the report, from the JSON

Resumable: mutants already in ``--out`` are skipped (written atomically after each one); a result whose
mutant the current draw no longer holds, or holds on another source line (the module was edited since),
is dropped and its module's new mutants run.
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module → the test files a developer runs for it (the fast, focused ones first: ``-x`` stops a killed
#: mutant at its first failure, so only survivors pay for the slow files).
TARGETS = {
    "geo6d/metrics/bop19.py": ["tests/test_metrics_bop19.py", "tests/test_score.py", "tests/test_slips_bop19.py"],
    "geo6d/app/scoring.py": ["tests/test_score.py", "tests/test_slips_scoring.py"],
    "geo6d/readers/bop_results.py": ["tests/test_bop_results.py"],
    "geo6d/constraints.py": ["tests/test_core_constraints.py", "tests/test_robust.py",
                             "tests/test_slips_constraints.py"],
    "geo6d/robust.py": ["tests/test_robust.py", "tests/test_slips_robust.py"],
    "geo6d/nn/data.py": ["tests/test_nn_data.py", "tests/test_slips_nn_data.py"],
    "geo6d/sample.py": ["tests/test_slips_sample.py", "tests/test_core_sample.py"],
    "geo6d/reference.py": ["tests/test_core_reference.py", "tests/test_slips_reference.py"],
    # the error models of every verification tolerance: only the report's checks use them
    "verification/bounds.py": ["tests/test_slips_bounds.py", "tests/test_verification_report.py"],
    # the readers' mask-box scan (mask_roi) and unit checks
    "geo6d/readers/instances.py": ["tests/test_slips_instances.py", "tests/test_bop.py", "tests/test_ycbv.py"],
    # the ray caster and its float64 hits
    "geo6d/sim/render.py": ["tests/test_slips_render.py", "tests/test_render.py"],
    # the paired bootstrap behind every verdict of the study and the curves
    "geo6d/app/stats.py": ["tests/test_stats.py"],
    # which code produced a committed result
    "geo6d/_provenance.py": ["tests/test_provenance.py"],
    # the learning curves: budgets, resumption, the verdict-by-budget table
    "geo6d/app/curves.py": ["tests/test_curves.py"],
    # the shared per-pixel and per-point kernels (back-projection, rays, the mean's blocks, the Geo6D rows)
    "geo6d/_kernels.py": ["tests/test_core_camera.py", "tests/test_core_constraints.py", "tests/test_core_reference.py",
                          "tests/test_core_sample.py"],
    # the validators and the compiled pose checks (finite, max |RᵀR − I|, det) every public call runs
    "geo6d/_validate.py": ["tests/test_core_validation.py", "tests/test_core_sample.py"],
}

#: The batch's placeholder rotations without poses, whose shape no test can see (two constants of its line).
_NO_POSE_ROTATIONS = ("geo6d/sample.py", "Rb, tb = np.tile(np.eye(3, dtype=dtype), (B, 1, 1)), "
                      "np.zeros((B, 3), dtype=dtype)  # writable: see kernel_array")
_NO_POSE_ROTATIONS_WHY = ("the rotations of a batch without poses are never read (the kernel's with_pose is False and "
                          "the samples' R is None): only their type, which any shape keeps, reaches the kernel")

#: Survivors no test can tell apart from the original: (module, source line stripped, old, new) → why.
#: Keyed by the source text, not the line number, so that edits elsewhere do not orphan them.
EQUIVALENT = {
    ("geo6d/sample.py", "if not (finite and _finite3(t) and dev <= pose_tol and det > 0):", ">", ">="):
        "det R = 0 cannot pass dev <= pose_tol: |det R|^2 = det(RᵀR), within 3·pose_tol of 1 when RᵀR is within "
        "pose_tol of I, so det > 0 and det >= 0 accept the same matrices",
    ("geo6d/sample.py", "lo, hi = offsets[b], offsets[b + 1]", "1", "2"):
        "hi is only the capacity handed to crop b's kernel, which writes its own count of rows (at most "
        "offsets[b + 1] - lo) from lo: a larger end is never written or read",
    (*_NO_POSE_ROTATIONS, "3", "4"): _NO_POSE_ROTATIONS_WHY,
    ("geo6d/sample.py", "t0 = work[w + h:w + h + 3]", "3", "4"):
        "the split kernel's own view of t0: every helper reads and writes its first three entries only, and the "
        "caller reads t0 from work itself (a fourth entry in the view is never touched)",
    (*_NO_POSE_ROTATIONS, "1", "2"): _NO_POSE_ROTATIONS_WHY,
    ("geo6d/sample.py", "return n - start", "-", "+"):
        "every caller that reads the count passes start = 0 (the parallel kernel takes its counts from its "
        "own first pass and ignores this one)",
    ("geo6d/nn/data.py", "self.R, self.t = np.asarray(self.R, np.float64).reshape(-1, 3, 3), np.asarray(self.t, "
     "np.float64).reshape(-1, 3)", "1", "2"):
        "numpy's reshape takes any negative size as the unknown one: reshape(-2, 3, 3) is reshape(-1, 3, 3)",
    ("geo6d/robust.py", "if n_starts > 0 and len(idx) > subset_size:", ">", ">="):
        "with exactly subset_size points every random subset is the whole set: the LMedS start is the "
        "least-squares fit it would replace",
    ("geo6d/robust.py", "best = cands[0]", "0", "1"):
        "the refinement loop keeps the smallest median over the refined candidates, cands[0]'s among them "
        "(never worse than its own, the least): only an exact tie of two medians could end elsewhere",
    ("geo6d/metrics/bop19.py", "Km = np.zeros((1, 3, 3))  # unused without projection", "1", "2"):
        "the placeholder camera of MSSD is never read (MSSD does not project); any shape works",
    ("geo6d/readers/bop_results.py", 'return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"', "<", "<="):
        "copysign(1.0, x) is ±1, never 0",
    ("geo6d/readers/bop_results.py", "if -12 <= d.adjusted() <= 20:", "20", "21"):
        "only the notation of ‖t‖ ≥ 1e21 mm changes (fixed vs exponent); both read back to the same float",
    ("geo6d/readers/instances.py", "proj = x[front, :2] / x[front, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]",
     "3", "4"):
        "x has 3 columns: numpy clips a slice at the end, so x[:, 2:4] is x[:, 2:3]",
    ("geo6d/readers/instances.py", "K_half[:2] *= 0.5", "2", "3"):
        "the checks read only fx, fy, cx, cy of K (rows 0 and 1): halving its last row [0, 0, 1] as well "
        "changes nothing they compute",
    ("geo6d/sim/render.py", "label = np.full(gid.shape, -1, dtype=np.int64)", "1", "2"):
        "the fill is always overwritten: a ray that hits has one of the scene's geometry ids (the scene "
        "holds only the meshes), and a miss (t_hit = inf) is set to -1 by the next line",
    ("geo6d/sim/render.py", "if min_incidence > 0:", ">", ">="):
        "with min_incidence = 0 the extra filter keeps cos >= 0, true of every pixel (cos = abs(n·ω), 0 on "
        "background): the same pixels are kept",
    ("geo6d/_provenance.py", "r = subprocess.run([\"git\", \"-C\", str(PACKAGE), *args], capture_output=True, "
     "text=True, timeout=30)", "30", "31"):
        "the limit on a git call that hangs: only a git that answers after 30 s and before 31 s could tell",
    ("geo6d/app/curves.py", "workers=cfg.workers if cfg.benchmark == \"lmo_like\" else 1)", "1", "2"):
        "load_benchmark uses its rendering workers for lmo_like only: the other benchmarks ignore the value",
    ("geo6d/app/stats.py", "_WEIGHTS_CACHED_BYTES = 64 << 20", "64", "65"):
        "the memory bound of the kept weight tables: which tables are kept, not any interval (kept or drawn "
        "afresh they are the same numbers, tested); the bound itself is tested at its edge",
}

#: Survivors that are not equivalent but have no test yet, with the reason (rendered beside them;
#: they count as catchable and not killed).  Keyed like EQUIVALENT.
OPEN = {
    ("geo6d/sample.py", "self._buf = np.empty(nbytes + nbytes // 4, dtype=np.uint8)  # headroom for larger crops",
     "4", "5"):
        "observable only through Workspace.nbytes and how often the memory grows; the 25 % headroom is a "
        "performance choice no docstring states, so a test could only read the number back from the code "
        "(documenting it in Workspace would give a test its meaning)",
    ("geo6d/app/curves.py", "fig, axes = plt.subplots(1, len(splits), figsize=(4.2 * len(splits), 3.6), squeeze=False)",
     "3.6", "5.4"):
        "the picture's height: presentation only, checked by looking at curves.png (a test could only read the "
        "number back)",
    ("geo6d/app/curves.py", "ax.plot(budgets, acc.mean(1), \"o-\", color=f\"C{i}\", label=row, lw=1.5, ms=3)", "3", "4"):
        "the markers' size: presentation only, checked by looking at curves.png",
    ("geo6d/app/curves.py", "ax.grid(True, which=\"both\", alpha=0.3)", "0.3", "0.44999999999999996"):
        "the grid's opacity: presentation only, checked by looking at curves.png",
    ("geo6d/app/curves.py", "axes[0][0].legend(fontsize=7)", "0", "1"):
        "which panel carries the legend: presentation only, checked by looking at curves.png",
}

_CMP = {ast.Lt: "<=", ast.LtE: "<", ast.Gt: ">=", ast.GtE: ">", ast.Eq: "!=", ast.NotEq: "=="}
_BIN = {ast.Add: "-", ast.Sub: "+", ast.Mult: "/", ast.Div: "*"}
_CMP_TXT = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
_BIN_TXT = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}


def _docstring_lines(tree) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                out.update(range(first.lineno, first.end_lineno + 1))
    return out


def candidates(path: Path) -> list[dict]:
    """Every one-line mutation site of the module: {line, col, end, old, new, kind}."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    skip = _docstring_lines(tree)
    out = []

    def add(node_line, col, end, new, kind):
        text = lines[node_line - 1]
        old = text[col:end]
        if node_line in skip or not old.strip() or old == new:
            return
        out.append(dict(line=node_line, col=col, end=end, old=old, new=new, kind=kind))

    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and node.lineno == node.end_lineno:
            seg_line = lines[node.lineno - 1]
            left_end = node.left.end_col_offset
            for op, right in zip(node.ops, node.comparators):
                if type(op) not in _CMP:
                    break
                gap = seg_line[left_end:right.col_offset]
                sym = _CMP_TXT[type(op)]
                i = gap.find(sym)
                if i >= 0 and gap.count(sym) == 1:
                    add(node.lineno, left_end + i, left_end + i + len(sym), _CMP[type(op)], "comparison")
                left_end = right.end_col_offset
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN and node.lineno == node.end_lineno \
                and node.left.end_lineno == node.right.lineno:
            seg = lines[node.lineno - 1][node.left.end_col_offset:node.right.col_offset]
            sym = _BIN_TXT[type(node.op)]
            if seg.count(sym) == 1 and "**" not in seg and "//" not in seg:
                i = node.left.end_col_offset + seg.find(sym)
                add(node.lineno, i, i + 1, _BIN[type(node.op)], "arithmetic")
        elif isinstance(node, ast.BoolOp) and node.lineno == node.end_lineno:
            word, other = ("and", "or") if isinstance(node.op, ast.And) else ("or", "and")
            a, b = node.values[0], node.values[1]
            if a.end_lineno == b.lineno == node.lineno:
                seg = lines[node.lineno - 1][a.end_col_offset:b.col_offset]
                if seg.count(word) == 1:
                    i = a.end_col_offset + seg.find(word)
                    add(node.lineno, i, i + len(word), other, "boolean")
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not) and node.lineno == node.operand.lineno:
            add(node.lineno, node.col_offset, node.operand.col_offset, "", "negation")
        elif isinstance(node, ast.Constant) and node.lineno == node.end_lineno and not isinstance(node.value, bool):
            if isinstance(node.value, int):
                add(node.lineno, node.col_offset, node.end_col_offset, str(node.value + 1), "constant")
            elif isinstance(node.value, float) and node.value != 0.0:
                add(node.lineno, node.col_offset, node.end_col_offset, repr(node.value * 1.5), "constant")
    for c in out:  # a mutant must still parse
        c["id"] = f"{c['line']}:{c['col']}:{c['kind']}"
    return out


def _valid(src_lines, c) -> bool:
    text = src_lines[c["line"] - 1]
    new = text[:c["col"]] + c["new"] + text[c["end"]:]
    try:
        ast.parse("\n".join(src_lines[:c["line"] - 1] + [new] + src_lines[c["line"]:]))
    except SyntaxError:
        return False
    return True


def draw(module: str, n: int, seed: int = 0) -> list[dict]:
    path = ROOT / module
    src_lines = path.read_text().splitlines()
    cands = [c for c in candidates(path) if _valid(src_lines, c)]
    rng = random.Random(f"{seed}:{module}")
    return sorted(rng.sample(cands, min(n, len(cands))), key=lambda c: c["line"])


def _scratch() -> Path:
    # beside the repository, so that tests finding ../shared/data from their own path still find it
    d = Path(tempfile.mkdtemp(prefix=".geo6d-mutate-", dir=ROOT.parent))
    # docs/ and scripts/: tests that tie code to a committed result, or run a script, read them
    for name in ("geo6d", "verification", "tests", "docs", "scripts", "setup.cfg", "pyproject.toml"):
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, d / name, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
        elif src.exists():
            shutil.copy2(src, d / name)
    return d


def run_tests(where: Path, tests: list[str], timeout: int) -> tuple[str, float]:
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(where), "PYTHONDONTWRITEBYTECODE": "1"}
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                           cwd=where, env=env, capture_output=True, text=True, timeout=timeout)
        status = "survived" if r.returncode == 0 else "killed"
    except subprocess.TimeoutExpired:
        status = "killed (timeout)"
    return status, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-module", type=int, default=12, help="mutants drawn per module (the committed run: 12)")
    ap.add_argument("--only", action="append", default=None, help="a module of TARGETS (repeatable)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "mutation.json"))
    ap.add_argument("--timeout", type=int, default=600)
    ap.add_argument("--render", metavar="MD", help="write the report from --out (no run)")
    ap.add_argument("--retest", action="store_true", help="run the survivors of --out again (after new tests)")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from geo6d._io import atomic_write_text

    out = Path(a.out)
    doc = json.loads(out.read_text()) if out.is_file() else {"mutants": {}}
    if a.render:
        atomic_write_text(a.render, render(doc))
        return 0
    if a.retest:  # the survivors of the modules run now go again
        mods = set(a.only or TARGETS)
        doc["mutants"] = {k: v for k, v in doc["mutants"].items() if v["status"] != "survived" or v["module"] not in mods}
    scratch = _scratch()
    try:
        for module in a.only or list(TARGETS):
            tests = TARGETS[module]
            original = (ROOT / module).read_text()
            drawn = draw(module, a.per_module)
            # a result is stale when the module changed under it (or the draw did): its mutant is no longer
            # drawn, or is drawn with another source line or change; stale results go, their mutants run afresh
            src_lines = original.splitlines()
            current = {f"{module}:{c['id']}": (src_lines[c["line"] - 1].strip(), c["old"], c["new"]) for c in drawn}
            doc["mutants"] = {k: v for k, v in doc["mutants"].items() if v["module"] != module
                              or current.get(k) == (v["source"], v["old"], v["new"])}
            todo = [c for c in drawn if f"{module}:{c['id']}" not in doc["mutants"]]
            if not todo:
                continue
            status, secs = run_tests(scratch, tests, a.timeout)  # the unmutated module must pass first
            if status != "survived":
                raise SystemExit(f"error: {', '.join(tests)} fail on the unmutated {module}: fix them first")
            for c in todo:
                key = f"{module}:{c['id']}"
                lines = original.splitlines(keepends=True)
                text = lines[c["line"] - 1]
                lines[c["line"] - 1] = text[:c["col"]] + c["new"] + text[c["end"]:]
                (scratch / module).write_text("".join(lines))
                status, secs = run_tests(scratch, tests, a.timeout)
                (scratch / module).write_text(original)
                doc["mutants"][key] = {**c, "module": module, "status": status, "seconds": round(secs, 1),
                                       "source": text.strip()}
                atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
                print(f"{status:>16}  {module}:{c['line']}  {c['old']!r} -> {c['new']!r}  ({secs:.0f} s)", flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    atomic_write_text(out, json.dumps(doc, indent=1) + "\n")
    print(render(doc).split("\n\n")[1])
    return 0


def render(doc: dict) -> str:
    ms = list(doc["mutants"].values())
    by: dict = {}
    for m in ms:
        by.setdefault(m["module"], []).append(m)
    killed = sum(m["status"].startswith("killed") for m in ms)
    n_eq = sum(m["status"] == "survived" and (m["module"], m["source"], m["old"], m["new"]) in EQUIVALENT for m in ms)
    lines = ["# Mutation testing", "",
             f"{killed} of {len(ms)} mutants killed ({killed / max(len(ms), 1):.1%}); {n_eq} of the survivors are "
             f"equivalent, so {killed} of {len(ms) - n_eq} that a test could catch ({killed / max(len(ms) - n_eq, 1):.1%}). "
             "Generated by `make mutate` (`python scripts/mutate.py`, then `--render docs/mutation.md`; do not edit).", "",
             "| module | tests | mutants | killed | score |", "|---|---|---:|---:|---:|"]
    order = {m: i for i, m in enumerate(TARGETS)}
    for mod, rows in sorted(by.items(), key=lambda kv: order.get(kv[0], len(order))):
        k = sum(r["status"].startswith("killed") for r in rows)
        lines.append(f"| `{mod}` | {', '.join(f'`{t}`' for t in TARGETS.get(mod, []))} | {len(rows)} | {k} | "
                     f"{k / len(rows):.0%} |")
    lines += ["", "## Survivors", "",
              "Each is a slip the tests above do not catch: a test of meaning is missing, or the mutant is "
              "equivalent (the reason is then given here).", "",
              "| module:line | kind | change | source line | why no test yet |", "|---|---|---|---|---|"]
    equivalent = []
    for m in ms:
        if m["status"] == "survived":
            key = (m["module"], m["source"], m["old"], m["new"])
            why = EQUIVALENT.get(key)
            src = m["source"].replace("|", "¦")
            row = f"| `{m['module']}:{m['line']}` | {m['kind']} | `{m['old']}` → `{m['new'] or '(removed)'}` | `{src[:110]}` |"
            if why:
                equivalent.append(row + f" {why.replace('|', '¦')} |")
            else:
                lines.append(row + f" {OPEN.get(key, '').replace('|', '¦')} |")
    if equivalent:
        lines += ["", "### Equivalent mutants", "", "| module:line | kind | change | source line | why no test can "
                  "tell it apart |", "|---|---|---|---|---|"] + equivalent
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
