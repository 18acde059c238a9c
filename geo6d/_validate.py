"""Argument validation shared by every public function.

Errors follow one pattern: they name the argument and say
"expected ..., got ..." so the caller knows which input to fix and how.
Validation uses ``raise`` (never ``assert``, which ``python -O`` strips).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._numba import flat, jit, kernel_array

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))

#: Default tolerance on max |RᵀR − I| per dtype: loose enough for rotations
#: that were stored as float32, tight enough to reject LM-O's raw 1e-2 drift.
ROTATION_TOL = {np.dtype(np.float32): 1e-4, np.dtype(np.float64): 1e-6}


def _describe(x: Any) -> str:
    if isinstance(x, np.ndarray):
        return f"array of shape {x.shape} and dtype {x.dtype}"
    return f"{type(x).__name__}"


def infer_dtype(x: Any) -> np.dtype:
    """The float dtype an input keeps: its own if float32/float64, else float64."""
    dt = getattr(x, "dtype", None)
    return np.dtype(dt) if dt is not None and np.dtype(dt) in FLOAT_DTYPES else np.dtype(np.float64)


def float_array(x: Any, name: str, dtype: np.dtype | None = None) -> np.ndarray:
    """Return ``x`` as a C-contiguous float32/float64 array.

    With ``dtype=None`` the input must already be floating point (its dtype is
    kept); otherwise any real numeric input is cast to ``dtype``.
    """
    if isinstance(x, np.ndarray):
        arr = x
    else:
        try:
            arr = np.asarray(x)
        except Exception as exc:  # ragged lists and the like
            raise TypeError(f"expected a numeric array for '{name}', got {_describe(x)}") from exc
    kind = arr.dtype.kind
    if kind == "c":
        raise TypeError(f"expected a real float array for '{name}', got complex dtype {arr.dtype}")
    if dtype is None:
        if arr.dtype not in FLOAT_DTYPES:
            raise TypeError(
                f"expected a float32 or float64 array for '{name}', got dtype {arr.dtype}"
            )
        return np.ascontiguousarray(arr)
    if kind not in "fiu":
        raise TypeError(f"expected a real numeric array for '{name}', got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype)


@jit
def _all_finite(flat):
    # One pass, no temporary: np.isfinite(x).all() allocates a bool array as large as x.
    for i in range(flat.shape[0]):
        if not _finite(flat[i]):
            return False
    return True


def require_finite(arr: np.ndarray, name: str) -> np.ndarray:
    # One compiled pass with no temporary; np.isfinite(x).all() allocates a bool array and costs
    # more even for 3 entries.
    finite = _all_finite(arr.reshape(-1)) if arr.dtype in FLOAT_DTYPES else bool(np.all(np.isfinite(arr)))
    if not finite:
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"expected finite values in '{name}', got {bad} non-finite entries")
    return arr


def points(x: Any, name: str = "points", *, min_points: int = 1, dtype: np.dtype | None = None) -> np.ndarray:
    """(N, 3) finite float points; the float dtype is kept unless ``dtype`` is given."""
    arr = float_array(x, name, dtype)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected '{name}' of shape (N, 3), got shape {arr.shape}")
    if arr.shape[0] < min_points:
        raise ValueError(
            f"expected at least {min_points} points in '{name}', got {arr.shape[0]}"
        )
    return require_finite(arr, name)


def vector3(x: Any, name: str, dtype: np.dtype) -> np.ndarray:
    """(3,) finite vector cast to ``dtype``."""
    arr = float_array(x, name, dtype)
    if arr.shape != (3,):
        raise ValueError(f"expected '{name}' of shape (3,), got shape {arr.shape}")
    return require_finite(arr, name)


@jit(inline="always")
def _finite(x):
    # |x| < inf is False for ±inf and NaN (every comparison with NaN is): np.isfinite's answer without
    # its ufunc machinery, a visible share of the first sample's compile, and quiet as numpy scalars
    # (the JIT-off path: no "invalid value" warning, which x − x would raise for inf).
    return abs(x) < np.inf


@jit(inline="always")
def _finite3(t):
    # Whether the three entries of t are finite: t·0 is 0 for a finite entry and NaN for ±inf and NaN, and
    # a sum of zeros never overflows (one expression: no loop of _finite calls to compile).
    return t[0] * 0.0 + t[1] * 0.0 + t[2] * 0.0 == 0


@jit(inline="always")  # inlined into _pose_check: one compile on sample()'s first call
def _rotation_check(R):
    # One compiled pass over a C-contiguous (3, 3) matrix, in float64: (all finite, max |RᵀR − I|, det R).
    # Written out, not as loops over i, j, k: numba compiles straight-line code in about half the time of
    # the nested loops (a share of the first sample's compile, issue 19), and the sums are the loops' own:
    # G_ij = R_0i R_0j + R_1i R_1j + R_2i R_2j in that order, G symmetric, so six entries.  Read through
    # the flat view with np.float64 named once: each R[i, j] would be a tuple built and indexed, and each
    # np.float64 a global looked up, a dozen statements more per entry for numba to type and lower.
    r = flat(R)
    f64 = np.float64
    a, b, c = f64(r[0]), f64(r[1]), f64(r[2])
    d, e, f = f64(r[3]), f64(r[4]), f64(r[5])
    g, h, i = f64(r[6]), f64(r[7]), f64(r[8])
    # x·0 is 0 for a finite x and NaN for ±inf and NaN, and 0-sums never overflow (one expression,
    # not nine _finite calls: less to compile; the products below warn for inf with the JIT off anyway)
    finite = a * 0.0 + b * 0.0 + c * 0.0 + d * 0.0 + e * 0.0 + f * 0.0 + g * 0.0 + h * 0.0 + i * 0.0 == 0
    d0 = abs(a * a + d * d + g * g - 1.0)
    d1 = abs(b * b + e * e + h * h - 1.0)
    d2 = abs(c * c + f * f + i * i - 1.0)
    d3 = abs(a * b + d * e + g * h)
    d4 = abs(a * c + d * f + g * i)
    d5 = abs(b * c + e * f + h * i)
    dev = d0  # the largest, by comparisons (numba's max overload is a compile of its own)
    if d1 > dev:
        dev = d1
    if d2 > dev:
        dev = d2
    if d3 > dev:
        dev = d3
    if d4 > dev:
        dev = d4
    if d5 > dev:
        dev = d5
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return finite, dev, det


def rotation_deviation(R: np.ndarray) -> float:
    """max |RᵀR − I| over the entries (the size of the departure from O(3))."""
    return float(_rotation_check(kernel_array(np.ascontiguousarray(R, dtype=np.float64)))[1])


def rotation(x: Any, name: str, dtype: np.dtype, tol: float | None = None) -> np.ndarray:
    """(3, 3) proper rotation (finite, orthonormal within ``tol``, det +1)."""
    arr = float_array(x, name, dtype)
    if arr.shape != (3, 3):
        raise ValueError(f"expected '{name}' of shape (3, 3), got shape {arr.shape}")
    finite, dev, det = _rotation_check(kernel_array(arr))
    if not finite:
        require_finite(arr, name)  # raises, counting the bad entries
    tol = ROTATION_TOL[np.dtype(dtype)] if tol is None else tol
    if dev > tol:
        raise ValueError(
            f"expected '{name}' to be a rotation matrix, got max |RᵀR − I| = {dev:.3g} "
            f"(tolerance {tol:.0e}); re-orthonormalise slightly-off annotations with "
            f"geo6d.orthonormalize(R)"
        )
    if det < 0:
        raise ValueError(
            f"expected '{name}' to be a proper rotation (det +1), got a reflection (det {det:.3f})"
        )
    return arr


@jit
def _pose_check(R, t):
    # rotation()'s and vector3()'s checks of a (3, 3) R and a (3,) t in one compiled call:
    # (both finite, max |RᵀR − I|, det R).
    finite, dev, det = _rotation_check(R)
    return finite and _finite3(t), dev, det


def pose(R: Any, t: Any, dtype: np.dtype, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(rotation(R, "R", dtype, tol), vector3(t, "t", dtype))``, checked in one compiled call when
    both pass (a per-crop saving); anything that fails goes through those two, for their errors."""
    Rm, tv = float_array(R, "R", dtype), float_array(t, "t", dtype)
    if Rm.shape == (3, 3) and tv.shape == (3,):
        finite, dev, det = _pose_check(kernel_array(Rm), kernel_array(tv))
        if finite and dev <= (ROTATION_TOL[Rm.dtype] if tol is None else tol) and det > 0:
            return Rm, tv
    return rotation(R, "R", dtype, tol), vector3(t, "t", dtype)


def rotations(x: Any, name: str, dtype: np.dtype | None = None, tol: float | None = None) -> tuple[np.ndarray, bool]:
    """(B, 3, 3) proper rotations from (3, 3) or (B, 3, 3); returns (array, was_batched)."""
    arr = float_array(x, name, infer_dtype(x) if dtype is None else dtype)
    batched = arr.ndim == 3
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (3, 3):
        raise ValueError(f"expected '{name}' of shape (3, 3) or (B, 3, 3), got shape {np.shape(x)}")
    require_finite(arr, name)
    tol = ROTATION_TOL[arr.dtype] if tol is None else tol
    R64 = arr.astype(np.float64)
    dev = np.max(np.abs(np.einsum("bji,bjk->bik", R64, R64) - np.eye(3)), axis=(1, 2))
    worst = int(np.argmax(dev)) if dev.size else 0
    if dev.size and dev[worst] > tol:
        where = f" (entry {worst})" if batched else ""
        raise ValueError(
            f"expected '{name}' to be rotation matrices, got max |RᵀR − I| = {dev[worst]:.3g}{where} "
            f"(tolerance {tol:.0e}); re-orthonormalise slightly-off annotations with "
            f"geo6d.orthonormalize(R)"
        )
    det = np.linalg.det(R64) if dev.size else np.ones(0)
    if np.any(det < 0):
        raise ValueError(f"expected '{name}' to be proper rotations (det +1), got a reflection")
    return np.ascontiguousarray(arr), batched


def vectors3(x: Any, name: str, dtype: np.dtype | None = None) -> tuple[np.ndarray, bool]:
    """(B, 3) finite vectors from (3,) or (B, 3); returns (array, was_batched)."""
    arr = float_array(x, name, infer_dtype(x) if dtype is None else dtype)
    batched = arr.ndim == 2
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"expected '{name}' of shape (3,) or (B, 3), got shape {np.shape(x)}")
    require_finite(arr, name)
    return np.ascontiguousarray(arr), batched


def kernel_float_array(x: Any, name: str, dtype: np.dtype) -> np.ndarray:
    """:func:`float_array` of ``x`` in ``dtype`` as a kernel argument (``geo6d._numba.kernel_array``):
    ``x`` itself when it is already a writable C-contiguous ndarray of that dtype (a per-crop pose
    then costs two attribute checks, not a conversion)."""
    if type(x) is np.ndarray and x.dtype == dtype:
        flags = x.flags
        if flags.writeable and flags.c_contiguous:
            return x
    return kernel_array(float_array(x, name, dtype))


def positive_int(x: Any, name: str) -> int:
    """An integer ≥ 1 (bools and non-integral floats are refused)."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"expected an integer for '{name}', got {_describe(x)}")
    if x < 1:
        raise ValueError(f"expected '{name}' >= 1, got {x}")
    return int(x)


def positive_scalar(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"expected a real number for '{name}', got {_describe(x)}") from exc
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"expected a finite positive '{name}', got {v}")
    return v
