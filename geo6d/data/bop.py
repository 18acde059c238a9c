"""Reader for datasets in the BOP format (LM, LM-O, YCB-V, T-LESS, …) yielding Geo6D samples.

Layout read (see ``bop_datasets_format.md`` in the BOP toolkit's docs)::

    ROOT/camera.json                        optional; fallback for depth_scale
    ROOT/<models_dir>/models_info.json      per obj_id: diameter (mm), symmetries_*
    ROOT/<models_dir>/obj_XXXXXX.ply        vertices in mm (ASCII or binary PLY)
    ROOT/<split>/XXXXXX/scene_camera.json   per image: cam_K (row-major 3×3), depth_scale
    ROOT/<split>/XXXXXX/scene_gt.json       per image: [{obj_id, cam_R_m2c, cam_t_m2c (mm)}]
    ROOT/<split>/XXXXXX/scene_gt_info.json  optional: bbox_obj, bbox_visib, px_count_*, visib_fract
    ROOT/<split>/XXXXXX/<depth_dir>/IIIIII.png   uint16, × depth_scale = mm
    ROOT/<split>/XXXXXX/<rgb_dir>/IIIIII.png|jpg
    ROOT/<split>/XXXXXX/<mask_dir>/IIIIII_GGGGGG.png   G = index in scene_gt[I]

Everything the reader returns is in **metres**: model points, diameters,
translations, symmetry translations, depth.  Rotations ``cam_R_m2c`` are
re-orthonormalised (nearest rotation, :func:`geo6d.orthonormalize`): LM-O's
are off by up to |RᵀR − I| ≈ 1e-2.

Sanity checks catch unit slips: a diameter outside [5 mm, 2 m] after the
mm → m conversion, a model whose own extent disagrees with its
``models_info`` diameter by more than 10 %, a GT depth ``t_z`` or a median
frame depth outside [0.05 m, 20 m], an 8-bit depth PNG, and, per instance, a GT
pose that does not fit the instance's depth and mask (:func:`check_instance_units`:
``t_z`` against the median masked depth, the projected model against the mask,
the visible points against the posed model) raise a :class:`UnitSlipError` (a
:class:`DataFileError`) that names the file and the likely slip (depth_scale
× 0.1 or × 10, cam_t × 0.1 or × 10, cam_R_m2c transposed, cam_K × 2).

Skip policy (never raised): an instance is skipped, and recorded in
:attr:`BopDataset.skipped` (and logged at INFO level on ``geo6d.data``), when

* its image has no depth file  → reason ``"no depth"``,
* its mask file is absent       → ``"no mask"``,
* fewer than ``min_points`` mask pixels have valid (> 0) depth → ``"too few points"``,
* (only with ``on_bad_file="skip"``) its depth / mask / RGB file is broken
  → ``"bad file"``.

A missing or malformed JSON file, a missing mask *folder* and (by default)
a truncated image raise :class:`DataFileError`: they are set-up errors, not
properties of one instance.
"""
from __future__ import annotations

import functools
import json
import logging
import math
import os
import re
import sys
from dataclasses import dataclass
from typing import Any, Iterable, Iterator

import numpy as np

from .. import metrics
from .._progress import progress_bar
from .images import DataFileError, UnitSlipError, numeric, read_depth, read_mask, read_rgb, require_key
from .bop_results import Result, read_results, write_results  # noqa: F401  (re-exported)
from .symmetry import is_symmetric, symmetry_transforms

__all__ = [
    "BopDataset",
    "Instance",
    "Skip",
    "GroundTruth",
    "ObjectModel",
    "read_json",
    "read_ply_vertices",
    "DIAMETER_RANGE_M",
    "SKIP_REASONS",
    "Result",
    "write_results",
    "read_results",
]

log = logging.getLogger("geo6d.data")

MM = 1e-3
#: Plausible object diameters in metres; outside, a unit slip is the likely cause.
DIAMETER_RANGE_M = (0.005, 2.0)
#: Plausible GT distances of an object from the camera (t_z), metres.
TZ_RANGE_M = (0.05, 20.0)
SKIP_REASONS = ("no depth", "no mask", "too few points", "bad file")
_BOP_NAMES = dict(depth="depth_scale (scene_camera.json)", t="cam_t_m2c", R="cam_R_m2c", K="cam_K (scene_camera.json)")


# --------------------------------------------------------------------------- files


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file; a missing or malformed file raises :class:`DataFileError` naming it."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFileError(path, "expected a JSON file, got no such file")
    try:
        with open(path, "rb") as f:
            return json.loads(f.read().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataFileError(path, f"expected valid JSON, got a parse error ({exc})") from exc


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_ply_vertices(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (and vertex colours) of a PLY file, ASCII or binary.

    Only the header and the ``vertex`` element are decoded (faces are not
    needed for points, metrics or ICP), which keeps the reader small and its
    errors precise: a truncated vertex block, a missing ``x/y/z`` property or
    an unknown format raise :class:`DataFileError`.

    Returns
    -------
    xyz : (M, 3) float64, in the file's units (mm for BOP)
    rgb : (M, 3) uint8 or None when the file has no ``red/green/blue``
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFileError(path, "expected a PLY model file, got no such file")
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataFileError(path, "expected a PLY header ('ply' … 'end_header'), got none")
    body_start = data.find(b"\n", end) + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt, elements = None, []
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            if tok[1] == "list":
                elements[-1][2].append(("list", tok[-1]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((_PLY_TYPES[tok[1]], tok[2]))
            else:
                raise DataFileError(path, f"expected a known PLY property type, got {line!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DataFileError(path, f"expected a PLY format ascii/binary_*_endian, got {fmt!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise DataFileError(path, "expected an 'element vertex', got none", key="vertex")
    vi = names.index("vertex")
    _, n_vert, props = elements[vi]
    if any(p[0] == "list" for p in props):
        raise DataFileError(path, "expected scalar vertex properties, got a list property", key="vertex")
    pnames = [p[1] for p in props]
    for c in "xyz":
        if c not in pnames:
            raise DataFileError(path, f"expected a vertex property '{c}', got {pnames}", key="vertex")
    before = elements[:vi]
    if fmt == "ascii":
        lines = data[body_start:].split(b"\n")
        skip = sum(e[1] for e in before)
        rows = lines[skip:skip + n_vert]
        if len(rows) < n_vert or (n_vert and not rows[-1].strip()):
            raise DataFileError(path, f"expected {n_vert} vertex lines, got a truncated file", key="vertex")
        try:
            table = np.array(b" ".join(rows).split(), dtype=np.float64)
        except ValueError as exc:
            raise DataFileError(path, f"expected numeric vertex lines, got {exc}", key="vertex") from exc
        if table.size != n_vert * len(props):
            raise DataFileError(
                path, f"expected {n_vert} × {len(props)} vertex values, got {table.size}", key="vertex")
        table = table.reshape(n_vert, len(props))
        col = {n: table[:, i] for i, n in enumerate(pnames)}
    else:
        if any(p[0] == "list" for e in before for p in e[2]):
            raise DataFileError(path, "expected the vertex element before list elements, got it after", key="vertex")
        endian = "<" if fmt == "binary_little_endian" else ">"
        offset = body_start + sum(e[1] * np.dtype([(n, endian + t) for t, n in e[2]]).itemsize for e in before)
        dt = np.dtype([(n, endian + t) for t, n in props])
        if len(data) < offset + n_vert * dt.itemsize:
            raise DataFileError(
                path, f"expected {n_vert * dt.itemsize} bytes of vertices, got {max(0, len(data) - offset)} "
                "(truncated file)", key="vertex")
        rec = np.frombuffer(data, dtype=dt, count=n_vert, offset=offset)
        col = {n: rec[n].astype(np.float64) for n in pnames}
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1)
    if not np.all(np.isfinite(xyz)):
        raise DataFileError(path, "expected finite vertex coordinates, got NaN/inf", key="vertex")
    rgb = None
    if all(c in col for c in ("red", "green", "blue")):
        rgb = np.stack([col["red"], col["green"], col["blue"]], axis=1).astype(np.uint8)
    return xyz, rgb


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class ObjectModel:
    """One object: points in metres and its symmetries (see :mod:`geo6d.data.symmetry`).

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


@dataclass(frozen=True)
class GroundTruth:
    """One annotated instance of an image, converted to metres.

    ``R`` is the re-orthonormalised ``cam_R_m2c``; ``raw_deviation`` is
    max |RᵀR − I| of the stored matrix.  Boxes are [x, y, w, h] px or None.
    """

    gt_index: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    raw_deviation: float
    bbox_obj: tuple | None = None
    bbox_visib: tuple | None = None
    visib_fract: float | None = None
    px_count_visib: int | None = None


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


# --------------------------------------------------------------------------- helpers shared with ycbv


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
    """(cKDTree of the model points, r = max ‖p‖), cached on the dataset per model."""
    from scipy.spatial import cKDTree

    cache = ds.__dict__.setdefault("_unit_index", {})
    key = (model.obj_id, model.path)
    if key not in cache:
        pts = np.asarray(model.points, np.float64)
        cache[key] = (cKDTree(pts), float(np.linalg.norm(pts, axis=1).max()))
    return cache[key]


def _unit_findings(uv, d, mask_box, R, t, K, tree, r_max, diameter) -> list[str]:
    """Which checks the pose (R, t), intrinsics K and depths d (at pixels uv) fail; [] if none."""
    tol = UNIT_CHECK_TOLERANCES
    bad = []
    med = float(np.median(d))
    if abs(med - t[2]) > r_max + max(tol["depth_abs"], tol["depth_rel"] * abs(t[2])):
        bad.append(f"the median masked depth {med:.4g} m is {med / t[2]:.3g} × the GT t_z {t[2]:.4g} m "
                   f"(the object's surface lies within ±{r_max:.3g} m of t_z)")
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


def check_instance_units(ds, *, depth_m, K, mask, valid, R, t, model: ObjectModel, where: tuple, names: dict):
    """Raise :class:`UnitSlipError` when an instance's GT pose, depth, mask and K disagree.

    Three checks (tolerances and measured margins: :data:`UNIT_CHECK_TOLERANCES`): the GT
    ``t_z`` against the median masked depth, the projected model against the mask, and the
    visible points against the GT-posed model.  On a failure, the usual slips are tried one
    at a time — depth × 0.1 / × 10 (a wrong depth_scale or factor_depth), t × 0.1 / × 10,
    ``Rᵀ`` for ``R``, ``K`` halved / doubled — and the message names the ones that make all
    three checks pass.

    ``where`` is ``(path, key)`` of the annotation blamed; ``names`` maps "depth", "t", "R"
    and "K" to the names of those fields in the source.
    """
    vs, us = np.nonzero(valid)
    step = max(1, len(us) // _SURFACE_POINTS)
    uv = np.c_[us[::step], vs[::step]].astype(np.float64)
    d = np.asarray(depth_m[vs[::step], us[::step]], np.float64)
    mvs, mus = np.nonzero(mask)
    box = (mus.min(), mvs.min(), mus.max(), mvs.max())
    tree, r_max = _model_index(ds, model)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    K = np.asarray(K, np.float64)
    bad = _unit_findings(uv, d, box, R, t, K, tree, r_max, model.diameter)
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
        if not _unit_findings(uv, args["d"], box, args["R"], args["t"], args["K"], tree, r_max, model.diameter):
            causes.append(cause)
    likely = ("likely cause: " + " or ".join(causes)) if causes else (
        "none of the usual slips (depth or t × 10 / × 0.1, R transposed, K × 2) explains it")
    raise UnitSlipError(where[0], f"expected the GT pose to fit the instance's depth and mask, got: "
                        f"{'; '.join(bad)}; {likely} (a unit slip?)", key=where[1])


def mask_roi(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the True pixels of a non-empty mask (w, h counted inclusively)."""
    vs, us = np.nonzero(mask)
    return int(us.min()), int(vs.min()), int(us.max() - us.min() + 1), int(vs.max() - vs.min() + 1)


def make_instance(ds, *, depth_m, K, mask, R, t, rgb_img, model: ObjectModel, ids: dict,
                  bbox=None, visib_fract=None, frame="", where: tuple = ("", None),
                  names: dict | None = None) -> Instance | Skip:
    """Build the Instance (or the Skip record) for one mask; ``ds`` carries the options.

    With ``ds.check_units`` the instance goes through :func:`check_instance_units`
    (``where`` and ``names`` are passed on to it).
    """
    import geo6d

    n_mask = int(mask.sum())
    valid = mask & (depth_m > 0) & np.isfinite(depth_m)
    n_valid = int(valid.sum())
    if n_valid < ds.min_points:
        return Skip(**ids, reason="too few points",
                    detail=f"{n_valid} valid depth pixels in a mask of {n_mask} (min_points={ds.min_points})",
                    frame=frame)
    if getattr(ds, "check_units", True):
        check_instance_units(ds, depth_m=depth_m, K=K, mask=mask, valid=valid, R=R, t=t, model=model, where=where,
                             names=names or dict(depth="depth scale", t="t", R="R", K="K"))
    roi = mask_roi(mask)
    dt = np.dtype(ds.dtype)
    x, y, w, h = roi  # geo6d.sample takes the box as (u0, v0, u1, v1), both ends inclusive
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


def _validate_options(ds, min_points, strategy, kind, dtype, on_bad_file):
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


# --------------------------------------------------------------------------- dataset


class BopDataset:
    """Geo6D samples from a BOP-format dataset, everything in metres.

    Parameters
    ----------
    root : path
        Dataset folder (the one holding ``models/`` and the split folders).
    split : str
        Split folder, e.g. ``"test"``, ``"train_pbr"``.
    mask_dir : str
        Visible-mask folder inside each scene (``"mask_visib"``; the LM-O
        copy in ``shared/data`` has ``"mask_visib_derived"``).
    models_dir : str
        ``"models"`` or ``"models_eval"``.
    depth_dir, rgb_dir : str
    min_points : int
        Instances with fewer valid depth pixels in their mask are skipped
        (recorded in :attr:`skipped`), never raised.
    strategy, kind, exact
        Passed to :func:`geo6d.sample` (reference point, feature kind).
    max_sym_disc_step : float
        Discretisation of continuous symmetries (bop_toolkit's 0.01).
    dtype : float32 or float64
        Float dtype of the samples.
    with_rgb : bool
        Attach per-point colours (reads the RGB image).
    on_bad_file : "raise" or "skip"
        What a truncated / unreadable depth, mask or RGB image does.
    check_units : bool
        Check every instance's GT pose against its depth and mask
        (:func:`check_instance_units`: a wrong depth_scale, cam_t × 10, a transposed
        cam_R_m2c, cam_K × 2 raise :class:`UnitSlipError`); off only for data known to break
        the tolerances of :data:`UNIT_CHECK_TOLERANCES`.

    Examples
    --------
    >>> ds = BopDataset("lmo", mask_dir="mask_visib_derived")        # doctest: +SKIP
    >>> for inst in ds.iter_instances(scenes=[2]):                    # doctest: +SKIP
    ...     inst.sample.inputs, inst.sample.targets, inst.symmetries
    >>> ds.skipped[:3]                                                # doctest: +SKIP
    """

    def __init__(self, root, split: str = "test", *, mask_dir: str = "mask_visib", models_dir: str = "models",
                 depth_dir: str = "depth", rgb_dir: str = "rgb", min_points: int = 32, strategy: str = "mean",
                 kind: str = "geo6d", exact: bool = False, max_sym_disc_step: float = 0.01,
                 dtype=np.float64, with_rgb: bool = True, on_bad_file: str = "raise", check_units: bool = True):
        self.root = os.fspath(root)
        if not os.path.isdir(self.root):
            raise DataFileError(self.root, "expected a BOP dataset folder, got no such folder")
        self.check_units = bool(check_units)
        self.split, self.mask_dir, self.models_dir = split, mask_dir, models_dir
        self.depth_dir, self.rgb_dir = depth_dir, rgb_dir
        self.exact, self.max_sym_disc_step, self.with_rgb = bool(exact), float(max_sym_disc_step), bool(with_rgb)
        _validate_options(self, min_points, strategy, kind, dtype, on_bad_file)
        self.skipped: list[Skip] = []
        self._models: dict[int, ObjectModel] = {}
        self._scenes: dict[int, tuple] = {}
        self._models_info: dict[int, dict] | None = None

    # ---------------------------------------------------------------- models
    @property
    def models_info_path(self) -> str:
        return os.path.join(self.root, self.models_dir, "models_info.json")

    @property
    def models_info(self) -> dict[int, dict]:
        """``models_info.json`` keyed by integer obj_id (raw file values, mm)."""
        if self._models_info is None:
            path = self.models_info_path
            raw = read_json(path)
            if not isinstance(raw, dict) or not raw:
                raise DataFileError(path, f"expected a non-empty object keyed by obj_id, got {type(raw).__name__}")
            info = {}
            for k, v in raw.items():
                try:
                    oid = int(k)
                except ValueError as exc:
                    raise DataFileError(path, "expected integer obj_id keys", key=k) from exc
                d = require_key(v, "diameter", path, f" for object {k}")
                if isinstance(d, bool) or not isinstance(d, (int, float)):
                    raise DataFileError(path, f"expected a number, got {d!r}", key=f"{k} → diameter")
                check_diameter(float(d) * MM, path, f"{k} → diameter")
                info[oid] = v
            self._models_info = info
        return self._models_info

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.models_info)

    def model(self, obj_id: int) -> ObjectModel:
        """The object's points (m), diameter (m, from models_info), symmetries (m); cached."""
        obj_id = int(obj_id)
        if obj_id not in self._models:
            info = self.models_info.get(obj_id)
            if info is None:
                raise DataFileError(self.models_info_path, f"expected an entry for obj_id {obj_id}, got none",
                                    key=str(obj_id))
            path = os.path.join(self.root, self.models_dir, f"obj_{obj_id:06d}.ply")
            xyz, rgb = read_ply_vertices(path)
            pts = xyz * MM
            diameter = float(info["diameter"]) * MM
            own = metrics.diameter(pts)
            if not 0.9 <= own / diameter <= 1.1:
                raise UnitSlipError(
                    path, f"expected the model's extent ({own:.4g} m after mm → m) to match its models_info "
                    f"diameter ({diameter:.4g} m) within 10 %, got a ratio {own / diameter:.3g}; "
                    "are the model and models_info in the same unit (mm)? (a unit slip)")
            syms = symmetry_transforms(info, self.max_sym_disc_step, translation_scale=MM,
                                       path=self.models_info_path, obj_id=obj_id)
            self._models[obj_id] = ObjectModel(obj_id, f"obj_{obj_id:06d}", pts, diameter, is_symmetric(info),
                                               syms, rgb, path)
        return self._models[obj_id]

    # ---------------------------------------------------------------- scenes
    def scene_dir(self, scene_id: int) -> str:
        return os.path.join(self.root, self.split, f"{int(scene_id):06d}")

    def scene_ids(self) -> list[int]:
        base = os.path.join(self.root, self.split)
        if not os.path.isdir(base):
            raise DataFileError(base, f"expected a split folder '{self.split}', got no such folder")
        return sorted(int(d) for d in os.listdir(base) if re.fullmatch(r"\d+", d) and os.path.isdir(
            os.path.join(base, d)))

    def _scene(self, scene_id: int):
        scene_id = int(scene_id)
        if scene_id not in self._scenes:
            d = self.scene_dir(scene_id)
            if not os.path.isdir(d):
                raise DataFileError(d, "expected a scene folder, got no such folder")
            cam_path, gt_path = os.path.join(d, "scene_camera.json"), os.path.join(d, "scene_gt.json")
            info_path = os.path.join(d, "scene_gt_info.json")
            cam, gt = read_json(cam_path), read_json(gt_path)
            info = read_json(info_path) if os.path.isfile(info_path) else None
            for p, obj in ((cam_path, cam), (gt_path, gt), (info_path, info)):
                if obj is not None and not isinstance(obj, dict):
                    raise DataFileError(p, f"expected an object keyed by image id, got {type(obj).__name__}")
            self._scenes[scene_id] = (cam, gt, info, cam_path, gt_path, info_path)
        return self._scenes[scene_id]

    def image_ids(self, scene_id: int) -> list[int]:
        """Image ids annotated in ``scene_gt.json``, sorted."""
        _, gt, _, _, gt_path, _ = self._scene(scene_id)
        try:
            return sorted(int(k) for k in gt)
        except ValueError as exc:
            raise DataFileError(gt_path, "expected integer image-id keys") from exc

    @functools.cached_property
    def _root_camera(self) -> dict | None:
        p = os.path.join(self.root, "camera.json")
        return read_json(p) if os.path.isfile(p) else None

    def camera(self, scene_id: int, im_id: int) -> tuple[np.ndarray, float]:
        """``(K (3, 3), depth_scale)``: raw depth × depth_scale = mm."""
        cam, _, _, cam_path, _, _ = self._scene(scene_id)
        entry = require_key(cam, str(int(im_id)), cam_path)
        K = numeric(require_key(entry, "cam_K", cam_path, f" for image {im_id}"), (3, 3), cam_path,
                    f"{im_id} → cam_K")
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0 and K[2, 0] == 0):
            raise DataFileError(cam_path, f"expected a pinhole K [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}",
                                key=f"{im_id} → cam_K")
        if "depth_scale" in entry:
            scale = entry["depth_scale"]
            where = (cam_path, f"{im_id} → depth_scale")
        elif self._root_camera is not None and "depth_scale" in self._root_camera:
            scale = self._root_camera["depth_scale"]
            where = (os.path.join(self.root, "camera.json"), "depth_scale")
        else:
            raise DataFileError(cam_path, "expected a depth_scale here or in ROOT/camera.json, got none",
                                key=f"{im_id} → depth_scale")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
            raise DataFileError(where[0], f"expected a positive number, got {scale!r}", key=where[1])
        return K, float(scale)

    def gt(self, scene_id: int, im_id: int) -> list[GroundTruth]:
        """The image's annotated instances in metres, rotations re-orthonormalised."""
        from geo6d import orthonormalize
        from geo6d._validate import rotation_deviation

        _, gt, info, _, gt_path, info_path = self._scene(scene_id)
        items = require_key(gt, str(int(im_id)), gt_path)
        if not isinstance(items, list):
            raise DataFileError(gt_path, f"expected a list of instances, got {type(items).__name__}", key=str(im_id))
        infos = info.get(str(int(im_id))) if info is not None else None
        if infos is not None and (not isinstance(infos, list) or len(infos) != len(items)):
            raise DataFileError(info_path, f"expected {len(items)} entries like scene_gt.json, got "
                                f"{len(infos) if isinstance(infos, list) else type(infos).__name__}", key=str(im_id))
        out = []
        for g, item in enumerate(items):
            ctx = f" for image {im_id}, instance {g}"
            key = f"{im_id}[{g}]"
            oid = require_key(item, "obj_id", gt_path, ctx)
            R_raw = numeric(require_key(item, "cam_R_m2c", gt_path, ctx), (3, 3), gt_path, key + " → cam_R_m2c")
            t = numeric(require_key(item, "cam_t_m2c", gt_path, ctx), (3,), gt_path, key + " → cam_t_m2c") * MM
            dev = rotation_deviation(R_raw)
            if dev > 0.1 or np.linalg.det(R_raw) < 0:
                raise DataFileError(gt_path, f"expected a rotation matrix, got max |RᵀR − I| = {dev:.3g}",
                                    key=key + " → cam_R_m2c")
            check_tz(t, gt_path, key + " → cam_t_m2c")
            extra = {}
            if infos is not None:
                gi = infos[g] if isinstance(infos[g], dict) else {}
                bo, bv = gi.get("bbox_obj"), gi.get("bbox_visib")
                extra = dict(bbox_obj=tuple(bo) if bo is not None else None,
                             bbox_visib=tuple(bv) if bv is not None else None,
                             visib_fract=gi.get("visib_fract"), px_count_visib=gi.get("px_count_visib"))
            out.append(GroundTruth(g, int(oid), orthonormalize(R_raw), t, dev, **extra))
        return out

    # ---------------------------------------------------------------- frames
    def _image_path(self, scene_id: int, folder: str, im_id: int) -> str | None:
        base = os.path.join(self.scene_dir(scene_id), folder, f"{int(im_id):06d}")
        for ext in (".png", ".jpg", ".tif"):
            if os.path.isfile(base + ext):
                return base + ext
        return None

    def instances(self, scene_id: int, image: int | None = None) -> list[Instance]:
        """All kept instances of one image (or of every image of the scene when ``image`` is None).

        Skipped instances are appended to :attr:`skipped`.
        """
        ims = self.image_ids(scene_id) if image is None else [int(image)]
        out: list[Instance] = []
        for im in ims:
            out.extend(self._frame_instances(int(scene_id), im))
        return out

    def iter_instances(self, scenes: Iterable[int] | None = None, images: Iterable[int] | None = None,
                       obj_ids: Iterable[int] | None = None, *, progress: bool | str = False) -> Iterator[Instance]:
        """Iterate kept instances over scenes (default: all of the split) and images (default: all).

        ``obj_ids`` restricts the objects; other objects are not read at all.
        ``progress``: a tqdm bar over the images on stderr — ``False`` (default) off,
        ``True`` on when stderr is a terminal, ``"force"`` on always (:func:`geo6d._progress.progress_bar`).
        """
        objs = None if obj_ids is None else {int(o) for o in obj_ids}
        scenes = self.scene_ids() if scenes is None else list(scenes)
        images = None if images is None else list(images)
        frames = ((int(s), int(im)) for s in scenes for im in (self.image_ids(s) if images is None else images))
        total = None
        if progress is not False:  # counting the images reads every scene's scene_gt.json first
            frames = list(frames)
            total = len(frames)
        for s, im in progress_bar(frames, total=total, unit="image", desc=f"{os.path.basename(self.root)}/{self.split}",
                                  progress=progress):
            yield from self._frame_instances(s, im, objs)

    def _skip(self, rec: Skip) -> None:
        self.skipped.append(rec)
        log.info("skipped %s image %s instance %s (obj %s): %s %s", rec.scene_id, rec.im_id, rec.gt_index,
                 rec.obj_id, rec.reason, rec.detail)

    def _frame_instances(self, scene_id: int, im_id: int, objs: set | None = None) -> list[Instance]:
        gts = [g for g in self.gt(scene_id, im_id) if objs is None or g.obj_id in objs]
        if not gts:
            return []
        frame = f"{self.split}/{scene_id:06d}/{im_id:06d}"

        def ids(g):
            return dict(scene_id=scene_id, im_id=im_id, gt_index=g.gt_index, obj_id=g.obj_id)

        depth_path = self._image_path(scene_id, self.depth_dir, im_id)
        if depth_path is None:
            for g in gts:
                self._skip(Skip(**ids(g), reason="no depth", detail=f"no {self.depth_dir}/{im_id:06d}.png",
                                frame=frame))
            return []
        mask_root = os.path.join(self.scene_dir(scene_id), self.mask_dir)
        if not os.path.isdir(mask_root):
            raise DataFileError(mask_root, f"expected a mask folder '{self.mask_dir}' in the scene, got none; "
                                "pass mask_dir= (e.g. 'mask_visib_derived')")
        K, depth_scale = self.camera(scene_id, im_id)
        try:
            depth = read_depth(depth_path, depth_scale * MM, "depth_scale (scene_camera.json)")
            rgb_path = self._image_path(scene_id, self.rgb_dir, im_id) if self.with_rgb else None
            rgb = read_rgb(rgb_path) if rgb_path is not None else None
            if rgb is not None and rgb.shape[:2] != depth.shape:
                raise DataFileError(rgb_path, f"expected the size of the depth image {depth.shape}, "
                                    f"got {rgb.shape[:2]}")
        except DataFileError as exc:
            if self.on_bad_file == "raise" or isinstance(exc, UnitSlipError):
                raise
            for g in gts:
                self._skip(Skip(**ids(g), reason="bad file", detail=str(exc), frame=frame))
            return []
        out = []
        for g in gts:
            mpath = os.path.join(mask_root, f"{im_id:06d}_{g.gt_index:06d}.png")
            if not os.path.isfile(mpath):
                self._skip(Skip(**ids(g), reason="no mask", detail=f"no {self.mask_dir}/{os.path.basename(mpath)}",
                                frame=frame))
                continue
            try:
                mask = read_mask(mpath, depth.shape)
            except DataFileError as exc:
                if self.on_bad_file == "raise":
                    raise
                self._skip(Skip(**ids(g), reason="bad file", detail=str(exc), frame=frame))
                continue
            res = make_instance(self, depth_m=depth, K=K, mask=mask, R=g.R, t=g.t, rgb_img=rgb,
                                model=self.model(g.obj_id), ids=ids(g), bbox=g.bbox_visib,
                                visib_fract=g.visib_fract, frame=frame,
                                where=(os.path.join(self.scene_dir(scene_id), "scene_gt.json"),
                                       f"{im_id}[{g.gt_index}]"), names=_BOP_NAMES)
            if isinstance(res, Skip):
                self._skip(res)
            else:
                out.append(res)
        return out
