"""The BOP Challenge 2019 pose-error metrics: MSSD, MSPD, VSD, their recalls and AR.

Definitions (Hodaň et al., "BOP Challenge 2020 on 6D Object Localization", ECCVW 2020,
§2.2; bop_toolkit ``pose_error.py``, ``visibility.py``, ``bop_toolkit/scripts/eval_calc_scores.py``),
written for geo6d's conventions: **metres** everywhere, poses ``x = R p + t`` batched as
``R`` (B, 3, 3), ``t`` (B, 3), symmetries as (S, 4, 4) transforms ``[[S_R, S_t], [0, 1]]``
in metres (what :attr:`geo6d.readers.BopDataset.model` gives, identity first).

* **MSSD** ``= min_S max_x ‖(R̂ x + t̂) − (R̄ (S_R x + S_t) + t̄)‖`` (metres): the symmetry
  is applied to the model in the *ground-truth* pose, ``R̄_S = R̄ S_R``,
  ``t̄_S = R̄ S_t + t̄``, as in bop_toolkit's ``mssd``.
* **MSPD** ``= min_S max_x ‖π(K, R̂ x + t̂) − π(K, R̄_S x + t̄_S)‖`` (pixels), with
  ``π(K, X) = (K X)_{1,2} / (K X)_3``.
* **VSD** on rendered depth maps (see :func:`vsd`): the BOP19 visibility masks and the
  step cost, one error per misalignment tolerance τ.
* :func:`bop_recall` — the fraction of targets whose error is strictly below a threshold,
  averaged over the thresholds (and over τ for VSD); **AR** (:func:`average_recall`) is
  the mean of the three recalls.  BOP19's threshold sets: :func:`mssd_thresholds`
  (0.05 … 0.5 × diameter), :func:`mspd_thresholds` (5 … 50 px × width / 640),
  :data:`VSD_TAUS` × :data:`VSD_THRESHOLDS` (0.05 … 0.5 each), δ = :data:`VSD_DELTA`.

A missing estimate is a failure: give it the error ``+inf``.  Pose-level scoring of a
results file against a dataset (estimate selection, rendering) is
:func:`geo6d.app.scoring.score_results`; this module never imports open3d.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from geo6d import _validate as _v
from geo6d._numba import jit, kernel_array
from geo6d.metrics._checks import error_array, finish, poses

__all__ = [
    "mssd",
    "mspd",
    "vsd",
    "vsd_visibility",
    "depth_to_distance",
    "bop_recall",
    "average_recall",
    "mssd_thresholds",
    "mspd_thresholds",
    "MSSD_FRACTIONS",
    "MSPD_PIXELS",
    "VSD_TAUS",
    "VSD_THRESHOLDS",
    "VSD_DELTA",
]

# The thresholds are formed exactly as bop_toolkit's eval_bop19_pose.py forms them
# (np.arange(0.05, 0.51, 0.05), np.arange(5, 51, 5)): its 0.3 is 0.3, where 0.05 * 6 is
# 0.30000000000000004 and would let a VSD error of exactly 0.3 (a ratio of pixel counts) pass.
#: MSSD correctness thresholds as fractions of the object diameter (BOP19: 0.05 … 0.5).
MSSD_FRACTIONS = np.arange(0.05, 0.51, 0.05)
#: MSPD correctness thresholds in pixels at an image width of 640 (BOP19: 5 … 50).
MSPD_PIXELS = np.arange(5, 51, 5).astype(np.float64)
#: VSD misalignment tolerances τ as fractions of the diameter (BOP19: 0.05 … 0.5).
VSD_TAUS = np.arange(0.05, 0.51, 0.05)
#: VSD correctness thresholds θ on the error in [0, 1] (BOP19: 0.05 … 0.5).
VSD_THRESHOLDS = np.arange(0.05, 0.51, 0.05)
#: VSD visibility tolerance δ in metres (BOP19: 15 mm for every dataset but ITODD's 5 mm).
VSD_DELTA = 0.015

for _a in (MSSD_FRACTIONS, MSPD_PIXELS, VSD_TAUS, VSD_THRESHOLDS):
    _a.setflags(write=False)


# --------------------------------------------------------------------------- kernels


@jit
def _min_max_kernel(Re, te, Rg, tg, SR, St, K, pts, project, out):
    """out[k] = min_s max_i ‖f(R̂_k p_i + t̂_k) − f(R̄_k (S_R,s p_i + S_t,s) + t̄_k)‖ (float64).

    ``f`` is the identity (MSSD) or, with ``project``, the pinhole projection
    ``π(K_k, X) = ((K X)_1, (K X)_2) / X_3`` (MSPD).  The identity symmetry of an exact
    estimate gives exactly 0 (both sides are the same operations on the same numbers).
    A symmetry whose running maximum reaches the best minimum so far is abandoned: it
    cannot win, and the winner's maximum is computed in full, so the result is the exact
    min-max.  When projecting, a point at or behind the camera plane (z ≤ 0) makes the
    estimate's error +inf and rules a symmetric GT pose out.
    """
    B, S, N = Re.shape[0], SR.shape[0], pts.shape[0]
    e = np.empty((N, 3))
    r = np.empty((3, 3))
    c = np.empty(3)
    for k in range(B):
        ok = np.bool_(True)
        for i in range(N):
            for a in range(3):
                e[i, a] = Re[k, a, 0] * pts[i, 0] + Re[k, a, 1] * pts[i, 1] + Re[k, a, 2] * pts[i, 2] + te[k, a]
            if project:
                Z = e[i, 2]
                if not Z > 0.0:
                    ok = False
                    break
                u = (K[k, 0, 0] * e[i, 0] + K[k, 0, 1] * e[i, 1] + K[k, 0, 2] * Z) / Z
                v = (K[k, 1, 0] * e[i, 0] + K[k, 1, 1] * e[i, 1] + K[k, 1, 2] * Z) / Z
                e[i, 0], e[i, 1], e[i, 2] = u, v, 0.0
        if not ok:
            out[k] = np.inf
            continue
        best = np.inf
        for s in range(S):
            # the symmetric GT pose R̄ S_R, R̄ S_t + t̄
            for a in range(3):
                for j in range(3):
                    r[a, j] = Rg[k, a, 0] * SR[s, 0, j] + Rg[k, a, 1] * SR[s, 1, j] + Rg[k, a, 2] * SR[s, 2, j]
                c[a] = Rg[k, a, 0] * St[s, 0] + Rg[k, a, 1] * St[s, 1] + Rg[k, a, 2] * St[s, 2] + tg[k, a]
            worst = 0.0
            for i in range(N):
                x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
                X = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + c[0]
                Y = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + c[1]
                Z = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + c[2]
                if project:
                    if not Z > 0.0:
                        worst = np.inf
                        break
                    u = (K[k, 0, 0] * X + K[k, 0, 1] * Y + K[k, 0, 2] * Z) / Z
                    v = (K[k, 1, 0] * X + K[k, 1, 1] * Y + K[k, 1, 2] * Z) / Z
                    X, Y, Z = u, v, 0.0
                d0, d1, d2 = e[i, 0] - X, e[i, 1] - Y, e[i, 2] - Z
                d = d0 * d0 + d1 * d1 + d2 * d2
                if d > worst:
                    worst = d
                    if worst >= best:
                        break
            if worst < best:
                best = worst
        out[k] = math.sqrt(best)


# --------------------------------------------------------------------------- validation


def _symmetries(symmetries: Any) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3, 3) rotations and (S, 3) translations (float64) of (S, 4, 4) transforms."""
    T = _v.float_array(symmetries, "symmetries", np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] < 1:
        raise ValueError(f"expected 'symmetries' of shape (S, 4, 4) with S >= 1, got shape {T.shape}")
    _v.require_finite(T, "symmetries")
    last = np.abs(T[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    if last > 1e-9:
        raise ValueError(f"expected 'symmetries' with last rows [0, 0, 0, 1], got max deviation {last:.3g}")
    SR, _ = _v.rotations(np.ascontiguousarray(T[:, :3, :3]), "symmetries")
    return SR, np.ascontiguousarray(T[:, :3, 3])


def _intrinsics(K: Any, B: int) -> np.ndarray:
    """(B, 3, 3) float64 camera matrices from (3, 3) or (B, 3, 3) with last row [0, 0, 1]."""
    Km = _v.float_array(K, "K", np.float64)
    if Km.ndim == 2:
        Km = Km[None]
    if Km.ndim != 3 or Km.shape[1:] != (3, 3):
        raise ValueError(f"expected 'K' of shape (3, 3) or (B, 3, 3), got shape {np.shape(K)}")
    _v.require_finite(Km, "K")
    if Km.shape[0] not in (1, B):
        raise ValueError(f"expected 'K' of shape (3, 3) or ({B}, 3, 3) like the poses, got shape {Km.shape}")
    if np.any(Km[:, 2] != np.array([0.0, 0.0, 1.0])) or np.any(Km[:, 0, 0] <= 0) or np.any(Km[:, 1, 1] <= 0):
        raise ValueError("expected 'K' as [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                         f"got {Km[0].tolist()}")
    return kernel_array(np.ascontiguousarray(np.broadcast_to(Km, (B, 3, 3))))  # LINEMOD_K is read-only


# --------------------------------------------------------------------------- MSSD, MSPD


def mssd(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, model_points: Any, symmetries: Any, *,
         rotation_tol: float | None = None):
    """Maximum Symmetry-aware Surface Distance (metres).

    ``MSSD = min_{S ∈ symmetries} max_i ‖(R̂ p_i + t̂) − (R̄ (S_R p_i + S_t) + t̄)‖``

    — the largest distance between corresponding model points, for the symmetric copy of
    the ground truth closest to the estimate.  The symmetry acts on the model in the GT
    pose, as in bop_toolkit (``R̄_S = R̄ S_R``, ``t̄_S = R̄ S_t + t̄``).

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (B, 3, 3) rotations
    t_est, t_gt : (3,) or (B, 3) translations, metres
    model_points : (m, 3) model points in the object frame, metres
    symmetries : (S, 4, 4) symmetry transforms, translations in metres (identity included;
        ``np.eye(4)[None]`` for an object without symmetries)
    rotation_tol : float, optional
        the largest max |RᵀR − I| accepted of ``R_est`` and ``R_gt`` (default: the library's
        rotation tolerance, 1e-6 in float64).  The metric applies the matrices as given, so
        annotations can be scored as stored, as BOP's evaluation does (LM-O's are off SO(3) by
        up to 2e-3): :func:`geo6d.app.scoring.score_results` passes 0.1.

    Returns
    -------
    float or (B,) array, metres, in the float dtype of the poses and points
    """
    return _min_max(R_est, t_est, R_gt, t_gt, model_points, symmetries, None, rotation_tol)


def mspd(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, model_points: Any, symmetries: Any, K: Any, *,
         rotation_tol: float | None = None):
    """Maximum Symmetry-aware Projection Distance (pixels).

    ``MSPD = min_{S ∈ symmetries} max_i ‖π(K, R̂ p_i + t̂) − π(K, R̄ (S_R p_i + S_t) + t̄)‖``

    with ``π(K, X) = ((K X)_1, (K X)_2) / (K X)_3`` (pixel centres at integer coordinates,
    as ``bop_toolkit.misc.project_pts``).  An estimate that puts a model point at or behind
    the camera plane (z ≤ 0) cannot be projected and scores ``+inf`` (a failure); the
    ground truth must be in front of the camera.

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (B, 3, 3) rotations
    t_est, t_gt : (3,) or (B, 3) translations, metres
    model_points : (m, 3) model points in the object frame, metres
    symmetries : (S, 4, 4) symmetry transforms, translations in metres
    K : (3, 3) or (B, 3, 3) camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels
    rotation_tol : float, optional
        the largest max |RᵀR − I| accepted of ``R_est`` and ``R_gt`` (default: the library's
        rotation tolerance, 1e-6 in float64).  The metric applies the matrices as given, so
        annotations can be scored as stored, as BOP's evaluation does (LM-O's are off SO(3) by
        up to 2e-3): :func:`geo6d.app.scoring.score_results` passes 0.1.

    Returns
    -------
    float or (B,) array, pixels, in the float dtype of the poses and points
    """
    if K is None:
        raise ValueError("expected a (3, 3) or (B, 3, 3) camera matrix 'K', got None")
    return _min_max(R_est, t_est, R_gt, t_gt, model_points, symmetries, K, rotation_tol)


def _min_max(R_est, t_est, R_gt, t_gt, model_points, symmetries, K, rotation_tol):
    """Validate, then MSSD (``K`` None) or MSPD through :func:`_min_max_kernel`."""
    Re, te, Rg, tg, batched, dtype = poses(R_est, t_est, R_gt, t_gt, rotation_tol)
    pts = _v.points(model_points, "model_points").astype(np.float64)
    SR, St = _symmetries(symmetries)
    if K is None:
        Km = np.zeros((1, 3, 3))  # unused without projection
    else:
        Km = _intrinsics(K, Re.shape[0])
        z_gt = np.einsum("bj,nj->bn", Rg[:, 2], pts) + tg[:, 2:3]
        if not np.all(z_gt > 0):
            k = int(np.argmin(z_gt.min(axis=1)))
            raise ValueError("expected the ground truth in front of the camera (every posed model point "
                             f"at z > 0), got z = {z_gt[k].min():.4g} m" + (f" (pose {k})" if batched else ""))
    out = np.empty(Re.shape[0], dtype=np.float64)
    _min_max_kernel(Re, te, Rg, tg, SR, St, Km, pts, K is not None, out)
    return finish(out, batched, np.result_type(dtype, _v.infer_dtype(model_points)))


# --------------------------------------------------------------------------- VSD


def _depth_maps(x: Any, name: str) -> tuple[np.ndarray, bool]:
    arr = _v.float_array(x, name)
    if arr.ndim not in (2, 3) or arr.shape[-1] < 1 or arr.shape[-2] < 1:
        raise ValueError(f"expected '{name}' of shape (H, W) or (B, H, W), got shape {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        raise ValueError(f"expected finite depths in '{name}' (0 = no surface), "
                         f"got {int(arr.size - finite.sum())} non-finite entries")
    if (arr < 0).any():
        raise ValueError(f"expected non-negative depths in '{name}' (0 = no surface), got minimum {arr.min()}")
    return (arr if arr.ndim == 3 else arr[None]), arr.ndim == 3


def depth_to_distance(depth: Any, K: Any) -> np.ndarray:
    """Distance from the camera centre of each pixel's surface point (bop_toolkit's distance image).

    ``dist(u, v) = depth(u, v) · ‖((u − c_x − s (v − c_y) / f_y) / f_x, (v − c_y) / f_y, 1)‖``,
    the length of the back-projected point ``K⁻¹ (u, v, 1)ᵀ · depth``; pixel ``(u, v)``
    is column u, row v (centres at integer coordinates).  0 stays 0.

    Parameters
    ----------
    depth : (H, W) or (B, H, W) depth maps, metres, 0 = no measurement
    K : (3, 3) camera matrix of the maps

    Returns
    -------
    array of the shape and float dtype of ``depth``
    """
    d, batched = _depth_maps(depth, "depth")
    Km = _intrinsics(K, 1)[0]
    H, W = d.shape[1:]
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    y = (v - Km[1, 2]) / Km[1, 1]
    x = (u - Km[0, 2] - Km[0, 1] * y) / Km[0, 0]
    scale = np.sqrt(x * x + y * y + 1.0).astype(d.dtype)
    out = d * scale
    return out if batched else out[0]


def vsd_visibility(dist_est: Any, dist_gt: Any, dist_test: Any, delta: float = VSD_DELTA):
    """The BOP19 visibility masks of the object in the estimated and the GT pose.

    With ``D̂``, ``D̄`` the rendered model (0 = no surface) and ``D_I`` the test image
    (0 = no measurement), all distances in metres (bop_toolkit's ``visib_mode="bop19"``,
    which counts pixels *without* a measurement as visible, for shiny objects)::

        V̄ = (D̄ > 0) ∧ (D̄ − D_I ≤ δ ∨ D_I = 0)
        V̂ = [(D̂ > 0) ∧ (D̂ − D_I ≤ δ ∨ D_I = 0)] ∨ [V̄ ∧ (D̂ > 0)]

    (the second term of V̂: the estimate is not blamed for being occluded where the GT
    surface is visible; Hodaň et al., ECCVW 2016, Eq. 14).

    Parameters
    ----------
    dist_est, dist_gt, dist_test : (H, W) or (B, H, W), metres (one shape, or a shared
        (H, W) ``dist_test``)
    delta : float, metres, the tolerance δ

    Returns
    -------
    (visib_est, visib_gt) : bool arrays of the broadcast shape
    """
    de, be = _depth_maps(dist_est, "dist_est")
    dg, bg = _depth_maps(dist_gt, "dist_gt")
    dt, bt = _depth_maps(dist_test, "dist_test")
    de, dg, dt, _ = _broadcast_maps((de, be, "dist_est"), (dg, bg, "dist_gt"), (dt, bt, "dist_test"))
    delta = _v.positive_scalar(delta, "delta")
    ve, vg = _visibility(de, dg, dt, delta)
    if not (be or bg or bt):
        return ve[0], vg[0]
    return ve, vg


def _broadcast_maps(*maps):
    """Common (B, H, W) of validated maps; returns the arrays and whether any was batched."""
    shapes = {name: a.shape for a, _, name in maps}
    hw = {s[1:] for s in shapes.values()}
    if len(hw) > 1:
        desc = ", ".join(f"{n}: {s[1:]}" for n, s in shapes.items())
        raise ValueError(f"expected depth maps of one size (H, W), got {desc}")
    sizes = {a.shape[0] for a, batched, _ in maps if batched}
    if len(sizes) > 1:
        desc = ", ".join(f"{n}: {a.shape[0]}" for a, b, n in maps if b)
        raise ValueError(f"expected the same batch size B for all batched depth maps, got {desc}")
    B = sizes.pop() if sizes else 1
    out = [np.broadcast_to(a, (B,) + a.shape[1:]) for a, _, _ in maps]
    return (*out, any(b for _, b, _ in maps))


def _visibility(de: np.ndarray, dg: np.ndarray, dt: np.ndarray, delta: float):
    dtype = np.result_type(de.dtype, dg.dtype, dt.dtype)
    dl = dtype.type(delta)
    no_meas = dt == 0
    vg = (dg > 0) & ((dg.astype(dtype) - dt.astype(dtype) <= dl) | no_meas)
    ve = (de > 0) & ((de.astype(dtype) - dt.astype(dtype) <= dl) | no_meas)
    ve = ve | (vg & (de > 0))
    return ve, vg


def vsd(depth_est: Any, depth_gt: Any, depth_test: Any, diameter: Any, *, K: Any = None,
        delta: float = VSD_DELTA, taus: Any = VSD_TAUS, normalized_by_diameter: bool = True):
    """Visible Surface Discrepancy, one error per misalignment tolerance τ (in [0, 1]).

    The model is rendered alone in the estimated and the GT pose (``depth_est``,
    ``depth_gt``; 0 = no surface) and compared with the test depth image ``depth_test``
    (0 = no measurement).  With ``K`` the three maps are first turned into distance
    images (:func:`depth_to_distance`), as bop_toolkit does; without it they are compared
    as given (pass distance images).  With the visibility masks ``V̂, V̄`` of
    :func:`vsd_visibility` (tolerance δ) and ``d(p) = |D̂(p) − D̄(p)| / diameter``
    (``/ diameter`` only if ``normalized_by_diameter``)::

        e_VSD(τ) = ( #{p ∈ V̂ ∩ V̄ : d(p) ≥ τ} + #(V̂ ∪ V̄ ∖ V̂ ∩ V̄) ) / #(V̂ ∪ V̄)

    (the "step" pixel cost of BOP 2017 onwards), and 1 when ``V̂ ∪ V̄`` is empty.

    Parameters
    ----------
    depth_est, depth_gt : (H, W) or (B, H, W) rendered depth, metres
    depth_test : (H, W) or (B, H, W) the test image's depth, metres
    diameter : float or (B,) object diameter, metres
    K : (3, 3) camera matrix of the maps, optional (see above)
    delta : float, metres (BOP19: 0.015)
    taus : (T,) tolerances — fractions of the diameter when ``normalized_by_diameter``
        (BOP19: 0.05 … 0.5), else metres
    normalized_by_diameter : bool

    Returns
    -------
    (T,) array, or (B, T) when any map is batched, in the float dtype of the maps
    """
    de, be = _depth_maps(depth_est, "depth_est")
    dg, bg = _depth_maps(depth_gt, "depth_gt")
    dt, bt = _depth_maps(depth_test, "depth_test")
    de, dg, dt, batched = _broadcast_maps((de, be, "depth_est"), (dg, bg, "depth_gt"), (dt, bt, "depth_test"))
    dtype = np.result_type(de.dtype, dg.dtype, dt.dtype)
    B = de.shape[0]
    delta = _v.positive_scalar(delta, "delta")
    if not isinstance(normalized_by_diameter, (bool, np.bool_)):
        raise TypeError(f"expected a bool for 'normalized_by_diameter', got {type(normalized_by_diameter).__name__}")
    tau = _v.float_array(taus, "taus", np.float64)
    if tau.ndim != 1 or tau.size < 1:
        raise ValueError(f"expected 'taus' of shape (T,) with T >= 1, got shape {tau.shape}")
    if not (np.isfinite(tau).all() and (tau > 0).all()):
        raise ValueError(f"expected finite positive 'taus', got {tau.tolist()}")
    dia = _v.float_array(diameter, "diameter", np.float64)
    if dia.ndim == 0:
        dia = np.full(B, float(dia))
    if dia.shape != (B,):
        raise ValueError(f"expected 'diameter' scalar or of shape ({B},), got shape {dia.shape}")
    if not (np.isfinite(dia).all() and (dia > 0).all()):
        raise ValueError(f"expected finite positive 'diameter' (metres), got {dia.tolist()}")
    if K is not None:
        Km = _intrinsics(K, 1)[0]
        de, dg, dt = (depth_to_distance(m, Km).astype(dtype, copy=False) for m in (de, dg, dt))
    ve, vg = _visibility(de, dg, dt, delta)
    inter = ve & vg
    n_union = (ve | vg).sum(axis=(1, 2))
    n_comp = n_union - inter.sum(axis=(1, 2))
    out = np.ones((B, tau.size), dtype=np.float64)
    for k in range(B):
        if n_union[k] == 0:
            continue
        d = np.abs(dg[k][inter[k]].astype(dtype) - de[k][inter[k]].astype(dtype))
        if normalized_by_diameter:
            d = d / dtype.type(dia[k])
        # #{d ≥ τ} for every τ at once: sort the distances, count those left of τ
        below = np.searchsorted(np.sort(d), tau.astype(dtype), side="left")
        out[k] = (d.size - below + n_comp[k]) / float(n_union[k])
    out = out.astype(dtype)
    return out if batched else out[0]


# --------------------------------------------------------------------------- recalls


def mssd_thresholds(diameter: float, fractions: Any = MSSD_FRACTIONS) -> np.ndarray:
    """BOP19 MSSD thresholds in metres: ``θ = fractions × diameter`` (0.05 … 0.5 × d)."""
    d = _v.positive_scalar(diameter, "diameter")
    f = _thresholds(fractions, "fractions")
    return f * d


def mspd_thresholds(image_width: int, pixels: Any = MSPD_PIXELS) -> np.ndarray:
    """BOP19 MSPD thresholds in pixels: ``θ = pixels × image_width / 640`` (5 … 50 px at 640).

    bop_toolkit scales the error by ``640 / width`` instead; the comparison is the same.
    """
    w = _v.positive_int(image_width, "image_width")
    return _thresholds(pixels, "pixels") * (w / 640.0)


def _thresholds(th: Any, name: str) -> np.ndarray:
    t = _v.float_array(th, name, np.float64)
    if t.ndim != 1 or t.size < 1:
        raise ValueError(f"expected '{name}' of shape (T,) with T >= 1, got shape {t.shape}")
    if not (np.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"expected finite positive '{name}', got {t.tolist()}")
    return t


def bop_recall(errors: Any, thresholds: Any) -> float:
    """BOP recall: the fraction of targets with error strictly below θ, averaged over θ.

    ``recall = mean_{θ} mean_{k} mean_{n} [e_{n,k} < θ_n]``

    * ``errors`` (N,) — one error per target, ``+inf`` for a missing estimate (a failure);
      or (N, T_τ) for VSD, one column per τ, averaged as well (the BOP19 VSD recall is the
      mean over τ × θ);
    * ``thresholds`` (T,) shared by all targets, or (N, T) per target (e.g.
      :func:`mssd_thresholds` of each target's object, :func:`mspd_thresholds` of its image).

    This is the BOP recall when each target's error is that of its matched estimate
    (one instance per object and image; :func:`geo6d.app.scoring.score_results` does the
    greedy matching of several instances).  No target scores 0.0, as bop_toolkit's
    ``calc_recall``.

    Returns
    -------
    float in [0, 1]
    """
    e = _v.float_array(errors, "errors", np.float64)
    if e.ndim not in (1, 2):
        raise ValueError(f"expected 'errors' of shape (N,) or (N, T_tau), got shape {e.shape}")
    flat = error_array(e.reshape(-1), "errors")  # non-negative, no NaN, +inf allowed
    e = flat.reshape(e.shape if e.ndim == 2 else (e.shape[0], 1))
    th = _v.float_array(thresholds, "thresholds", np.float64)
    if th.ndim == 1:
        th = np.broadcast_to(th, (e.shape[0], th.shape[0]))
    if th.ndim != 2 or th.shape[0] != e.shape[0] or th.shape[1] < 1:
        raise ValueError(f"expected 'thresholds' of shape (T,) or ({e.shape[0]}, T) with T >= 1, "
                         f"got shape {np.shape(thresholds)}")
    if not (np.isfinite(th).all() and (th > 0).all()):
        raise ValueError("expected finite positive 'thresholds', got "
                         f"{th[~(np.isfinite(th) & (th > 0))][:3].tolist()}")
    if e.shape[0] == 0:
        return 0.0
    hits = e[:, :, None] < th[:, None, :]  # (N, T_tau, T)
    return float(hits.mean())


def average_recall(recall_vsd: float, recall_mssd: float, recall_mspd: float) -> float:
    """BOP19 AR = (AR_VSD + AR_MSSD + AR_MSPD) / 3, each recall in [0, 1]."""
    vals = []
    for name, r in (("recall_vsd", recall_vsd), ("recall_mssd", recall_mssd), ("recall_mspd", recall_mspd)):
        try:
            x = float(r)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"expected a real number for '{name}', got {type(r).__name__}") from exc
        if not 0.0 <= x <= 1.0:
            raise ValueError(f"expected '{name}' in [0, 1], got {x}")
        vals.append(x)
    return float(sum(vals) / 3.0)
