"""Object symmetries from BOP ``models_info.json`` as a discrete set of rigid transforms.

A symmetry ``S = (S_R, S_t)`` maps the model onto itself:
``{S_R a + S_t : a ∈ model} ≈ model``.  A ground-truth pose ``(R, t)`` is then
indistinguishable from every ``(R S_R, R S_t + t)``, which is what ADD-S and a
symmetry-aware loss (minimum over the set) need.

BOP stores two kinds (see ``bop_datasets_format.md`` in the BOP toolkit's docs):

* ``symmetries_discrete``: a list of row-major 4×4 matrices, translation in mm;
* ``symmetries_continuous``: a list of ``{"axis": [3], "offset": [3] (mm)}``,
  a rotation by any angle about the line through ``offset`` along ``axis``.

The discretisation follows the rule of ``bop_toolkit_lib.misc.get_symmetry_transformations``:
a continuous symmetry becomes ``n = ceil(π / max_sym_disc_step)`` rotations by
``θ_i = 2π i / n`` (i = 0 … n−1), so that a vertex at the largest possible
distance from the axis (half the diameter) moves by at most
``max_sym_disc_step × diameter`` between consecutive rotations
(``(2π/n)·(diameter/2) ≤ step·diameter``).  Each rotation about the axis
through ``o`` is ``R_i = Rodrigues(axis, θ_i)``, ``t_i = o − R_i o``.  Every
discrete symmetry (the identity first) is combined with every discretised
continuous one as ``C ∘ D``: ``R = R_C R_D``, ``t = R_C t_D + t_C``.

Unlike bop_toolkit, the result is in **metres** (translations × 1e-3 by
default) and the discrete rotations, stored with 6 digits in the files
(|RᵀR − I| up to ~1e-5 for LM-O's eggbox), are re-orthonormalised.
"""
from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from .images import DataFileError

__all__ = ["symmetry_transforms", "is_symmetric", "symmetric_poses", "continuous_steps"]

_MAX_DISCRETE_DEVIATION = 1e-3  # |RᵀR − I| beyond this is not rounding but a wrong matrix


def continuous_steps(max_sym_disc_step: float) -> int:
    """Number of rotations a continuous symmetry is discretised into: ``ceil(π / step)``."""
    step = float(max_sym_disc_step)
    if not (math.isfinite(step) and 0 < step <= 1):
        raise ValueError(f"expected 'max_sym_disc_step' in (0, 1], got {max_sym_disc_step!r}")
    return int(math.ceil(math.pi / step))


def is_symmetric(model_info: dict) -> bool:
    """True when ``model_info`` declares any discrete or continuous symmetry (BOP's definition)."""
    return bool(model_info.get("symmetries_discrete")) or bool(model_info.get("symmetries_continuous"))


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    # R = I + sin θ [k]× + (1 − cos θ) [k]×², k the unit axis.
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def symmetry_transforms(
    model_info: dict,
    max_sym_disc_step: float = 0.01,
    *,
    translation_scale: float = 1e-3,
    path: str | os.PathLike = "models_info.json",
    obj_id: Any = None,
) -> np.ndarray:
    """All symmetry transforms of one object as (S, 4, 4) homogeneous matrices, identity first.

    Parameters
    ----------
    model_info : dict
        One object's entry of ``models_info.json`` (translations in file units).
    max_sym_disc_step : float
        Largest step, as a fraction of the diameter, that the vertex furthest
        from a continuous axis travels between consecutive discretised
        rotations (bop_toolkit's parameter; its evaluation uses 0.01).
    translation_scale : float
        Metres per file unit of the translations and offsets (1e-3: BOP mm).
    path, obj_id
        Only used in error messages.

    Returns
    -------
    (S, 4, 4) float64 ndarray
        ``T[k] = [[S_R, S_t], [0, 0, 0, 1]]`` with ``S_t`` in metres;
        ``S = (1 + n_discrete) × max(1, n_continuous × ceil(π / step))``.
        ``T[0]`` is the identity.  An object without symmetries gives (1, 4, 4).
    """
    from geo6d import orthonormalize

    where = f"'{obj_id}' → " if obj_id is not None else ""
    discrete = [(np.eye(3), np.zeros(3))]
    for i, sym in enumerate(model_info.get("symmetries_discrete") or []):
        key = f"{where}symmetries_discrete[{i}]"
        try:
            T = np.asarray(sym, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataFileError(path, f"expected 16 numbers, got {sym!r:.60}", key=key) from exc
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise DataFileError(path, f"expected 16 finite numbers (row-major 4×4), got {T.size} values", key=key)
        T = T.reshape(4, 4)
        if np.max(np.abs(T[3] - [0, 0, 0, 1])) > 1e-6:
            raise DataFileError(path, f"expected a last row [0, 0, 0, 1], got {T[3].tolist()}", key=key)
        dev = float(np.max(np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3))))
        if dev > _MAX_DISCRETE_DEVIATION or np.linalg.det(T[:3, :3]) < 0:
            raise DataFileError(
                path, f"expected a proper rotation block, got max |RᵀR − I| = {dev:.3g}, "
                f"det {np.linalg.det(T[:3, :3]):.3f}", key=key)
        discrete.append((orthonormalize(T[:3, :3]), T[:3, 3] * translation_scale))

    continuous = []
    conts = model_info.get("symmetries_continuous") or []
    n_steps = continuous_steps(max_sym_disc_step) if conts else 0
    for i, sym in enumerate(conts):
        key = f"{where}symmetries_continuous[{i}]"
        if not isinstance(sym, dict) or "axis" not in sym or "offset" not in sym:
            raise DataFileError(path, f"expected a dict with 'axis' and 'offset', got {sym!r:.60}", key=key)
        try:
            axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
            offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3) * translation_scale
        except (TypeError, ValueError) as exc:
            raise DataFileError(path, f"expected 3 numbers for 'axis' and 'offset', got {sym!r:.60}", key=key) from exc
        if not (np.all(np.isfinite(axis)) and np.all(np.isfinite(offset)) and np.linalg.norm(axis) > 0):
            raise DataFileError(path, f"expected a finite non-zero axis, got {axis.tolist()}", key=key)
        for j in range(n_steps):
            R = _rodrigues(axis, 2.0 * math.pi * j / n_steps)
            continuous.append((R, offset - R @ offset))

    out = []
    for Rd, td in discrete:
        for Rc, tc in continuous or [(np.eye(3), np.zeros(3))]:
            T = np.eye(4)
            T[:3, :3] = Rc @ Rd
            T[:3, 3] = Rc @ td + tc
            out.append(T)
    return np.stack(out)


def symmetric_poses(R: Any, t: Any, symmetries: Any) -> tuple[np.ndarray, np.ndarray]:
    """The poses equivalent to ``(R, t)`` under an object's symmetries.

    ``x = R (S_R a + S_t) + t`` gives ``R_k = R S_R,k`` and ``t_k = R S_t,k + t``.

    Parameters
    ----------
    R : (3, 3) rotation, t : (3,) metres
    symmetries : (S, 4, 4) from :func:`symmetry_transforms`

    Returns
    -------
    Rs : (S, 3, 3), ts : (S, 3) in the float dtype of ``R``.
    """
    from geo6d import _validate as V

    dtype = V.infer_dtype(R)
    R = V.rotation(R, "R", dtype)
    t = V.vector3(t, "t", dtype)
    T = V.float_array(symmetries, "symmetries", dtype)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] < 1:
        raise ValueError(f"expected 'symmetries' of shape (S, 4, 4), got shape {T.shape}")
    V.require_finite(T, "symmetries")
    Rs = np.einsum("ij,sjk->sik", R, T[:, :3, :3])
    ts = np.einsum("ij,sj->si", R, T[:, :3, 3]) + t
    return Rs, ts
