"""Cold start, as a user meets it: a fresh process, an empty ``NUMBA_CACHE_DIR``, then a warm one.

Each process runs the README's core snippet (``geo6d.sample`` on a 640×480 frame, then
``geo6d.solve_pose``) and times ``import geo6d``, the first ``sample`` and the first
``solve_pose`` (both compile or load their kernels there) and the same calls once more.  The
empty-cache processes each get a new cache folder; the warm ones share a folder filled by one
process before them.  ``kernels`` lists what the snippet compiled (kernel → specialisations;
issue 19: only what a call uses, no parallel variant before it runs).  Medians and ranges over the processes (issue 19's goals: import ≤ 0.5 s,
the first ``sample`` ≤ 3 s with an empty cache).
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from numba.core.event import Listener

from .harness import NO_BASELINE, alternate_trees, archive_tree, fresh_process_env, tree_child

#: The README core snippet's import and first ``sample``, timed (t0, t1, a, b); also run by
#: scripts/compare_trees.py against older trees, so it names nothing those lack.  In two parts, so
#: that the child can start recording numba's compiles between the import and the first call.
SNIPPET_IMPORT = r"""
import json, time
t0 = time.perf_counter()
import geo6d
t1 = time.perf_counter()
"""
SNIPPET_CALLS = r"""
import numpy as np
K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
depth = np.zeros((480, 640))
depth[200:280, 280:360] = np.linspace(0.78, 0.82, 80)[:, None]
mask = depth > 0
R, t = np.eye(3), np.array([0.0, 0.0, 0.8])
a = time.perf_counter()
s = geo6d.sample(depth, K, mask, R, t)
b = time.perf_counter()
"""
SNIPPET = SNIPPET_IMPORT + SNIPPET_CALLS

#: numba's compile events from here on (outside the timed regions): the first sample's time spent
#: compiling is the union of the outermost compiles (a kernel's compile may start another's).
RECORD = r"""
from numba.core import event as _event
from benchmarks.bench_cold import CompileRecorder
_recorder = CompileRecorder()
_event.register("numba:compile", _recorder)
from geo6d._numba import compile_seconds
"""


class CompileRecorder(Listener):
    """A numba event listener keeping ``(time.perf_counter(), is_start)`` of each event (numba's own
    RecordingListener stamps ``time.time()``, not comparable with the benchmark's timers)."""

    def __init__(self) -> None:
        self.buffer: list[tuple[float, bool]] = []

    def on_start(self, event) -> None:
        self.buffer.append((time.perf_counter(), True))

    def on_end(self, event) -> None:
        self.buffer.append((time.perf_counter(), False))


def outermost_seconds(buffer, since: float, until: float) -> float:
    """Seconds inside outermost compile events of a :class:`CompileRecorder` buffer that lie
    between ``since`` and ``until`` (``time.perf_counter`` times)."""
    depth, start, total = 0, 0.0, 0.0
    for ts, is_start in buffer:
        if is_start:
            if depth == 0:
                start = ts
            depth += 1
        else:
            depth -= 1
            if depth == 0 and since <= start and ts <= until:
                total += ts - start
    return total


CHILD = SNIPPET_IMPORT + RECORD + SNIPPET_CALLS + r"""
sample_passes = compile_seconds()
sol = geo6d.solve_pose(s.points, s.t0, s.targets)
c = time.perf_counter()
geo6d.sample(depth, K, mask, R, t)
d = time.perf_counter()
geo6d.solve_pose(s.points, s.t0, s.targets)
e = time.perf_counter()
from geo6d._numba import compiled_kernels
from benchmarks.bench_cold import outermost_seconds
print(json.dumps(dict(import_s=t1 - t0, first_sample_s=b - a, first_solve_s=c - b, later_sample_s=d - c,
                      later_solve_s=e - d, kernels=compiled_kernels(), compile_passes=sample_passes,
                      sample_compiling_s=outermost_seconds(_recorder.buffer, a, b))))
"""

KEYS = ("import_s", "first_sample_s", "first_solve_s", "later_sample_s", "later_solve_s")


def _child(cache: str) -> dict:
    env = fresh_process_env(NUMBA_CACHE_DIR=cache, PYTHONWARNINGS="ignore")
    r = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=600,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def _stats(runs: list[dict]) -> dict:
    out = {}
    for k in KEYS:
        v = sorted(r[k] for r in runs)
        out[k] = {"median": v[len(v) // 2], "min": v[0], "max": v[-1]}
    return out


def run(quick: bool = False) -> dict:
    n = 2 if quick else 3
    empty, warm = [], []
    with tempfile.TemporaryDirectory() as shared:
        _child(shared)  # fills the warm numba cache (and writes geo6d's bytecode, see fresh_process_env)
        for _ in range(n):  # alternate, so that both see the same machine load
            with tempfile.TemporaryDirectory() as fresh:
                empty.append(_child(fresh))
            warm.append(_child(shared))
    # where the empty-cache first sample's time went: the process with the median first sample
    mid = sorted(empty, key=lambda r: r["first_sample_s"])[len(empty) // 2]
    return {"processes": n, "bytecode": True, "empty_cache": _stats(empty), "warm_cache": _stats(warm),
            "first_sample_vs_baseline": versus_baseline(quick),
            "kernels": empty[0]["kernels"],  # what the snippet compiled: the same in every process
            "first_sample_breakdown": {"first_sample_s": mid["first_sample_s"],
                                       "compiling_s": mid["sample_compiling_s"], "passes": mid["compile_passes"]}}


#: The tree before issue 19's work on the first sample's compile (the commit before the session that
#: made the serial kernel allocate nothing and compile no ravel, min/max or isfinite).
COLD_BASELINE = "7643b6ae903ea9940ab56ba31393bc8c528df076"

#: The import and first sample in a fresh process with an empty numba cache, for :func:`versus_baseline`
#: and ``scripts/compare_trees.py --what cold``; names nothing the baseline lacks.
BASELINE_CHILD = SNIPPET + r"""
print(json.dumps({"geo6d": geo6d.__file__, "import_s": t1 - t0, "first_sample_s": b - a}))
"""


def versus_baseline(quick: bool = False, baseline: str = COLD_BASELINE) -> dict:
    """The empty-cache first sample of this checkout against ``baseline``'s geo6d, in fresh processes
    that alternate between the two trees (5 each, 3 when quick), so that the machine's slow spells hit
    both (its speed drifts 1.4-2x between hours): ``{"baseline", "before_s", "after_s", "ratio" (median
    after / median before), "ratio_range" (the rounds' after / before, lowest and highest)}``, or
    ``{"baseline", "skipped": why}`` where this checkout has no git history holding the commit."""
    runs = alternate_trees(baseline, BASELINE_CHILD, 3 if quick else 5, swap=True, archive=archive_tree,
                           child=tree_child)
    if runs is None:
        return {"baseline": baseline, "skipped": NO_BASELINE}
    before, after = ([r["first_sample_s"] for r in results] for results in runs)
    rounds = [a / b for a, b in zip(after, before)]
    return {"baseline": baseline, "before_s": before, "after_s": after,
            "ratio": statistics.median(after) / statistics.median(before),
            "ratio_range": [min(rounds), max(rounds)],
            "description": "the first sample with an empty numba cache, in fresh processes alternating "
                           "between the baseline's geo6d and this one"}


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
