"""Scores over many poses: :func:`diameter`, :func:`accuracy`, :func:`fraction_below`,
:func:`auc_vocap`, :func:`auc_exact` and their per-object :class:`Summary`."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from geo6d import _validate as _v
from geo6d.metrics import _kernels as _k
from geo6d.metrics._checks import error_array

__all__ = ["diameter", "Summary", "accuracy", "fraction_below", "auc_vocap", "auc_exact"]


# --------------------------------------------------------------------------- diameter


def diameter(points: Any) -> float:
    """Object diameter: the exact largest distance between two model points.

    ``diam = max_{i,j} ||p_i − p_j||``.  The farthest pair are extreme
    points, so the maximum is taken (numba, O(h²)) over the convex hull's
    vertices plus the points Qhull found coplanar with its facets; small or
    (numerically) flat inputs use all points.  Same units as ``points``.

    Parameters
    ----------
    points : (m, 3) float array, m ≥ 1

    Returns
    -------
    float (0.0 for a single point)
    """
    pts = _v.points(points, "points").astype(np.float64)
    cand = pts
    if pts.shape[0] > 2048:
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(pts, qhull_options="Qc")
            keep = [hull.vertices]
            if hull.coplanar.size:
                keep.append(hull.coplanar[:, 0])
            cand = pts[np.unique(np.concatenate(keep))]
        except QhullError:
            cand = pts  # flat or degenerate: exact brute force over every point
    return float(_k._max_pairwise_kernel(np.ascontiguousarray(cand)))


# --------------------------------------------------------------------------- scores


@dataclass(frozen=True)
class Summary:
    """A score per object plus the two aggregates papers use.

    Attributes
    ----------
    per_object : dict
        ``{label: score}`` in sorted label order.
    counts : dict
        ``{label: number of samples}``.
    pooled : float
        The score of all samples together (YCB-Video's "ALL" row).
    class_mean : float
        The mean of the per-object scores (LineMOD's "Average" row).
    """

    per_object: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    pooled: float = 0.0
    class_mean: float = 0.0


def _labels(labels: Any, n: int) -> np.ndarray:
    lab = np.asarray(labels)
    if lab.ndim != 1 or lab.shape[0] != n:
        raise ValueError(f"expected 'labels' of shape ({n},) like 'errors', got shape {lab.shape}")
    return lab


def _grouped(e: np.ndarray, labels: Any, score, extra: np.ndarray | None = None) -> Summary:
    lab = _labels(labels, e.shape[0])
    keys = sorted(set(lab.tolist()), key=lambda x: (str(type(x)), x))
    per, counts = {}, {}
    for key in keys:
        sel = lab == key
        per[key] = score(e[sel], None if extra is None else extra[sel])
        counts[key] = int(sel.sum())
    pooled = score(e, extra)
    mean = float(np.mean(list(per.values()))) if per else 0.0
    return Summary(per, counts, pooled, mean)


#: :func:`accuracy` warns when the median diameter exceeds this (metres): the largest object
#: of the benchmarks is well below it (BOP readers refuse diameters above 2 m), so such
#: diameters are most likely millimetres.
MM_DIAMETER_M = 2.0
#: :func:`auc_vocap` warns when the median finite error exceeds this many ``max_threshold``:
#: errors in millimetres (a good method: 5-50) rather than metres.
MM_ERROR_FACTOR = 10.0


def accuracy(errors: Any, diameters: Any, fraction: float = 0.1, *, labels: Any = None, check_units: bool = True):
    """LineMOD / LM-O accuracy: the fraction of poses with error < fraction × diameter.

    ``acc = #{k : e_k < fraction · d_k} / N`` — strictly below, as in the
    reference evaluators; a +inf error is a failure.  Returned as a fraction
    in [0, 1]; an empty set scores 0.0.

    Parameters
    ----------
    errors : (N,) non-negative errors (ADD, ADD-S or ADD(S)), metres; +inf allowed
    diameters : float, (N,) per sample, or (with ``labels``) ``{label: diameter}``
    fraction : float, default 0.1 (the "0.1d" criterion)
    labels : (N,) object labels, optional

    Returns
    -------
    float, or :class:`Summary` when ``labels`` is given

    Warns
    -----
    UserWarning
        When the median diameter exceeds :data:`MM_DIAMETER_M` (2 m): millimetre diameters
        with metre errors let every pose pass.  A warning, not an error, because errors and
        diameters both in millimetres are legal and score right (the criterion is a ratio).
        ``check_units=False`` turns the check off where the units are known (geo6d's own callers).
    """
    e = error_array(errors)
    fraction = _v.positive_scalar(fraction, "fraction")
    if isinstance(diameters, Mapping):
        if labels is None:
            raise ValueError("expected 'labels' with a {label: diameter} mapping, got labels=None")
        lab = _labels(labels, e.shape[0])
        missing = sorted({x for x in lab.tolist() if x not in diameters}, key=str)
        if missing:
            raise ValueError(f"expected a diameter for every label, got none for {missing}")
        d = np.array([diameters[x] for x in lab.tolist()], dtype=np.float64)
    else:
        if np.ndim(diameters) == 0:
            d = np.full(e.shape[0], _v.positive_scalar(diameters, "diameters"))
        else:
            d = _v.float_array(diameters, "diameters", np.float64)
        if d.ndim == 0:
            d = np.full(e.shape[0], float(d))
        elif d.shape != e.shape:
            raise ValueError(f"expected 'diameters' scalar or of shape {e.shape}, got {d.shape}")
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise ValueError("expected finite positive 'diameters', got "
                         f"{d[~(np.isfinite(d) & (d > 0))][:3].tolist()}")

    if check_units and d.size and np.median(d) > MM_DIAMETER_M:
        # a warning, not an error: errors and diameters both in mm are a legal input (the
        # criterion is a ratio) and score right; only mm diameters with m errors are wrong
        warnings.warn(f"'diameters' have a median of {float(np.median(d)):.4g}, above any benchmark object's "
                      f"{MM_DIAMETER_M:g} m: millimetres? With errors in metres every pose passes; give both "
                      "in metres", UserWarning, stacklevel=2)

    def score(err, dia):
        return float(np.count_nonzero(err < fraction * dia) / err.shape[0]) if err.size else 0.0

    if labels is None:
        return score(e, d)
    return _grouped(e, labels, score, d)


def fraction_below(errors: Any, threshold: float = 0.02, *, labels: Any = None):
    """Fraction of errors strictly below ``threshold`` (metres): the "< 2 cm" column.

    ``#{k : e_k < threshold} / N`` over all N poses (+inf counts as a
    failure, as in the YCB-Video toolbox); an empty set scores 0.0.
    """
    e = error_array(errors)
    threshold = _v.positive_scalar(threshold, "threshold")

    def score(err, _):
        return float(np.count_nonzero(err < threshold) / err.shape[0]) if err.size else 0.0

    return score(e, None) if labels is None else _grouped(e, labels, score)


def auc_vocap(errors: Any, max_threshold: float = 0.1, *, labels: Any = None, check_units: bool = True):
    """AUC of the accuracy–threshold curve exactly as the YCB-Video toolbox's VOCap.

    The toolbox's steps (PoseCNN, plot_accuracy_keyframe.m; PVN3D/FFB6D
    ``cal_auc``): errors above ``max_threshold`` become +inf but still count
    in n; sort; accuracy_j = j / n; keep the k finite errors d_1 ≤ … ≤ d_k;
    ``mrec = [0, d_1, …, d_k, max]``, ``mpre = [0, acc_1, …, acc_k, acc_k]``
    made non-decreasing by a forward running max;
    ``AP = Σ_{i : mrec_i ≠ mrec_{i−1}} (mrec_i − mrec_{i−1}) · mpre_i``, and
    the result is ``AP / max × 100`` (percent).  With no finite error (or no
    error at all) the result is 0.0, as in the Python ports.

    Each interval ``(d_{j−1}, d_j]`` is credited with the accuracy *at its
    right end* (counting d_j itself), so VOCap exceeds the true area
    (:func:`auc_exact`) by exactly ``d_k / (n · max) × 100``, d_k being the
    largest error ≤ max.

    Parameters
    ----------
    errors : (N,) non-negative errors (ADD-S or ADD(S)), metres; +inf allowed
    max_threshold : float, default 0.1 m
    labels : (N,) object labels, optional

    Returns
    -------
    float in [0, 100], or :class:`Summary` when ``labels`` is given

    Warns
    -----
    UserWarning
        When the median finite error exceeds :data:`MM_ERROR_FACTOR` ``· max_threshold``
        (1 m by default): errors in millimetres, which all count as failures.  A warning,
        not an error, because a method that fails everywhere has such errors legally.
        ``check_units=False`` turns the check off where the units are known (geo6d's own callers,
        whose errors are metres by construction).
    """
    e = error_array(errors)
    mx = _v.positive_scalar(max_threshold, "max_threshold")
    finite = e[np.isfinite(e)]
    if check_units and finite.size and np.median(finite) > MM_ERROR_FACTOR * mx:
        # a warning, not an error: a method that fails everywhere has legal errors far above
        # the threshold too; errors in mm (5-50 for a good method) look the same and score 0
        warnings.warn(f"'errors' have a median of {float(np.median(finite)):.4g} m, {MM_ERROR_FACTOR:g} × "
                      f"max_threshold={mx:g} m or more: millimetres? The toolbox's AUC takes metres",
                      UserWarning, stacklevel=2)

    def score(err, _):
        if err.size == 0:
            return 0.0
        d = np.sort(np.where(err > mx, np.inf, err))
        return float(_k._vocap_kernel(d, mx) * (1.0 / mx) * 100.0)

    return score(e, None) if labels is None else _grouped(e, labels, score)


def auc_exact(errors: Any, max_threshold: float = 0.1, *, labels: Any = None):
    """The true area under the accuracy–threshold curve, normalised, in percent.

    ``AUC = (1 / max) ∫_0^max acc(x) dx × 100`` with
    ``acc(x) = #{k : e_k < x} / n``, which integrates in closed form to
    ``AUC = mean_k max(0, max − e_k) / max × 100``.

    How and why it differs from :func:`auc_vocap`: VOCap integrates a step
    function that takes on each interval between consecutive sorted errors
    the accuracy at the interval's *right* end (it includes the error that
    ends the interval), instead of the accuracy inside it.  That
    over-estimates the area by exactly ``d_k / (n · max) × 100``, with d_k the
    largest error ≤ max: negligible for thousands of poses, large for few (a
    single error of 0.05 m scores 100 % with VOCap, 50 % here).  Published
    YCB-Video tables use VOCap; this one is the area the name promises.  An
    empty set scores 0.0.
    """
    e = error_array(errors)
    mx = _v.positive_scalar(max_threshold, "max_threshold")

    def score(err, _):
        if err.size == 0:
            return 0.0
        return float(np.mean(np.clip(mx - err, 0.0, None)) / mx * 100.0)

    return score(e, None) if labels is None else _grouped(e, labels, score)
