"""Pinhole camera model: intrinsics, back-projection of depth, projection.

Conventions (docs/design.md §2): ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; pixel
``(u, v)`` (column, row) with depth ``d`` back-projects to

    x = (u − cx)·d / fx,   y = (v − cy)·d / fy,   z = d.

Depth images store raw sensor units; ``depth_scale`` converts them to metres
(BOP: ``depth_scale`` mm → ×1e-3; YCB-Video: 1 / factor_depth).  A depth of 0
or a non-finite value means "no measurement" and the pixel is dropped.

Also here: the LineMOD camera (:data:`LINEMOD_K`, :data:`LINEMOD_IMAGE_SIZE`), and the
crop-input rules :func:`geo6d.sample` shares with :func:`backproject`
(:func:`camera_args`, :func:`depth_dtype`, :func:`check_metres`).  The per-pixel kernels
live in the private ``geo6d._kernels``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _validate as V
from ._kernels import _put_point, _rays, _valid
from ._numba import flat, jit

__all__ = ["Intrinsics", "backproject", "project", "LINEMOD_K", "LINEMOD_IMAGE_SIZE", "MAX_CROP_DEPTH_M",
           "as_intrinsics", "camera_args", "depth_dtype", "check_metres"]

#: The LineMOD / LM-O camera (Kinect v1, 640 × 480), the one definition in geo6d: BOP's
#: ``lm/camera.json`` and ``lmo/camera.json`` (fx 572.4114, fy 573.57043, cx 325.2611,
#: cy 242.04899; the copy in ``../shared/data/lmo/camera.json``).  Read-only; derived
#: cameras (a crop, a scaled image) start from ``LINEMOD_K.copy()``.
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
LINEMOD_K.flags.writeable = False
#: ``(width, height)`` in pixels of the images :data:`LINEMOD_K` belongs to (BOP's camera.json).
LINEMOD_IMAGE_SIZE = (640, 480)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels.

    Parameters
    ----------
    fx, fy : float
        Focal lengths (pixels), positive.
    cx, cy : float
        Principal point (pixels).
    """

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            V.positive_scalar(getattr(self, name), name)
        for name in ("cx", "cy"):
            v = getattr(self, name)
            if not math.isfinite(float(v)):
                raise ValueError(f"expected a finite '{name}', got {v}")

    @property
    def matrix(self) -> np.ndarray:
        """The (3, 3) float64 matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @classmethod
    def from_matrix(cls, K: Any) -> "Intrinsics":
        """Build from a (3, 3) pinhole matrix (zero skew, last row ``[0, 0, 1]``)."""
        return cls(*_matrix_camera(K))


def _matrix_camera(K: Any) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of a validated (3, 3) pinhole matrix, as Python floats."""
    if not (isinstance(K, np.ndarray) and K.dtype == np.float64):
        K = V.float_array(K, "K", np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"expected 'K' of shape (3, 3), got shape {K.shape}")
    (fx, s, cx), (z, fy, cy), (a, b, c) = K.tolist()  # Python floats: cheap per-crop checks
    # A sum of the nine is finite if they all are, save where it overflows: only then, or for a
    # non-finite entry, is each entry tested (a check of nine per crop, in one addition chain).
    if not math.isfinite(fx + s + cx + z + fy + cy + a + b + c) and not all(
            map(math.isfinite, (fx, s, cx, z, fy, cy, a, b, c))):
        raise ValueError(f"expected finite values in 'K', got {K.tolist()}")
    if s or z or a or b or c != 1.0:
        raise ValueError(
            "expected 'K' = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (zero skew), "
            f"got {K.tolist()}"
        )
    if fx > 0 and fy > 0:
        return fx, fy, cx, cy
    return V.positive_scalar(fx, "fx"), V.positive_scalar(fy, "fy"), cx, cy


def as_intrinsics(K: Any) -> Intrinsics:
    """Accept an :class:`Intrinsics` or a (3, 3) matrix."""
    return K if isinstance(K, Intrinsics) else Intrinsics.from_matrix(K)


@jit
def _backproject(depth, mask, scale, cam, points, pixels):
    # Row-major pixel order.  A plain branch per pixel: measured as fast as
    # branch-free compaction on random masks and twice as fast on object masks.
    xs = np.empty(depth.shape[1], points.dtype)
    ys = np.empty(depth.shape[0], points.dtype)
    _rays(cam, xs, ys, 0, xs.size, 0, ys.size)
    n = np.int64(0)
    pf = flat(points)
    qf = flat(pixels)
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            d = depth[v, u] * scale
            if _valid(mask[v, u], d):
                _put_point(pf, qf, n, u, v, xs[u], ys[v], d)
                n += 1
    return n


def camera_args(K: Any) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` of an :class:`Intrinsics` or a validated (3, 3) matrix, as Python floats.

    The camera argument of every kernel that back-projects (one compiled signature),
    obtained without building an :class:`Intrinsics` (a per-crop cost :func:`geo6d.sample`
    avoids).  Raises ``ValueError`` for a matrix that is not ``[[fx, 0, cx], [0, fy, cy],
    [0, 0, 1]]`` with finite entries and ``fx, fy > 0``.
    """
    if isinstance(K, Intrinsics):
        return float(K.fx), float(K.fy), float(K.cx), float(K.cy)
    return _matrix_camera(K)


def depth_dtype(depth: np.ndarray) -> np.dtype:
    """The working float dtype of a depth image: float32 / float64 kept, integer sensor depth
    (uint16 PNGs) → float64 (the dtype of the points :func:`backproject` returns)."""
    return depth.dtype if depth.dtype in V.FLOAT_DTYPES else np.dtype(np.float64)


#: Largest typical depth (metres) of a crop: a crop whose depth in metres (``depth ×
#: depth_scale``) averages more is taken for millimetres read as metres and refused.
#: An error, not a warning: no RGB-D sensor measures objects at 20 m (the datasets'
#: objects lie at 0.3-2 m), while millimetres under ``depth_scale=1`` put a crop at
#: 300-2000 "m", so no legal input looks the same.
MAX_CROP_DEPTH_M = 20.0


def check_metres(depth_m: float, depth_scale: float, what: str = "'depth'") -> None:
    """Refuse a crop whose typical depth in metres exceeds :data:`MAX_CROP_DEPTH_M`.

    ``depth_m`` is the crop's typical depth after ``depth_scale`` (the median or the mean
    point's); raises ``ValueError`` naming ``what`` and, for ``depth_scale == 1``, the fix.
    """
    if depth_m > MAX_CROP_DEPTH_M:
        hint = " Pass depth_scale=0.001 for a depth image in millimetres." if depth_scale == 1.0 else ""
        raise ValueError(
            f"expected {what} in metres after depth_scale={depth_scale:g} (a crop at most {MAX_CROP_DEPTH_M:g} m "
            f"away), got a typical depth of {depth_m:.4g} m: millimetres read as metres?{hint}")


def backproject(
    depth: Any, K: Any, mask: Any = None, depth_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a depth image into camera-frame points.

    Parameters
    ----------
    depth : (H, W) array
        Depth in raw units (float32/float64, or an unsigned/signed integer
        sensor image); ``depth * depth_scale`` is metres.  0 or non-finite
        means no measurement.
    K : Intrinsics or (3, 3) array
        Pinhole intrinsics.
    mask : (H, W) bool array, optional
        Pixels to consider (e.g. the object's visible mask).  Default: all.
    depth_scale : float
        Multiplier from raw depth units to metres (``1e-3`` for BOP's mm).

    Returns
    -------
    points : (N, 3) array
        ``[(u − cx) d / fx, (v − cy) d / fy, d]`` in metres, row-major pixel
        order; float32 if ``depth`` is float32, else float64.
    pixels : (N, 2) int64 array
        The ``(u, v)`` = (column, row) of each point.

    Raises
    ------
    ValueError
        When the median depth of the points exceeds :data:`MAX_CROP_DEPTH_M` (20 m):
        millimetres read as metres (``depth_scale=1`` on a BOP depth image).
    """
    if not isinstance(depth, np.ndarray):
        depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"expected 'depth' of shape (H, W), got shape {depth.shape}")
    if depth.dtype.kind not in "fiu":
        raise TypeError(f"expected a real numeric 'depth' image, got dtype {depth.dtype}")
    dtype = depth_dtype(depth)
    depth = np.ascontiguousarray(depth, dtype=dtype)
    cam = camera_args(K)
    scale = V.positive_scalar(depth_scale, "depth_scale")
    if mask is None:
        mask = np.ones(depth.shape, dtype=np.bool_)
    else:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ValueError(
                f"expected 'mask' of the depth's shape {depth.shape}, got shape {mask.shape}"
            )
        if mask.dtype != np.bool_:
            if mask.dtype.kind not in "iu":
                raise TypeError(f"expected a boolean (or 0/1 integer) 'mask', got dtype {mask.dtype}")
            mask = mask != 0
        mask = np.ascontiguousarray(mask)
    n_max = int(np.count_nonzero(mask))
    points = np.empty((n_max, 3), dtype=dtype)
    pixels = np.empty((n_max, 2), dtype=np.int64)
    n = _backproject(depth, mask, dtype.type(scale), cam, points, pixels)
    if n:
        check_metres(float(np.median(points[:n, 2])), scale)
    return points[:n], pixels[:n]


def project(points: Any, K: Any) -> np.ndarray:
    """Project camera-frame points to pixels: ``u = fx x/z + cx``, ``v = fy y/z + cy``.

    Parameters
    ----------
    points : (N, 3) float array
        Camera-frame points with positive depth ``z`` (metres).
    K : Intrinsics or (3, 3) array

    Returns
    -------
    (N, 2) array of ``(u, v)`` in the points' float dtype.
    """
    pts = V.points(points, "points")
    if np.any(pts[:, 2] <= 0):
        raise ValueError(
            f"expected positive depth (z > 0) in 'points', got {int(np.sum(pts[:, 2] <= 0))} points with z <= 0"
        )
    cam = as_intrinsics(K)
    z = pts[:, 2]
    uv = np.empty((pts.shape[0], 2), dtype=pts.dtype)
    uv[:, 0] = cam.fx * pts[:, 0] / z + cam.cx
    uv[:, 1] = cam.fy * pts[:, 1] / z + cam.cy
    return uv
