"""Argument checks that several metric modules share (errors, scores, reporting, bop19).

* :func:`poses` — validated (R_est, t_est, R_gt, t_gt), batched or not;
* :func:`finish` — a batch of values in the result dtype, or one float;
* :func:`error_array` — a 1-D array of pose errors (non-negative, +inf for a failure).

Private to :mod:`geo6d.metrics`; the public metrics validate through these.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from geo6d import _validate as _v

__all__ = ["poses", "finish", "error_array"]


def poses(R_est: Any, t_est: Any, R_gt: Any, t_gt: Any, rotation_tol: float | None = None):
    """Validated float64 (B,3,3),(B,3),(B,3,3),(B,3); batched flag; result dtype.
    ``rotation_tol``: the largest max |RᵀR − I| accepted (None: the library's, per dtype)."""
    if rotation_tol is not None:
        rotation_tol = _v.positive_scalar(rotation_tol, "rotation_tol")
    dtypes = [_v.infer_dtype(x) for x in (R_est, t_est, R_gt, t_gt)]
    Re, be = _v.rotations(R_est, "R_est", tol=rotation_tol)
    te, bte = _v.vectors3(t_est, "t_est")
    Rg, bg = _v.rotations(R_gt, "R_gt", tol=rotation_tol)
    tg, btg = _v.vectors3(t_gt, "t_gt")
    arrays = [Re, te, Rg, tg]
    flags = [be, bte, bg, btg]
    names = ["R_est", "t_est", "R_gt", "t_gt"]
    sizes = {names[i]: arrays[i].shape[0] for i in range(4) if flags[i]}
    if len(set(sizes.values())) > 1:
        desc = ", ".join(f"{k}: {v}" for k, v in sizes.items())
        raise ValueError(f"expected the same batch size B for all batched poses, got {desc}")
    B = next(iter(sizes.values())) if sizes else 1
    out = [np.ascontiguousarray(np.broadcast_to(a.astype(np.float64), (B,) + a.shape[1:]))
           for a in arrays]
    return (*out, bool(sizes), np.result_type(*dtypes))


def finish(values: np.ndarray, batched: bool, dtype: np.dtype):
    """A batch of values in the result dtype, or a Python float for unbatched poses."""
    if batched:
        return values.astype(dtype)
    return float(values[0])


def error_array(errors: Any, name: str = "errors") -> np.ndarray:
    """1-D float64 errors: non-negative, +inf allowed (a failure), NaN rejected."""
    e = _v.float_array(errors, name, np.float64)
    if e.ndim != 1:
        raise ValueError(f"expected '{name}' of shape (N,), got shape {e.shape}")
    if np.isnan(e).any():
        raise ValueError(f"expected no NaN in '{name}', got {int(np.isnan(e).sum())} "
                         "(mark failed or missing poses with +inf)")
    if (e < 0).any():
        raise ValueError(f"expected non-negative '{name}', got minimum {e.min()}")
    return e
