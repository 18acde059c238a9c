"""What the dataset readers share: the records they yield and the checks they apply.

:class:`geo6d.readers.bop.BopDataset` and :class:`geo6d.readers.ycbv.YcbvDataset` read different
files into the same records, through the same rules:

* the records: :class:`ObjectModel` (points in metres, symmetries), :class:`Instance` (one
  visible object with its :class:`geo6d.Sample`) and :class:`Skip` (why an instance was not
  returned, ``reason`` in :data:`SKIP_REASONS`);
* the unit checks: :func:`check_diameter` (:data:`DIAMETER_RANGE_M`), :func:`check_tz`
  (:data:`TZ_RANGE_M`) and the per-instance :func:`check_instance_units`
  (:data:`UNIT_CHECK_TOLERANCES`), which raise :class:`geo6d.readers.images.UnitSlipError`;
* :func:`make_instance` (one mask → an Instance or a Skip) and :func:`validate_options`
  (the reader options both take: min_points, strategy, kind, dtype, on_bad_file).

Everything is in metres.  :mod:`geo6d.readers.bop` re-exports the records and constants.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .images import UnitSlipError

__all__ = [
    "ObjectModel",
    "Instance",
    "Skip",
    "SKIP_REASONS",
    "DIAMETER_RANGE_M",
    "TZ_RANGE_M",
    "UNIT_CHECK_TOLERANCES",
    "check_diameter",
    "check_tz",
    "check_instance_units",
    "mask_roi",
    "make_instance",
    "validate_options",
]

#: Plausible object diameters in metres; outside, a unit slip is the likely cause.
DIAMETER_RANGE_M = (0.005, 2.0)
#: Plausible GT distances of an object from the camera (t_z), metres.
TZ_RANGE_M = (0.05, 20.0)
SKIP_REASONS = ("no depth", "no mask", "too few points", "bad file")


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class ObjectModel:
    """One object: points in metres and its symmetries (see :mod:`geo6d.readers.symmetry`).

    ``symmetries`` is (S, 4, 4), metres, identity first; ``symmetric`` is the
    source's own flag (BOP: any symmetry in models_info; YCB-V: the classic list).
    """

    obj_id: int
    name: str
    points: np.ndarray
    diameter: float
    symmetric: bool
    symmetries: np.ndarray
    colors: np.ndarray | None = None
    path: str = ""



@dataclass
class Instance:
    """A visible object instance with its Geo6D sample.

    Attributes
    ----------
    scene_id, im_id, gt_index, obj_id : int
        ``gt_index`` is the instance's index in the image's GT list.
    sample : geo6d.Sample
        points (N, 3) m, pixels, t0, inputs, targets, translation target, R, t.
    rgb : (N, 3) float in [0, 1] or None
        Colour of each sample point.
    model_points : (M, 3) m, object frame
    diameter : float, m
    symmetric : bool
    symmetries : (S, 4, 4) m, identity first
    R : (3, 3), t : (3,) m — ground truth, object → camera (float64; ``sample.R``/``sample.t``
        carry the sample's dtype)
    K : (3, 3) float64
    roi : (x, y, w, h) px, box of the mask pixels
    bbox : (x, y, w, h) or None — ``bbox_visib`` of the source, else ``roi``
    visib_fract : float or None
    n_mask : int — pixels in the mask; n_valid : int — of them with depth
    frame : str — where the frame came from (for messages)
    """

    scene_id: int | None
    im_id: int
    gt_index: int
    obj_id: int
    sample: Any
    rgb: np.ndarray | None
    model_points: np.ndarray
    diameter: float
    symmetric: bool
    symmetries: np.ndarray
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    roi: tuple
    bbox: tuple | None
    visib_fract: float | None
    n_mask: int
    n_valid: int
    frame: str = ""


@dataclass(frozen=True)
class Skip:
    """Why an instance was not returned (``reason`` ∈ :data:`SKIP_REASONS`)."""

    scene_id: int | None
    im_id: int
    gt_index: int
    obj_id: int
    reason: str
    detail: str = ""
    frame: str = ""


# --------------------------------------------------------------------------- checks and construction


def check_diameter(diameter_m: float, path: str, key: str, unit: str = "mm") -> float:
    lo, hi = DIAMETER_RANGE_M
    if not (math.isfinite(diameter_m) and lo <= diameter_m <= hi):
        raise UnitSlipError(
            path, f"expected an object diameter in [{lo * 1e3:g} mm, {hi:g} m] after conversion, "
            f"got {diameter_m:.4g} m; are the values in {unit}? (a unit slip)", key=key)
    return diameter_m


def check_tz(t_m: np.ndarray, path: str, key: str, unit: str = "mm") -> None:
    lo, hi = TZ_RANGE_M
    if not lo <= float(t_m[2]) <= hi:
        raise UnitSlipError(
            path, f"expected an object distance t_z in [{lo}, {hi}] m, got {t_m[2]:.4g} m; "
            f"are the translations in {unit}? (a unit slip)", key=key)


#: Tolerances of the per-instance unit checks (:func:`check_instance_units`), each with
#: what the real frames (LM-O scene 2 image 3 with mask_visib_derived, YCB-V
#: data/0000/000001 and data_syn/000000: 25 instances) measure and what the slips give.
#:
#: * ``depth``: ``|median masked depth − t_z| ≤ r + max(2 cm, 5 % t_z)`` with ``r`` the
#:   largest distance of a model point from the model origin (every surface point's depth lies
#:   within ``t_z ± r``); real: ≤ 0.55 r; a ×10 / ×0.1 slip in depth or t: ≥ 5.8 r.
#: * ``projection``: the mask's box may stick out of the box of the projected model points
#:   by at most 10 % of the latter's size + 2 px; real: ≤ 1 %; K × 2: ≥ 18 %; t × 10: ≥ 360 %.
#: * ``surface``: median distance of the visible points to the GT-posed model
#:   ``≤ max(5 % diameter, 5 mm)``; real: ≤ 3.4 % and ≤ 3.5 mm; R transposed: 5-16 % on the
#:   real objects whose rotation is not close to a half-turn or to a symmetry (a rotation
#:   R with Rᵀ ≈ R, or an object that looks the same, cannot be caught: 4 of the 25 instances).
UNIT_CHECK_TOLERANCES = {"depth_abs": 0.02, "depth_rel": 0.05, "projection": 0.10, "projection_px": 2.0,
                         "surface_rel": 0.05, "surface_abs": 0.005}
_SURFACE_POINTS = 1000  # visible points (an even stride) the surface check looks at


def _model_index(ds, model: ObjectModel):
    """(cKDTree of the model points, r = max ‖p‖, the convex hull's vertices), cached on the
    dataset per model."""
    from scipy.spatial import ConvexHull, QhullError, cKDTree

    cache = ds.__dict__.setdefault("_unit_index", {})
    key = (model.obj_id, model.path)
    if key not in cache:
        pts = np.asarray(model.points, np.float64)
        try:
            hull = pts[ConvexHull(pts).vertices]
        except (QhullError, ValueError):  # flat or tiny: every point
            hull = pts
        cache[key] = (cKDTree(pts), float(np.linalg.norm(pts, axis=1).max()), hull)
    return cache[key]


def _unit_findings(uv, d, mask_box, R, t, K, tree, r_max, diameter, hull=None) -> list[str]:
    """Which checks the pose (R, t), intrinsics K and depths d (at pixels uv) fail; [] if none."""
    tol = UNIT_CHECK_TOLERANCES
    bad = []
    med = float(np.median(d))
    if abs(med - t[2]) > r_max + max(tol["depth_abs"], tol["depth_rel"] * abs(t[2])):
        bad.append(f"the median masked depth {med:.4g} m is {med / t[2]:.3g} × the GT t_z {t[2]:.4g} m "
                   f"(the object's surface lies within ±{r_max:.3g} m of t_z)")
    # the projected model's box: a pinhole projection's extremes over a polytope in front of the
    # camera lie at its vertices, so the hull's vertices give the same box as every point
    x = None
    if hull is not None:
        x = hull @ R.T + t
        if not np.all(x[:, 2] > 1e-6):
            x = None
    if x is None:
        x = tree.data @ R.T + t
    front = x[:, 2] > 1e-6
    if np.count_nonzero(front) < 2:
        bad.append("the GT-posed model lies behind the camera")
        return bad
    proj = x[front, :2] / x[front, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    lo, hi = proj.min(0), proj.max(0)
    size = float(max(hi - lo))
    out = float(max(lo[0] - mask_box[0], lo[1] - mask_box[1], mask_box[2] - hi[0], mask_box[3] - hi[1], 0.0))
    if out > tol["projection"] * size + tol["projection_px"]:
        bad.append(f"the mask's box {list(map(int, mask_box))} sticks out of the projected model's box "
                   f"[{lo[0]:.0f}, {lo[1]:.0f}, {hi[0]:.0f}, {hi[1]:.0f}] by {out:.0f} px")
    pts = np.c_[(uv[:, 0] - K[0, 2]) * d / K[0, 0], (uv[:, 1] - K[1, 2]) * d / K[1, 1], d]
    nn = float(np.median(tree.query((pts - t) @ R)[0]))
    if nn > max(tol["surface_rel"] * diameter, tol["surface_abs"]):
        bad.append(f"the visible points lie {nn * 1e3:.3g} mm (median) from the GT-posed model's surface "
                   f"(diameter {diameter * 1e3:.4g} mm)")
    return bad


def check_instance_units(ds, *, depth_m, K, mask, valid, R, t, model: ObjectModel, where: tuple, names: dict,
                         roi: tuple | None = None):
    """Raise :class:`UnitSlipError` when an instance's GT pose, depth, mask and K disagree.

    Three checks (tolerances and measured margins: :data:`UNIT_CHECK_TOLERANCES`): the GT
    ``t_z`` against the median masked depth, the projected model against the mask, and the
    visible points against the GT-posed model.  On a failure, the usual slips are tried one
    at a time — depth × 0.1 / × 10 (a wrong depth_scale or factor_depth), t × 0.1 / × 10,
    ``Rᵀ`` for ``R``, ``K`` halved / doubled — and the message names the ones that make all
    three checks pass.

    ``where`` is ``(path, key)`` of the annotation blamed; ``names`` maps "depth", "t", "R"
    and "K" to the names of those fields in the source.  ``roi`` (x, y, w, h), the mask's box
    when the caller has it, limits the scans to it (the same pixels, in the same order).
    """
    x0, y0, w, h = mask_roi(mask) if roi is None else roi
    win = (slice(y0, y0 + h), slice(x0, x0 + w))
    vs, us = np.nonzero(valid[win])
    vs, us = vs + y0, us + x0
    step = max(1, len(us) // _SURFACE_POINTS)
    uv = np.c_[us[::step], vs[::step]].astype(np.float64)
    d = np.asarray(depth_m[vs[::step], us[::step]], np.float64)
    box = (x0, y0, x0 + w - 1, y0 + h - 1)
    tree, r_max, hull = _model_index(ds, model)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    K = np.asarray(K, np.float64)
    bad = _unit_findings(uv, d, box, R, t, K, tree, r_max, model.diameter, hull)
    if not bad:
        return
    K_half, K_double = K.copy(), K.copy()
    K_half[:2] *= 0.5
    K_double[:2] *= 2.0
    candidates = [
        (f"{names['depth']} off by × 10 (depth read 10 × too large{names.get('depth_x10', '')})",
         dict(d=d * 0.1)),
        (f"{names['depth']} off by × 0.1 (depth read 10 × too small)", dict(d=d * 10.0)),
        (f"{names['t']} × 10 (translation 10 × too large)", dict(t=t * 0.1)),
        (f"{names['t']} × 0.1 (translation 10 × too small)", dict(t=t * 10.0)),
        (f"{names['R']} transposed (camera → model instead of model → camera)", dict(R=R.T)),
        (f"{names['K']} × 2 (intrinsics of an image twice the size)", dict(K=K_half)),
        (f"{names['K']} × 0.5 (intrinsics of an image half the size)", dict(K=K_double)),
    ]
    causes = []
    for cause, fix in candidates:
        args = dict(d=d, R=R, t=t, K=K)
        args.update(fix)
        if not _unit_findings(uv, args["d"], box, args["R"], args["t"], args["K"], tree, r_max, model.diameter, hull):
            causes.append(cause)
    likely = ("likely cause: " + " or ".join(causes)) if causes else (
        "none of the usual slips (depth or t × 10 / × 0.1, R transposed, K × 2) explains it")
    raise UnitSlipError(where[0], f"expected the GT pose to fit the instance's depth and mask, got: "
                        f"{'; '.join(bad)}; {likely} (a unit slip?)", key=where[1])


def mask_roi(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the True pixels of a non-empty mask (w, h counted inclusively)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))  # not a full nonzero
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)


def make_instance(ds, *, depth_m, K, mask, R, t, rgb_img, model: ObjectModel, ids: dict,
                  bbox=None, visib_fract=None, frame="", where: tuple = ("", None),
                  names: dict | None = None) -> Instance | Skip:
    """Build the Instance (or the Skip record) for one mask; ``ds`` carries the options.

    With ``ds.check_units`` the instance goes through :func:`check_instance_units`
    (``where`` and ``names`` are passed on to it).
    """
    import geo6d

    # every per-pixel step works in the mask's box (the frame is 10-100 × larger than an object)
    roi = mask_roi(mask) if mask.any() else (0, 0, 0, 0)
    x, y, w, h = roi
    win = (slice(y, y + h), slice(x, x + w))
    n_mask = int(mask[win].sum())
    d_win = depth_m[win]
    valid = np.zeros(mask.shape, dtype=bool)
    valid[win] = mask[win] & (d_win > 0) & np.isfinite(d_win)
    n_valid = int(valid[win].sum())
    if n_valid < ds.min_points:
        return Skip(**ids, reason="too few points",
                    detail=f"{n_valid} valid depth pixels in a mask of {n_mask} (min_points={ds.min_points})",
                    frame=frame)
    if getattr(ds, "check_units", True):
        check_instance_units(ds, depth_m=depth_m, K=K, mask=mask, valid=valid, R=R, t=t, model=model, where=where,
                             names=names or dict(depth="depth scale", t="t", R="R", K="K"), roi=roi)
    dt = np.dtype(ds.dtype)  # geo6d.sample takes the box as (u0, v0, u1, v1), both ends inclusive
    smp = geo6d.sample(depth_m.astype(dt, copy=False), K.astype(dt), valid, R=R.astype(dt), t=t.astype(dt),
                       strategy=ds.strategy, kind=ds.kind, depth_scale=1.0, roi=(x, y, x + w - 1, y + h - 1),
                       exact=ds.exact)
    colors = None
    if rgb_img is not None:
        u, v = smp.pixels[:, 0], smp.pixels[:, 1]
        colors = (rgb_img[v, u].astype(dt) / dt.type(255.0))
    return Instance(
        **ids, sample=smp, rgb=colors, model_points=model.points.astype(dt, copy=False),
        diameter=model.diameter, symmetric=model.symmetric, symmetries=model.symmetries,
        R=R, t=t, K=K, roi=roi, bbox=bbox if bbox is not None else roi, visib_fract=visib_fract,
        n_mask=n_mask, n_valid=n_valid, frame=frame)


def validate_options(ds, min_points, strategy, kind, dtype, on_bad_file) -> None:
    """Check the reader options both readers take and set them on ``ds`` (``min_points``, ``strategy``,
    ``kind``, ``dtype`` as a numpy dtype, ``on_bad_file``)."""
    import geo6d

    if isinstance(min_points, bool) or not isinstance(min_points, (int, np.integer)) or min_points < 3:
        raise ValueError(f"expected 'min_points' an integer ≥ 3, got {min_points!r}")
    strategies = getattr(geo6d, "STRATEGIES", None)
    if strategies is not None and strategy not in strategies:
        raise ValueError(f"expected 'strategy' one of {tuple(strategies)}, got {strategy!r}")
    if np.dtype(dtype) not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise TypeError(f"expected 'dtype' float32 or float64, got {dtype!r}")
    if on_bad_file not in ("raise", "skip"):
        raise ValueError(f"expected 'on_bad_file' 'raise' or 'skip', got {on_bad_file!r}")
    ds.min_points, ds.strategy, ds.kind, ds.dtype, ds.on_bad_file = int(min_points), strategy, kind, \
        np.dtype(dtype), on_bad_file
