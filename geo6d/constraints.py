"""Geo6D constraints: camera-frame features, object-frame targets, the
corrected identity's residual and the closed-form pose it implies.

The identity (docs/design.md §3)
------------------------
For a visible point ``x_i = (x_i, y_i, d_i)`` with object coordinates
``a_i = Rᵀ(x_i − t)`` and a reference point ``t0 = (x0, y0, d0)`` with
``a_0 = Rᵀ(t0 − t)``, dividing ``x = R a + t`` by depth and subtracting gives,
exactly,

    [Δx_i, Δy_i, 0]ᵀ = R·ΔABC_i − κ_i·t = R·ΔABC_i − κ_i·Δt − κ_i·t0

    Δx_i = x_i/d_i − x0/d0,  Δy_i = y_i/d_i − y0/d0,  Δd_i = d_i − d0,
    κ_i = Δd_i / (d_i d0),   ΔABC_i = a_i/d_i − a_0/d0,  Δt = t − t0.

**Erratum.** The paper's Eq. (3) prints the last term as ``− t0/(d_i d0)``;
the factor ``Δd_i`` is missing.  The printed form leaves a residual
``(1 − Δd_i)·t0/(d_i d0)``-sized error (order 1 on generic data) while the
corrected form holds to rounding.  :func:`constraint_residual` implements the
corrected identity; :func:`paper_eq3_residual` evaluates the printed one so
that the erratum can be demonstrated (tests/test_core_constraints.py).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import _validate as V
from ._kernels import _CHANNEL_TAGS, _features_rows, _reference_object_coords, _targets_rows
from ._numba import jit
from ._small_linalg import _inverse, _sym_eigvals
from .reference import MIN_POINTS

__all__ = [
    "KINDS",
    "KIND_SPECS",
    "KindSpec",
    "feature_names",
    "camera_features",
    "object_targets",
    "translation_target",
    "recover_translation",
    "constraint_residual",
    "paper_eq3_residual",
    "PoseSolution",
    "DegenerateConfiguration",
    "solve_pose",
    "gate_pose",
    "confident",
]

@dataclass(frozen=True)
class KindSpec:
    """One feature kind (the inputs of an ablation row, docs/design.md §4): its channel names, and
    how its features and its Geo-head targets are computed from validated float arrays
    (``features(points, t0, exact)`` → (N, C), ``targets(points, R, t, t0)`` → (N, 3)).  ``exact``:
    whether ``exact=True`` may append the κ channel."""

    name: str
    channels: tuple
    features: Callable
    targets: Callable
    exact: bool = False


def _geo6d_features_np(pts, ref, exact):
    out = np.empty((pts.shape[0], 8 if exact else 7), dtype=pts.dtype)  # the kernel writes κ into an 8th column
    _geo6d_features(pts, ref, out, pts.dtype.type(1), _CHANNEL_TAGS[out.shape[1]])
    return out


def _geo6d_targets_np(pts, Rm, tv, ref):
    out = np.empty_like(pts)
    _geo6d_targets(pts, Rm, tv, ref, out, pts.dtype.type(1))
    return out


#: Every feature kind, by name; the torch twins are :data:`geo6d.nn.functional` ``_TORCH_KINDS``
#: (a test checks both cover this registry).  A new kind is one entry here and one there.
KIND_SPECS: dict[str, KindSpec] = {s.name: s for s in (
    KindSpec("geo6d", ("dx", "dy", "dd", "d*d0", "x0/(d*d0)", "y0/(d*d0)", "d0/(d*d0)"), _geo6d_features_np,
             _geo6d_targets_np, exact=True),
    KindSpec("offset", ("x-x0", "y-y0", "d-d0"), lambda pts, ref, exact: pts - ref,
             lambda pts, Rm, tv, ref: (pts - ref) @ Rm),
    KindSpec("absolute", ("x", "y", "d"), lambda pts, ref, exact: pts.copy(), lambda pts, Rm, tv, ref: (pts - tv) @ Rm),
)}
#: Feature kinds, in registry order.
KINDS = tuple(KIND_SPECS)


def _check_kind(kind: str) -> None:
    if kind not in KIND_SPECS:
        raise ValueError(f"expected 'kind' in {KINDS}, got {kind!r}")


def feature_names(kind: str = "geo6d", exact: bool = False) -> tuple[str, ...]:
    """Channel names of :func:`camera_features`, in channel order."""
    _check_kind(kind)
    if exact and not KIND_SPECS[kind].exact:
        exact_kinds = " or ".join(repr(k) for k, spec in KIND_SPECS.items() if spec.exact)
        raise ValueError(f"exact=True adds the κ channel of kind {exact_kinds} only, got kind {kind!r}")
    return KIND_SPECS[kind].channels + (("kappa",) if exact else ())


# --------------------------------------------------------------------------- validation

def _crop(points: Any, t0: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated (points, t0): ≥ 3 finite points with d > 0 and d0 > 0, one dtype."""
    pts = V.points(points, "points", min_points=MIN_POINTS)
    if np.any(pts[:, 2] <= 0):
        raise ValueError(
            f"expected positive depth d in 'points', got {int(np.sum(pts[:, 2] <= 0))} points with d <= 0"
        )
    ref = V.vector3(t0, "t0", pts.dtype)
    if not ref[2] > 0:
        raise ValueError(f"expected a reference point with depth d0 > 0 in 't0', got d0 = {ref[2]}")
    return pts, ref


def _pose(R: Any, t: Any, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray]:
    return V.rotation(R, "R", dtype), V.vector3(t, "t", dtype)


def _per_point(x: Any, name: str, n: int, dtype: np.dtype) -> np.ndarray:
    arr = V.float_array(x, name, dtype)
    if arr.shape != (n, 3):
        raise ValueError(f"expected '{name}' of shape ({n}, 3) to match 'points', got shape {arr.shape}")
    return V.require_finite(arr, name)


def _non_negative(x: Any, name: str, n: int) -> np.ndarray:
    """(n,) finite non-negative float64 per-point values (weights, variances)."""
    arr = V.float_array(x, name, np.float64)
    if arr.shape != (n,):
        raise ValueError(f"expected '{name}' of shape ({n},) to match 'points', got shape {arr.shape}")
    V.require_finite(arr, name)
    if np.any(arr < 0):
        raise ValueError(f"expected non-negative '{name}', got minimum {arr.min()}")
    return arr


# --------------------------------------------------------------------------- kernels

# The per-point rows (_features_rows, _targets_rows, _reference_object_coords) are in
# geo6d._kernels, inlined into the kernels below and into the fused sample path, so
# each formula is written once.

@jit
def _geo6d_features(points, t0, out, one, tag):
    # points and out C-contiguous (the wrappers make them so): the rows kernel reads them flat
    _features_rows(points, 0, points.shape[0], t0, out, one, tag)


@jit
def _geo6d_targets(points, R, t, t0, out, one):
    _targets_rows(points, 0, points.shape[0], R, t, _reference_object_coords(R, t, t0), out, one)


@jit(inline="always")
def _residual_row(x, y, d, x0, y0, d0, q0, q1, q2, R, t):
    # r = [Δx, Δy, 0] − (R q − κ t), κ = (d − d0)/(d d0): the identity of docs/design.md §3
    k = (d - d0) / (d * d0)
    r0 = (x / d - x0 / d0) - (R[0, 0] * q0 + R[0, 1] * q1 + R[0, 2] * q2 - k * t[0])
    r1 = (y / d - y0 / d0) - (R[1, 0] * q0 + R[1, 1] * q1 + R[1, 2] * q2 - k * t[1])
    r2 = 0.0 - (R[2, 0] * q0 + R[2, 1] * q1 + R[2, 2] * q2 - k * t[2])
    return r0, r1, r2


@jit
def _residual(points, t0, dabc, R, t, out):
    x0, y0, d0 = t0[0], t0[1], t0[2]
    for i in range(points.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _residual_row(
            points[i, 0], points[i, 1], points[i, 2], x0, y0, d0, dabc[i, 0], dabc[i, 1], dabc[i, 2], R, t)


@jit
def _weighted_square_residual(points, t0, dabc, w, R, t):
    """Σ w_i ‖r_i‖² in float64 (R, t float64; t = 0 drops the κ terms)."""
    x0, y0, d0 = np.float64(t0[0]), np.float64(t0[1]), np.float64(t0[2])
    total = 0.0
    for i in range(points.shape[0]):
        r0, r1, r2 = _residual_row(
            np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2]), x0, y0, d0,
            np.float64(dabc[i, 0]), np.float64(dabc[i, 1]), np.float64(dabc[i, 2]), R, t)
        total += np.float64(w[i]) * (r0 * r0 + r1 * r1 + r2 * r2)
    return total


@jit
def _solver_moments(points, t0, dabc, w):
    """Float64 sums of docs/design.md §5: W, S, q̄, ū and Σ w q uᵀ (u = [Δx, Δy, 0])."""
    x0, y0, d0 = t0[0], t0[1], t0[2]
    Wsum = 0.0
    S = 0.0
    qbar = np.zeros(3)
    ubar = np.zeros(3)
    M = np.zeros((3, 3))
    for i in range(points.shape[0]):
        wi = np.float64(w[i])
        x = np.float64(points[i, 0])
        y = np.float64(points[i, 1])
        d = np.float64(points[i, 2])
        k = (d - d0) / (d * d0)
        u0 = x / d - x0 / d0
        u1 = y / d - y0 / d0
        Wsum += wi
        S += wi * k * k
        for a in range(3):
            q = np.float64(dabc[i, a])
            qbar[a] += wi * k * q
            M[a, 0] += wi * q * u0
            M[a, 1] += wi * q * u1
        ubar[0] += wi * k * u0
        ubar[1] += wi * k * u1
    return Wsum, S, qbar, ubar, M


# --------------------------------------------------------------------------- features and targets

def camera_features(points: Any, t0: Any, kind: str = "geo6d", *, exact: bool = False) -> np.ndarray:
    """Camera-frame input channels of a crop (docs/design.md §4, the paper's Eq. 4).

    ``kind="geo6d"`` gives, per point, in this order::

        [Δx_i, Δy_i, Δd_i, d_i·d0, x0/(d_i d0), y0/(d_i d0), d0/(d_i d0)] (+ [κ_i] if exact)

    with ``Δx_i = x_i/d_i − x0/d0``, ``Δy_i = y_i/d_i − y0/d0``,
    ``Δd_i = d_i − d0`` and ``κ_i = Δd_i/(d_i d0)``.  ``kind="offset"`` gives
    ``x_i − t0`` and ``kind="absolute"`` gives ``x_i`` (ablations).

    Parameters
    ----------
    points : (N, 3) float array, N ≥ 3, metres, positive depth
    t0 : (3,) reference point, ``d0 > 0``
    kind : {"geo6d", "offset", "absolute"}
    exact : bool
        Append ``κ_i``, the exact coefficient of ``t`` in the identity (geo6d only).

    Returns
    -------
    (N, C) array in the points' dtype; channel names from :func:`feature_names`.
    """
    feature_names(kind, exact)  # validates kind and exact
    pts, ref = _crop(points, t0)
    return KIND_SPECS[kind].features(pts, ref, exact)


def object_targets(points: Any, R: Any, t: Any, t0: Any, kind: str = "geo6d") -> np.ndarray:
    """Object-frame regression targets of the Geo head (docs/design.md §4).

    With ``a_i = Rᵀ(x_i − t)`` and ``a_0 = Rᵀ(t0 − t)``:
    ``"geo6d"`` → ``ΔABC_i = a_i/d_i − a_0/d0``; ``"offset"`` → ``a_i − a_0``;
    ``"absolute"`` → ``a_i``.

    Parameters
    ----------
    points : (N, 3) float array, camera frame, metres
    R : (3, 3) rotation, object → camera
    t : (3,) translation, metres (``x_cam = R a + t``)
    t0 : (3,) reference point, ``d0 > 0``
    kind : {"geo6d", "offset", "absolute"}

    Returns
    -------
    (N, 3) array in the points' dtype.
    """
    _check_kind(kind)
    pts, ref = _crop(points, t0)
    Rm, tv = _pose(R, t, pts.dtype)
    return KIND_SPECS[kind].targets(pts, Rm, tv, ref)


def translation_target(t: Any, t0: Any) -> np.ndarray:
    """The translation head's target ``Δt = t − t0`` (metres)."""
    dtype = V.infer_dtype(t)
    return V.vector3(t, "t", dtype) - V.vector3(t0, "t0", dtype)


def recover_translation(dt: Any, t0: Any) -> np.ndarray:
    """Inverse of :func:`translation_target`: ``t = Δt + t0``."""
    dtype = V.infer_dtype(dt)
    return V.vector3(dt, "dt", dtype) + V.vector3(t0, "t0", dtype)


# --------------------------------------------------------------------------- the identity

def constraint_residual(points: Any, t0: Any, dabc: Any, R: Any, t: Any) -> np.ndarray:
    """Left minus right side of the corrected identity, per point.

        r_i = [Δx_i, Δy_i, 0]ᵀ − (R·ΔABC_i − κ_i·t)

    Zero (to rounding) when ``dabc = object_targets(points, R, t, t0)``.

    Parameters
    ----------
    points : (N, 3) float array;  t0 : (3,);  dabc : (N, 3) ΔABC;  R : (3, 3);  t : (3,)

    Returns
    -------
    (N, 3) array in the points' dtype (dimensionless: normalised image units).
    """
    pts, ref = _crop(points, t0)
    q = _per_point(dabc, "dabc", pts.shape[0], pts.dtype)
    Rm, tv = _pose(R, t, pts.dtype)
    out = np.empty_like(pts)
    _residual(pts, ref, q, Rm, tv, out)
    return out


def paper_eq3_residual(points: Any, t0: Any, dabc: Any, R: Any, t: Any) -> np.ndarray:
    """Residual of the identity **as printed** in the paper's Eq. (3) — wrong on purpose.

        r_i = [Δx_i, Δy_i, 0]ᵀ − (R·ΔABC_i − κ_i·Δt − t0/(d_i d0))

    It differs from :func:`constraint_residual` by ``(1 − Δd_i)·t0/(d_i d0)``
    and so does not vanish on exact data; kept only to document the erratum.
    """
    pts, ref = _crop(points, t0)
    tv = V.vector3(t, "t", pts.dtype)
    d = pts[:, 2:3]
    dd0 = d * ref[2]
    kappa = (d - ref[2]) / dd0
    # corrected residual + κ t0 − t0/(d d0) turns "− κ t0" into the printed "− t0/(d d0)"
    return constraint_residual(pts, ref, dabc, R, tv) - kappa * ref + ref / dd0


# --------------------------------------------------------------------------- closed-form pose

@dataclass(frozen=True)
class PoseSolution:
    """Result of :func:`solve_pose`.

    Attributes
    ----------
    R : (3, 3) rotation, object → camera.
    t : (3,) translation in metres, or ``None`` when not ``observable``.
    rms : float
        ``sqrt(Σ w ‖R q_i − κ_i t − u_i‖² / Σ w)``, the weighted RMS residual of
        the identity at the solution (dimensionless).  When ``t`` is not
        observable it is evaluated with the κ terms dropped.
    observable : bool
        False when the crop has (numerically) no depth variation, ``S ≈ 0``:
        then ``κ_i ≈ 0`` for every point and the identity does not determine ``t``.
    depth_spread : float
        ``sqrt(S / Σw)·d0``, the weighted RMS of ``Δd_i/d_i``.
    singular_values : (3,) singular values of ``M``.
    covariance : (6, 6) float64
        Linearised least-squares (sandwich) covariance of ``(θ, t)`` at the solution
        (docs/design.md §5): ``H⁻¹ (Σ w² J_iᵀ r_i r_iᵀ J_i) H⁻¹ · 3n/(3n − 6)`` with
        ``H = Σ w J_iᵀ J_i``, ``J_i = [−[R q_i]×, −κ_i I]`` (θ a small rotation vector, radians,
        left-multiplied; t in metres).  The t block is NaN when ``S ≈ 0`` (then H is the
        rotation block alone).
    rotation_se : float
        Standard error of the rotation along its worst axis, radians (``sqrt λmax`` of the θ block).
    translation_se : float
        Standard error of ``t`` along its worst direction, metres (NaN when ``S ≈ 0``).
    rotation_bias, translation_bias : float
        Bounds on the errors-in-variables shrinkage of the pose by noise in κ and q (radians,
        metres): ``E/λmin(H')`` relative, plus the solve's rounding and the size of a
        ``kappa_variance`` correction (NaN translation when ``S ≈ 0``).
    sigma : float
        The residual scale ``σ̂`` (dimensionless).
    observable : bool
        The data determine the pose: ``S`` above ``tol`` and the stated error bound
        ``Z_SE·translation_se + translation_bias ≤`` :data:`TRANSLATION_RTOL` ``·‖t‖`` and
        ``Z_SE·rotation_se ≤`` :data:`ROTATION_TOL`.  When False, ``t`` is None and ``R`` is only
        the best fit: a plane, a near-plane or a single face (their R and t are confounded,
        §5), or noise that swamps the crop's depth variation.
    """

    R: np.ndarray
    t: np.ndarray | None
    rms: float
    observable: bool
    depth_spread: float
    singular_values: np.ndarray
    covariance: np.ndarray
    rotation_se: float
    rotation_bias: float
    translation_se: float
    translation_bias: float
    sigma: float

    @property
    def translation_bound(self) -> float:
        """The stated bound on ``‖t̂ − t‖`` (metres): ``Z_SE·translation_se + translation_bias``."""
        return Z_SE * self.translation_se + self.translation_bias

    @property
    def rotation_bound(self) -> float:
        """The stated bound on the rotation error (radians): ``Z_SE·rotation_se + rotation_bias``."""
        return Z_SE * self.rotation_se + self.rotation_bias


#: With ``kappa_variance``, ``t`` counts as unobservable when the corrected
#: ``S' = S − Σ w var κ`` keeps less than this fraction of ``S``: depth noise then
#: explains almost all of the crop's depth variation.
MIN_RELIABILITY = 0.05

class DegenerateConfiguration(ValueError):
    """The crop does not determine the rotation (rank(M) < 2 numerically, see :data:`RANK_RTOL`):
    collinear or coincident points / ΔABC, or a planar visible surface.  A ``ValueError``, so
    ``except ValueError`` keeps working; callers that score many crops catch this one to leave
    such crops out by name."""


#: ``M``'s second singular value must exceed this fraction of its first for the rotation to be
#: unique: below it the rotation about one axis (and ``t``, which depends on ``R``) is fixed by
#: rounding, not by the data.  A planar face seen nearly head-on gives this (``κ`` is then a
#: linear function of ``q``, so R and t are confounded): measured 2.7e-9 on a float32 ray-cast
#: wedge, whose pose came out 586 mm off; every other crop measured ≥ 3.7e-3 (rendered), ≥ 0.09
#: (real LM-O, GT ΔABC), and trained networks' ΔABC ≥ 4.8e-4 on every study split.
RANK_RTOL = 1e-6
#: Standard errors per stated bound.  The bounds are on the *norm* of a 3-vector error (the
#: rotation angle ‖θ‖, ‖t̂ − t‖) whose covariance is at most ``se²·I`` (se: the worst direction's
#: standard error), so ‖error‖/se is at most a χ with 3 degrees of freedom; Z_SE is its quantile
#: at the tail of four standard errors of one coordinate, P(|z| > 4) = 6.3e-5:
#: ``sqrt(chi2.isf(2·norm.sf(4), 3))`` (tests/test_core_constraints.py checks it with scipy).
#: (4 alone, a one-dimensional z applied to a 3-D norm, was exceeded once in 6000 curved crops.)
Z_SE = 4.697
#: ``observable`` needs the stated translation bound within this fraction of ``‖t‖``.
TRANSLATION_RTOL = 0.1
#: ``observable`` needs the stated rotation bound within this angle (radians, 5°).
ROTATION_TOL = float(np.radians(5.0))
#: Rounding steps allowed per residual component in the float64 solve (its noise floor).
ROUNDING_ULPS = 64


@jit
def _uncertainty_sums(pts, ref, q, w, R, t):
    """Float64 sums of :func:`_uncertainty` (p = R q, r = p − κ t − u, g = Jᵀr = [p × r, −κ r]):
    Σ w p pᵀ, Σ w κ p, S = Σ w κ², Σ w² g gᵀ, Σ w‖r‖², Σ w‖p‖².  Every per-point quantity and
    every sum is a local scalar (the symmetric sums once per pair), so that they live in
    registers: small arrays here would be memory the loop reads and writes for every term."""
    x0, y0, d0 = ref[0], ref[1], ref[2]
    u0r, u1r = x0 / d0, y0 / d0
    t0_, t1_, t2_ = t[0], t[1], t[2]
    p00 = p01 = p02 = p11 = p12 = p22 = 0.0
    k0 = k1 = k2 = 0.0
    b00 = b01 = b02 = b03 = b04 = b05 = b11 = b12 = b13 = b14 = b15 = 0.0
    b22 = b23 = b24 = b25 = b33 = b34 = b35 = b44 = b45 = b55 = 0.0
    S = 0.0
    wrr = 0.0
    wpp = 0.0
    for i in range(pts.shape[0]):
        wi = w[i]
        if wi == 0.0:
            continue
        d = pts[i, 2]
        k = (d - d0) / (d * d0)
        qa, qb, qc = q[i, 0], q[i, 1], q[i, 2]
        pa = R[0, 0] * qa + R[0, 1] * qb + R[0, 2] * qc
        pb = R[1, 0] * qa + R[1, 1] * qb + R[1, 2] * qc
        pc = R[2, 0] * qa + R[2, 1] * qb + R[2, 2] * qc
        ra = pa - k * t0_ - (pts[i, 0] / d - u0r)
        rb = pb - k * t1_ - (pts[i, 1] / d - u1r)
        rc = pc - k * t2_
        g0 = pb * rc - pc * rb
        g1 = pc * ra - pa * rc
        g2 = pa * rb - pb * ra
        g3 = -k * ra
        g4 = -k * rb
        g5 = -k * rc
        wk = wi * k
        k0 += wk * pa
        k1 += wk * pb
        k2 += wk * pc
        p00 += wi * pa * pa
        p01 += wi * pa * pb
        p02 += wi * pa * pc
        p11 += wi * pb * pb
        p12 += wi * pb * pc
        p22 += wi * pc * pc
        w2 = wi * wi
        b00 += w2 * g0 * g0
        b01 += w2 * g0 * g1
        b02 += w2 * g0 * g2
        b03 += w2 * g0 * g3
        b04 += w2 * g0 * g4
        b05 += w2 * g0 * g5
        b11 += w2 * g1 * g1
        b12 += w2 * g1 * g2
        b13 += w2 * g1 * g3
        b14 += w2 * g1 * g4
        b15 += w2 * g1 * g5
        b22 += w2 * g2 * g2
        b23 += w2 * g2 * g3
        b24 += w2 * g2 * g4
        b25 += w2 * g2 * g5
        b33 += w2 * g3 * g3
        b34 += w2 * g3 * g4
        b35 += w2 * g3 * g5
        b44 += w2 * g4 * g4
        b45 += w2 * g4 * g5
        b55 += w2 * g5 * g5
        S += wk * k
        wrr += wi * (ra * ra + rb * rb + rc * rc)
        wpp += wi * (pa * pa + pb * pb + pc * pc)
    pk = np.empty(3)
    pk[0], pk[1], pk[2] = k0, k1, k2
    P = _symmetric((p00, p01, p02, p11, p12, p22), 3)
    B = _symmetric((b00, b01, b02, b03, b04, b05, b11, b12, b13, b14, b15,
                    b22, b23, b24, b25, b33, b34, b35, b44, b45, b55), 6)
    return P, pk, S, B, wrr, wpp


@jit
def _symmetric(upper, n):
    """The symmetric n×n matrix whose upper triangle, row by row, is the tuple ``upper``."""
    M = np.empty((n, n))
    k = np.int64(0)
    for a in range(n):
        for b in range(a, n):
            M[a, b] = M[b, a] = upper[k]
            k += 1
    return M


_ZERO3 = np.zeros(3)
_EPS = {np.dtype(np.float32): float(np.finfo(np.float32).eps), np.dtype(np.float64): float(np.finfo(np.float64).eps)}


def _det3(A: np.ndarray) -> float:
    """det of a 3×3 array, in Python floats (``np.linalg.det``'s LU costs more than the solve's
    own arithmetic at small N; used only for the sign of an orthogonal matrix's ±1)."""
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _uncertainty(pts, ref, q, w, n_pos, R, t, var_sum, eps):
    """(covariance, rotation_se, translation_se, rotation_bias, translation_bias, sigma): docs/design.md §5.

    Linearised least squares at the solution with per-point Jacobians ``J_i = [−[p_i]×, −κ_i I]``
    (``p_i = R q_i``; the t columns dropped when ``t`` is None) and residuals ``r_i``:
    ``H = Σ w JᵀJ`` and the sandwich ``Cov = H⁻¹ (Σ w² J_iᵀ r_i r_iᵀ J_i) H⁻¹ · 3n/(3n − 6)``, which
    holds for noise that differs between points and is correlated across a point's three
    components (depth noise moves κ_i, i.e. r_i along t).  A float64 rounding floor,
    ``ULPS·eps64`` per component, keeps it from vanishing on exact data.  Errors in the regressors
    (noisy κ, q) shrink the estimate along H's weak directions by up to ``E / λmin(H')``
    relative, with ``E = Σ w‖r‖²`` (an upper bound on the regressors' noise energy) and ``H'`` the
    Hessian in the relative parameters ``(θ, t/‖t‖)``; the solve's forward rounding error,
    ``ULPS·eps·cond(H')`` relative (``eps`` of the input dtype), is added to that bias bound, and
    so is what a ``kappa_variance`` correction moved, ``Σ w var κ · ‖t‖² / λmin(H')`` (the same
    perturbation argument: it is all error were the stated variance wrong)."""
    P, pk, S, B, wrr, wpp = _uncertainty_sums(pts, ref, q, w, R, np.zeros(3) if t is None else t)
    cov = np.empty((6, 6))
    tn = 0.0 if t is None else math.hypot(*t.tolist())  # ‖t‖, as confident() takes it
    rot_se, t_se, rot_bias, bias, sigma = _uncertainty_tail(
        P, pk, S, B, wrr, wpp, float(w.sum()), n_pos, t is not None, tn, var_sum, eps,
        ROUNDING_ULPS * float(np.finfo(np.float64).eps), float(ROUNDING_ULPS), cov)
    return cov, rot_se, t_se, rot_bias, bias, sigma


@jit
def _uncertainty_tail(P, pk, S, B, wrr, wpp, Wsum, n_pos, has_t, tn, var_sum, eps, e64, ulps, cov):
    """:func:`_uncertainty`'s algebra after its sums, in one call (numpy's per-call cost on these 3×3
    and 6×6 matrices was most of solve_pose's time at small N): fills ``cov`` (6, 6) and returns
    (rotation_se, translation_se, rotation_bias, translation_bias, sigma)."""
    inf, nan = np.inf, np.nan
    dof = 3 * n_pos - 6
    sq = wrr + Wsum * (e64 * (1.0 + np.sqrt(wpp / Wsum))) ** 2
    m = 6 if has_t else 3
    H = np.zeros((m, m))
    tr = P[0, 0] + P[1, 1] + P[2, 2]
    for i in range(3):
        for j in range(3):
            H[i, j] = (tr if i == j else 0.0) - P[i, j]
    if has_t:  # [[H, −[pk]×], [[pk]×, S I]] with [p]× = [[0, −p2, p1], [p2, 0, −p0], [−p1, p0, 0]]
        for i in range(3):
            H[3 + i, 3 + i] = S
        H[3, 1], H[3, 2], H[4, 0], H[4, 2], H[5, 0], H[5, 1] = -pk[2], pk[1], pk[2], -pk[0], -pk[1], pk[0]
        for i in range(3):
            for j in range(3):
                H[j, 3 + i] = H[3 + i, j]  # −[pk]× = [pk]×ᵀ
    lam = np.empty(m)
    _sym_eigvals(H, lam)
    for i in range(6):
        for j in range(6):
            cov[i, j] = nan
    sigma = np.sqrt(sq / dof) if dof > 0 else inf
    Hi = np.empty((m, m))
    if not (lam[0] > 0 and dof > 0 and _inverse(H, Hi)):
        for i in range(m):
            for j in range(m):
                cov[i, j] = inf
        return inf, (inf if has_t else nan), inf, (inf if has_t else nan), sigma
    floor = sq - wrr  # the rounding floor's share of sq
    c1, c2 = 3 * n_pos / dof, floor / dof
    for i in range(m):  # cov = Hi B Hi · 3n/dof + (floor/dof) Hi, in loops: np.dot would bind BLAS
        for j in range(m):
            acc = 0.0
            for k in range(m):
                bk = 0.0
                for l in range(m):
                    bk += B[k, l] * Hi[l, j]
                acc += Hi[i, k] * bk
            cov[i, j] = acc * c1 + c2 * Hi[i, j]
    rot_se = _top_se(cov, 0)
    if not has_t:
        return rot_se, nan, sq / lam[0] + e64 * lam[m - 1] / lam[0], nan, sigma
    t_se = _top_se(cov, 3)
    for i in range(6):  # H' = H in the relative parameters (θ, t/‖t‖): D H D, D = diag(1, 1, 1, ‖t‖ ×3)
        for j in range(6):
            H[i, j] *= (tn if i >= 3 else 1.0) * (tn if j >= 3 else 1.0)
    _sym_eigvals(H, lam)
    if not lam[0] > 0:
        return rot_se, t_se, inf, inf, sigma
    rel = sq / lam[0] + ulps * eps * lam[5] / lam[0] + var_sum * tn * tn / lam[0]
    return rot_se, t_se, rel, rel * tn, sigma


@jit(inline="always")
def _top_se(cov, a):
    """√λmax of the symmetrised 3×3 block of ``cov`` at (a, a), 0 if it is negative."""
    sym = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            sym[i, j] = 0.5 * (cov[a + i, a + j] + cov[a + j, a + i])
    lam = np.empty(3)
    _sym_eigvals(sym, lam)
    return np.sqrt(max(lam[2], 0.0))


def solve_pose(
    points: Any,
    t0: Any,
    dabc: Any,
    weights: Any = None,
    *,
    tol: float | None = None,
    kappa_variance: Any = None,
    gate: bool = True,
) -> PoseSolution:
    """Closed-form pose from the identity, given per-point ``ΔABC`` (docs/design.md §5).

    Minimises ``Σ w_i ‖R q_i − κ_i t − u_i‖²`` over ``R ∈ SO(3)`` and ``t``
    exactly, with ``u_i = [Δx_i, Δy_i, 0]`` and ``q_i = ΔABC_i``::

        S = Σ w κ²     q̄ = Σ w κ q     ū = Σ w κ u
        M = Σ w q uᵀ − q̄ ūᵀ / S  =  U Σ Vᵀ
        R = V diag(1, 1, det(V Uᵀ)) Uᵀ
        t = Σ w κ (R q − u) / S  =  (R q̄ − ū) / S

    Parameters
    ----------
    points : (N, 3) float array, N ≥ 3, camera frame, metres
    t0 : (3,) the reference point the features were built with
    dabc : (N, 3) ΔABC (e.g. a Geo head's prediction)
    weights : (N,) non-negative, optional (default all 1)
    tol : float, optional
        Observability threshold on ``depth_spread`` (default ``1e3·eps`` of the
        points' dtype).
    gate : bool, withhold ``t`` unless the stated error bounds are small (see Returns)
    kappa_variance : (N,) non-negative, optional
        Per-point variance of ``κ_i`` caused by depth noise (``σ_i²/d_i⁴`` to
        first order: :func:`geo6d.robust.kappa_variance`).  Least squares with a
        noisy regressor ``κ`` shrinks ``t`` (errors in variables, by about
        ``σ²|t|/var(d)``); the classical correction replaces ``S`` by
        ``S' = S − Σ w_i var κ_i`` in both ``M`` and ``t`` (derivation in
        :mod:`geo6d.robust`).  ``t`` is ``None`` when ``S' ≤`` :data:`MIN_RELIABILITY` ``· S``.

    Returns
    -------
    PoseSolution
        With its linearised uncertainty (covariance, standard errors, bias bounds; docs/design.md
        §5).  ``t`` is ``None`` (never made up) and ``observable`` False when the depth spread is
        below ``tol`` or when the stated error bounds exceed :data:`TRANSLATION_RTOL` ``·‖t‖`` or
        :data:`ROTATION_TOL`: planes, near-planes and single faces (R and t confounded), and crops
        whose noise swamps their depth variation.  ``R`` is then only the best fit.
        ``gate=False`` returns the closed form as it is (``t`` whenever the depth spread allows,
        ``observable`` that rule alone), for studies of the estimator and for iterations such as
        IRLS; :func:`gate_pose` then applies the decision.

    Raises
    ------
    ValueError
        For fewer than 3 positively weighted points; :class:`DegenerateConfiguration` (a
        ``ValueError``) for a degenerate configuration (rank(M) < 2 numerically, σ2 ≤ :data:`RANK_RTOL` · σ1: collinear
        ΔABC or image offsets, a planar surface seen nearly head-on) whose rotation is not
        unique.
    """
    sol = _solve_pose(points, t0, dabc, weights, tol=tol, kappa_variance=kappa_variance)
    return gate_pose(sol) if gate else sol


def confident(sol: PoseSolution) -> bool:
    """``sol``'s stated bounds are within :data:`TRANSLATION_RTOL` ``·‖t‖`` and :data:`ROTATION_TOL`
    (False when it has no ``t``)."""
    if sol.t is None:
        return False
    tn = math.hypot(*np.asarray(sol.t, dtype=np.float64).tolist())  # Python floats: no numpy call for 3 numbers
    return bool(sol.translation_bound <= TRANSLATION_RTOL * tn and sol.rotation_bound <= ROTATION_TOL)


def gate_pose(sol: PoseSolution) -> PoseSolution:
    """``sol`` with ``t = None, observable = False`` unless it is :func:`confident`: the data do not
    fix the pose, and a guess is never returned as an answer (what ``solve_pose`` does by default)."""
    if sol.t is None or confident(sol):
        return sol
    return dataclasses.replace(sol, t=None, observable=False)


def _solve_pose(points, t0, dabc, weights=None, *, tol=None, kappa_variance=None) -> PoseSolution:
    """The closed form of :func:`solve_pose` and its uncertainty, before the confidence gate."""
    pts, ref = _crop(points, t0)
    n = pts.shape[0]
    q = _per_point(dabc, "dabc", n, pts.dtype)
    w = np.ones(n, dtype=np.float64) if weights is None else _non_negative(weights, "weights", n)
    n_pos = n if weights is None else int(np.count_nonzero(w > 0))
    if n_pos < MIN_POINTS:
        raise ValueError(f"expected at least {MIN_POINTS} points with positive weight, got {n_pos}")
    ref64 = ref.astype(np.float64)
    Wsum, S, qbar, ubar, M = _solver_moments(pts, ref64, q, w)
    # one pass over the 15 moments: a NaN or inf anywhere makes the sum of their products with 0 NaN
    if not (math.isfinite(Wsum) and math.isfinite(S)
            and math.isfinite(float(qbar @ _ZERO3 + ubar @ _ZERO3 + _ZERO3 @ M @ _ZERO3))):
        raise ValueError(
            "expected points, weights and 'dabc' whose moments fit in float64 (κ = Δd/(d d0) and x/d grow "
            f"as 1/d), got min depth {float(pts[:, 2].min()):.3g}, max |dabc| {float(np.abs(q).max()):.3g}, "
            f"max weight {float(w.max()):.3g}")
    eps = _EPS[pts.dtype]
    tol = 1e3 * eps if tol is None else float(tol)
    reliable = True
    if kappa_variance is not None:
        kv = _non_negative(kappa_variance, "kappa_variance", n)
        S_raw, S = S, S - float(w @ kv)
        reliable = S > MIN_RELIABILITY * S_raw
    var_sum = S_raw - S if kappa_variance is not None else 0.0
    spread = math.sqrt(max(S, 0.0) / Wsum) * float(ref[2])  # float64 (a Python float times float32 is float32)
    observable = reliable and spread > tol
    if observable:
        M = M - (qbar[:, None] * ubar[None, :]) / S  # np.outer's products, without its call
    U, sv, Vt = np.linalg.svd(M)
    if not sv[1] > RANK_RTOL * max(sv[0], 1e-300) or sv[0] == 0.0:
        raise DegenerateConfiguration(
            f"degenerate configuration: rank(M) < 2 (σ2/σ1 ≤ RANK_RTOL = {RANK_RTOL:g}: collinear or coincident "
            "points / ΔABC, or a planar surface seen nearly head-on), the rotation is not unique; "
            f"singular values of M: {sv.tolist()}"
        )
    Vm = Vt.T
    Ut = U.T
    Vm = Vm * np.array([1.0, 1.0, np.sign(_det3(Vm @ Ut)) or 1.0])  # V·diag(1, 1, ±1): the same products
    R = Vm @ Ut
    t = (R @ qbar - ubar) / S if observable else None
    # unobservable: the residual with the κ terms dropped, i.e. at t = 0
    sq = _weighted_square_residual(pts, ref, q, w, R, np.zeros(3) if t is None else t)
    rms = math.sqrt(sq / Wsum)
    cov, rot_se, t_se, rot_bias, bias, sigma = _uncertainty(
        pts.astype(np.float64, copy=False), ref64, q.astype(np.float64, copy=False), w, n_pos, R,
        t, var_sum, eps)
    return PoseSolution(
        R=R.astype(pts.dtype),
        t=None if t is None else t.astype(pts.dtype),
        rms=rms,
        observable=bool(observable),
        depth_spread=spread,
        singular_values=sv,
        covariance=cov,
        rotation_se=rot_se,
        rotation_bias=rot_bias,
        translation_se=t_se,
        translation_bias=bias,
        sigma=sigma,
    )
