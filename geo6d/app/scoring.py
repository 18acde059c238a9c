"""Score anyone's BOP19 results against a BOP dataset's ground truth (``geo6d score``).

:func:`score_results` follows the BOP 2019 evaluation (bop_toolkit ``eval_calc_errors.py``,
``eval_calc_scores.py``, ``pose_matching.py``, ``score.py``), in metres:

* **Targets**: the entries of ``test_targets_bop19.json`` (:func:`geo6d.readers.targets.read_targets`), each
  ``(scene_id, im_id, obj_id, inst_count)``; the valid GT instances of a target are the
  ``inst_count`` most visible ones of the object in the image (``visib_fract``,
  bop_toolkit's ``visib_gt_min = -1``).  Without a targets file: every GT instance with
  ``visib_fract ≥ 0.1``, which is how BOP builds that file.  Targets of an image without a
  depth file are not scored when VSD is computed (recorded in ``skipped``).
* **Estimates**: per (scene, image, object), the ``inst_count`` best-scored rows
  (ties keep file order).  A target left without an estimate is a failure (error +inf).
* **Errors** of every kept estimate against every valid GT instance of its object:
  ADD(S) (:func:`geo6d.metrics.add_s` with the dataset's symmetric flag), ADD-S
  (:func:`geo6d.metrics.adds`), MSSD, MSPD (:mod:`geo6d.metrics.bop19`, over the
  dataset's discretised symmetries) and VSD (the model rendered alone in both poses by
  the Open3D ray caster, :func:`geo6d.sim.render.render`, against the test depth).
* **Recalls** (BOP's): for every threshold, the estimates of an (image, object) are
  matched greedily in order of decreasing score, each to the unmatched valid GT instance
  with the smallest error below the threshold; recall = matches / targets over all targets
  (pooled), averaged over the thresholds (MSSD θ = 0.05 … 0.5 × diameter, MSPD θ =
  5 … 50 px × width / 640, VSD over τ × θ); **AR** = the mean of the three.
* **Per-target errors** (and ADD(S)-0.1d, ADD-S AUC (VOCap, 0 … 0.1 m) on them): each
  metric assigns the kept estimates to the valid GT instances smallest error first; with
  one instance per object and image (LM-O) a target's error is the smallest among its
  kept estimates, below a threshold exactly when BOP's matching succeeds there.

**As the official evaluation, by default**: the GT rotations and the estimates' rotations
are used as stored (``cam_R_m2c`` and the CSV's R; LM-O's annotations are off SO(3) by up to
2e-3, and MSSD, MSPD and VSD apply the matrices as given), and the thresholds are formed as
bop_toolkit forms them (:data:`geo6d.metrics.bop19.MSSD_FRACTIONS` …) and compared, strictly,
with the normalised errors (MSSD / diameter, MSPD × 640 / width), as ``eval_calc_scores.py``
does.  ``orthonormalize=True`` replaces both by their nearest rotations first (a different
number: not BOP's).  ADD(S) and ADD-S (geo6d's, not BOP's) always use the nearest rotations.
A rotation off SO(3) by more than 0.1 is an error.  The targets of an image without a depth
file are never scored (with or without VSD: the target set does not depend on ``vsd``; they
are listed in ``skipped``).  Open3D is imported only when VSD is computed.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .._progress import progress_bar

from .. import metrics
from ..metrics import bop19
from ..readers.bop import MM, read_json
from ..readers.images import DataFileError, read_depth
from ..readers.targets import Target, read_targets

__all__ = ["TargetScore", "ScoreResult", "score_results", "VISIB_GT_MIN",
           "STORED_ROTATION_TOL"]

#: Below this many targets an object's ADD-S AUC is marked in the table (VOCap's right-end rule).
FEW_TARGETS = 10

#: Minimum visible fraction of a GT instance to be a target when no targets file is given.
VISIB_GT_MIN = 0.1

_METRICS = ("add_s", "adds", "mssd", "mspd", "vsd")


# --------------------------------------------------------------------------- targets


def _targets_from_gt(dataset) -> list[Target]:
    """BOP's rule for building the targets: GT instances with visib_fract ≥ 0.1, counted."""
    out = []
    for s in dataset.scene_ids():
        for im in dataset.image_ids(s):
            counts: dict[int, int] = {}
            for g in dataset.gt(s, im):
                if g.visib_fract is None:
                    raise DataFileError(os.path.join(dataset.scene_dir(s), "scene_gt_info.json"),
                                        "expected visib_fract for every GT instance (to choose the targets), "
                                        "got none; pass a targets file", key=f"{im}[{g.gt_index}]")
                if g.visib_fract >= VISIB_GT_MIN:
                    counts[g.obj_id] = counts.get(g.obj_id, 0) + 1
            out.extend(Target(s, im, o, n) for o, n in sorted(counts.items()))
    return out


def _as_targets(targets) -> list[Target]:
    if isinstance(targets, (str, os.PathLike)):
        return read_targets(targets)
    out = []
    for i, t in enumerate(targets):
        if isinstance(t, Target):
            out.append(t)
        elif isinstance(t, dict):
            try:
                out.append(Target(*(int(t[k]) for k in ("scene_id", "im_id", "obj_id", "inst_count"))))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"expected targets[{i}] with integer scene_id, im_id, obj_id, inst_count, "
                                 f"got {t!r:.80}") from exc
        else:
            raise TypeError(f"expected targets as a path, Targets or dicts, got {type(t).__name__} at [{i}]")
    return out


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class TargetScore:
    """The errors of one valid GT instance (a target), metres / pixels; +inf = no estimate.

    ``vsd`` holds one error per τ; ``est_index`` is the index in ``results`` of the estimate
    assigned by MSSD (-1: none), ``score`` its confidence (NaN: none).
    """

    scene_id: int
    im_id: int
    obj_id: int
    gt_index: int
    visib_fract: float | None
    est_index: int
    score: float
    add_s: float
    adds: float
    mssd: float
    mspd: float
    vsd: tuple | None


@dataclass(frozen=True)
class ScoreResult:
    """What :func:`score_results` returns.  Recalls are fractions in [0, 1].

    Attributes
    ----------
    targets : tuple of TargetScore
    skipped : tuple of (scene_id, im_id, obj_id, reason)
    diameters : {obj_id: diameter (m)}
    names : {obj_id: display name}
    add_s_accuracy : geo6d.metrics.Summary — ADD(S) < 0.1 d per object, pooled, class mean
    adds_auc : geo6d.metrics.Summary — ADD-S AUC (VOCap, percent, 0 … ``max_threshold`` m)
    recall_mssd, recall_mspd, recall_vsd : float (``recall_vsd`` None without VSD)
    per_object : {obj_id: {"mssd", "mspd", "vsd", "ar", "targets"}}
    ar : float or None — (VSD + MSSD + MSPD) / 3
    n_results, n_considered : rows given; rows kept as the best-scored of a target
    settings : dict of what was used (models folder, δ, τ, thresholds, targets)
    """

    targets: tuple
    skipped: tuple
    diameters: dict
    names: dict
    add_s_accuracy: Any
    adds_auc: Any
    recall_mssd: float
    recall_mspd: float
    recall_vsd: float | None
    ar: float | None
    per_object: dict
    n_results: int
    n_considered: int
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (+inf errors become ``null``)."""
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "settings": self.settings,
            "n_results": self.n_results, "n_considered": self.n_considered, "n_targets": len(self.targets),
            "ar": num(self.ar), "recall_vsd": num(self.recall_vsd), "recall_mssd": num(self.recall_mssd),
            "recall_mspd": num(self.recall_mspd),
            "add_s_0.1d": {"per_object": {str(k): v for k, v in self.add_s_accuracy.per_object.items()},
                           "class_mean": self.add_s_accuracy.class_mean, "pooled": self.add_s_accuracy.pooled},
            "adds_auc": {"per_object": {str(k): v for k, v in self.adds_auc.per_object.items()},
                         "class_mean": self.adds_auc.class_mean, "pooled": self.adds_auc.pooled},
            "per_object": {str(k): {kk: num(vv) if kk != "targets" else vv for kk, vv in v.items()}
                           for k, v in self.per_object.items()},
            "diameters_m": {str(k): v for k, v in self.diameters.items()},
            "targets": [{"scene_id": t.scene_id, "im_id": t.im_id, "obj_id": t.obj_id, "gt_index": t.gt_index,
                         "visib_fract": t.visib_fract, "est_index": t.est_index,
                         "score": None if math.isnan(t.score) else t.score,
                         "add_s": num(t.add_s), "adds": num(t.adds), "mssd": num(t.mssd), "mspd": num(t.mspd),
                         "vsd": None if t.vsd is None else [num(v) for v in t.vsd]} for t in self.targets],
            "skipped": [{"scene_id": s, "im_id": i, "obj_id": o, "reason": r} for s, i, o, r in self.skipped],
        }

    def table(self) -> str:
        """Per object: targets, ADD(S)-0.1d, MSSD / MSPD / VSD recalls and AR, in percent."""
        def pct(x):
            return "-" if x is None else f"{100 * x:.1f}"

        head = ["Object", "N", "ADD(S)-0.1d", "ADD-S AUC", "MSSD", "MSPD", "VSD", "AR"]
        rows = []
        few = [oid for oid, po in self.per_object.items() if po["targets"] < FEW_TARGETS]
        for oid, po in self.per_object.items():
            auc = f"{self.adds_auc.per_object[oid]:.1f}" + ("*" if oid in few else "")
            rows.append([self.names.get(oid, str(oid)), str(po["targets"]), pct(self.add_s_accuracy.per_object[oid]),
                         auc, pct(po["mssd"]), pct(po["mspd"]),
                         pct(po["vsd"]), pct(po["ar"])])
        mean = ["Mean", str(len(self.targets)), pct(self.add_s_accuracy.class_mean),
                f"{self.adds_auc.class_mean:.1f}", "", "", "", ""]
        all_ = ["All (BOP)", str(len(self.targets)), pct(self.add_s_accuracy.pooled), f"{self.adds_auc.pooled:.1f}",
                pct(self.recall_mssd), pct(self.recall_mspd), pct(self.recall_vsd), pct(self.ar)]
        table = [head] + rows + [mean, all_]
        w = [max(len(r[c]) for r in table) for c in range(len(head))]

        def line(r):
            return "  ".join(x.ljust(w[c]) if c == 0 else x.rjust(w[c]) for c, x in enumerate(r))

        rule = "-" * (sum(w) + 2 * (len(w) - 1))
        out = [line(head), rule] + [line(r) for r in rows] + [rule, line(mean), line(all_)]
        out.append("ADD(S)-0.1d and recalls in %; 'Mean' = mean over objects, 'All' = pooled over targets "
                   "(BOP's recall and AR); ADD-S AUC: VOCap, 0-0.1 m")
        if few:
            out.append(f"* fewer than {FEW_TARGETS} targets: VOCap's AUC (the area under the accuracy curve closed "
                       "at its right end) is 100.0 for one error below the end; read the pooled value")
        if self.skipped:
            out.append(f"{len(self.skipped)} target(s) not scored (e.g. {self.skipped[0][3]})")
        return "\n".join(out)


# --------------------------------------------------------------------------- matching


def _matches(err: np.ndarray, th: float) -> int:
    """BOP's greedy matching of one (image, object): estimates (rows, by decreasing score)
    each take the unmatched GT (column) with the smallest error strictly below ``th``."""
    taken = np.zeros(err.shape[1], dtype=bool)
    n = 0
    for row in err:
        cand = np.where(taken, np.inf, row)
        if cand.size and cand.min() < th:
            taken[int(np.argmin(cand))] = True
            n += 1
    return n


def _assign(err: np.ndarray) -> np.ndarray:
    """Threshold-free assignment for the per-target errors: (G,) estimate row per GT column
    (-1: none), smallest error first (ties: the better-scored estimate).

    With one valid GT instance this gives it the smallest error among the kept estimates,
    which is below a threshold exactly when BOP's greedy matching matches it at that
    threshold; so :func:`geo6d.metrics.bop19.bop_recall` of the per-target errors is BOP's
    recall whenever each (image, object) has one instance.
    """
    E, G = err.shape
    out = np.full(G, -1, dtype=np.int64)
    used = np.zeros(E, dtype=bool)
    order = np.lexsort((np.arange(E * G) // max(G, 1), err.reshape(-1)))  # by error, then by row
    for flat in order:
        r, g = divmod(int(flat), G)
        if not used[r] and out[g] < 0:
            out[g], used[r] = r, True
    return out


# --------------------------------------------------------------------------- rendering


def _window(points: np.ndarray, poses, K: np.ndarray, W: int, H: int):
    """Pixel box (x0, y0, x1, y1), end exclusive, holding the projections of the model under
    all ``poses``; the whole image if a point is at or behind the camera plane."""
    lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    for R, t in poses:
        X = points @ R.T + t
        if not np.all(X[:, 2] > 0):
            return 0, 0, W, H
        uv = (X[:, :2] / X[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        uv[:, 0] += K[0, 1] * X[:, 1] / X[:, 2]
        lo, hi = np.minimum(lo, uv.min(axis=0)), np.maximum(hi, uv.max(axis=0))
    x0, y0 = (max(0, int(math.floor(v)) - 1) for v in lo)
    x1, y1 = min(W, int(math.ceil(hi[0])) + 2), min(H, int(math.ceil(hi[1])) + 2)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def _vsd_pair(mesh, Re, te, Rg, tg, depth, K, diameter, delta, taus) -> np.ndarray:
    """VSD of one (estimate, GT) pair, rendered in the box that holds both projections."""
    from ..sim.render import crop_intrinsics, render

    H, W = depth.shape
    box = _window(mesh.vertices, [(Re, te), (Rg, tg)], K, W, H)
    if box is None:  # neither pose is seen in the image: nothing visible, error 1
        return np.ones(len(taus))
    x0, y0, x1, y1 = box
    Kc = crop_intrinsics(K, x0, y0)
    # the matrices as given (as stored, like BOP's renderer), up to STORED_ROTATION_TOL
    d_est = render([mesh], [(Re, te)], Kc, x1 - x0, y1 - y0, rotation_tol=STORED_ROTATION_TOL).depth
    d_gt = render([mesh], [(Rg, tg)], Kc, x1 - x0, y1 - y0, rotation_tol=STORED_ROTATION_TOL).depth
    return bop19.vsd(d_est, d_gt, depth[y0:y1, x0:x1], diameter, K=Kc, delta=delta, taus=taus)


# --------------------------------------------------------------------------- scoring


#: The largest max |RᵀR − I| of a stored rotation that is scored (as stored, or orthonormalised).
STORED_ROTATION_TOL = 0.1


def _nearest(R: np.ndarray) -> np.ndarray:
    """The nearest rotation; a rotation as exact as the metrics ask for is kept bit for bit."""
    from geo6d import orthonormalize
    from geo6d._validate import ROTATION_TOL, rotation_deviation

    return R if rotation_deviation(R) <= ROTATION_TOL[np.dtype(np.float64)] else orthonormalize(R)


def _rotation(R: Any, i: int) -> np.ndarray:
    from geo6d._validate import rotation_deviation

    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"expected results[{i}].R a finite (3, 3) rotation, got shape {R.shape}")
    dev = rotation_deviation(R)
    if dev > STORED_ROTATION_TOL or np.linalg.det(R) <= 0:
        raise ValueError(f"expected results[{i}].R a rotation matrix, got max |RᵀR − I| = {dev:.3g}, "
                         f"det {np.linalg.det(R):.3f}")
    return R


def _rows(results: Sequence) -> list[tuple]:
    out = []
    for i, r in enumerate(results):
        try:
            ids = (int(r.scene_id), int(r.im_id), int(r.obj_id))
            score = float(r.score)
            t = np.asarray(r.t, dtype=np.float64).reshape(-1)
        except (AttributeError, TypeError, ValueError) as exc:
            raise TypeError(f"expected results[{i}] with scene_id, im_id, obj_id, score, R, t "
                            f"(a geo6d.readers.bop.Result), got {type(r).__name__}") from exc
        if t.shape != (3,) or not np.all(np.isfinite(t)) or not math.isfinite(score):
            raise ValueError(f"expected results[{i}] with a finite score and t (3,) in metres, got score {score}, "
                             f"t {t.tolist()}")
        R = _rotation(r.R, i)
        out.append((*ids, score, R, t, i, _nearest(R)))
    return out


def _stored(g) -> np.ndarray:
    """A GT instance's rotation as stored (the nearest rotation when the reader kept none)."""
    return g.R if g.R_stored is None else np.asarray(g.R_stored, dtype=np.float64)


def _image_width(dataset, scene_id: int, im_id: int, depth) -> int:
    if depth is not None:
        return int(depth.shape[1])
    cam = os.path.join(dataset.root, "camera.json")
    if os.path.isfile(cam):
        w = read_json(cam).get("width")
        if isinstance(w, int) and not isinstance(w, bool) and w > 0:
            return w
    raise DataFileError(cam, "expected the image width (camera.json 'width') for the MSPD thresholds, got none")


def _depth_path(dataset, scene_id: int, im_id: int) -> str | None:
    base = os.path.join(dataset.scene_dir(scene_id), dataset.depth_dir, f"{int(im_id):06d}")
    for ext in (".png", ".tif"):
        if os.path.isfile(base + ext):
            return base + ext
    return None


def _pair_errors(ests, valid, model, K, depth, meshes: dict, orthonormalize: bool, delta, taus):
    """Every metric's error of every kept estimate (rows) against every valid GT instance
    (columns): ``{metric: (E, G)}`` and the VSD errors ``(E, G, T)`` (1 where not computed: ``depth``
    None)."""
    E, G = len(ests), len(valid)
    err = {m: np.full((E, G), np.inf) for m in _METRICS if m != "vsd"}
    err_vsd = np.ones((E, G, taus.size))
    if not E:
        return err, err_vsd
    # BOP's metrics: the matrices as stored (unless orthonormalize); ADD(S), ADD-S: rotations
    Rn = np.stack([r[7] for r in ests for _ in valid])
    Rgn = np.stack([g.R for _ in ests for g in valid])
    Re = Rn if orthonormalize else np.stack([r[4] for r in ests for _ in valid])
    Rg = Rgn if orthonormalize else np.stack([_stored(g) for _ in ests for g in valid])
    te = np.stack([r[5] for r in ests for _ in valid])
    tg = np.stack([g.t for _ in ests for g in valid])
    pts = model.points
    err["add_s"] = metrics.add_s(Rn, te, Rgn, tg, pts, bool(model.symmetric)).reshape(E, G)
    err["adds"] = metrics.adds(Rn, te, Rgn, tg, pts).reshape(E, G)
    tol = dict(rotation_tol=STORED_ROTATION_TOL)
    err["mssd"] = bop19.mssd(Re, te, Rg, tg, pts, model.symmetries, **tol).reshape(E, G)
    err["mspd"] = bop19.mspd(Re, te, Rg, tg, pts, model.symmetries, K, **tol).reshape(E, G)
    if depth is not None:
        if model.obj_id not in meshes:
            from ..sim.objects import load_mesh

            meshes[model.obj_id] = load_mesh(model.path, "mm")
        for a in range(E):
            for b in range(G):
                k = a * G + b
                err_vsd[a, b] = _vsd_pair(meshes[model.obj_id], Re[k], te[k], Rg[k], tg[k], depth, K,
                                          model.diameter, delta, taus)
    return err, err_vsd


def _count_matches(h: dict, err: dict, err_vsd: np.ndarray, diameter: float, width: int, vsd: bool) -> None:
    """Add one target's BOP matches (greedy, per threshold) to the object's counts ``h``: the errors
    normalised and compared with the thresholds as ``eval_calc_scores.py`` does."""
    mssd_n, mspd_n = err["mssd"] / diameter, err["mspd"] * (640.0 / width)
    for j, th in enumerate(bop19.MSSD_FRACTIONS):
        h["mssd"][j] += _matches(mssd_n, th)
    for j, th in enumerate(bop19.MSPD_PIXELS):
        h["mspd"][j] += _matches(mspd_n, th)
    if vsd:
        for a in range(err_vsd.shape[2]):
            for j, th in enumerate(bop19.VSD_THRESHOLDS):
                h["vsd"][a, j] += _matches(err_vsd[:, :, a], th)


def score_results(results: Sequence, dataset, *, targets: Any = None, vsd: bool = True,
                  delta: float = bop19.VSD_DELTA, taus: Any = bop19.VSD_TAUS, max_threshold: float = 0.1,
                  orthonormalize: bool = False, progress: bool | str = False) -> ScoreResult:
    """Score BOP19 result rows against ``dataset``'s ground truth (see the module docstring).

    Parameters
    ----------
    results : sequence of :class:`geo6d.readers.bop.Result` (or rows with scene_id, im_id,
        obj_id, score, R (3, 3), t (3,) **metres**)
    dataset : :class:`geo6d.readers.BopDataset` — its split, models folder (BOP evaluates with
        ``models_eval``), depth folder
    targets : path of ``test_targets_bop19.json``, or a list of :class:`Target` / dicts;
        None: every GT instance with ``visib_fract ≥ 0.1``
    vsd : bool — compute VSD (renders with Open3D, needs the depth images); without it
        ``recall_vsd`` and ``ar`` are None
    delta : float, metres — VSD visibility tolerance (BOP19: 0.015)
    taus : (T,) VSD misalignment tolerances, fractions of the diameter (BOP19: 0.05 … 0.5)
    max_threshold : float, metres — upper end of the ADD-S AUC
    orthonormalize : bool — score the nearest rotations of the GT and the estimates instead
        of the matrices as stored (default False: as the official evaluation)
    progress : False, True (when stderr is a terminal) or "force" — a tqdm bar over the images

    Returns
    -------
    ScoreResult
    """
    for name, flag in (("vsd", vsd), ("orthonormalize", orthonormalize)):
        if not isinstance(flag, bool):
            raise TypeError(f"expected a bool for '{name}', got {type(flag).__name__}")
    delta = float(delta)
    if not (math.isfinite(delta) and delta > 0):
        raise ValueError(f"expected a finite positive 'delta' (metres), got {delta}")
    taus = np.asarray(bop19._thresholds(taus, "taus"))
    rows = _rows(results)
    tlist = _targets_from_gt(dataset) if targets is None else _as_targets(targets)
    by_image: dict[tuple, list[Target]] = {}
    for t in tlist:
        by_image.setdefault((t.scene_id, t.im_id), []).append(t)
    est_by: dict[tuple, list] = {}
    for r in rows:
        est_by.setdefault(r[:3], []).append(r)

    scored: list[TargetScore] = []
    skipped: list[tuple] = []
    # per object: matched counts per threshold (summed over images) and target counts
    hits: dict[int, dict[str, np.ndarray]] = {}
    n_tar: dict[int, int] = {}
    meshes: dict[int, Any] = {}
    n_considered = 0
    keys = sorted(by_image)
    for scene_id, im_id in progress_bar(keys, total=len(keys), desc="score", unit="image", progress=progress):
        gts = dataset.gt(scene_id, im_id)
        K, depth_scale = dataset.camera(scene_id, im_id)
        depth = None
        path = _depth_path(dataset, scene_id, im_id)
        if path is None:  # in either mode: the target set must not depend on vsd
            skipped.extend((scene_id, im_id, t.obj_id, "no depth file") for t in by_image[(scene_id, im_id)])
            continue
        if vsd:
            depth = read_depth(path, depth_scale * MM, "depth_scale (scene_camera.json)")
        width = _image_width(dataset, scene_id, im_id, depth)
        for tgt in by_image[(scene_id, im_id)]:
            oid = tgt.obj_id
            cands = [g for g in gts if g.obj_id == oid]
            # the inst_count most visible instances are the valid GT (bop_toolkit, visib_gt_min = -1)
            cands.sort(key=lambda g: -(g.visib_fract if g.visib_fract is not None else 0.0))
            valid = cands[:tgt.inst_count]
            if not valid:
                skipped.append((scene_id, im_id, oid, "no GT instance of the object"))
                continue
            model = dataset.model(oid)
            ests = sorted(est_by.get((scene_id, im_id, oid), []), key=lambda r: -r[3])[:tgt.inst_count]
            n_considered += len(ests)
            err, err_vsd = _pair_errors(ests, valid, model, K, depth if vsd else None, meshes, orthonormalize,
                                        delta, taus)
            n_tar[oid] = n_tar.get(oid, 0) + len(valid)
            _count_matches(hits.setdefault(oid, {"mssd": np.zeros(10), "mspd": np.zeros(10),
                                                 "vsd": np.zeros((taus.size, bop19.VSD_THRESHOLDS.size))}),
                           err, err_vsd, model.diameter, width, vsd)
            # per-target errors: each metric's assignment, smallest error first
            picks = {m: _assign(err[m]) for m in err}
            pick_vsd = _assign(err_vsd.mean(axis=2))
            for b, g in enumerate(valid):
                def e_of(m):
                    a = picks[m][b]
                    return float(err[m][a, b]) if a >= 0 else math.inf

                a_m, a_v = picks["mssd"][b], pick_vsd[b]
                vs = None
                if vsd:
                    vs = tuple(float(x) for x in err_vsd[a_v, b]) if a_v >= 0 else tuple([math.inf] * taus.size)
                scored.append(TargetScore(
                    scene_id, im_id, oid, g.gt_index, g.visib_fract,
                    int(ests[a_m][6]) if a_m >= 0 else -1, float(ests[a_m][3]) if a_m >= 0 else math.nan,
                    e_of("add_s"), e_of("adds"), e_of("mssd"), e_of("mspd"), vs))

    return _summarise(dataset, scored, skipped, hits, n_tar, vsd, taus, delta, max_threshold, targets,
                      len(rows), n_considered, orthonormalize)


def _summarise(dataset, scored, skipped, hits, n_tar, vsd, taus, delta, max_threshold, targets, n_rows,
               n_considered, orthonormalize) -> ScoreResult:

    objs = sorted(n_tar)
    diameters = {o: float(dataset.model(o).diameter) for o in objs}
    labels = np.array([t.obj_id for t in scored], dtype=np.int64)
    add_s = np.array([t.add_s for t in scored], dtype=np.float64)
    adds = np.array([t.adds for t in scored], dtype=np.float64)
    acc = metrics.accuracy(add_s, diameters, 0.1, labels=labels, check_units=False)  # metres by construction
    auc = metrics.auc_vocap(adds, max_threshold, labels=labels, check_units=False)
    total = sum(n_tar.values())

    def pooled(m):
        if total == 0:
            return 0.0
        return float(np.mean(sum(hits[o][m] for o in objs) / total))

    per_object = {}
    for o in objs:
        rec = {m: float(np.mean(hits[o][m] / n_tar[o])) for m in ("mssd", "mspd")}
        rec["vsd"] = float(np.mean(hits[o]["vsd"] / n_tar[o])) if vsd else None
        rec["ar"] = bop19.average_recall(rec["vsd"], rec["mssd"], rec["mspd"]) if vsd else None
        rec["targets"] = n_tar[o]
        per_object[o] = rec
    r_mssd, r_mspd = pooled("mssd"), pooled("mspd")
    r_vsd = pooled("vsd") if vsd else None
    ar = bop19.average_recall(r_vsd, r_mssd, r_mspd) if vsd else None
    settings = {
        "split": dataset.split, "models_dir": dataset.models_dir,
        "targets": (os.fspath(targets) if isinstance(targets, (str, os.PathLike))
                    else f"GT instances with visib_fract >= {VISIB_GT_MIN}" if targets is None else "given list"),
        "vsd": vsd, "vsd_delta_m": delta, "vsd_taus": [float(x) for x in taus],
        "vsd_thresholds": [float(x) for x in bop19.VSD_THRESHOLDS],
        "mssd_fractions": [float(x) for x in bop19.MSSD_FRACTIONS],
        "mspd_pixels_at_640": [float(x) for x in bop19.MSPD_PIXELS],
        "adds_auc_max_m": max_threshold,
        "rotations": "orthonormalised" if orthonormalize else "as stored (BOP's evaluation)",
    }
    names = dataset.display_names
    return ScoreResult(tuple(scored), tuple(skipped), diameters, {o: names.get(o, str(o)) for o in objs},
                       acc, auc, r_mssd, r_mspd, r_vsd, ar, per_object, n_rows, n_considered, settings)
