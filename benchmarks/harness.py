"""Timing and machine-description helpers shared by the benchmark modules."""
from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np


#: The checkout holding geo6d and benchmarks/, first on a fresh process's path.
ROOT = Path(__file__).resolve().parents[1]


def fresh_process_env(**extra: str) -> dict[str, str]:
    """The environment of a benchmark's fresh process: the parent's with this checkout first on
    PYTHONPATH (whatever the working directory), without PYTHONDONTWRITEBYTECODE (set in some
    sandboxes and CI images), plus ``extra``.  Python then keeps the bytecode of geo6d's sources as a
    user's copy has it (pip compiles an installed package; a checkout writes it on its first import),
    instead of compiling every module again in every process while the packages it is compared with
    load theirs from site-packages.  Each benchmark's warm-up process writes it."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def timeit(fn: Callable[[], Any], *, repeat: int = 15, min_time: float = 0.02, warmup: int = 2) -> float:
    """Median seconds per call of ``fn`` (see :func:`timeit_many`)."""
    return timeit_many({"fn": fn}, repeat=repeat, min_time=min_time, warmup=warmup)["fn"]


def timeit_many(fns: dict[str, Callable[[], Any]], *, repeat: int = 15, min_time: float = 0.02,
                warmup: int = 2) -> dict[str, float]:
    """Median seconds per call of each function, the samples interleaved.

    ``warmup`` calls of each run first (JIT compilation, caches) outside the
    timed region; each sample runs a function enough times to last at least
    ``min_time`` so that timer resolution does not matter.  Round k takes
    sample k of every function in turn, so a slow spell of a shared machine
    hits all implementations alike instead of whichever was running: the
    ratios between them are what the benchmarks report.
    """
    inner: dict[str, int] = {}
    samples: dict[str, list[float]] = {}
    for name, fn in fns.items():
        for _ in range(warmup):
            fn()
        t0 = time.perf_counter()
        fn()
        one = max(time.perf_counter() - t0, 1e-9)
        inner[name] = max(1, int(min_time / one))
        samples[name] = [one] if inner[name] == 1 else []  # a slow call is itself a sample
    for _ in range(repeat):
        for name, fn in fns.items():
            if len(samples[name]) >= repeat:
                continue
            t0 = time.perf_counter()
            for _ in range(inner[name]):
                fn()
            samples[name].append((time.perf_counter() - t0) / inner[name])
    return {name: float(np.median(v)) for name, v in samples.items()}


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU as the history counts models: its name and, from ``/proc/cpuinfo`` (or the text given),
    family, model and whether it has AVX-512.  A VM may name every host CPU alike ("AMD EPYC" for Milan
    and Turin, twice as fast), so the name alone would pool different machines into one model."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            break  # the first processor's block describes the machine
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or "unknown"
    if "cpu family" not in fields or "model" not in fields:
        return name
    avx512 = ", AVX-512" if "avx512f" in fields.get("flags", "").split() else ""
    return f"{name} (family {fields['cpu family']}, model {fields['model']}{avx512})"


def machine() -> dict:
    import numba
    import scipy

    info = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:  # pragma: no cover
        pass
    try:
        import open3d

        info["open3d"] = open3d.__version__
    except ImportError:  # pragma: no cover
        pass
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = [f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} threads)"
                        for d in threadpool_info()]
    except ImportError:
        pass
    return info


def write_json_atomic(path: Path, obj: Any) -> None:
    from geo6d._io import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=1))


def write_text_atomic(path: Path, text: str) -> None:
    from geo6d._io import atomic_write_text

    atomic_write_text(path, text)


def archive_tree(commit: str, dest: Path, paths: tuple[str, ...] = ("geo6d",)) -> Path | None:
    """Extract ``paths`` of this checkout's ``commit`` into ``dest`` (``git archive``); ``dest``, or
    None where there is no git history holding the commit (an installed copy, a shallow clone)."""
    import io
    import subprocess
    import tarfile

    try:
        r = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", commit, *paths],
                           capture_output=True, timeout=120)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(r.stdout)) as tar:
        tar.extractall(dest, filter="data")
    return dest


#: What a ``versus_baseline`` result says where the checkout cannot give the baseline's tree.
NO_BASELINE = "no git history holding the baseline commit"


def alternate_trees(baseline: str, code: str, rounds: int, *, swap: bool, archive=None,
                    child=None) -> tuple[list[dict], list[dict]] | None:
    """The JSON results of ``code`` run in fresh processes (:func:`tree_child`) against ``baseline``'s
    geo6d and this checkout's, ``rounds`` times each, alternating so that a slow spell of the machine hits
    both (``swap``: which tree goes first alternates too): ``(before, after)``, or None where this
    checkout has no git history holding ``baseline``.  ``archive``/``child`` default to
    :func:`archive_tree`/:func:`tree_child` (the benchmarks pass their own names, which tests replace)."""
    import tempfile

    archive = archive or archive_tree
    child = child or tree_child
    with tempfile.TemporaryDirectory() as tmp:
        old = archive(baseline, Path(tmp) / "before")
        if old is None:
            return None
        before: list[dict] = []
        after: list[dict] = []
        for i in range(rounds):
            pair = ((before, old), (after, ROOT))
            for out, tree in (pair[::-1] if swap and i % 2 else pair):
                out.append(child(tree, code))
    return before, after


def tree_child(tree: Path, code: str, *, timeout: float = 900, extra_env: dict[str, str] | None = None) -> dict:
    """Run ``code`` in a fresh process with ``tree``'s geo6d first on the path (then this checkout,
    for ``benchmarks``), an empty numba cache and another working folder; the JSON object its last
    line prints.  Raises if the child imported geo6d from elsewhere (its ``"geo6d"`` key: the
    module's ``__file__``, popped)."""
    import subprocess
    import tempfile

    env = fresh_process_env(PYTHONWARNINGS="ignore", **(extra_env or {}))
    env["PYTHONPATH"] = os.pathsep.join([str(tree), str(ROOT)])
    with tempfile.TemporaryDirectory() as cache:
        env["NUMBA_CACHE_DIR"] = cache
        # cwd elsewhere: ``python -c`` puts the working folder first on sys.path
        r = subprocess.run([sys.executable, "-c", code], env=env, cwd=cache, capture_output=True, text=True,
                           timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"the child process in {tree} failed: {r.stderr.strip().splitlines()[-1:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if not out.pop("geo6d").startswith(str(tree)):
        raise RuntimeError(f"the child did not import geo6d from {tree}")
    return out
