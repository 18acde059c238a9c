"""Feature extraction for one crop: back-projection, reference point (mean),
Geo6D inputs (7 channels) and ΔABC targets, float32, N valid points.

Implementations compared in the same run:

* ``geo6d``   — ``geo6d.sample`` (the fused numba path; serial by default)
* ``geo6d, threads=2`` — ``geo6d.sample(..., threads=2)``: crops of ≥
  ``geo6d.PARALLEL_MIN_PIXELS`` mask pixels split over both cores (smaller ones serial)
* ``numpy``   — the plain vectorised numpy a user would write (below)
* ``torch``   — the same in torch on the CPU (all its threads)
* ``floor``   — the memory floor: ``np.copy`` of a buffer the size of the
  outputs into fresh memory.  It reads and writes at least as many bytes as
  the extraction (the outputs are ≥ 10× the crop's input bytes), and, like the
  extraction, must fault in fresh output pages.

and the batch driver ``geo6d.sample_batch`` over 64 crops with 1 and 2 threads,
writing into fresh memory and into a reused ``geo6d.Workspace`` (a data loader's
loop), next to ``sample`` crop by crop and the memory floor of the batch's bytes.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

import geo6d
from geo6d._kernels import _CHANNEL_TAGS, _features_rows
from geo6d._numba import flat, jit
from geo6d.camera import LINEMOD_K

from .harness import timeit_many
from .render import LAYOUT_COLUMNS, LAYOUT_ROWS

SIZES = (1_024, 4_096, 16_384, 65_536, 262_144)
K = LINEMOD_K.copy()


def make_crop(n: int, seed: int = 0):
    side = int(np.ceil(np.sqrt(n / 0.8)))
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.8, 1.2, (side, side)).astype(np.float32)
    mask = np.zeros(depth.shape, bool)
    mask.flat[rng.choice(side * side, n, replace=False)] = True
    R = Rotation.random(random_state=seed).as_matrix().astype(np.float32)
    t = np.array([0.01, -0.02, 1.0], np.float32)
    return depth, mask, R, t


def numpy_features(depth, mask, K, R, t):
    v, u = np.nonzero(mask)
    d = depth[v, u]
    ok = (d > 0) & np.isfinite(d)
    u, v, d = u[ok], v[ok], d[ok]
    x = (u - K[0, 2]).astype(np.float32) * d / np.float32(K[0, 0])
    y = (v - K[1, 2]).astype(np.float32) * d / np.float32(K[1, 1])
    pts = np.stack([x, y, d], 1)
    t0 = pts.mean(0)
    dd0 = d * t0[2]
    inputs = np.stack([x / d - t0[0] / t0[2], y / d - t0[1] / t0[2], d - t0[2], dd0,
                       t0[0] / dd0, t0[1] / dd0, t0[2] / dd0], 1)
    a = (pts - t) @ R
    a0 = R.T @ (t0 - t)
    targets = a / d[:, None] - a0 / t0[2]
    return pts, np.stack([u, v], 1), inputs, targets


def torch_features(depth, mask, K, R, t):
    import torch

    v, u = torch.nonzero(mask, as_tuple=True)
    d = depth[v, u]
    ok = (d > 0) & torch.isfinite(d)
    u, v, d = u[ok], v[ok], d[ok]
    x = (u - K[0, 2]) * d / K[0, 0]
    y = (v - K[1, 2]) * d / K[1, 1]
    pts = torch.stack([x, y, d], 1)
    t0 = pts.mean(0)
    dd0 = d * t0[2]
    inputs = torch.stack([x / d - t0[0] / t0[2], y / d - t0[1] / t0[2], d - t0[2], dd0,
                          t0[0] / dd0, t0[1] / dd0, t0[2] / dd0], 1)
    a = (pts - t) @ R
    a0 = R.T @ (t0 - t)
    targets = a / d[:, None] - a0 / t0[2]
    return pts, torch.stack([u, v], 1), inputs, targets


def run(quick: bool = False) -> dict:
    import torch

    rows = []
    sizes = SIZES[:3] if quick else SIZES
    for n in sizes:
        depth, mask, R, t = make_crop(n)
        s = geo6d.sample(depth, K, mask, R, t)
        ref = numpy_features(depth, mask, K, R, t)
        # same numbers first: the comparison is only meaningful between equal outputs
        np.testing.assert_allclose(s.inputs, ref[2], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(s.targets, ref[3], rtol=1e-3, atol=1e-5)
        td, tm = torch.from_numpy(depth), torch.from_numpy(mask)
        tK, tR, tt = (torch.tensor(K, dtype=torch.float32), torch.from_numpy(R), torch.from_numpy(t))
        in_bytes = depth.nbytes + mask.nbytes + R.nbytes + t.nbytes
        out_bytes = sum(a.nbytes for a in (s.points, s.pixels, s.inputs, s.targets, s.t0))
        src = np.ones(out_bytes, np.uint8)

        times = timeit_many({
            "geo6d": lambda: geo6d.sample(depth, K, mask, R, t),
            "geo6d, threads=2": lambda: geo6d.sample(depth, K, mask, R, t, threads=2),
            "numpy": lambda: numpy_features(depth, mask, K, R, t),
            "torch": lambda: torch_features(td, tm, tK, tR, tt),
            "floor": lambda: src.copy(),
        }, repeat=21, min_time=0.05)
        rows.append({"n": n, "bytes_in": in_bytes, "bytes_out": out_bytes, "seconds": times})
    return {"rows": rows, "fixed": run_fixed(), "batch": run_batch(quick), "contention": run_contention(),
            "layout": run_layout(), "parallel_min_pixels": geo6d.PARALLEL_MIN_PIXELS}


@jit
def _features_row_major(points, t0, out, one, tag):
    # geo6d's own feature loop (inlined, as in sample's kernel) over all points into (N, 7).
    _features_rows(points, 0, points.shape[0], t0, out, one, tag)


@jit
def _features_columns(points, t0, out, one):
    # The same arithmetic, in the same order, into 7 separate columns: out is (7, N), a layout the
    # API does not have; its contiguous stores show what the interleaved (N, 7) stores cost.
    p = flat(points)
    x0, y0, d0 = t0[0], t0[1], t0[2]
    inv_d0 = one / d0
    for i in range(points.shape[0]):
        x, y, d = p[3 * i], p[3 * i + 1], p[3 * i + 2]
        inv_d = one / d
        inv_dd0 = inv_d * inv_d0
        out[0, i] = x * inv_d - x0 * inv_d0
        out[1, i] = y * inv_d - y0 * inv_d0
        out[2, i] = d - d0
        out[3, i] = d * d0
        out[4, i] = x0 * inv_dd0
        out[5, i] = y0 * inv_dd0
        out[6, i] = inv_d


def run_layout(n: int = 16_384) -> dict:
    """The feature loop alone on one crop's points (float32, one thread): into geo6d's row-major
    (N, 7) inputs against the same arithmetic into 7 separate columns (equal values, checked), to
    measure what the interleaved stores of the row-major layout cost."""
    depth, mask, R, t = make_crop(n)
    s = geo6d.sample(depth, K, mask, R, t)
    one = np.float32(1)
    rows, cols = np.empty((s.n_points, 7), np.float32), np.empty((7, s.n_points), np.float32)
    _features_row_major(s.points, s.t0, rows, one, _CHANNEL_TAGS[7])
    _features_columns(s.points, s.t0, cols, one)
    if not (np.array_equal(rows, s.inputs) and np.array_equal(cols.T, rows)):
        raise RuntimeError("the layout benchmark's two loops do not compute sample's inputs")
    return {"n": int(s.n_points), "seconds": timeit_many({
        LAYOUT_ROWS: lambda: _features_row_major(s.points, s.t0, rows, one, _CHANNEL_TAGS[7]),
        LAYOUT_COLUMNS: lambda: _features_columns(s.points, s.t0, cols, one),
    }, repeat=21, min_time=0.05)}


def run_fixed() -> dict:
    """The fixed per-call cost of ``geo6d.sample`` (issue 20): a 4×4 float32 crop, 16 points, with
    and without a pose, so that validation, allocation, dispatch and the result object dominate."""
    depth, mask, R, t = make_crop(16)
    return {"n": int(mask.sum()), "seconds": timeit_many({
        "with pose": lambda: geo6d.sample(depth, K, mask, R, t),
        "no pose": lambda: geo6d.sample(depth, K, mask),
    }, repeat=21, min_time=0.05)}


def run_contention(n: int = 16_384) -> dict:
    """One crop of n points on 2 threads and on 1 while another process keeps one core busy:
    a thread-split crop waits for its slowest thread, which now shares its core."""
    import subprocess
    import sys

    depth, mask, R, t = make_crop(n)
    fns = {"geo6d": lambda: geo6d.sample(depth, K, mask, R, t),
           "geo6d, threads=2": lambda: geo6d.sample(depth, K, mask, R, t, threads=2)}
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        seconds = timeit_many(fns, repeat=21, min_time=0.05)
    finally:
        busy.kill()
        busy.wait()
    return {"n": n, "busy_processes": 1, "seconds": seconds}


def run_batch(quick: bool = False) -> dict:
    """64 crops of 16k points: the batched kernel on 1 and 2 threads, fresh memory or a workspace."""
    crops = [make_crop(16_384, seed=k) for k in range(16 if quick else 64)]
    depths, masks, Rs, ts = map(list, zip(*crops))
    ws = {1: geo6d.Workspace(), 2: geo6d.Workspace()}

    def loop():
        return [geo6d.sample(d, K, m, R_, t_) for d, m, R_, t_ in crops]

    def batch(workers, workspace=None):
        return lambda: geo6d.sample_batch(depths, K, masks, Rs, ts, workers=workers, workspace=workspace)

    out_bytes = sum(a.nbytes for s in batch(2)() for a in (s.points, s.pixels, s.inputs, s.targets))
    src = np.ones(out_bytes, np.uint8)
    # Pairs interleaved separately: calls that map and unmap 70 MB of fresh memory disturb
    # whatever runs next (page zeroing, TLB shootdowns), so each ratio compares like with like.
    seconds = {}
    for group in ({"sample_batch + Workspace, 1 thread": batch(1, ws[1]),
                   "sample_batch + Workspace, 2 threads": batch(2, ws[2])},
                  {"sample_batch, 1 thread": batch(1), "sample_batch, 2 threads": batch(2)},
                  {"sample loop, 1 thread": loop, "floor (fresh copy of the batch's bytes)": lambda: src.copy()}):
        seconds.update(timeit_many(group, repeat=11, min_time=0.05))
    return {"crops": len(crops), "n": 16_384, "bytes_out": out_bytes, "seconds": seconds}
