import re

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.spatial.transform import Rotation

import geo6d
from geo6d import backproject, camera_features, object_targets, reference_point, sample, sample_batch
from conftest import DTYPES, LINEMOD_K


def crop(seed, dtype, shape=(48, 64)):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 1.5, shape).astype(dtype)
    depth[rng.random(shape) < 0.1] = 0
    mask = rng.random(shape) < 0.6
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.0, 0.05, 1.0]) + rng.normal(0, 0.1, 3)
    return depth, mask, R, t


@given(st.integers(0, 10_000), st.sampled_from(DTYPES), st.booleans(), st.booleans())
def test_fused_path_equals_step_by_step(seed, dtype, exact, with_pose):
    depth, mask, R, t = crop(seed, dtype)
    s = sample(depth, LINEMOD_K, mask, R if with_pose else None, t if with_pose else None, exact=exact)
    pts, pix = backproject(depth, LINEMOD_K, mask)
    t0 = reference_point(pts)
    np.testing.assert_array_equal(s.points, pts)
    np.testing.assert_array_equal(s.pixels, pix)
    np.testing.assert_array_equal(s.t0, t0)
    np.testing.assert_array_equal(s.inputs, camera_features(pts, t0, exact=exact))
    if with_pose:
        np.testing.assert_array_equal(s.targets, object_targets(pts, R, t, t0))
        np.testing.assert_allclose(s.translation_target, t - t0, atol=1e-6 * np.linalg.norm(t))
    else:
        assert s.targets is None and s.translation_target is None


@pytest.mark.parametrize("strategy", geo6d.STRATEGIES)
@pytest.mark.parametrize("kind", geo6d.KINDS)
def test_every_strategy_and_kind(strategy, kind):
    depth, mask, R, t = crop(1, np.float64)
    s = sample(depth, LINEMOD_K, mask, R, t, strategy=strategy, kind=kind)
    assert s.strategy == strategy and s.kind == kind
    assert np.all(np.isfinite(s.inputs)) and np.all(np.isfinite(s.targets))
    if kind == "geo6d":
        r = geo6d.constraint_residual(s.points, s.t0, s.targets, R, t)
        assert np.abs(r).max() < 1e-12


def test_sample_batch_equals_loop_and_validates():
    crops = [crop(k, np.float32, shape=(30 + k, 40)) for k in range(6)]
    depths, masks, Rs, ts = map(list, zip(*crops))
    batch = sample_batch(depths, LINEMOD_K, masks, Rs, ts, workers=2)
    for b, (d, m, R, t) in zip(batch, crops):
        ref = sample(d, LINEMOD_K, m, R, t)
        np.testing.assert_array_equal(b.inputs, ref.inputs)
        np.testing.assert_array_equal(b.targets, ref.targets)
    with pytest.raises(ValueError, match="one mask per depth crop, got 5 masks for 6 crops"):
        sample_batch(depths, LINEMOD_K, masks[:5])
    with pytest.raises(ValueError, match="expected 'workers' >= 1, got 0"):
        sample_batch(depths, LINEMOD_K, masks, workers=0)
    with pytest.raises(TypeError, match="expected an integer for 'workers', got float"):
        sample_batch(depths, LINEMOD_K, masks, workers=2.5)


@pytest.mark.parametrize("with_pose", [True, False])
@pytest.mark.parametrize("dtype", DTYPES)
def test_batched_kernel_path_equals_sample(with_pose, dtype):
    crops = [crop(k, dtype, shape=(32, 40)) for k in range(7)]  # equal shapes: one parallel call
    depths, masks, Rs, ts = map(list, zip(*crops))
    kw = dict(Rs=Rs, ts=ts) if with_pose else {}
    batch = sample_batch(depths, LINEMOD_K, masks, workers=2, exact=True, **kw)
    for b, (d, m, R, t) in zip(batch, crops):
        ref = sample(d, LINEMOD_K, m, R if with_pose else None, t if with_pose else None, exact=True)
        for f in ("points", "pixels", "t0", "inputs"):
            np.testing.assert_array_equal(getattr(b, f), getattr(ref, f))
        if with_pose:
            np.testing.assert_array_equal(b.targets, ref.targets)
            np.testing.assert_array_equal(b.translation_target, ref.translation_target)
        else:
            assert b.targets is None
    tiny = [m.copy() for m in masks]
    tiny[3][:] = False
    tiny[3][0, :2] = True
    with pytest.raises(ValueError, match=r"'masks\[3\]', got [0-2] \(mask has 2 pixels"):
        sample_batch(depths, LINEMOD_K, tiny, workers=2)
    assert sample_batch([], LINEMOD_K, []) == []


def test_an_int_threads_skips_its_validation_call(monkeypatch):
    # A share of sample()'s fixed cost: an int threads >= 1 (the default 1) is taken as it is; anything else
    # (a bool, 0, a float) goes to positive_int, which names the argument.
    from geo6d import _validate as V

    def called(*args, **kwargs):
        raise AssertionError("positive_int was called")

    depth, mask, R, t = crop(1, np.float64)
    monkeypatch.setattr(V, "positive_int", called)
    sample(depth, LINEMOD_K, mask, R, t)
    sample(depth, LINEMOD_K, mask, R, t, threads=1)
    sample(depth, LINEMOD_K, mask, R, t, threads=2)
    for bad in (True, 0, 1.0):
        with pytest.raises(AssertionError, match="positive_int was called"):
            sample(depth, LINEMOD_K, mask, R, t, threads=bad)


def test_batch_pose_count_error_names_both_counts_and_a_stack_is_used_as_is():
    # Three crops: one (3, 3) rotation or one (3,) translation has the right len() (3), so only the
    # batched path's check of the validated arrays can tell that it is one pose, not three.
    crops = [crop(k, np.float64, shape=(32, 40)) for k in range(3)]
    depths, masks, Rs, ts = map(list, zip(*crops))
    with pytest.raises(ValueError, match=r"expected 3 poses, got 1 rotations and 3 translations"):
        sample_batch(depths, LINEMOD_K, masks, Rs[0], np.stack(ts))
    with pytest.raises(ValueError, match=r"expected 3 poses, got 3 rotations and 1 translations"):
        sample_batch(depths, LINEMOD_K, masks, np.stack(Rs), ts[0])
    stack = np.stack(depths)  # a (B, H, W) array is the batch as it is: no copy of the crops
    assert sample_module._stacked(stack) is stack
    assert sample_module._stacked(depths) is not None and sample_module._stacked(depths).shape == stack.shape


# --- the parallel single-crop kernel, the fork guard, the workspace ---------------------------------------

import importlib
import math
import multiprocessing
import sys

from geo6d import Workspace
from geo6d._numba import threads

sample_module = importlib.import_module("geo6d.sample")  # geo6d.sample is also the function
FIELDS = ("points", "pixels", "t0", "inputs", "targets", "translation_target")


@pytest.fixture(autouse=True, scope="module")
def _split_from_8192():
    # These tests split crops of about 13k mask pixels (quick also with the JIT off): the split's bits
    # must not depend on where the calibrated threshold lies (the threshold's own test is below).
    # Module scope: hypothesis refuses function-scoped fixtures in its tests.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sample_module, "PARALLEL_MIN_PIXELS", 8192)
        yield


def test_threads_split_only_crops_of_at_least_parallel_min_pixels(monkeypatch):
    """sample(..., threads=2) runs the split kernel from PARALLEL_MIN_PIXELS mask pixels on, the serial
    one below (issue 20: a split that does not pay must not be taken), in a process that may split."""
    if not sample_module.parallel_allowed():
        pytest.skip("no parallel kernels in this process (forked after import)")
    depth, mask, R, t = big_crop(0, np.float32)
    n = int(np.count_nonzero(mask))
    calls = []
    real = sample_module._fused_geo6d_mean_parallel

    def spy(*args):
        calls.append(args[-3])  # the chunk count
        return real(*args)

    monkeypatch.setattr(sample_module, "_fused_geo6d_mean_parallel", spy)
    monkeypatch.setattr(sample_module, "PARALLEL_MIN_PIXELS", n + 1)
    below = sample(depth, LINEMOD_K, mask, R, t, threads=2)
    assert calls == []
    monkeypatch.setattr(sample_module, "PARALLEL_MIN_PIXELS", n)
    at = sample(depth, LINEMOD_K, mask, R, t, threads=2)
    assert calls == [2]
    assert_same_sample(below, at)
    assert geo6d.PARALLEL_MIN_PIXELS == 32768  # the calibrated value the README and benchmarks cite


def big_crop(seed, dtype, shape=(120, 160)):
    # ≥ PARALLEL_MIN_PIXELS mask pixels (as _split_from_8192 sets it), so sample() splits the crop over threads
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 1.5, shape).astype(dtype)
    depth[rng.random(shape) < 0.1] = 0
    depth[rng.random(shape) < 0.02] = np.nan
    mask = rng.random(shape) < 0.7
    assert np.count_nonzero(mask) >= sample_module.PARALLEL_MIN_PIXELS
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.0, 0.05, 1.0]) + rng.normal(0, 0.1, 3)
    return depth, mask, R, t


def assert_same_sample(a, b):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=f)


@given(st.integers(0, 10_000), st.sampled_from(DTYPES), st.booleans(), st.booleans())
def test_parallel_crop_equals_serial_and_step_by_step(seed, dtype, exact, with_pose):
    depth, mask, R, t = big_crop(seed, dtype)
    pose = (R, t) if with_pose else (None, None)
    par = sample(depth, LINEMOD_K, mask, *pose, exact=exact, threads=2)
    ser = sample(depth, LINEMOD_K, mask, *pose, exact=exact)  # the default: serial
    with threads(1):  # more bands than numba threads: the bands queue, same bits
        queued = sample(depth, LINEMOD_K, mask, *pose, exact=exact, threads=3)
    assert_same_sample(par, ser)
    assert_same_sample(queued, ser)
    pts, pix = backproject(depth, LINEMOD_K, mask)
    t0 = reference_point(pts)
    np.testing.assert_array_equal(par.points, pts)
    np.testing.assert_array_equal(par.pixels, pix)
    np.testing.assert_array_equal(par.t0, t0)
    np.testing.assert_array_equal(par.inputs, camera_features(pts, t0, exact=exact))
    if with_pose:
        np.testing.assert_array_equal(par.targets, object_targets(pts, R, t, t0))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("scale, raw", [(1e-3, "smallest_subnormal"), (4.0, "half_max")])
def test_split_counts_what_the_scan_keeps_when_scaling_underflows_or_overflows(dtype, scale, raw):
    """The split path counts each band's valid pixels first (_count_valid), with the scan's own rule on
    the scaled depth, 0 < depth·depth_scale < inf: a raw depth that scaling takes to 0 (a subnormal times
    1e-3) or to inf (half the largest float times 4) is dropped by both, so the split equals the serial
    call and keeps exactly the pixels numpy's product keeps."""
    depth, mask, R, t = big_crop(5, dtype)
    raw_depth = (depth / dtype(scale)).astype(dtype)
    bad = np.finfo(dtype).smallest_subnormal if raw == "smallest_subnormal" else np.finfo(dtype).max / 2
    where = np.flatnonzero(mask & (depth > 0) & np.isfinite(depth))[::97]
    raw_depth.flat[where] = bad
    with np.errstate(over="ignore"):
        scaled = raw_depth * dtype(scale)
    keep = mask & (scaled > 0) & (scaled < np.inf)
    assert not keep.flat[where].any() and len(where) > 10
    par = sample(raw_depth, LINEMOD_K, mask, R, t, depth_scale=scale, threads=2)
    ser = sample(raw_depth, LINEMOD_K, mask, R, t, depth_scale=scale)
    assert_same_sample(par, ser)
    assert par.n_points == np.count_nonzero(keep)


@pytest.mark.parametrize("chunks", [2, 3, 7, 120])
@pytest.mark.parametrize("layout", ["random", "top_rows_only", "one_band_empty", "bottom_row_only", "whole_blocks"])
def test_parallel_kernel_is_independent_of_the_chunking(chunks, layout):
    # Called directly with more bands than threads: bands with no valid pixel, bands that start or
    # end inside one of the mean's blocks, trailing empty bands, and a band per image row.
    depth, mask, R, t = big_crop(3, np.float64)
    if layout == "top_rows_only":
        mask[40:] = False
    elif layout == "one_band_empty":
        mask[50:70] = False
    elif layout == "bottom_row_only":
        mask[:-1] = False
    elif layout == "whole_blocks":  # exactly 2 blocks of the mean: the last block ends with the points
        valid = np.flatnonzero(mask & (depth > 0) & np.isfinite(depth))
        mask[:] = False
        mask.flat[valid[: 2 * sample_module.MEAN_BLOCK]] = True
    n_max = int(np.count_nonzero(mask))
    Rm, tv = R.astype(np.float64), t.astype(np.float64)

    def run(kernel, *extra):
        pix = np.full((n_max, 2), -1, np.int64)
        pts = np.full((n_max, 3), np.nan)
        inp = np.full((n_max, 7), np.nan)
        tgt = np.full((n_max, 3), np.nan)
        cam = geo6d.camera.camera_args(LINEMOD_K)
        work = np.full(depth.shape[0] + depth.shape[1] + 6, np.nan)  # the rays, then t0 and Δt
        sums = np.full(sample_module._blocks(n_max), np.nan)  # stale scratch: the kernels clear what they read
        out = kernel(depth, mask, 1.0, cam, Rm, tv, True, pts, pix, inp, tgt, 1.0, (0,) * 7, *extra, work, sums)
        n = out[0] if isinstance(out, tuple) else out
        return n, work[-6:-3].copy(), work[-3:].copy(), pts[:n], pix[:n], inp[:n], tgt[:n]

    box = sample_module._mask_box_count(mask)[0]
    ser = run(sample_module._fused_geo6d_mean, box + (0, 0), 0.0)
    par = run(sample_module._fused_geo6d_mean_parallel, chunks)
    whole = run(sample_module._fused_geo6d_mean, (0, mask.shape[0], 0, mask.shape[1], 0, 0), 0.0)
    for a, b in zip(ser, whole):  # the box is only where to look: scanning the frame gives the same bits
        np.testing.assert_array_equal(a, b)
    pts, _ = backproject(depth, LINEMOD_K, mask)
    assert par[0] == ser[0] == len(pts)
    np.testing.assert_array_equal(ser[1], reference_point(pts))
    np.testing.assert_array_equal(ser[2], tv - ser[1])  # Δt, numpy's own subtraction
    for a, b in zip(ser[1:], par[1:]):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("variant", ["parallel", "serial"])
def test_a_last_block_cut_by_a_band_edge_is_summed_from_the_points(variant):
    # Two bands of one image row each: row 0 holds points 0..2099, row 1 points 2100..2147, so the last
    # block of the mean (2048..2147, the last entry of the block table) starts in band 0, which does not
    # end the points, and ends in band 1, which does not start it: no band sums it, and the mean must
    # sum it from the points.  The block table arrives stale (NaN, a reused workspace's leftovers), so
    # the kernel must clear every entry it may read, the last one too.
    B = sample_module.MEAN_BLOCK
    w = B + 52
    depth = np.full((2, w), 0.8)
    depth[0] += np.linspace(0.0, 0.05, w)
    mask = np.zeros((2, w), bool)
    mask[0] = True
    mask[1, :B + 100 - w] = True
    n_max = int(np.count_nonzero(mask))
    assert n_max == B + 100 and n_max % B != 0
    pix = np.empty((n_max, 2), np.int64)
    pts = np.empty((n_max, 3))
    inp = np.empty((n_max, 7))
    tgt = np.empty((n_max, 3))
    work = np.full(2 + w + 6, np.nan)
    sums = np.full(sample_module._blocks(n_max), np.nan)
    kernel = sample_module._fused_geo6d_mean_parallel
    kernel = kernel.parallel if variant == "parallel" else kernel.serial
    cam = geo6d.camera.camera_args(LINEMOD_K)
    n = kernel(depth, mask, 1.0, cam, np.eye(3), np.array([0.0, 0.0, 0.8]), True, pts, pix, inp, tgt, 1.0,
               (0,) * 7, 2, work, sums)
    assert n == n_max
    want, _ = backproject(depth, LINEMOD_K, mask)
    np.testing.assert_array_equal(pts, want)
    np.testing.assert_array_equal(work[-6:-3], reference_point(want))
    np.testing.assert_array_equal(work[-3:], np.array([0.0, 0.0, 0.8]) - work[-6:-3])


def test_mean_is_summed_blockwise():
    # The blockwise order is the definition: the float64 mean equals the ordered sum of block sums,
    # and is within a few ulps of math.fsum (exactly rounded) on a long float32 column.
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3, 3, (3 * sample_module.MEAN_BLOCK + 17, 3)).astype(np.float32)
    pts[:, 2] += 3.5  # positive depth
    got = reference_point(pts)
    B = sample_module.MEAN_BLOCK
    for k in range(3):
        col = pts[:, k].astype(np.float64)
        blocks = [sum(col[lo:lo + B].tolist()) for lo in range(0, len(col), B)]  # sequential sums
        total = 0.0
        for s in blocks:
            total += s
        assert got[k] == np.float32(total / len(col))
        assert abs(total - math.fsum(col)) <= 1e-12 * math.fsum(np.abs(col))


def _child_sample(conn, depth, mask, R, t):
    s = sample(depth, LINEMOD_K, mask, R, t, threads=2)
    b = sample_batch([depth, depth], LINEMOD_K, [mask, mask], [R, R], [t, t], workers=2)
    conn.send((s.inputs, s.targets, b[1].inputs, sample_module.parallel_allowed()))
    conn.close()


@pytest.mark.skipif(sys.platform != "linux", reason="fork start method")
def test_forked_worker_runs_serial_kernels_with_the_same_results():
    # GNU OpenMP does not survive fork: numba terminates a child that starts a parallel region after
    # its parent did.  A DataLoader-style forked worker must fall back to the serial kernels.
    depth, mask, R, t = big_crop(5, np.float32)
    parent = sample(depth, LINEMOD_K, mask, R, t, threads=2)  # the parent's OpenMP pool is now running
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_sample, args=(send, depth, mask, R, t))
    proc.start()
    send.close()
    assert recv.poll(120), "the forked child sent nothing"
    inputs, targets, batch_inputs, child_parallel = recv.recv()
    proc.join(30)
    assert proc.exitcode == 0
    assert child_parallel is False
    np.testing.assert_array_equal(inputs, parent.inputs)
    np.testing.assert_array_equal(targets, parent.targets)
    np.testing.assert_array_equal(batch_inputs, parent.inputs)


def test_workspace_reuses_memory_only_when_nothing_refers_to_it():
    depth, mask, R, t = big_crop(7, np.float32)
    ws = Workspace()
    assert ws.nbytes == 0
    ref = sample(depth, LINEMOD_K, mask, R, t)
    first = sample(depth, LINEMOD_K, mask, R, t, workspace=ws)
    assert_same_sample(first, ref)
    held = ws.nbytes
    addr = first.inputs.__array_interface__["data"][0]
    kept_inputs = first.inputs.copy()
    # `first` is alive: the second call must not write into its memory
    other_depth = depth * 1.1
    second = sample(other_depth, LINEMOD_K, mask, R, t, workspace=ws)
    np.testing.assert_array_equal(first.inputs, kept_inputs)
    assert second.inputs.__array_interface__["data"][0] != addr
    # a view of a view keeps it alive too
    tail = second.targets[5:][::2]
    del second
    third = sample(depth, LINEMOD_K, mask, R, t, workspace=ws)
    assert_same_sample(third, ref)
    assert tail.base is not None and np.all(np.isfinite(tail))
    kept_tail = tail.copy()
    del first, third
    fourth = sample(depth, LINEMOD_K, mask, R, t, workspace=ws)
    np.testing.assert_array_equal(tail, kept_tail)  # still untouched: `tail` holds the previous buffer
    addr4 = fourth.inputs.__array_interface__["data"][0]
    del fourth, tail
    fifth = sample(depth, LINEMOD_K, mask, R, t, workspace=ws)  # nothing alive: same memory again
    assert fifth.inputs.__array_interface__["data"][0] == addr4
    assert ws.nbytes >= held
    assert_same_sample(fifth, ref)


def test_workspace_shared_by_threads_and_by_the_batch_driver():
    from concurrent.futures import ThreadPoolExecutor

    crops = [big_crop(k, np.float32) for k in range(8)]
    refs = [sample(d, LINEMOD_K, m, R, t) for d, m, R, t in crops]
    ws = Workspace()
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda c: sample(c[0], LINEMOD_K, c[1], c[2], c[3], workspace=ws), crops * 3))
    for g, r in zip(got, refs * 3):
        assert_same_sample(g, r)
    depths, masks, Rs, ts = map(list, zip(*crops))
    for workers in (1, 2):
        for _ in range(2):  # the second call reuses the first one's memory once it is dropped
            batch = sample_batch(depths, LINEMOD_K, masks, Rs, ts, workers=workers, workspace=ws)
            for b, r in zip(batch, refs):
                assert_same_sample(b, r)
            del batch


def test_workspace_argument_is_validated():
    depth, mask, R, t = big_crop(8, np.float32)
    for call in (lambda: sample(depth, LINEMOD_K, mask, R, t, workspace=bytearray(10)),
                 lambda: sample_batch([depth] * 2, LINEMOD_K, [mask] * 2, workspace="memory"),
                 lambda: sample(depth, LINEMOD_K, mask, strategy="median", workspace=1.0)):
        with pytest.raises(TypeError, match="expected a geo6d.Workspace for 'workspace', got (bytearray|str|float)"):
            call()


def test_intrinsics_object_and_matrix_give_the_same_sample():
    depth, mask, R, t = big_crop(9, np.float64)
    a = sample(depth, geo6d.Intrinsics.from_matrix(LINEMOD_K), mask, R, t)
    b = sample(depth, LINEMOD_K.tolist(), mask, R, t)  # a nested list is a matrix too
    assert_same_sample(a, b)
    bad = np.array(LINEMOD_K, dtype=float)
    bad[0, 0] = -1
    with pytest.raises(ValueError, match="expected a finite positive 'fx', got -1.0"):
        sample(depth, bad, mask, R, t)


@pytest.mark.parametrize("workers", [1, 2])
def test_large_mask_with_almost_no_depth_is_an_error(workers):
    depth, mask, R, t = big_crop(10, np.float32)
    depth[:] = 0
    depth[5, 7] = depth[60, 9] = 1.0
    mask[5, 7] = mask[60, 9] = True
    with pytest.raises(ValueError, match=r"at least 3 pixels with valid depth in 'mask', got 2 \(mask has \d+ pixels"):
        sample(depth, LINEMOD_K, mask, R, t, threads=workers)


def test_threads_argument_is_validated():
    depth, mask, R, t = big_crop(11, np.float32)
    with pytest.raises(ValueError, match="expected 'threads' >= 1, got 0"):
        sample(depth, LINEMOD_K, mask, R, t, threads=0)
    for bad in (2.0, True, "2"):
        with pytest.raises(TypeError, match="expected an integer for 'threads', got"):
            sample(depth, LINEMOD_K, mask, R, t, threads=bad)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("strategy", ["roi_center_mean_depth", "roi_center_nearest_depth"])
def test_default_roi_is_the_masks_inclusive_box(dtype, strategy):
    # Hand-worked L-shaped mask: columns 3..6 of rows 2..3, and column 3 of rows 4..5 (valid depth
    # everywhere). Its pixels' box, both ends inclusive, is u 3..6, v 2..5: centre (4.5, 3.5).
    # With fx = 100, fy = 200, cx = 2, cy = 1: x0 = (4.5 − 2) d0 / 100, y0 = (3.5 − 1) d0 / 200.
    # (An end-exclusive box 3..7 × 2..6 would give the centre (5, 4): half a pixel off.)
    K = np.array([[100.0, 0.0, 2.0], [0.0, 200.0, 1.0], [0.0, 0.0, 1.0]])
    depth = np.zeros((8, 10), dtype=dtype)
    mask = np.zeros((8, 10), bool)
    mask[2:4, 3:7] = True
    mask[4:6, 3] = True
    depth[mask] = 1.0
    depth[2, 3] = 0.5  # the nearest point
    depth[5, 3] = 2.0
    d0 = {"roi_center_mean_depth": (0.5 + 8 * 1.0 + 2.0) / 10, "roi_center_nearest_depth": 0.5}[strategy]
    s = sample(depth, K, mask, strategy=strategy)
    np.testing.assert_allclose(s.t0, [2.5 * d0 / 100, 2.5 * d0 / 200, d0], rtol=1e-6)
    assert s.t0.dtype == dtype
    # the same as reference_point with the box given explicitly
    np.testing.assert_array_equal(s.t0, reference_point(s.points, strategy, roi=(3, 2, 6, 5), K=K))


def _box_oracle(mask):
    """The box (end exclusive) and count from np.nonzero: independent of both scans."""
    vs, us = np.nonzero(mask)
    if vs.size == 0:
        return [0, 0, 0, 0], 0
    return [vs.min(), vs.max() + 1, us.min(), us.max() + 1], vs.size


@given(h=st.integers(129, 300), w8=st.integers(16, 90), extra=st.integers(0, 7), seed=st.integers(0, 2 ** 32 - 1),
       n=st.integers(0, 40), edge=st.sampled_from(["none", "corners", "first_row", "last_col", "one_pixel"]))
def test_mask_box_count_against_nonzero(h, w8, extra, seed, n, edge):
    """Issue 20: the box and count come from a word-wise scan (8 pixels a uint64, whole rows OR-ed,
    nonzero bytes counted by bit folding); widths not a multiple of 8 take numpy's path.  Both equal
    np.nonzero's box and count, for masks with pixels on the frame's edges, in the first/last word of
    a row, in one pixel, or none, and for mask bytes other than 1."""
    rng = np.random.default_rng(seed)
    W = 8 * w8 + extra
    mask = np.zeros((h, W), bool)
    mask[rng.integers(0, h, n), rng.integers(0, W, n)] = True
    if edge == "corners":
        mask[0, 0] = mask[-1, -1] = True
    elif edge == "first_row":
        mask[0, rng.integers(0, W)] = True
    elif edge == "last_col":
        mask[rng.integers(0, h), W - 1] = True
    elif edge == "one_pixel":
        mask[:] = False
        mask[rng.integers(0, h), rng.integers(0, W)] = True
    box, count = sample_module._mask_box_count(mask)
    want_box, want_count = _box_oracle(mask)
    assert count == want_count
    np.testing.assert_array_equal(box, want_box)
    np.testing.assert_array_equal(sample_module._mask_box_naive(mask), want_box)
    # mask bytes other than 1 (a uint8 array viewed as bool) are True everywhere in numpy: here too
    raw = mask.view(np.uint8) * np.uint8(rng.integers(1, 256))
    box2, count2 = sample_module._mask_box_count(raw.view(bool))
    assert count2 == want_count
    np.testing.assert_array_equal(box2, want_box)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_full_frame_mask_equals_its_crop(dtype):
    """sample() on a 640×480 frame with a small mask scans the mask's box only: the result is the
    same bits as on the bounding-box crop with the principal point moved (points, pixels shifted)."""
    rng = np.random.default_rng(1)
    depth = np.zeros((480, 640), dtype)
    depth[150:230, 400:470] = rng.uniform(0.7, 0.9, (80, 70)).astype(dtype)
    mask = depth > 0
    mask[150:160, 400:410] = False  # not a rectangle
    box = sample_module._mask_box_count(mask)[0]
    np.testing.assert_array_equal(box, [150, 230, 400, 470])
    np.testing.assert_array_equal(sample_module._mask_box_count(np.zeros((480, 640), bool))[0], [0, 0, 0, 0])
    np.testing.assert_array_equal(sample_module._mask_box_count(np.zeros((4, 5), bool))[0], [0, 4, 0, 5])  # small: whole
    odd = np.zeros((300, 201), bool)  # a width the word scan cannot take
    odd[7, 200] = odd[299, 3] = True
    np.testing.assert_array_equal(sample_module._mask_box_count(odd)[0], [7, 300, 3, 201])
    full = geo6d.sample(depth, LINEMOD_K, mask)
    pts, pix = backproject(depth, LINEMOD_K, mask)
    np.testing.assert_array_equal(full.points, pts)
    np.testing.assert_array_equal(full.pixels, pix)
    assert full.points.dtype == dtype


def test_the_quick_result_constructor_builds_a_plain_frozen_sample():
    """_sample_of skips the frozen dataclass's per-field setattr: the result must be the same Sample."""
    import dataclasses

    vals = (np.zeros((2, 3)), np.zeros((2, 2), np.int64), np.ones(3), np.zeros((2, 7)), ("a",), None, None,
            None, None, "geo6d", "mean")
    a, b = sample_module._sample_of(*vals), geo6d.Sample(*vals)
    assert type(a) is geo6d.Sample and repr(a) == repr(b) and a.n_points == 2
    assert [getattr(a, f.name) is v for f, v in zip(dataclasses.fields(geo6d.Sample), vals)] == [True] * len(vals)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.kind = "offset"


def test_workspace_takes_a_quarter_more_than_a_call_needs():
    """Documented: an allocating Workspace takes n + n // 4 bytes for a call of n bytes, so a crop up to
    a quarter larger reuses it.  n from the outputs' layout (4 views, each on a 64-byte offset, then the
    kernel's scratch: 4 float64 block sums per 2048 points and the W + H rays, t0 and Δt)."""
    depth = np.full((10, 10), 0.8)
    mask = np.ones((10, 10), bool)
    ws = Workspace()
    s = sample(depth, LINEMOD_K, mask, np.eye(3), np.array([0.0, 0.0, 0.8]), workspace=ws)
    n = 100
    up = lambda b: -(-b // 64) * 64  # noqa: E731
    # pixels, points, inputs, targets (float64), block sums, rays + t0 + Δt
    need = up(16 * n) + up(24 * n) + up(7 * 8 * n) + up(24 * n) + 8 * 4 + 8 * (10 + 10 + 6)
    assert ws.nbytes == need + need // 4
    del s
    bigger = np.ones((11, 11), bool)  # 121 points: more than fits without the headroom, less than with it
    big_need = up(16 * 121) + up(24 * 121) + up(56 * 121) + up(24 * 121) + 8 * 4 + 8 * (11 + 11 + 6)
    assert need < big_need <= need + need // 4
    sample(np.full((11, 11), 0.8), LINEMOD_K, bigger, np.eye(3), np.array([0.0, 0.0, 0.8]), workspace=ws)
    assert ws.nbytes == need + need // 4  # reused, not grown


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("case", ["reflection", "scaled", "nan_R", "inf_t", "shape_R", "shape_t", "barely"])
def test_the_kernels_pose_check_raises_the_validators_errors(dtype, case):
    """sample()'s serial kernel checks R and t itself (one compile less); a bad pose must raise the very
    error of geo6d._validate.pose, on the serial and the split path, and an acceptable one pass."""
    from geo6d import _validate as V

    tol = V.ROTATION_TOL[np.dtype(dtype)]
    R = Rotation.random(random_state=3).as_matrix()
    t = np.array([0.01, 0.0, 0.8])
    if case == "reflection":
        R = -R
    elif case == "scaled":
        R = R * (1 + 3 * tol)
    elif case == "barely":
        R = R * (1 + 0.3 * tol)
    elif case == "nan_R":
        R[1, 2] = np.nan
    elif case == "inf_t":
        t[0] = np.inf
    elif case == "shape_R":
        R = R[:2]
    elif case == "shape_t":
        t = t[:2]
    for side, threads in ((20, 1), (100, 2)):  # a small crop (serial kernel), a large one split over threads
        depth = np.full((side, side), 0.8, dtype)
        mask = np.ones((side, side), bool)
        try:
            V.pose(R, t, np.dtype(dtype))
        except (ValueError, TypeError) as exc:
            with pytest.raises(type(exc), match=re.escape(str(exc))):
                sample(depth, LINEMOD_K, mask, R, t, threads=threads)
        else:
            assert case == "barely"
            s = sample(depth, LINEMOD_K, mask, R, t, threads=threads)
            assert s.targets.shape == (side * side, 3) and s.R.dtype == dtype


@pytest.mark.parametrize("threads", [1, 2])
def test_sensor_integers_and_strided_depth_convert_the_box_only(threads, monkeypatch):
    """Issue 20: sample() on a uint16 frame (with depth_scale) or a strided float view converts only
    the mask's box for the serial kernel (the split one converts the frame): the very same bits as on
    the frame converted whole by numpy first, the pixels in the frame's coordinates."""
    rng = np.random.default_rng(4)
    raw = np.zeros((240, 320), np.uint16)  # more than BOX_MIN_PIXELS: the box is found and scanned
    raw[60:150, 100:210] = rng.integers(5000, 9000, (90, 110))
    raw[rng.random(raw.shape) < 0.05] = 0  # holes
    mask = raw > 0
    mask[60:70, 100:120] = False
    monkeypatch.setattr(sample_module, "PARALLEL_MIN_PIXELS", 1000)  # threads=2 takes the split here
    R, t = Rotation.random(random_state=4).as_matrix(), np.array([0.01, -0.02, 0.8])
    metres = raw.astype(np.float64)  # what _prepare would have converted, scaled by the kernel
    got = sample(raw, LINEMOD_K, mask, R, t, depth_scale=1e-4, threads=threads)
    want = sample(metres, LINEMOD_K, mask, R, t, depth_scale=1e-4, threads=threads)
    assert_same_sample(got, want)
    assert got.pixels[:, 0].min() >= 100 and got.pixels[:, 1].min() >= 60  # the frame's coordinates
    np.testing.assert_array_equal(got.points, backproject(raw, LINEMOD_K, mask, 1e-4)[0])
    for dtype in DTYPES:  # a strided view (every other column of a wider frame) of float depth
        wide = np.zeros((240, 640), dtype)
        wide[:, ::2] = (raw * 1e-4).astype(dtype)
        view = wide[:, ::2]
        assert not view.flags.c_contiguous
        assert_same_sample(sample(view, LINEMOD_K, mask, R, t, threads=threads),
                           sample(np.ascontiguousarray(view), LINEMOD_K, mask, R, t, threads=threads))
