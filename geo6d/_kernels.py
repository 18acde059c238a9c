"""The per-pixel and per-point numba kernels that several core modules share.

Each is written once here and inlined into the kernels that need it, so that the
step-by-step path (:func:`geo6d.backproject`, :func:`geo6d.reference_point`,
:func:`geo6d.camera_features`, :func:`geo6d.object_targets`) and the fused path of
:func:`geo6d.sample` compute the very same bits:

==============================  ====================================================  ==========================
kernel                          computes                                              used by
==============================  ====================================================  ==========================
``_valid``                      a mask pixel with a measurement (``0 < d < inf``)     camera, sample
``_count_valid``                such pixels in a band of image rows                   sample
``_rays``                       ``(u − cx)/fx`` per column, ``(v − cy)/fy`` per row   camera, sample
``_put_point``                  one back-projected point and its pixel                camera, sample
``_block_sums``                 float64 sums of a block of the mean                   reference, sample
``_features_rows``              a range of points' Geo6D input channels               constraints, sample
``_targets_rows``               a range of points' ΔABC targets                       constraints, sample
``_reference_object_coords``    ``a_0 / d0 = Rᵀ(t0 − t) / d0``                        constraints, sample
==============================  ====================================================  ==========================

Private: the public, validated functions are in :mod:`geo6d.camera`,
:mod:`geo6d.reference`, :mod:`geo6d.constraints` and :mod:`geo6d.sample` (the formulas
are written out there and in docs/design.md §2-4); the numpy oracles of the kernels
are in tests/oracles.py.  Compiled with the one policy of :mod:`geo6d._numba`.
"""
from __future__ import annotations

import numpy as np

from ._numba import flat, jit

# --------------------------------------------------------------------------- pixels (camera)


@jit(inline="always")
def _valid(m, d):
    # A mask pixel with a measurement: 0, negative or non-finite depth is none (False
    # for NaN too).  Bitwise &, so that the counting loop has no branch and vectorises.
    return m & (d > 0) & (d < np.inf)


#: The unsigned offsets of :func:`_put_point`'s stores: a global constant is one statement for numba to
#: type and lower, ``np.uint64(1)`` four (a share of the first sample's compile, issue 19).
_U1, _U2 = np.uint64(1), np.uint64(2)


@jit(inline="always")
def _put_point(points, pixels, n, u, v, x_ray, y_ray, d):
    # Row n: [(u − cx)/fx · d, (v − cy)/fy · d, d] and (u, v); returns (x, y).  ``points`` and ``pixels``
    # are flat views (``flat``) of the (N, 3) and (N, 2) arrays: one index to compute per store, not two,
    # and unsigned, so that no store is wrapped for a negative index (n ≥ 0; the compiler cannot tell).
    x = x_ray * d
    y = y_ray * d
    i = np.uint64(3 * n)
    j = np.uint64(2 * n)
    points[i] = x
    points[i + _U1] = y
    points[i + _U2] = d
    pixels[j] = u
    pixels[j + _U1] = v
    return x, y


@jit
def _count_valid(depth, mask, scale, v0, v1):
    """Pixels of rows v0..v1 with a mask and valid depth."""
    n = np.int64(0)
    for v in range(v0, v1):
        for u in range(depth.shape[1]):
            n += _valid(mask[v, u], depth[v, u] * scale)
    return n


@jit(inline="always")
def _rays(cam, xs, ys, u0, u1, v0, v1):
    # xs[u] = (u − cx)/fx for u0 ≤ u < u1 and ys[v] = (v − cy)/fy for v0 ≤ v < v1 (the columns and rows
    # scanned: a full frame's are mostly outside an object's box), cam = (fx, fy, cx, cy), computed
    # in float64 and rounded once to the arrays' dtype (the points', as numpy's astype would), so
    # float32 images are then processed in float32 arithmetic throughout.  The caller allocates
    # them (sample's serial kernel allocates nothing: no allocation routine to compile on first use).
    fx, fy, cx, cy = cam
    for u in range(u0, u1):
        xs[u] = (u - cx) / fx
    for v in range(v0, v1):
        ys[v] = (v - cy) / fy


# --------------------------------------------------------------------------- the mean (reference)


@jit(inline="always")
def _block_sums(points, lo, hi):
    # Accumulate in float64 so float32 crops of 256k points keep full precision.
    sx = 0.0
    sy = 0.0
    sz = 0.0
    f64 = np.float64  # named once (less to compile)
    for i in range(lo, hi):
        sx += f64(points[i, 0])
        sy += f64(points[i, 1])
        sz += f64(points[i, 2])
    return sx, sy, sz


# --------------------------------------------------------------------------- rows (constraints)


#: ``_CHANNEL_TAGS[c]``: a tuple of c zeros, the row kernels' ``tag`` argument.  Its length is part of the
#: compiled signature, so the channel count is a constant there (the flat loop vectorises) and a caller
#: of the 7 channels never compiles the 8-channel loop (less to compile on the first call).
_CHANNEL_TAGS = {7: (0,) * 7, 8: (0,) * 8}


@jit(inline="always")
def _features_rows(points, lo, hi, t0, out, one, tag):
    # The input channels of points lo..hi (len(tag) of them, = out.shape[1]), one division per point.
    # Flat views and a constant channel count: that loop LLVM vectorises (2-D indexing or a run-time
    # row width keep it scalar).  ``one`` is 1 in the points' dtype (a literal 1.0 would promote
    # float32 to float64).
    p = flat(points)
    o = flat(out)
    width = len(tag)
    x0 = t0[0]  # one statement each: a tuple built and unpacked is more to compile (issue 19)
    y0 = t0[1]
    d0 = t0[2]
    inv_d0 = one / d0
    for i in range(lo, hi):
        x = p[3 * i]
        y = p[3 * i + 1]
        d = p[3 * i + 2]
        inv_d = one / d
        inv_dd0 = inv_d * inv_d0
        k = width * i
        o[k] = x * inv_d - x0 * inv_d0
        o[k + 1] = y * inv_d - y0 * inv_d0
        o[k + 2] = d - d0
        o[k + 3] = d * d0
        o[k + 4] = x0 * inv_dd0
        o[k + 5] = y0 * inv_dd0
        o[k + 6] = inv_d  # = d0/(d d0), without the rounding of the product
        if width == 8:
            o[k + 7] = (d - d0) * inv_dd0


@jit(inline="always")
def _targets_rows(points, lo, hi, R, t, a0, out, one):
    # ΔABC_i = Rᵀ(x_i − t)/d_i − a_0/d0 of points lo..hi, with a0 = Rᵀ(t0 − t)/d0 precomputed;
    # flat views, as _features_rows, so that the loop vectorises (R's too: r[3i + j] = R[i, j], a constant
    # index where R[i, j] is a tuple built and indexed, less to compile).
    p = flat(points)
    o = flat(out)
    r = flat(R)
    for i in range(lo, hi):
        c0 = p[3 * i] - t[0]
        c1 = p[3 * i + 1] - t[1]
        c2 = p[3 * i + 2] - t[2]
        inv_d = one / p[3 * i + 2]
        o[3 * i] = (r[0] * c0 + r[3] * c1 + r[6] * c2) * inv_d - a0[0]
        o[3 * i + 1] = (r[1] * c0 + r[4] * c1 + r[7] * c2) * inv_d - a0[1]
        o[3 * i + 2] = (r[2] * c0 + r[5] * c1 + r[8] * c2) * inv_d - a0[2]


@jit(inline="always")
def _reference_object_coords(R, t, t0):
    """a_0 / d0 = Rᵀ(t0 − t) / d0, the reference point's term of ΔABC, in t0's dtype, as a 3-tuple."""
    # Inlined and a tuple, not an array: no kernel or allocation routine to compile on the first sample;
    # R read flat (C-contiguous, as _targets_rows).
    r = flat(R)
    dx = t0[0] - t[0]
    dy = t0[1] - t[1]
    dz = t0[2] - t[2]
    return ((r[0] * dx + r[3] * dy + r[6] * dz) / t0[2],
            (r[1] * dx + r[4] * dy + r[7] * dz) / t0[2],
            (r[2] * dx + r[5] * dy + r[8] * dz) / t0[2])
