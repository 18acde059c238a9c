"""Pose errors: ADD, ADD-S, ADD(S), rotation / translation errors and the Eq. 7 decomposition.

See the package docstring of :mod:`geo6d.metrics` for the definitions and conventions;
the pose checks the metric modules share (``poses``, ``finish``) are in the private
``geo6d.metrics._checks``.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from geo6d import _validate as _v
from geo6d.metrics import _kernels as _k
from geo6d.metrics._checks import finish, poses
from geo6d.metrics._index import ModelIndex, model_index

__all__ = ["add", "adds", "add_s", "DIRECTIONS", "rotation_error_deg", "translation_error",
           "AddLossParts", "add_loss_decomposition"]

#: The two ADD-S nearest-neighbour directions (see :func:`adds`).
DIRECTIONS = ("gt_to_pred", "pred_to_gt")


# --------------------------------------------------------------------------- pose validation


def _model(model_points: Any, index: ModelIndex | None) -> ModelIndex:
    if index is not None:
        if not isinstance(index, ModelIndex):
            raise TypeError(f"expected a ModelIndex for 'index', got {type(index).__name__}")
        if isinstance(model_points, ModelIndex) and model_points is not index:
            raise ValueError("expected 'index' to be the ModelIndex passed as 'model_points', "
                             "got two different indexes")
        if model_points is not None and not isinstance(model_points, ModelIndex):
            pts = _v.points(model_points, "model_points")
            if pts.shape != index.points.shape or not np.array_equal(pts, index.points):
                raise ValueError(
                    "expected 'index' to be built from 'model_points', got an index of "
                    f"{len(index)} points that differs from the {pts.shape[0]} model points given"
                )
        return index
    if model_points is None:
        raise ValueError("expected 'model_points' (an (m, 3) array or a ModelIndex), got None")
    return model_index(model_points)


# --------------------------------------------------------------------------- ADD, ADD-S, ADD(S)


def add(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, model_points: Any):
    """ADD: mean distance between corresponding posed model points (metres).

    ``ADD = mean_i ||(R̂ p_i + t̂) − (R̄ p_i + t̄)|| = mean_i ||(R̂ − R̄) p_i + (t̂ − t̄)||``
    (the second form, used here, avoids cancelling the large camera offsets).

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (B, 3, 3) rotations
    t_est, t_gt : (3,) or (B, 3) translations, metres
    model_points : (m, 3) points in the object frame, metres (or a ModelIndex)

    Returns
    -------
    float or (B,) array
    """
    Re, te, Rg, tg, batched, dtype = poses(R_est, t_est, R_gt, t_gt)
    if isinstance(model_points, ModelIndex):
        pts, pdt = model_points.points, model_points.dtype
    else:
        pts = _v.points(model_points, "model_points")
        pdt = pts.dtype
    out = np.empty(Re.shape[0], dtype=np.float64)
    _k._add_kernel(Re - Rg, te - tg, pts.astype(np.float64), out)
    return finish(out, batched, np.result_type(dtype, pdt))


def adds(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, model_points: Any,
         direction: str = "gt_to_pred", *, index: ModelIndex | None = None):
    """ADD-S: mean nearest-neighbour distance between the two posed models (metres).

    ``"gt_to_pred"`` (default; PoseCNN paper, YCB-Video toolbox, bop_toolkit
    ``adi``, PVN3D/FFB6D):
    ``ADD-S = mean_i min_j ||(R̄ p_i + t̄) − (R̂ p_j + t̂)||``.

    ``"pred_to_gt"`` (Geo6D paper's printed formula; DenseFusion LineMOD,
    ES6D and Geo6D evaluators):
    ``ADD-S = mean_i min_j ||(R̂ p_i + t̂) − (R̄ p_j + t̄)||``.

    The two are **not** equal in general (a nearest-neighbour mean is not
    symmetric: e.g. a dense cluster matched to a lone point); say which one a
    number uses.  Both satisfy ADD-S ≤ ADD.

    The searched copy is never rebuilt per pose: for "gt_to_pred" the
    ground-truth points are mapped into the estimate's object frame,
    ``q_i = R̂ᵀ(R̄ p_i + t̄ − t̂)``, and searched in the model's index
    (rotations preserve distances; R is validated to be a rotation).

    Parameters
    ----------
    R_est, R_gt : (3, 3) or (B, 3, 3) rotations
    t_est, t_gt : (3,) or (B, 3) translations, metres
    model_points : (m, 3) points in the object frame, metres, or a ModelIndex
    direction : {"gt_to_pred", "pred_to_gt"}
    index : ModelIndex, optional
        A prebuilt index of ``model_points`` (default: :func:`model_index`,
        which caches one per model).

    Returns
    -------
    float or (B,) array
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"expected 'direction' in {DIRECTIONS}, got {direction!r}")
    Re, te, Rg, tg, batched, dtype = poses(R_est, t_est, R_gt, t_gt)
    idx = _model(model_points, index)
    if direction == "gt_to_pred":  # queries: GT points in the estimate's frame
        Rs, ts, Rq, tq = Re, te, Rg, tg
    else:                          # queries: estimated points in the GT frame
        Rs, ts, Rq, tq = Rg, tg, Re, te
    A = np.ascontiguousarray(np.einsum("bji,bjk->bik", Rs, Rq))
    b = np.ascontiguousarray(np.einsum("bji,bj->bi", Rs, tq - ts))
    return finish(idx._mean_nn(A, b), batched, np.result_type(dtype, idx.dtype))


def add_s(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, model_points: Any, symmetric: bool,
          direction: str = "gt_to_pred", *, index: ModelIndex | None = None):
    """ADD(S): :func:`adds` if ``symmetric`` else :func:`add`.

    ``symmetric`` is a bool for the object; look it up in the table of the
    benchmark being reproduced, e.g. ``obj_id in YCBV_POSECNN_SYMMETRIC``.
    """
    if not isinstance(symmetric, (bool, np.bool_)):
        raise TypeError(f"expected a bool for 'symmetric', got {type(symmetric).__name__}")
    if symmetric:
        return adds(R_est, t_est, R_gt, t_gt, model_points, direction, index=index)
    if direction not in DIRECTIONS:
        raise ValueError(f"expected 'direction' in {DIRECTIONS}, got {direction!r}")
    return add(R_est, t_est, R_gt, t_gt, model_points if index is None else index)


# --------------------------------------------------------------------------- R/t errors, Eq. 7


def _pair(est: Any, gt: Any, name_est: str, name_gt: str, validate):
    """Validate an (estimate, ground truth) pair of poses' parts; batch sizes must agree
    when both are batched.  Returns ((est, gt) as (B, …) arrays, batched, result dtype)."""
    dtype = np.result_type(_v.infer_dtype(est), _v.infer_dtype(gt))
    a, ba = validate(est, name_est)
    b, bb = validate(gt, name_gt)
    if ba and bb and a.shape[0] != b.shape[0]:
        raise ValueError(f"expected the same batch size for '{name_est}' and '{name_gt}', "
                         f"got {a.shape[0]} and {b.shape[0]}")
    return (a, b), ba or bb, dtype


def rotation_error_deg(R_est: Any, R_gt: Any):
    """Geodesic rotation error in degrees: the angle of R̂ᵀR̄.

    ``θ = atan2(‖vee(M − Mᵀ)‖ / 2, (tr M − 1) / 2)`` with ``M = R̂ᵀ R̄`` —
    equal to ``arccos((tr M − 1)/2)`` but accurate near 0° and 180°.

    Returns float or (B,) array in [0, 180].
    """
    (Re, Rg), batched, dtype = _pair(R_est, R_gt, "R_est", "R_gt", _v.rotations)
    B = max(Re.shape[0], Rg.shape[0])
    Re = np.ascontiguousarray(np.broadcast_to(Re.astype(np.float64), (B, 3, 3)))
    Rg = np.ascontiguousarray(np.broadcast_to(Rg.astype(np.float64), (B, 3, 3)))
    out = np.empty(B, dtype=np.float64)
    _k._rotation_angle_kernel(Re, Rg, out)
    return finish(np.degrees(out), batched, dtype)


def translation_error(t_est: Any, t_gt: Any):
    """Translation error ``‖t̂ − t̄‖`` (units of the inputs: metres). float or (B,)."""
    (te, tg), batched, dtype = _pair(t_est, t_gt, "t_est", "t_gt", _v.vectors3)
    d = te.astype(np.float64) - tg.astype(np.float64)
    return finish(np.sqrt(np.einsum("bi,bi->b", d, d)), batched, dtype)


class AddLossParts(NamedTuple):
    """The squared-ADD loss and its Eq. 7 parts (floats, or (B,) arrays), metres².

    ``total = rotation + translation + cross`` up to rounding.
    """

    rotation: Any
    translation: Any
    cross: Any
    total: Any


def add_loss_decomposition(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, points: Any) -> AddLossParts:
    """Decompose the squared-ADD loss as in the paper's Eq. 7.

    With ``ΔR = R̂ − R̄`` and ``Δt = t̂ − t̄``::

        L = mean_i ‖(R̂ p_i + t̂) − (R̄ p_i + t̄)‖²
          = mean_i ‖ΔR p_i‖²          (rotation)
          + ‖Δt‖²                      (translation)
          + 2 Δtᵀ ΔR mean_i p_i        (cross)

    The cross term vanishes when the points are centred on the origin of the
    object frame.  ``total`` is L computed directly from the point
    differences; the three parts add up to it (up to rounding).

    Returns
    -------
    AddLossParts(rotation, translation, cross, total)
    """
    Re, te, Rg, tg, batched, dtype = poses(R_est, t_est, R_gt, t_gt)
    pts = _v.points(points, "points")
    B = Re.shape[0]
    parts = [np.empty(B, dtype=np.float64) for _ in range(4)]
    _k._add_decomposition_kernel(Re - Rg, te - tg, pts.astype(np.float64), *parts)
    dt = np.result_type(dtype, pts.dtype)
    return AddLossParts(*(finish(p, batched, dt) for p in parts))
