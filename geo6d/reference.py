"""Reference-point strategies ``t0 = (x0, y0, d0)`` (docs/design.md §4, the paper's Table 6).

| strategy                   | x0, y0                               | d0                     |
|----------------------------|--------------------------------------|------------------------|
| ``mean`` (default)         | mean of the visible points           | mean visible depth     |
| ``roi_center_mean_depth``  | back-projection of the ROI centre     | mean visible depth     |
| ``roi_center_nearest_depth``| back-projection of the ROI centre    | smallest visible depth |
| ``median``                 | per-axis median of the visible points | per-axis median        |
| ``trimmed_mean``           | per-axis mean after cutting ``trim`` of each tail | same        |

The ROI ``(u0, v0, u1, v1)`` is a pixel box with both ends inclusive (docs/design.md
§4): with pixel centres at integer coordinates (:func:`geo6d.backproject`), the
box of a mask is ``(min u, min v, max u, max v)`` and its centre
``(uc, vc) = ((u0 + u1)/2, (v0 + v1)/2)`` is the centre of the mask's pixels.
(An end-exclusive box ``(min u, min v, max u + 1, max v + 1)`` would put it half
a pixel right of and below that.)  The centre back-projects at depth ``d0`` to
``x0 = (uc − cx) d0 / fx``, ``y0 = (vc − cy) d0 / fy``.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from . import _validate as V
from ._kernels import _block_sums
from ._numba import jit
from .camera import as_intrinsics

__all__ = ["STRATEGIES", "STRATEGY_SPECS", "StrategySpec", "check_strategy", "reference_point", "MIN_POINTS"]

class StrategySpec(NamedTuple):
    """What a reference-point strategy needs and how it sets ``d0``: the one registry that the
    numpy core (:func:`reference_point`), the torch twin (:func:`geo6d.nn.functional.reference_point`),
    :func:`geo6d.sample` and the CLI choices all read."""

    needs_roi: bool  #: (x0, y0) from the ROI centre, so ``roi`` and ``K`` are required
    depth: str  #: ROI strategies: "mean" or "nearest" visible depth; else "" (per coordinate)


#: name → :class:`StrategySpec`; a new strategy is one entry here plus its two functions
#: (``_NUMPY`` below, ``geo6d.nn.functional._TORCH``), which tests check against this table.
STRATEGY_SPECS: dict[str, StrategySpec] = {
    "mean": StrategySpec(False, ""),
    "roi_center_mean_depth": StrategySpec(True, "mean"),
    "roi_center_nearest_depth": StrategySpec(True, "nearest"),
    "median": StrategySpec(False, ""),
    "trimmed_mean": StrategySpec(False, ""),
}
STRATEGIES = tuple(STRATEGY_SPECS)


def check_strategy(strategy: Any) -> StrategySpec:
    """The spec of a known strategy; ``ValueError`` naming the choices otherwise."""
    spec = STRATEGY_SPECS.get(strategy) if isinstance(strategy, str) else None
    if spec is None:
        raise ValueError(f"expected 'strategy' in {STRATEGIES}, got {strategy!r}")
    return spec

#: Fewest valid points any constraint computation accepts: fewer cannot fix a pose.
MIN_POINTS = 3


#: Rows per block of the mean's sum.  The order of summation is part of the
#: definition (blocks of ``MEAN_BLOCK`` rows, each summed in order, block sums
#: added in order), so the parallel kernels, which sum blocks on different
#: threads, give the very same bits as the serial ones.
MEAN_BLOCK = 2048


@jit
def _column_mean(points):
    """Per-column float64 mean of (n, 3) points, summed blockwise (:data:`MEAN_BLOCK`)."""
    n = points.shape[0]
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for lo in range(0, n, MEAN_BLOCK):
        bx, by, bz = _block_sums(points, lo, min(lo + MEAN_BLOCK, n))
        sx += bx
        sy += by
        sz += bz
    return sx / n, sy / n, sz / n


def _trimmed_mean(points: np.ndarray, trim: float) -> np.ndarray:
    n = points.shape[0]
    k = int(np.floor(trim * n))  # cut k points from each tail, as scipy.stats.trim_mean
    srt = np.sort(points.astype(np.float64), axis=0)
    return srt[k : n - k].mean(axis=0)


#: The per-coordinate strategies' numpy functions ((N, 3) points, trim) → float64 (3,).
_NUMPY = {
    "mean": lambda pts, trim: np.array(_column_mean(pts), dtype=np.float64),
    "median": lambda pts, trim: np.median(pts.astype(np.float64), axis=0),
    "trimmed_mean": lambda pts, trim: _trimmed_mean(pts, trim),
}


def reference_point(
    points: Any,
    strategy: str = "mean",
    *,
    roi: Any = None,
    K: Any = None,
    trim: float = 0.1,
) -> np.ndarray:
    """Reference point ``t0`` of a crop's visible points.

    Parameters
    ----------
    points : (N, 3) float array, N ≥ 3
        Camera-frame visible points (metres), positive depth.
    strategy : str
        One of :data:`STRATEGIES` (see the module docstring for the formulas).
    roi : (u0, v0, u1, v1), optional
        Pixel box of the crop, both ends inclusive (``u1`` = the largest column of
        the crop, not one past it); required by the ``roi_center_*`` strategies.
    K : Intrinsics or (3, 3) array, optional
        Required by the ``roi_center_*`` strategies.
    trim : float in [0, 0.5)
        Fraction cut from each tail by ``trimmed_mean``.

    Returns
    -------
    t0 : (3,) array in the points' dtype, with ``d0 > 0``.
    """
    pts = V.points(points, "points", min_points=MIN_POINTS)
    if np.any(pts[:, 2] <= 0):
        raise ValueError(
            f"expected positive depth in 'points', got {int(np.sum(pts[:, 2] <= 0))} points with d <= 0"
        )
    spec = check_strategy(strategy)
    if strategy == "trimmed_mean" and not (0.0 <= float(trim) < 0.5):
        raise ValueError(f"expected 'trim' in [0, 0.5), got {trim}")
    if not spec.needs_roi:
        t0 = _NUMPY[strategy](pts, float(trim))
    else:
        if roi is None or K is None:
            missing = " and ".join(n for n, v in (("roi", roi), ("K", K)) if v is None)
            raise ValueError(f"strategy {strategy!r} needs {missing} (roi=(u0, v0, u1, v1) in pixels)")
        box = V.float_array(roi, "roi", np.float64)
        if box.shape != (4,):
            raise ValueError(f"expected 'roi' = (u0, v0, u1, v1), got shape {box.shape}")
        V.require_finite(box, "roi")
        if box[2] < box[0] or box[3] < box[1]:
            raise ValueError(f"expected 'roi' with u1 >= u0 and v1 >= v0, got {box.tolist()}")
        cam = as_intrinsics(K)
        z = pts[:, 2].astype(np.float64)
        d0 = z.mean() if spec.depth == "mean" else z.min()
        uc, vc = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
        t0 = np.array([(uc - cam.cx) * d0 / cam.fx, (vc - cam.cy) * d0 / cam.fy, d0])
    return t0.astype(pts.dtype)
