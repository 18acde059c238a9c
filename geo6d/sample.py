"""Everything a data loader needs for one object crop, in one call."""
from __future__ import annotations

import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import _validate as V
from ._validate import _finite3, _rotation_check
from ._numba import flat, jit, jit_parallel, kernel_array, parallel_allowed, prange
from ._numba import threads as numba_threads
from ._kernels import (_CHANNEL_TAGS, _block_sums, _count_valid, _features_rows, _put_point, _rays,
                       _reference_object_coords, _targets_rows, _valid)
from .camera import backproject, camera_args, check_metres, depth_dtype
from .constraints import camera_features, feature_names, object_targets, translation_target
from .reference import MEAN_BLOCK, MIN_POINTS, check_strategy, reference_point

__all__ = ["Sample", "Workspace", "sample", "sample_batch"]


@dataclass(frozen=True)
class Sample:
    """One crop's Geo6D inputs and (with a ground-truth pose) targets.

    Attributes
    ----------
    points : (N, 3) visible camera-frame points, metres.
    pixels : (N, 2) int64 ``(u, v)`` of each point.
    t0 : (3,) reference point.
    inputs : (N, C) camera features (:func:`geo6d.camera_features`).
    feature_names : names of the C input channels.
    targets : (N, 3) object-frame targets, or None without a pose.
    translation_target : (3,) ``Δt = t − t0``, or None without a pose.
    R, t : the ground-truth pose, or None.
    kind, strategy : the feature kind and reference strategy used.
    """

    points: np.ndarray
    pixels: np.ndarray
    t0: np.ndarray
    inputs: np.ndarray
    feature_names: tuple[str, ...]
    targets: np.ndarray | None
    translation_target: np.ndarray | None
    R: np.ndarray | None
    t: np.ndarray | None
    kind: str
    strategy: str

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])


@jit(inline="always")
def _backproject_summing(depth, mask, scale, xs, ys, v0, v1, u0, u1, points, pixels, start, total, sums, dv, du):
    # Back-project rows v0..v1 (columns u0..u1, the mask's box) into rows start.. of points/pixels and, on the way, sum
    # the points of each MEAN_BLOCK block of rows that lies wholly in this range
    # (sums[4b:4b+3], and sums[4b+3] = 1 once done), exactly as _column_mean sums it.  A block cut by the range's
    # edges is left to _complete_blocks; the range that ends the points (n == total,
    # or total < 0: the range is the whole image) also completes its last block.
    n = np.int64(start)  # not the literal 0 the serial kernel passes (geo6d._numba: typing rounds)
    first = n  # the first row of the block being summed
    edge = (start // MEAN_BLOCK + 1) * MEAN_BLOCK
    bx = 0.0
    by = 0.0
    bz = 0.0
    pf = flat(points)
    qf = flat(pixels)
    # Pixel (u, v)'s depth is depth[v − dv, u − du]: the caller may pass the box alone (dv, du = v0, u0), converted
    # from sensor integers, instead of the whole frame.  Unsigned row and column indices: the compiler cannot
    # tell that the box's bounds are ≥ 0, and with signed ones it wraps every depth, mask and ray load for
    # negative indices (benchmarks: --only features).
    # A flat index into depth: a 2-D index with the offsets cost an eighth of a 16k crop's time.
    df = flat(depth)
    u64, f64 = np.uint64, np.float64  # named once: each np.<type> is a global and an attribute to compile
    dw = u64(depth.shape[1])
    du_ = u64(du)
    for v in range(u64(v0), u64(v1)):
        y_ray = ys[v]  # read once per row: the compiler cannot tell that the stores below leave ys alone
        row = (v - u64(dv)) * dw  # depth's row of pixel row v
        for u in range(u64(u0), u64(u1)):
            d = df[row + u - du_] * scale  # (row + u) − du ≥ 0: no wrap-around (u ≥ u0 ≥ du)
            if _valid(mask[v, u], d):
                x, y = _put_point(pf, qf, n, u, v, xs[u], y_ray, d)
                bx += f64(x)
                by += f64(y)
                bz += f64(d)
                n += 1
                if n == edge:
                    if first % MEAN_BLOCK == 0:
                        _put_block(sums, first // MEAN_BLOCK, bx, by, bz)
                    bx = 0.0
                    by = 0.0
                    bz = 0.0
                    first = edge
                    edge += MEAN_BLOCK
    if (total < 0 or n == total) and n > first and first % MEAN_BLOCK == 0:
        _put_block(sums, first // MEAN_BLOCK, bx, by, bz)
    return n - start


@jit(inline="always")
def _put_block(sums, b, bx, by, bz):
    k = 4 * b
    sums[k] = bx
    sums[k + 1] = by
    sums[k + 2] = bz
    sums[k + 3] = 1.0


@jit(inline="always")
def _translation_target(t, t0, work, k):
    # Δt = t − t0 into work[k:k + 3], in the points' dtype, as numpy's t − t0 (three statements at
    # offsets, no loop and no slice: less to compile on the first call).
    work[k] = t[0] - t0[0]
    work[k + 1] = t[1] - t0[1]
    work[k + 2] = t[2] - t0[2]


@jit(inline="always")
def _complete_blocks(points, n, sums):
    # Sum into the table the blocks of points[:n] that the back-projection could not (flag 0: a block cut
    # by a band's edges, only in the split kernel), each as _block_sums sums it.
    for b in range(-(-n // MEAN_BLOCK)):
        if sums[4 * b + 3] == 0:
            hi = b * MEAN_BLOCK + MEAN_BLOCK
            bx, by, bz = _block_sums(points, b * MEAN_BLOCK, hi if hi < n else n)  # no min(): one compile less
            _put_block(sums, b, bx, by, bz)


@jit(inline="always")
def _mean_of_sums(n, sums, t0):
    # t0 = the blockwise mean of n points (_column_mean's order) from their complete block-sum table: the
    # blocks' float64 sums added in block order.  The serial kernel's back-projection completes every block
    # (its one range holds every point), so it needs no _complete_blocks: less to compile on the first call.
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for b in range(-(-n // MEAN_BLOCK)):
        sx += sums[4 * b]
        sy += sums[4 * b + 1]
        sz += sums[4 * b + 2]
    t0[0] = sx / n
    t0[1] = sy / n
    t0[2] = sz / n


def _blocks(n_max: int) -> int:
    """The length of the block-sum table for up to ``n_max`` points (see :func:`_clear_blocks`)."""
    return 4 * (n_max // MEAN_BLOCK + 1)


@jit(inline="always")
def _clear_blocks(sums):
    # Per MEAN_BLOCK block of rows b: its three float64 sums in sums[4b:4b+3] and, in sums[4b+3], 1 once
    # they are done (0 before).  One flat float64 table (_blocks long): no bool array, no 2-D indexing.
    for b in range(sums.size // 4):  # a loop, not np.zeros: no parallel region for it, nothing more to compile
        sums[4 * b + 3] = 0.0


@jit
def _fused_geo6d_mean(depth, mask, scale, cam, R, t, with_pose, points, pixels, inputs, targets, one, tag, box,
                      pose_tol, work, sums):
    # The default pipeline (kind "geo6d", strategy "mean") in one compiled call and two
    # passes: back-projection summing the mean's blocks, then features and targets.
    # ``box`` (v0, v1, u0, u1, dv, du): rows v0..v1 and columns u0..u1, end exclusive, hold every mask pixel,
    # and the scan stays in them; pixel (u, v)'s depth is depth[v − dv, u − du] (``depth`` may be the box
    # alone, dv, du = v0, u0; ``mask`` is the whole frame, whose shape the rays and ``work`` follow).
    # ``pose_tol`` > 0: first the checks of geo6d._validate.pose on R and t (finite, max |RᵀR − I|
    # ≤ pose_tol, det > 0); a failure returns ok False before any work, for the caller to raise
    # that check's error.  Here rather than in a kernel of its own: one compile less on the first call.
    # The caller's memory: ``work`` (W + H + 6, the points' dtype) takes the rays, then t0 and Δt = t − t0,
    # ``sums`` (_blocks(len(points)), float64) the mean's block sums.  The kernel allocates nothing:
    # numba's allocation routines would be the first call's compiles too.  Returns (n, ok).
    h, w = mask.shape
    xs = work[:w]
    ys = work[w:w + h]
    t0 = work[w + h:w + h + 3]
    t0[0] = t0[1] = t0[2] = 0
    if with_pose and pose_tol > 0:
        finite, dev, det = _rotation_check(R)
        if not (finite and _finite3(t) and dev <= pose_tol and det > 0):
            return 0, False
    _rays(cam, xs, ys, box[2], box[3], box[0], box[1])
    # one range that holds every point (total −1): the back-projection writes every block of the table itself
    # (no flags to clear or read)
    n = _backproject_summing(depth, mask, scale, xs, ys, box[0], box[1], box[2], box[3], points, pixels, 0, -1,
                             sums, box[4], box[5])
    if n < 3:
        return n, True
    _mean_of_sums(n, sums, t0)
    # features and targets in two loops (each vectorises on its own), called here rather than through a
    # shared helper: numba copies an inlined helper's code once more for each level of nesting
    _features_rows(points, 0, n, t0, inputs, one, tag)
    if with_pose:
        _targets_rows(points, 0, n, R, t, _reference_object_coords(R, t, t0), targets, one)
        _translation_target(t, t0, work, w + h + 3)
    return n, True


@jit_parallel
def _fused_geo6d_mean_parallel(depth, mask, scale, cam, R, t, with_pose, points, pixels, inputs, targets, one,
                               tag, chunks, work, sums):
    # The same pipeline with its passes split into ``chunks`` bands (one per thread):
    # (1) count the valid pixels of each band of image rows, (2) back-project each band
    # straight into its final rows, summing the mean's blocks, (3) features and targets
    # of equal point ranges.  The same bits as the serial kernel, whatever ``chunks`` is.
    # ``work`` and ``sums`` as for the serial kernel; returns n.
    h, w = depth.shape
    xs = work[:w]
    ys = work[w:w + h]
    t0 = work[w + h:w + h + 3]
    t0[0] = t0[1] = t0[2] = 0
    step = -(-h // chunks)
    offsets = np.empty(chunks + 1, dtype=np.int64)
    offsets[0] = 0
    for c in prange(chunks):
        offsets[c + 1] = _count_valid(depth, mask, scale, min(c * step, h), min(c * step + step, h))
    for c in range(chunks):
        offsets[c + 1] += offsets[c]
    n = offsets[chunks]
    _rays(cam, xs, ys, 0, w, 0, h)
    _clear_blocks(sums)
    for c in prange(chunks):
        _backproject_summing(depth, mask, scale, xs, ys, min(c * step, h), min(c * step + step, h), 0,
                             depth.shape[1], points, pixels,
                             offsets[c], n, sums, 0, 0)
    if n < 3:
        return n
    _complete_blocks(points, n, sums)
    _mean_of_sums(n, sums, t0)
    if with_pose:
        _translation_target(t, t0, work, w + h + 3)
    a0 = _reference_object_coords(R, t, t0)
    for c in prange(chunks):
        lo, hi = c * n // chunks, (c + 1) * n // chunks
        _features_rows(points, lo, hi, t0, inputs, one, tag)
        if with_pose:
            _targets_rows(points, lo, hi, R, t, a0, targets, one)
    return n


class Workspace:
    """Reusable output memory for :func:`sample` and :func:`sample_batch`.

    Fresh memory is not free: the kernel zeroes every new page on first touch,
    which for a batch of crops costs about as much as the extraction itself.
    Pass the same workspace to successive calls (a data loader's loop) and each
    call writes into the memory of an earlier call's outputs, **but only once
    none of those arrays is referenced any more**: while any array of an
    earlier result is alive (kept in a list, wrapped by ``torch.from_numpy``, a
    view of a view), the workspace allocates new memory instead.  Results a
    caller keeps are therefore never overwritten, and results are identical
    with or without a workspace.  Safe to share between threads.

    When it must allocate, it takes a quarter more than the call needs (``n + n // 4`` bytes), so
    that a slightly larger crop later still fits.

    Attributes
    ----------
    nbytes : size of the memory currently held (0 before the first call).
    """

    def __init__(self) -> None:
        self._buf: np.ndarray | None = None
        self._lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        return 0 if self._buf is None else int(self._buf.nbytes)

    def _take(self, nbytes: int) -> np.ndarray:
        # Called under self._lock, which the caller holds until its views exist, so no
        # other thread can find the count at 2 between this check and those views.
        # Referenced only by self._buf and getrefcount's argument: no earlier view is alive.
        if self._buf is None or sys.getrefcount(self._buf) > 2 or self._buf.nbytes < nbytes:
            self._buf = np.empty(nbytes + nbytes // 4, dtype=np.uint8)  # headroom for larger crops
        return self._buf


_INT64 = np.dtype(np.int64)


def _outputs(n: int, channels: int, dtype: np.dtype, with_pose: bool, workspace: Workspace | None,
             work: int = 0, sums: int = 0):
    """(pixels (n, 2) int64, points (n, 3), inputs (n, channels), targets (n or 0, 3)) as views
    of one buffer, the workspace's or a fresh one: one allocation instead of four, which
    would make malloc grow and trim the heap on every crop.  Each view starts on a
    64-byte offset (the buffer itself is malloc-aligned).  With ``work``/``sums`` > 0 two more:
    the serial kernel's scratch (``work`` entries in ``dtype``, ``sums`` float64; see
    :func:`_fused_geo6d_mean`)."""
    size = dtype.itemsize
    o1 = (16 * n + 63) & -64
    o2 = o1 + ((3 * size * n + 63) & -64)
    o3 = o2 + ((channels * size * n + 63) & -64)
    m = n if with_pose else 0
    o4 = o3 + ((3 * size * m + 63) & -64)
    o5 = o4 + 8 * sums
    total = o5 + size * work if work else o3 + 3 * size * m
    if workspace is None:
        buf = np.empty(total, dtype=np.uint8)
    else:
        with workspace._lock:  # held until the views exist (see Workspace._take)
            buf = workspace._take(total)
            return _views(buf, n, channels, m, dtype, o1, o2, o3, o4, o5, work, sums)
    return _views(buf, n, channels, m, dtype, o1, o2, o3, o4, o5, work, sums)


_FLOAT64 = np.dtype(np.float64)


def _views(buf, n, channels, m, dtype, o1, o2, o3, o4, o5, work, sums):
    views = (np.ndarray((n, 2), _INT64, buf, 0), np.ndarray((n, 3), dtype, buf, o1),
             np.ndarray((n, channels), dtype, buf, o2), np.ndarray((m, 3), dtype, buf, o3))
    if not work:
        return views
    return views + (np.ndarray((work,), dtype, buf, o5), np.ndarray((sums,), _FLOAT64, buf, o4))


def _check_workspace(workspace: Any) -> None:
    if workspace is not None and not isinstance(workspace, Workspace):
        raise TypeError(f"expected a geo6d.Workspace for 'workspace', got {type(workspace).__name__}")


#: Fewest mask pixels for which ``sample(..., threads=n)`` splits a crop: below it
#: the split does not reliably pay for waking the threads of its three parallel regions.
#: Measured on a 2-core VM (``python scripts/thread_crossover.py``, three runs): threads=2 against
#: serial 0.66–0.96× at 8k points, 0.83–1.10× at 16k, 1.25–1.33× at 32k.
PARALLEL_MIN_PIXELS = 32768


_ONE = {np.dtype(np.float32): np.float32(1), np.dtype(np.float64): np.float64(1)}
_BOOL = np.dtype(np.bool_)  # a dtype compared with a dtype: a type object is converted on every comparison
_GEO6D_NAMES = {exact: feature_names("geo6d", exact) for exact in (False, True)}  # the fused path's channels
_WORK_TAIL = 6  # the kernels' work after the W + H rays: t0, then Δt (see _fused_geo6d_mean)


def _prepare(depth: np.ndarray, mask: np.ndarray, K: Any, depth_scale: float, convert: bool = True):
    """Depth in its working dtype (as given with ``convert`` False) and the mask, both C-contiguous;
    (fx, fy, cx, cy); scale."""
    dtype = depth_dtype(depth)
    return (np.ascontiguousarray(depth, dtype=dtype) if convert else depth, np.ascontiguousarray(mask), dtype,
            camera_args(K), V.positive_scalar(depth_scale, "depth_scale"))


def _fast_sample(depth, K, mask, R, t, depth_scale, exact, workspace, threads) -> Sample | None:
    """The fused path; returns None where it does not apply (caller falls back)."""
    if not (isinstance(depth, np.ndarray) and depth.ndim == 2 and depth.dtype.kind in "fiu"):
        return None
    mask = np.asarray(mask)
    if mask.dtype != _BOOL or mask.shape != depth.shape:
        return None
    depth, mask, dtype, cam, scale = _prepare(depth, mask, K, depth_scale, convert=False)  # converted below
    with_pose = R is not None
    if with_pose:
        Rm, tv = V.kernel_float_array(R, "R", dtype), V.kernel_float_array(t, "t", dtype)
        if Rm.shape != (3, 3) or tv.shape != (3,):
            V.pose(R, t, dtype)  # raises, naming the shape
    else:  # never read without a pose (zeros, not np.eye: a microsecond less per call); writable: see kernel_array
        Rm, tv = np.zeros((3, 3), dtype=dtype), np.zeros(3, dtype=dtype)
    box, n_max = _mask_box_count(mask)
    names = _GEO6D_NAMES[bool(exact)]
    h, w = depth.shape
    pixels, points, inputs, targets, work, sums = _outputs(n_max, len(names), dtype, with_pose, workspace,
                                                           w + h + _WORK_TAIL, _blocks(n_max))
    one = _ONE[dtype]  # the kernels' scalars in the working dtype (one signature per dtype)
    chunks = min(threads, h) if threads > 1 and n_max >= PARALLEL_MIN_PIXELS and parallel_allowed() else 1
    if depth.dtype == dtype and depth.flags.c_contiguous:
        box += (0, 0)
    elif chunks == 1:
        # Sensor integers (or a strided view): the serial kernel reads the box only, so only the box is
        # converted, not the frame (a 640×480 uint16 frame's conversion cost more than the sample).
        v0, v1, u0, u1 = box
        depth, box = np.ascontiguousarray(depth[v0:v1, u0:u1], dtype=dtype), (v0, v1, u0, u1, v0, u0)
    else:
        depth, box = np.ascontiguousarray(depth, dtype=dtype), box + (0, 0)
    args = (depth, mask, one if scale == 1.0 else dtype.type(scale), cam, Rm, tv, with_pose, points, pixels,
            inputs, targets, one, _CHANNEL_TAGS[len(names)])
    # the split path scans whole rows in bands (its crops are large: ≥ PARALLEL_MIN_PIXELS mask pixels)
    if chunks > 1:
        if with_pose:
            V.pose(R, t, dtype)  # raises for a bad pose (the serial kernel checks it itself)
        n = _fused_geo6d_mean_parallel(*args, chunks, work, sums)
    else:
        n, ok = _fused_geo6d_mean(*args, box, V.ROTATION_TOL[dtype] if with_pose else 0.0, work, sums)
        if not ok:
            V.pose(R, t, dtype)  # raises the check's own error
            raise RuntimeError("geo6d._validate.pose accepted a pose the kernel refused")  # pragma: no cover
    t0 = work[w + h:w + h + 3]
    if n < MIN_POINTS:
        _too_few(n, mask)
    check_metres(float(t0[2]), scale)  # t0 is the mean point: the check costs nothing here
    if n < n_max:  # pixels without valid depth: the outputs' first n rows (else they are whole already)
        points, pixels, inputs = points[:n], pixels[:n], inputs[:n]
        if with_pose:
            targets = targets[:n]
    return _sample_of(points, pixels, t0, inputs, names,
                      targets if with_pose else None, work[w + h + 3:] if with_pose else None,
                      Rm if with_pose else None, tv if with_pose else None, "geo6d", "mean")


_SAMPLE_FIELDS = tuple(Sample.__dataclass_fields__)


def _sample_of(*values) -> Sample:
    # Sample(*values) without the frozen dataclass's per-field object.__setattr__ (most of its
    # cost, a visible share of a small crop's call); the same instance (fields, eq, repr, frozen).
    out = object.__new__(Sample)
    out.__dict__.update(zip(_SAMPLE_FIELDS, values))
    return out


#: Frames of at most this many pixels are scanned whole: finding a box costs more than it saves.
BOX_MIN_PIXELS = 16384

@jit(inline="always")
def _nonzero_bytes(words):
    # How many bytes of the words are nonzero: each byte folded onto its lowest bit, then the eight
    # bits summed by shifts (no wrapping multiply: the JIT-off path runs it as numpy scalars).  The
    # words are int64: an arithmetic shift fills the top byte with copies of its own sign bit, which
    # leaves the question "is this byte nonzero" as it was, and after the mask every value is positive.
    n = np.int64(0)
    for j in range(words.size):
        x = words[j]
        x |= x >> 4
        x |= x >> 2
        x |= x >> 1
        x &= 0x0101010101010101
        x += x >> 32
        x += x >> 16
        x += x >> 8
        n += x & 255
    return n


@jit
def _box_and_count(words, cols):
    # (v0, v1, u0, u1, count) of the nonzero bytes of a C-contiguous (H, W) uint8 mask, W % 8 == 0, read
    # as its (H, W/8) little-endian int64 ``words`` (zeros when none); ``cols`` (W/8 zeros) takes the OR
    # of the object's rows.  One pass: each row OR-ed (a reduction LLVM vectorises), and only a row with
    # a pixel OR-ed into ``cols``; then the edge words of ``cols`` give the pixel edges and the box's
    # words the count (every nonzero byte lies in the box).  The pass is two plain loops, with no slices
    # and no kernel calls: this kernel is a share of the first sample's compile (issue 19) and compiles
    # in about 0.6 of the time of the former scan, which read rows from both ends and then only the words
    # outside the extent found so far (the same speed: either reads the frame once).  int64, not uint64:
    # numba promotes uint64 mixed with int64 to float64, and every uint64 constant is a typed call more.
    H, nw = words.shape
    v0 = H
    v1 = np.int64(0)
    for v in range(H):
        acc = np.int64(0)
        for j in range(nw):
            acc |= words[v, j]
        if acc != 0:
            for j in range(nw):
                cols[j] |= words[v, j]
            if v0 == H:
                v0 = v
            v1 = v + 1
    if v1 == 0:
        return 0, 0, 0, 0, 0
    j0 = np.int64(0)  # the words' column extent, end exclusive
    while cols[j0] == 0:
        j0 += 1
    j1 = nw
    while cols[j1 - 1] == 0:
        j1 -= 1
    n = np.int64(0)
    for v in range(v0, v1):
        n += _nonzero_bytes(words[v, j0:j1])
    left = cols[j0]
    right = cols[j1 - 1]
    k = np.int64(0)  # byte k of a little-endian word is pixel 8j + k
    while (left >> (8 * k)) & 255 == 0:
        k += 1
    u0 = 8 * j0 + k
    k = np.int64(7)
    while (right >> (8 * k)) & 255 == 0:
        k -= 1
    return v0, v1, u0, 8 * (j1 - 1) + k + 1, n


def _mask_box_count(mask: np.ndarray) -> tuple[tuple[int, int, int, int], int]:
    """(v0, v1, u0, u1) (Python ints: the kernels take it as a tuple), end exclusive, of the mask's True pixels ((0, 0, 0, 0) when none; the whole
    frame when it is small), and how many there are: the kernels scan this box, not the frame (the
    same pixels, in order), into outputs of that many rows.  ``mask``: C-contiguous bool."""
    H, W = mask.shape
    if H * W <= BOX_MIN_PIXELS:
        return (0, H, 0, W), int(np.count_nonzero(mask))
    if W % 8 == 0 and sys.byteorder == "little" and mask.flags.c_contiguous:
        v0, v1, u0, u1, n = _box_and_count(mask.view(np.int64), np.zeros(W // 8, np.int64))
        return (v0, v1, u0, u1), n
    v0, v1, u0, u1 = (int(x) for x in _mask_box_naive(mask))
    return (v0, v1, u0, u1), int(np.count_nonzero(mask[v0:v1, u0:u1]))


def _mask_box_naive(mask: np.ndarray) -> np.ndarray:
    """The box of :func:`_mask_box_count` with numpy (its oracle, and its path for other widths)."""
    H, W = mask.shape
    rows = mask.any(axis=1)
    if not rows.any():
        return np.zeros(4, dtype=np.int64)
    v0, v1 = int(rows.argmax()), H - int(rows[::-1].argmax())
    cols = mask[v0:v1].any(axis=0)
    return np.array([v0, v1, int(cols.argmax()), W - int(cols[::-1].argmax())], dtype=np.int64)


def _too_few(n: int, mask: Any) -> None:
    n_mask = int(np.count_nonzero(np.asarray(mask)))
    raise ValueError(
        f"expected at least {MIN_POINTS} pixels with valid depth in 'mask', got {n} "
        f"(mask has {n_mask} pixels; zero or non-finite depth is dropped)"
    )


def sample(
    depth: Any,
    K: Any,
    mask: Any,
    R: Any = None,
    t: Any = None,
    strategy: str = "mean",
    kind: str = "geo6d",
    *,
    depth_scale: float = 1.0,
    roi: Any = None,
    exact: bool = False,
    workspace: Workspace | None = None,
    threads: int = 1,
) -> Sample:
    """Back-project a masked depth crop and compute its Geo6D inputs and targets.

    Parameters
    ----------
    depth : (H, W) depth image (raw units; ``depth * depth_scale`` is metres)
    K : Intrinsics or (3, 3)
    mask : (H, W) bool, the object's visible pixels
    R, t : ground-truth pose (object → camera, metres), both or neither
    strategy : reference-point strategy (:data:`geo6d.STRATEGIES`)
    kind : feature/target kind ("geo6d", "offset", "absolute")
    depth_scale : raw depth units → metres
    roi : (u_min, v_min, u_max, v_max) for the ``roi_center_*`` strategies, both ends
        inclusive (docs/design.md §4); default the bounding box of the mask's valid
        pixels, ``(min u, min v, max u, max v)``, whose centre is the box's centre in the
        pixel-centre coordinates of :func:`geo6d.backproject`
    exact : append the κ channel to the inputs
    workspace : a :class:`Workspace` whose memory the outputs may reuse (the
        default kind and strategy); the results are the same without one
    threads : split a crop of at least :data:`geo6d.PARALLEL_MIN_PIXELS` mask
        pixels into this many bands, run on numba's threads (default 1: serial)

    The default kind and strategy run one compiled kernel.  With ``threads > 1``
    its passes are split over threads, with the very same results as the serial
    kernel; in a process forked after geo6d was imported it stays serial (GNU
    OpenMP does not survive ``fork``).  Serial is the default because a data
    loader calls this from many workers at once, and a crop split over threads
    waits for its slowest one: on a busy machine that is a scheduler time slice
    (see benchmarks/README.md).

    Raises
    ------
    ValueError
        If the mask leaves fewer than 3 pixels with valid depth (the count is
        given), or only one of R and t is passed.
    """
    if (R is None) != (t is None):
        raise ValueError("expected both 'R' and 't' (a ground-truth pose) or neither")
    if mask is None:
        raise ValueError("expected an object 'mask' of the depth's shape, got None")
    _check_workspace(workspace)
    if type(threads) is not int or threads < 1:  # the default, 1, skips a call (bools go on and are refused)
        threads = V.positive_int(threads, "threads")
    if kind == "geo6d" and strategy == "mean":
        fast = _fast_sample(depth, K, mask, R, t, depth_scale, exact, workspace, threads)
        if fast is not None:
            return fast
    points, pixels = backproject(depth, K, mask, depth_scale)
    if points.shape[0] < MIN_POINTS:
        _too_few(points.shape[0], mask)
    if roi is None and check_strategy(strategy).needs_roi:
        # both ends inclusive: an end-exclusive (max + 1) box would put the centre half a
        # pixel right of and below the pixels' own box (pixel centres at integers)
        roi = (pixels[:, 0].min(), pixels[:, 1].min(), pixels[:, 0].max(), pixels[:, 1].max())
    t0 = reference_point(points, strategy, roi=roi, K=K)
    inputs = camera_features(points, t0, kind, exact=exact)
    targets = dt = Rm = tv = None
    if R is not None:
        Rm = V.rotation(R, "R", points.dtype)
        tv = V.vector3(t, "t", points.dtype)
        targets = object_targets(points, Rm, tv, t0, kind)
        dt = translation_target(tv, t0)
    return Sample(points, pixels, t0, inputs, feature_names(kind, exact), targets, dt, Rm, tv, kind, strategy)


@jit_parallel
def _fused_batch(depths, masks, scale, cam, Rs, ts, with_pose, offsets, points, pixels, inputs, targets,
                 counts, work, sums, one, tag, boxes):
    # Crops in parallel; crop b writes rows offsets[b] .. offsets[b+1] (its mask count).
    # Each crop's scratch is its row of work and sums (see _fused_geo6d_mean): t0 of crop b is work[b, -6:-3],
    # its Δt work[b, -3:].
    for b in prange(depths.shape[0]):
        lo, hi = offsets[b], offsets[b + 1]
        n, _ = _fused_geo6d_mean(depths[b], masks[b], scale, cam, Rs[b], ts[b], with_pose,
                                 points[lo:hi], pixels[lo:hi], inputs[lo:hi], targets[lo:hi], one, tag,
                                 (boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3], 0, 0), 0.0,  # checked by the caller
                                 work[b], sums[b])
        counts[b] = n


def _stacked(crops: Sequence[Any]) -> np.ndarray | None:
    """(B, H, W) view/copy of equal-shaped 2-D crops, or None if they differ."""
    if isinstance(crops, np.ndarray) and crops.ndim == 3:
        return crops
    first = crops[0]
    if not all(isinstance(c, np.ndarray) and c.shape == first.shape and c.dtype == first.dtype for c in crops):
        return None
    return np.stack(crops) if first.ndim == 2 else None


def _batch_fast(depths, K, masks, Rs, ts, depth_scale, exact, workspace, split) -> list[Sample] | None:
    """All crops in one kernel call (default kind and strategy, equal crop shapes), over numba's
    threads when ``split``, else its serial twin (the same bits)."""
    D = _stacked(depths)
    M = _stacked(masks)
    if D is None or M is None or D.shape != M.shape or M.dtype != np.bool_ or D.dtype.kind not in "fiu":
        return None
    B = D.shape[0]
    D, M, dtype, cam, scale = _prepare(D, M, K, depth_scale)
    with_pose = Rs is not None
    if with_pose:
        Rb = kernel_array(V.rotations(np.asarray(Rs), "Rs", dtype)[0])
        tb = kernel_array(V.vectors3(np.asarray(ts), "ts", dtype)[0])
        if Rb.shape[0] != B or tb.shape[0] != B:
            raise ValueError(f"expected {B} poses, got {Rb.shape[0]} rotations and {tb.shape[0]} translations")
    else:
        Rb, tb = np.tile(np.eye(3, dtype=dtype), (B, 1, 1)), np.zeros((B, 3), dtype=dtype)  # writable: see kernel_array
    sizes = np.count_nonzero(M.reshape(B, -1), axis=1)
    offsets = np.zeros(B + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    total = int(offsets[-1])
    names = _GEO6D_NAMES[bool(exact)]
    pixels, points, inputs, targets = _outputs(total, len(names), dtype, with_pose, workspace)
    counts = np.empty(B, dtype=np.int64)
    work = np.empty((B, D.shape[1] + D.shape[2] + _WORK_TAIL), dtype=dtype)
    sums = np.empty((B, _blocks(int(sizes.max()))))
    (_fused_batch if split else _fused_batch.serial)(D, M, dtype.type(scale), cam, Rb, tb, with_pose, offsets, points, pixels, inputs, targets,
                 counts, work, sums, dtype.type(1), _CHANNEL_TAGS[len(names)], np.array([_mask_box_count(m)[0] for m in M], dtype=np.int64).reshape(B, 4))
    t0s, dts = work[:, -6:-3], work[:, -3:]
    out = []
    for b in range(B):
        n, lo = int(counts[b]), int(offsets[b])
        if n < MIN_POINTS:
            raise ValueError(
                f"expected at least {MIN_POINTS} pixels with valid depth in 'masks[{b}]', got {n} "
                f"(mask has {int(sizes[b])} pixels; zero or non-finite depth is dropped)")
        sl = slice(lo, lo + n)
        t0 = t0s[b]
        check_metres(float(t0[2]), scale, f"'depths[{b}]'")
        out.append(Sample(points[sl], pixels[sl], t0, inputs[sl], names,
                          targets[sl] if with_pose else None, dts[b] if with_pose else None,
                          Rb[b] if with_pose else None, tb[b] if with_pose else None, "geo6d", "mean"))
    return out


def sample_batch(
    depths: Sequence[Any],
    K: Any,
    masks: Sequence[Any],
    Rs: Sequence[Any] | None = None,
    ts: Sequence[Any] | None = None,
    *,
    workers: int = 1,
    workspace: Workspace | None = None,
    **kwargs: Any,
) -> list[Sample]:
    """:func:`sample` over many crops, serial unless ``workers`` asks for threads.

    Equal-shaped crops with the default kind and strategy (``"geo6d"``,
    ``"mean"``) go through one compiled call (crops split over ``workers``
    numba threads, no Python work per crop); anything else runs :func:`sample`
    crop by crop, on a thread pool when ``workers > 1`` (the kernels release
    the GIL).  Both give exactly the results of :func:`sample` crop by crop.
    In a process forked after geo6d was imported (a DataLoader worker) no
    parallel kernel runs: GNU OpenMP does not survive ``fork``.

    Parameters
    ----------
    depths, masks : sequences of (H_k, W_k) arrays, one per crop (crops may differ in size;
        the same depth image may be repeated with different object masks)
    K : intrinsics shared by all crops
    Rs, ts : optional per-crop ground-truth poses
    workers : threads (default 1: serial).  Opt-in, like ``sample(threads=)``: a batch
        split over threads finishes with its slowest thread, and on a busy machine that
        is a scheduler time slice, so more threads are not reliably faster
        (benchmarks/README.md measures both); the results are the same bits either way.
    workspace : a :class:`Workspace` whose memory the outputs may reuse (see there)
    **kwargs : passed to :func:`sample` (strategy, kind, depth_scale, exact, ...)

    Returns
    -------
    list of :class:`Sample`, in input order (the batched path's arrays are
    views of one buffer per call).
    """
    n = len(depths)
    if len(masks) != n:
        raise ValueError(f"expected one mask per depth crop, got {len(masks)} masks for {n} crops")
    if (Rs is None) != (ts is None):
        raise ValueError("expected both 'Rs' and 'ts' (per-crop poses) or neither")
    if Rs is not None and (len(Rs) != n or len(ts) != n):
        raise ValueError(f"expected {n} poses, got {len(Rs)} rotations and {len(ts)} translations")
    workers = V.positive_int(workers, "workers")
    _check_workspace(workspace)
    if n == 0:
        return []
    default = kwargs.get("kind", "geo6d") == "geo6d" and kwargs.get("strategy", "mean") == "mean" \
        and set(kwargs) <= {"kind", "strategy", "depth_scale", "exact"}
    if default:
        with numba_threads(workers):
            fast = _batch_fast(depths, K, masks, Rs, ts, kwargs.get("depth_scale", 1.0), kwargs.get("exact", False),
                               workspace, workers > 1 and parallel_allowed())
        if fast is not None:
            return fast

    def one(k: int) -> Sample:
        R = None if Rs is None else Rs[k]
        t = None if ts is None else ts[k]
        return sample(depths[k], K, masks[k], R, t, **kwargs)

    if workers == 1 or n < 2:
        return [one(k) for k in range(n)]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, range(n)))
