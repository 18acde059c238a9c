"""The checks' own formulas, written independently of geo6d (one definition each).

* :func:`dabc_from_object_points` -- ΔABC rebuilt from object points:
  ``ΔABC_i = a_i/d_i − a_0/d_0`` with ``a_0 = mean_i a_i``, which is exactly
  ``Rᵀ(t0 − t)`` for the "mean" reference point ``t0 = mean_i x_i`` (because
  ``x_i = R a_i + t`` is affine) -- so no pose enters it.

The tolerances' error models are in :mod:`verification.bounds`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["dabc_from_object_points"]


def dabc_from_object_points(points: np.ndarray, obj: np.ndarray, t0: np.ndarray) -> np.ndarray:
    """ΔABC_i = a_i/d_i − a_0/d_0 with a_0 = mean a_i (valid for the "mean" t0).

    Parameters
    ----------
    points : (N, 3) observed points, camera frame (metres); ``d_i = points[:, 2]``
    obj : (N, 3) their object-frame points ``a_i`` (metres)
    t0 : (3,) the reference point, the mean of ``points``; ``d_0 = t0[2]``

    Returns
    -------
    (N, 3) ΔABC (dimensionless)
    """
    return obj / points[:, 2:3] - obj.mean(axis=0) / t0[2]
