"""``import geo6d`` where numba cannot write its cache (read-only site-packages and $HOME).

numba looks for a cache directory next to the source (``__pycache__``), then in
the user-wide cache (``~/.cache/numba``); when neither is writable it raises
"cannot cache function" at decoration time, i.e. during ``import geo6d``.
geo6d must fall back to a private writable directory (or no cache) with one
warning.  Reproduced in a subprocess on a copy of the package whose
``__pycache__`` folders are plain files and whose $HOME lies below a plain
file: neither can be created, even by root (``chmod`` alone does not stop root).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import geo6d

PACKAGE = Path(geo6d.__file__).resolve().parent

SCRIPT = """
import warnings
warnings.simplefilter("always")
import numpy as np
import geo6d, geo6d.metrics as M
print("FILE", geo6d.__file__)
pts = np.random.default_rng(0).normal(size=(50, 3))
R = np.eye(3)
t = np.array([0.0, 0.0, 1.0])
print("ADD", M.add(R, t, R, t + [0.0, 0.0, 0.01], pts))  # one small kernel: compiled, then cached
"""


def _read_only_copy(tmp_path: Path) -> Path:
    """A copy of the package in which no ``__pycache__`` can be created."""
    root = tmp_path / "site"
    shutil.copytree(PACKAGE, root / "geo6d", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for folder in [p for p in (root / "geo6d").rglob("*") if p.is_dir()] + [root / "geo6d"]:
        (folder / "__pycache__").write_text("not a directory: numba's in-tree cache cannot live here\n")
    return root


def _run(tmp_path: Path, **env_overrides) -> subprocess.CompletedProcess:
    root = _read_only_copy(tmp_path)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file: nothing can be created below it\n")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_DISABLE_JIT", "PYTHONPATH")}
    env.update(PYTHONPATH=str(root), HOME=str(blocker / "home"), TMPDIR=str(tmp), **env_overrides)
    return subprocess.run([sys.executable, "-c", SCRIPT], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("cache_dir", [None, "unwritable"])
def test_import_falls_back_to_a_writable_cache_with_one_warning(tmp_path, cache_dir):
    extra = {} if cache_dir is None else {"NUMBA_CACHE_DIR": str(tmp_path / "blocker" / "numba")}
    proc = _run(tmp_path, **extra)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "cannot cache function" not in proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    assert Path(lines["FILE"]).resolve().is_relative_to((tmp_path / "site").resolve())  # the copy ran
    assert float(lines["ADD"]) == pytest.approx(0.01)
    warned = [line for line in proc.stderr.splitlines() if "numba cannot write its cache" in line]
    assert len(warned) == 1, proc.stderr[-3000:]
    # The kernels were cached in the fallback directory (under TMPDIR), not lost.
    cached = list((tmp_path / "tmp").rglob("*.nbi"))
    assert cached, f"expected numba index files under {tmp_path / 'tmp'}, got none; {proc.stderr[-2000:]}"


def test_import_with_a_writable_numba_cache_dir_does_not_warn(tmp_path):
    proc = _run(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "numba cannot write its cache" not in proc.stderr
    assert list((tmp_path / "numba-cache").rglob("*.nbi"))


# --------------------------------------------------------------------------- what a first call compiles

FIRST_CALLS = """
import json
import numpy as np
import geo6d
from geo6d._numba import compiled_kernels
seen = {"import": compiled_kernels()}
K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
depth = np.zeros((480, 640))
depth[200:280, 280:360] = np.linspace(0.78, 0.82, 80)[:, None]
mask = depth > 0
R, t = np.eye(3), np.array([0.0, 0.0, 0.8])
s = geo6d.sample(depth, K, mask, R, t)
seen["sample"] = compiled_kernels()
geo6d.solve_pose(s.points, s.t0, s.targets)
seen["solve"] = compiled_kernels()
geo6d.sample(*(a.astype(np.float32) for a in (depth, K)), mask, R.astype(np.float32), t.astype(np.float32))
seen["float32"] = compiled_kernels()
geo6d.sample_batch([depth] * 3, K, [mask] * 3)
seen["batch"] = compiled_kernels()
big = np.zeros((480, 640)); big[40:440, 40:600] = 0.8   # above PARALLEL_MIN_PIXELS
geo6d.sample(big, K, big > 0, R, t, threads=2)
seen["threads"] = compiled_kernels()
print(json.dumps(seen))
"""


def test_a_call_compiles_only_the_kernels_it_uses():
    """Issue 19: nothing compiles at import, a call compiles its own kernels once per dtype, and a
    parallel variant only when a parallel call runs (counted from numba's dispatchers in a fresh process;
    the kernels may come from the cache, which registers the same signatures)."""
    import json

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    r = subprocess.run([sys.executable, "-c", FIRST_CALLS], env=env, capture_output=True, text=True, timeout=600,
                       check=True)
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    assert seen["import"] == {}
    fused = "geo6d.sample._fused_geo6d_mean"
    first = seen["sample"]
    assert first.get(fused) == 1 and set(first.values()) == {1}   # one specialisation each
    assert not any(k.endswith("[parallel]") for k in first)
    assert {k.rsplit(".", 1)[0] for k in first} <= {"geo6d.sample", "geo6d._validate", "geo6d._kernels"}
    # solve_pose adds the solver's kernels and recompiles none of sample's
    added = {k: v for k, v in seen["solve"].items() if k not in first}
    # (with an empty cache the helpers its kernels call compile as kernels of their own: _small_linalg)
    assert added and all(k.startswith(("geo6d.constraints.", "geo6d._validate.", "geo6d._small_linalg.")) for k in added)
    assert all(seen["solve"][k] == v for k, v in first.items())
    # float32 input: a second specialisation of the same kernel, nothing else new
    assert seen["float32"][fused] == 2
    assert not any(k.endswith("[parallel]") for k in seen["float32"])
    # sample_batch is serial by default: its serial twin only
    assert "geo6d.sample._fused_batch[serial]" in seen["batch"]
    assert not any(k.endswith("[parallel]") for k in seen["batch"])
    # only a split call compiles a parallel variant
    par = [k for k in seen["threads"] if k.endswith("[parallel]")]
    assert par and all(k.startswith("geo6d.sample.") for k in par)


COMPILE_TIMES = """
import json, time
import numpy as np
import geo6d
from geo6d._numba import compile_seconds
x = np.random.default_rng(0).uniform(0.1, 0.2, size=(50, 3)) + [0, 0, 1]
t = time.perf_counter()
geo6d.reference_point(x)
wall = time.perf_counter() - t
print(json.dumps({"passes": compile_seconds(), "wall": wall}))
"""


def test_compile_seconds_reports_what_this_process_compiled(tmp_path):
    """Issue 19's compile share: with an empty cache the kernel a call compiled appears with numba's
    pass timings (typing and lowering within the total, the total within the call's wall time); a
    second process that loads it from the cache compiled nothing."""
    import json

    env = {**{k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"},
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = [json.loads(subprocess.run([sys.executable, "-c", COMPILE_TIMES], env=env, capture_output=True, text=True,
                                      timeout=600, check=True).stdout.strip().splitlines()[-1]) for _ in range(2)]
    first, second = runs
    assert first["passes"], "expected the first process to compile a kernel"
    for p in first["passes"].values():
        assert 0 < p["typing"] < p["total"] and 0 < p["lowering"] < p["total"]
    assert sum(p["total"] for p in first["passes"].values()) <= first["wall"]
    assert second["passes"] == {}


STALE_CHILD = """
import json
import numpy as np
import geo6d
from geo6d._numba import compile_seconds
K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
depth = np.zeros((48, 64)); depth[10:30, 20:40] = 0.8
mask = depth > 0
geo6d.sample(depth, K, mask, np.eye(3), np.array([0.0, 0.0, 0.8]))
print(json.dumps({"file": geo6d.__file__, "compiled": "geo6d.sample._fused_geo6d_mean" in compile_seconds()}))
"""


def test_an_edited_shared_helper_recompiles_the_kernels_that_inline_it(tmp_path):
    """numba stamps a kernel's cache with its own source file; geo6d adds the shared kernel sources
    (geo6d._numba.SHARED_KERNEL_SOURCES), so that editing a helper another module's kernel inlines
    (here _validate.py, whose pose check sample's kernel inlines) recompiles that kernel instead of
    loading its stale code, while editing a module no kernel depends on does not.  On a copy of the
    package with its own cache folder, in fresh processes."""
    import json

    site = tmp_path / "site"
    shutil.copytree(PACKAGE, site / "geo6d", ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    env.update(PYTHONPATH=str(site), NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def compiled() -> bool:
        r = subprocess.run([sys.executable, "-c", STALE_CHILD], env=env, cwd=tmp_path, capture_output=True,
                           text=True, timeout=600, check=True)
        out = json.loads(r.stdout.strip().splitlines()[-1])
        assert out["file"].startswith(str(site))
        return out["compiled"]

    assert compiled()          # an empty cache: compiles
    assert not compiled()      # unchanged: loads
    with open(site / "geo6d" / "_validate.py", "a") as f:
        f.write("\n# an edit\n")
    assert compiled()          # a shared helper changed: the inlining kernel is compiled again
    with open(site / "geo6d" / "cli.py", "a") as f:
        f.write("\n# an edit\n")
    assert not compiled()      # no kernel depends on cli.py


def test_every_kernel_imported_across_modules_is_in_the_shared_sources():
    """A kernel module that imports another module's kernel (to inline or call it) copies its code into
    its own cache: that other module must be in SHARED_KERNEL_SOURCES, or editing it leaves stale code."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    from geo6d._numba import SHARED_KERNEL_SOURCES, ParallelKernel

    shared = {str(PACKAGE / name) for name in SHARED_KERNEL_SOURCES}
    seen = set()
    for info in pkgutil.walk_packages([str(PACKAGE)], "geo6d."):
        if info.name.startswith(("geo6d.app", "geo6d.nn", "geo6d.sim", "geo6d.__main__")):
            continue  # no kernels there (torch, Open3D): importing them adds nothing to check
        mod = importlib.import_module(info.name)
        for value in vars(mod).values():
            if isinstance(value, (CPUDispatcher, ParallelKernel)) and value.py_func.__module__ != info.name:
                src = importlib.import_module(value.py_func.__module__).__file__
                seen.add(src)
                assert src in shared, f"{info.name} uses {value.py_func.__qualname__} from {src}"
    assert seen  # the check looked at something (sample's helpers from _kernels and _validate at least)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_read_only_or_strided_poses_and_cameras_compile_nothing_new(dtype):
    """Issue 19: numba types an array's read-only flag and layout, so a read-only R (a frozen record,
    ``LINEMOD_K``) or a transposed one would compile the very same kernel again (seconds on first
    use).  Such arguments reach the kernels as writable C-contiguous arrays: after the writable call,
    the others add no specialisation, and the results are the same."""
    import sys as _sys

    import geo6d
    from geo6d.camera import LINEMOD_K
    from geo6d.metrics import mspd, mssd

    S = _sys.modules["geo6d.sample"]
    bop19 = _sys.modules["geo6d.metrics.bop19"]
    V = _sys.modules["geo6d._validate"]
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.8, 1.2, (24, 24)).astype(dtype)
    mask = rng.uniform(size=depth.shape) < 0.7
    R = Rotation.random(random_state=3).as_matrix().astype(dtype)
    t = np.array([0.01, -0.02, 1.0], dtype)
    read_only, strided_R = R.copy(), np.asfortranarray(R)
    read_only.flags.writeable = False
    t_ro = t.copy()
    t_ro.flags.writeable = False
    K = np.array(LINEMOD_K)  # writable

    ref = geo6d.sample(depth, K, mask, R, t)
    batch = geo6d.sample_batch([depth, depth], K, [mask, mask], [R, R], [t, t])
    geo6d.sample_batch([depth, depth], K, [mask, mask])  # no pose: identity rotations
    pts = rng.uniform(-0.05, 0.05, (50, 3))
    errs = (mssd(R, t, R, t + 0.001, pts, np.eye(4)[None]), mspd(R, t, R, t + 0.001, pts, np.eye(4)[None], K))
    V.rotation(R, "R", np.dtype(dtype))
    V.pose(R, t, np.dtype(dtype))
    kernels = (S._fused_geo6d_mean, S._fused_batch.serial, bop19._min_max_kernel, V._rotation_check, V._pose_check)
    counts = [len(k.signatures) for k in kernels]

    for Ra, ta in ((read_only, t_ro), (strided_R, t)):
        s = geo6d.sample(depth, K, mask, Ra, ta)
        np.testing.assert_array_equal(s.targets, ref.targets)
        b = geo6d.sample_batch([depth, depth], K, [mask, mask], np.stack([Ra.T, Ra.T]).transpose(0, 2, 1),
                               [ta, ta])  # a strided batch
        np.testing.assert_array_equal(b[1].targets, batch[1].targets)
        V.rotation(Ra, "R", np.dtype(dtype))
        V.pose(Ra, ta, np.dtype(dtype))
    ro_batch = np.stack([R, R])
    ro_batch.flags.writeable = False
    geo6d.sample_batch([depth, depth], K, [mask, mask], ro_batch, [t, t])
    assert (mssd(read_only, t_ro, R, t + 0.001, pts, np.eye(4)[None]),
            mspd(read_only, t_ro, R, t + 0.001, pts, np.eye(4)[None], LINEMOD_K)) == errs
    assert [len(k.signatures) for k in kernels] == counts
