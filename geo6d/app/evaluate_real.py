"""``geo6d eval CKPT --bop-root DIR`` / ``--ycbv-root DIR``: a trained checkpoint on real frames.

Each annotated instance of the chosen frames is read by
:class:`geo6d.readers.BopDataset` / :class:`geo6d.readers.YcbvDataset` (metres,
re-orthonormalised ground truth) and turned into the network input **exactly
as the checkpoint's training crops were built** (:func:`crop_rule` reads the rule from the
saved config, for every benchmark: synthetic points, LM-O-like grids, real BOP / YCB-V
frames), by :func:`geo6d.nn.data.instance_input`:

* global host — points: the back-projected mask pixels with valid depth, subsampled without
  replacement to the training ``n_points`` (all of them when fewer), padded
  with ``(1, 1, 1)`` and ``mask = False`` (:func:`build_crop`); dense host — the
  ``grid_side²`` resized crop around the visible mask's box (:func:`geo6d.sim.grid.crop_to_grid`);
* rgb: the colour of each kept point in [0, 1] (read only when the model uses it);
* roi: ``(u_min, v_min, u_max, v_max)`` of the visible mask, max inclusive, in
  the pixels of the frame's ``K`` (training: the visible mask's box in the
  pixels of its ``K``); the reference point ``t0`` is then the model's own
  (``config.strategy``, computed inside :class:`geo6d.nn.Geo6D`);
* instances with fewer valid points than the training crops' minimum
  are skipped by the reader (reason ``"too few points"``).

Objects.  The network is not object-conditioned, but it was trained on some
objects only: a checkpoint trained with ``--models-dir`` carries its BOP
``obj_ids`` (and diameters) through the saved data config.  An instance is
evaluated when its id is one of them *and* the diameters agree within 5 %
(ids alone would pair, e.g., LM-O's driller 8 with YCB-V's gelatin box 8);
otherwise it is skipped with reason ``"object not in checkpoint"``.
``all_objects=True`` evaluates every instance (cross-object / plumbing runs).
YCB-V native class indices are compared as BOP ycbv obj_ids (the same numbers);
note that BOP's ycbv models are in a re-centred frame, so a model trained on
them is not scored correctly against the native poses.

Scores (:mod:`geo6d.metrics`, float64, the predicted rotation projected onto
SO(3) first): per instance ADD, ADD-S (``direction``) and ADD(S) =
:func:`geo6d.metrics.add_s` with the symmetric flag from the dataset (BOP:
``models_info`` symmetries; YCB-V: the reader's classic PoseCNN list) or from a
named :data:`geo6d.metrics.SYMMETRY_TABLES` table.  The table is
:func:`geo6d.metrics.report`: ``style="linemod"`` (ADD(S)-0.1d per object and
the Average row) for BOP, ``style="ycbv"`` (ADD-S / ADD(S) AUC, ALL row) for YCB-V.
``skipped_as_failures=True`` scores the reader's skips (no depth, too few
points, …) of checkpoint objects as failures (error +inf), as benchmark
protocols count a missing estimate.

Outputs beside the JSON report (BOP only): ``--bop-csv OUT.csv`` writes the
estimates as a BOP19 results file (:func:`results_rows`,
:func:`geo6d.readers.bop.write_results`; the network gives no confidence, so
score = 1, and no per-image time, so time = -1; a non-finite pose is left out,
which BOP counts as a missed target), and ``--viz N`` draws the N instances
with the largest ADD(S) / diameter (:func:`draw_worst`, :mod:`geo6d.app.show`).
"""
from __future__ import annotations

import functools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .._progress import progress_bar
from ..sim.synthetic import build_crop
from ..nn.data import instance_input

__all__ = ["build_crop", "checkpoint_objects", "training_crops", "crop_rule", "CropRule", "evaluate_frames",
           "main_from_args",
           "results_rows", "draw_worst", "SKIP_NOT_IN_CHECKPOINT", "SKIP_NO_RGB"]

SKIP_NOT_IN_CHECKPOINT = "object not in checkpoint"
SKIP_NO_RGB = "no rgb"
_DIAMETER_TOL = 0.05


# ----------------------------------------------------------------------------- crops
def training_crops(cfg):
    """The :class:`geo6d.sim.synthetic.SyntheticConfig` the checkpoint's training crops were built with
    (point benchmark only; :func:`crop_rule` covers every benchmark)."""
    from geo6d.sim import synthetic

    if cfg.data_path is not None and os.path.isfile(cfg.data_path):
        with np.load(cfg.data_path, allow_pickle=False) as z:
            saved = json.loads(str(z["config"])) if "config" in z.files else {}
        if saved:
            return synthetic.SyntheticConfig.from_dict(saved)
    return synthetic.SyntheticConfig.from_dict(cfg.data)


@dataclass(frozen=True)
class CropRule:
    """How the checkpoint's training crops were cut, and from which objects.

    ``host`` "global" (``n_points`` points) or "dense" (``grid_side²`` grid, ``margin``);
    ``min_points`` the fewest valid pixels a training crop had; ``obj_ids`` the training objects'
    ids (None: every object of the data).  Checkpoints of real frames name their ``reader``, its
    ``root`` and ``options`` (:data:`geo6d.readers.registry.READERS`); the simulated benchmarks
    name their BOP ``models_dir`` (None: procedural objects).
    """

    host: str
    n_points: int = 256
    grid_side: int = 32
    margin: float = 1.25
    min_points: int = 32
    models_dir: str | None = None
    obj_ids: tuple | None = None
    reader: str | None = None
    root: str | None = None
    options: dict | None = None


def crop_rule(cfg) -> CropRule:
    """The :class:`CropRule` of a checkpoint's :class:`~geo6d.nn.train.TrainConfig`, any benchmark."""
    from geo6d.readers.registry import READERS

    from ..nn.data import RealDataConfig

    host = cfg.model_config.host
    ids = lambda v: None if v is None else tuple(int(i) for i in v)  # noqa: E731
    if cfg.benchmark in READERS:
        d = RealDataConfig.from_dict(cfg.data)
        return CropRule(host, d.n_points, d.grid_side, d.margin, d.min_points, obj_ids=ids(d.obj_ids),
                        reader=d.reader, root=d.root, options=d.options)
    if cfg.benchmark == "lmo_like" and cfg.data_path is None:
        from geo6d.sim.lmo_like import LmoLikeConfig

        d = LmoLikeConfig.from_dict(cfg.data)
        models = None if d.lmo_root is None else os.path.join(d.lmo_root, "models")
        return CropRule(host, d.grid_side ** 2, d.grid_side, d.margin, d.min_points, models, ids(d.obj_ids))
    d = training_crops(cfg)
    return CropRule(host, d.n_points, min_points=d.min_points, models_dir=d.models_dir,
                    obj_ids=ids(d.obj_ids))


# ----------------------------------------------------------------------------- objects
def checkpoint_objects(cfg) -> dict[int, float | None] | None:
    """``{obj_id: diameter (m) or None}`` the checkpoint was trained on; None for procedural objects.

    Read from the training data config (:func:`crop_rule`): ``obj_ids`` (or every object of the
    training reader, or of ``models_dir/models_info.json``) and their diameters where the training
    data is still there (None otherwise).
    """
    rule = crop_rule(cfg)
    if rule.reader is not None:
        return _reader_objects(rule)
    if rule.models_dir is None:
        return None
    info_path = Path(rule.models_dir) / "models_info.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else None
    if rule.obj_ids is not None:
        ids = [int(i) for i in rule.obj_ids]
    elif info is not None:
        ids = sorted(int(k) for k in info)
    else:
        raise ValueError(f"expected the checkpoint's training models at {info_path} (to know its obj_ids), got no "
                         "such file; pass --all-objects to evaluate every instance")
    return {i: (float(info[str(i)]["diameter"]) * 1e-3 if info is not None and str(i) in info else None)
            for i in ids}


def _reader_objects(rule: CropRule) -> dict[int, float | None]:
    """:func:`checkpoint_objects` of a checkpoint trained on a reader's frames."""
    from geo6d.readers.images import DataFileError
    from geo6d.readers.registry import open_reader

    try:
        ds = open_reader(rule.reader, rule.root, rule.options)
        all_ids = ds.obj_ids()
    except (DataFileError, OSError) as exc:
        ds, all_ids, why = None, None, str(exc)
    chosen = rule.obj_ids if rule.obj_ids is not None else all_ids
    if chosen is None:
        raise ValueError(f"expected the checkpoint's {rule.reader} data at {rule.root} (to know its obj_ids), got "
                         f"{why}; pass --all-objects to evaluate every instance")

    def diameter(i):
        try:
            return float(ds.diameter(i))
        except (DataFileError, OSError, KeyError, IndexError):
            return None

    return {int(i): (diameter(i) if ds is not None else None) for i in chosen}


def _match(objs, obj_id: int, diameter: float) -> str | None:
    """None when the checkpoint covers the object, else the skip detail."""
    if objs is None:
        return "the checkpoint was trained on procedural objects (no obj_ids)"
    if obj_id not in objs:
        return f"obj_id {obj_id} not among the checkpoint's {sorted(objs)}"
    d = objs[obj_id]
    if d is not None and abs(d / diameter - 1.0) > _DIAMETER_TOL:
        return (f"obj_id {obj_id}: the checkpoint's object has diameter {d * 1e3:.1f} mm, this one "
                f"{diameter * 1e3:.1f} mm (a different dataset's object)")
    return None


# ----------------------------------------------------------------------------- evaluation
def _skip_dict(s, reason=None, detail=None) -> dict:
    return {"scene_id": s.scene_id, "im_id": s.im_id, "gt_index": s.gt_index, "obj_id": s.obj_id,
            "frame": s.frame, "reason": reason or s.reason, "detail": s.detail if detail is None else detail}


@torch.no_grad()
def _predict(model, crops: list[dict], Ks: list[np.ndarray], device, pose_source):
    """``R`` (B,3,3), ``t`` (B,3) float64 poses of a batch of crops (the float32 rotations projected
    onto SO(3)), ``ok`` (B,) whether the pose is finite and ``conf`` (B,) the confidence: the dense
    host's best valid per-pixel score (the pixel whose rotation is used), 1 for the global host
    (it has none)."""
    from geo6d import orthonormalize

    T = lambda x: torch.as_tensor(np.stack(x), dtype=torch.float32, device=device)  # noqa: E731
    pts, mask = T([c["points"] for c in crops]), torch.as_tensor(np.stack([c["mask"] for c in crops]), device=device)
    out = model(pts, mask, T([c["rgb"] for c in crops]), T([c["roi"] for c in crops]), T(Ks),
                pose_source=pose_source)
    R, t = out.R.double().cpu().numpy(), out.t.double().cpu().numpy()
    ok = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(axis=1)
    R[ok] = orthonormalize(R[ok]) if ok.any() else R[ok]
    conf = np.ones(len(crops))
    if out.score is not None:
        conf = torch.where(mask, out.score, torch.zeros_like(out.score)).amax(dim=1).double().cpu().numpy()
    return R, t, ok, conf


def _check_eval_options(direction: str, auc: str, symmetry_table: str | None) -> None:
    from geo6d import metrics

    if direction not in metrics.DIRECTIONS:
        raise ValueError(f"expected 'direction' in {metrics.DIRECTIONS}, got {direction!r}")
    if auc not in ("vocap", "exact"):
        raise ValueError(f"expected 'auc' 'vocap' or 'exact', got {auc!r}")
    if symmetry_table is not None and symmetry_table not in metrics.SYMMETRY_TABLES:
        raise ValueError(f"expected 'symmetry_table' in {sorted(metrics.SYMMETRY_TABLES)}, got {symmetry_table!r}")


def _skip_record(scene_id, im_id, gt_index, obj_id, frame, reason, detail) -> dict:
    return {"scene_id": scene_id, "im_id": im_id, "gt_index": gt_index, "obj_id": obj_id, "frame": frame,
            "reason": reason, "detail": detail}


def _frame_instances(dataset, frame, objs, all_objects: bool, skipped: list) -> list:
    """The kept instances of ``frame`` of the checkpoint's objects; the others, and the reader's skips,
    go to ``skipped`` (objects the checkpoint was not trained on: from the annotations, never decoded)."""
    keep = set()
    scene_id, im_id = dataset.frame_ids(frame)
    for gt_index, obj_id in dataset.frame_annotations(frame):
        why = None if all_objects else _match(objs, obj_id, dataset.diameter(obj_id))
        if why is None:
            keep.add(obj_id)
        else:
            skipped.append(_skip_record(scene_id, im_id, gt_index, obj_id, frame, SKIP_NOT_IN_CHECKPOINT, why))
    before = len(dataset.skipped)
    insts = dataset.frame_instances(frame, keep) if keep else []
    skipped.extend(_skip_dict(k) for k in dataset.skipped[before:])
    return insts


def _score_batch(model, pending, device, pose_source, symmetric, direction) -> list[dict]:
    """One batched forward over ``pending`` ``(instance, crop)`` pairs; a record per instance."""
    from geo6d import metrics

    R, t, ok, conf = _predict(model, [p[1] for p in pending], [p[0].K for p in pending], device, pose_source)
    records = []
    for (inst, crop), Ri, ti, oki, ci in zip(pending, R, t, ok, conf):
        sym = symmetric(inst.obj_id)
        pts = inst.model_points.astype(np.float64)
        if oki:
            e_add = float(metrics.add(Ri, ti, inst.R, inst.t, pts))
            e_adds = float(metrics.adds(Ri, ti, inst.R, inst.t, pts, direction))
            e = float(metrics.add_s(Ri, ti, inst.R, inst.t, pts, sym, direction))
        else:
            e_add = e_adds = e = float("inf")
        records.append({
            "scene_id": inst.scene_id, "im_id": inst.im_id, "gt_index": inst.gt_index, "obj_id": inst.obj_id,
            "frame": inst.frame, "n_valid": inst.n_valid, "n_used": int(crop["mask"].sum()),
            "roi": crop["roi"].tolist(), "diameter": float(inst.diameter), "symmetric": sym,
            "R_pred": Ri.tolist(), "t_pred": ti.tolist(), "R_gt": np.asarray(inst.R, float).tolist(),
            "t_gt": np.asarray(inst.t, float).tolist(), "add": e_add, "adds": e_adds, "add_s": e,
            "finite_pose": bool(oki), "correct_0.1d": bool(e < 0.1 * inst.diameter), "score": float(ci),
        })
    return records


def evaluate_frames(model, cfg, dataset, frames, *, all_objects: bool = False, seed: int = 0,
                    pose_source: str | None = None, symmetry_table: str | None = None,
                    direction: str = "gt_to_pred", skipped_as_failures: bool = False, batch_size: int = 64,
                    device="cpu", auc: str = "vocap", progress: bool | str = False) -> dict:
    """Score ``model`` on the instances of ``frames``; returns the report dict (see the module docstring).

    Parameters
    ----------
    model : trained :class:`geo6d.nn.Geo6D` (eval mode); cfg : its TrainConfig
    dataset : a :class:`geo6d.readers.protocol.Reader` (``min_points``, ``with_rgb`` set by the caller)
    frames : the reader's frame names (:meth:`~geo6d.readers.protocol.Reader.select_frames`)
    symmetry_table : a name of :data:`geo6d.metrics.SYMMETRY_TABLES`, or None for the dataset's flags
    auc : YCB-V table's AUC, "vocap" (the toolbox's, :func:`geo6d.metrics.auc_vocap`) or "exact"
    progress : a bar over the frames (:func:`geo6d._progress.progress_bar`)

    Returns
    -------
    dict with ``instances`` (per-instance poses and errors, metres), ``skipped``,
    ``summary`` (counts, per-object scores), ``table`` (the printed text).
    """
    from geo6d import metrics

    _check_eval_options(direction, auc, symmetry_table)
    objs = None if all_objects else checkpoint_objects(cfg)
    rule = crop_rule(cfg)
    uses_rgb = bool(model.config.rgb)
    table = metrics.SYMMETRY_TABLES.get(symmetry_table) if symmetry_table else None
    symmetric = (lambda o: bool(o in table)) if table is not None else dataset.is_symmetric  # noqa: E731
    records, skipped, pending = [], [], []
    seconds: dict[str, float] = {}  # per frame: reading + cropping + its instances' share of the forwards

    def spent(frame, since):
        seconds[frame] = seconds.get(frame, 0.0) + time.perf_counter() - since

    def flush():
        if pending:
            t_batch = time.perf_counter()
            records.extend(_score_batch(model, pending, device, pose_source, symmetric, direction))
            share = (time.perf_counter() - t_batch) / len(pending)  # each instance's share of the batched forward
            for inst, _ in pending:
                seconds[inst.frame] = seconds.get(inst.frame, 0.0) + share
            pending.clear()

    frames = list(frames)
    for fr in progress_bar(frames, total=len(frames), desc="eval", unit="frame", progress=progress):
        t_frame = time.perf_counter()
        insts = _frame_instances(dataset, fr, objs, all_objects, skipped)
        for inst in insts:
            if uses_rgb and inst.rgb is None:
                skipped.append(_skip_record(inst.scene_id, inst.im_id, inst.gt_index, inst.obj_id, inst.frame,
                                            SKIP_NO_RGB, "the model uses RGB and the frame has no colour image"))
                continue
            rng = np.random.default_rng([int(seed), int(inst.scene_id or 0), int(inst.im_id), int(inst.gt_index)])
            pending.append((inst, instance_input(inst, rule.host, rng, n_points=rule.n_points,
                                                 grid_side=rule.grid_side, margin=rule.margin, with_rgb=uses_rgb)))
            if len(pending) >= batch_size:
                spent(inst.frame, t_frame)
                flush()
                t_frame = time.perf_counter()
        if insts:
            spent(insts[0].frame, t_frame)
    flush()
    for r in records:
        r["image_seconds"] = seconds.get(r["frame"], -1.0)
    failures = [k for k in skipped if k["reason"] != SKIP_NOT_IN_CHECKPOINT] if skipped_as_failures else []
    summary, text, diam = _summarise(dataset, records, skipped, failures, symmetric, auc)
    summary.update(n_points=rule.n_points, min_points=int(dataset.min_points),
                   pose_source=pose_source or model.config.pose_source, adds_direction=direction,
                   symmetry_source=symmetry_table or dataset.symmetry_source)
    return {"summary": summary, "instances": records, "skipped": skipped, "table": text,
            "diameters": {str(o): d for o, d in diam.items()}}


def _summarise(dataset, records, skipped, failures, symmetric, auc) -> tuple[dict, str, dict]:
    """(summary, table text, diameters) of the evaluated instances (+ ``failures`` as failures), in the
    reader's report style: LineMOD's ADD(S)-0.1d per object, or YCB-V's AUCs."""
    from geo6d import metrics

    errs, s_errs = {}, {}
    for r in records + [{"obj_id": k["obj_id"], "add_s": float("inf"), "adds": float("inf")} for k in failures]:
        errs.setdefault(r["obj_id"], []).append(r["add_s"])
        s_errs.setdefault(r["obj_id"], []).append(r["adds"])
    objects = sorted(errs)
    diam = {o: dataset.diameter(o) for o in objects}
    names = {o: dataset.display_name(o) for o in objects}
    sym_ids = {o for o in objects if symmetric(o)}
    summary = {"evaluated": len(records), "skipped": len(skipped),
               "skipped_by_reason": _count([k["reason"] for k in skipped]), "failures_counted": len(failures),
               "objects": objects, "symmetric_objects": sorted(sym_ids), "style": dataset.report_style}
    if not objects:
        return summary, "", diam
    E = {o: np.asarray(errs[o]) for o in objects}
    if dataset.report_style == "linemod":
        # errors and diameters are metres by construction: no millimetre checks
        text = metrics.report(E, style="linemod", diameters=diam, names=names, symmetric=sym_ids, check_units=False)
        acc = metrics.accuracy(np.concatenate([E[o] for o in objects]),
                               np.concatenate([np.full(E[o].size, diam[o]) for o in objects]), 0.1,
                               labels=np.concatenate([np.full(E[o].size, o) for o in objects]), check_units=False)
        summary["accuracy_0.1d"] = {str(o): float(v) for o, v in acc.per_object.items()}
        summary["average_0.1d"] = float(acc.class_mean)
        return summary, text, diam
    S = {o: np.asarray(s_errs[o]) for o in objects}
    text = metrics.report(E, style="ycbv", adds_errors=S, names=names, symmetric=sym_ids, below=0.02, auc=auc,
                          check_units=False)
    area = functools.partial(metrics.auc_vocap, check_units=False) if auc == "vocap" else metrics.auc_exact
    summary.update(auc=auc, auc_adds={str(o): float(area(S[o])) for o in objects},
                   auc_add_s={str(o): float(area(E[o])) for o in objects},
                   auc_adds_all=float(area(np.concatenate(list(S.values())))),
                   auc_add_s_all=float(area(np.concatenate(list(E.values())))))
    return summary, text, diam


def _finite_or_null(x):
    """The report with non-finite floats (failed poses, +inf errors) as JSON ``null``."""
    if isinstance(x, dict):
        return {k: _finite_or_null(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_null(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def _count(xs) -> dict:
    out: dict = {}
    for x in xs:
        out[x] = out.get(x, 0) + 1
    return out


# ----------------------------------------------------------------------------- outputs
def results_rows(report: dict) -> list:
    """The report's finite estimates as :class:`geo6d.readers.bop.Result` rows.

    ``score``: the model's confidence (the dense host's best valid per-pixel score; 1 for the
    global host, which has none); ``time``: the image's wall seconds in :func:`evaluate_frames`
    (reading and cropping it plus its instances' share of the batched forwards; -1 when unknown).
    The rows keep the instances' order; ``t`` stays in metres (the CSV writer prints mm).
    """
    from geo6d.readers.bop import Result

    return [Result(int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]), float(r.get("score", 1.0)),
                   np.asarray(r["R_pred"]), np.asarray(r["t_pred"]), float(r.get("image_seconds", -1.0)))
            for r in report["instances"] if r["finite_pose"] and r["scene_id"] is not None]


def worst_caption(r: dict, name: str, k: int) -> str:
    """The title of :func:`draw_worst`'s k-th picture: the error relative to the diameter, and where
    it is (Δt per camera axis, the rotation error): two outlines can nearly coincide for an error
    along the viewing ray."""
    from geo6d import metrics, orthonormalize

    rel = r["add_s"] / r["diameter"]
    what = f"ADD(S) {r['add_s'] * 1e3:.1f} mm = {rel:.2f} d" if np.isfinite(rel) else "no finite estimate"
    if r["finite_pose"]:
        dt = (np.asarray(r["t_pred"], dtype=np.float64) - np.asarray(r["t_gt"], dtype=np.float64)) * 1e3
        rot = metrics.rotation_error_deg(orthonormalize(np.asarray(r["R_pred"], dtype=np.float64)),
                                         orthonormalize(np.asarray(r["R_gt"], dtype=np.float64)))
        what += f"; Δt = ({dt[0]:+.0f}, {dt[1]:+.0f}, {dt[2]:+.0f}) mm (x, y, depth), rotation {rot:.1f}°"
    return f"#{k} worst: {r['frame']} #{r['gt_index']} {name}, {what}"


def draw_worst(dataset, report: dict, n: int, report_path: str | os.PathLike) -> list[Path]:
    """PNGs of the ``n`` instances with the largest ADD(S) / diameter (failed poses first).

    Each picture is the instance's frame with its GT outline and the estimate's
    (:func:`geo6d.app.show.draw_frame`), written next to the report as
    ``<report stem>_worstKK_SSSSSS_IIIIII_gGG.png``.

    Parameters
    ----------
    dataset : the :class:`geo6d.readers.BopDataset` the report was made on
    report : :func:`evaluate_frames`'s dict
    n : int ≥ 0
    report_path : the report JSON's path (names and places the pictures)
    """
    from geo6d.readers.bop import Result
    from geo6d.app.show import draw_frame

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"expected --viz N an integer ≥ 0, got {n!r}")
    report_path = Path(report_path)
    names = dataset.display_names
    recs = sorted(report["instances"], key=lambda r: -(r["add_s"] / r["diameter"]))[:int(n)]
    paths = []
    for k, r in enumerate(recs, start=1):
        rel = r["add_s"] / r["diameter"]
        name = names.get(r["obj_id"], f"obj {r['obj_id']}")
        est = [Result(r["scene_id"], r["im_id"], r["obj_id"], 1.0, np.asarray(r["R_pred"]), np.asarray(r["t_pred"]))] \
            if r["finite_pose"] else []
        path = report_path.with_name(f"{report_path.stem}_worst{k:02d}_{r['scene_id']:06d}_{r['im_id']:06d}"
                                     f"_g{r['gt_index']:02d}.png")
        draw_frame(dataset, r["scene_id"], r["im_id"], est, path, gt_indices=[r["gt_index"]],
                   est_labels=[f"{name}: {rel:.2f} d"], title=worst_caption(r, name, k))
        paths.append(path)
    return paths


# ----------------------------------------------------------------------------- CLI
def main_from_args(args) -> int:
    """``geo6d eval CKPT --bop-root …`` / ``--ycbv-root …`` (flags in :mod:`geo6d.app.train_cli` and
    :mod:`geo6d.app.reader_flags`)."""
    from geo6d.readers.images import DataFileError
    from geo6d.readers.registry import READERS, open_reader, reader_class, selected_frames

    from .reader_flags import reader_from_args

    from .._io import atomic_write_text
    from ..nn.train import model_from_checkpoint

    bop_csv, viz = getattr(args, "bop_csv", None), getattr(args, "viz", 0) or 0
    try:
        name, root, options = reader_from_args(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if (bop_csv or viz) and not reader_class(name).bop_results:
        bop_roots = " or ".join(reader_class(n).root_flag for n in READERS if reader_class(n).bop_results)
        print(f"error: expected {bop_roots} with --bop-csv / --viz, got {reader_class(name).root_flag}",
              file=sys.stderr)
        return 2
    if viz < 0:
        print(f"error: expected --viz N an integer ≥ 0, got {viz}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    model, cfg = model_from_checkpoint(args.checkpoint, args.device)
    mc = model.config
    rule = crop_rule(cfg)
    min_points = int(args.min_points) if args.min_points is not None else int(rule.min_points)
    try:
        ds = open_reader(name, root, options, min_points=min_points, strategy=mc.strategy, with_rgb=bool(mc.rgb))
        frames = selected_frames(ds, options)
        reader = ds.name
        rep = evaluate_frames(model, cfg, ds, frames, all_objects=args.all_objects, seed=args.seed,
                              pose_source=args.pose_source, symmetry_table=args.symmetry_table,
                              direction=args.adds_direction, skipped_as_failures=args.skipped_as_failures,
                              batch_size=args.batch_size, device=args.device, auc=args.auc,
                              progress=not getattr(args, "no_progress", False))
    except (DataFileError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = rep["summary"]
    rep["summary"].update(checkpoint=str(args.checkpoint), root=root, reader=reader,
                          frames=frames,
                          seconds=time.perf_counter() - t_start)
    by = ", ".join(f"{k}: {v}" for k, v in s["skipped_by_reason"].items())
    print(f"[eval] {reader} {rep['summary']['root']}: {len(frames)} frame(s), evaluated {s['evaluated']} instance(s), "
          f"skipped {s['skipped']}{f' ({by})' if by else ''}")
    for sk in rep["skipped"]:
        print(f"[eval]   skipped {sk['frame']} #{sk['gt_index']} obj {sk['obj_id']}: {sk['reason']}"
              f"{' — ' + sk['detail'] if sk['detail'] else ''}")
    if rep["table"]:
        print(rep["table"])
    out = Path(args.out) if args.out else Path(args.checkpoint).with_name(f"eval_real_{reader}.json")
    if bop_csv:
        from geo6d.readers.bop import write_results

        rows = results_rows(rep)
        write_results(bop_csv, rows)
        rep["summary"]["bop_csv"] = str(bop_csv)
        print(f"[eval] wrote {bop_csv} ({len(rows)} estimate(s), BOP19 format)")
    if viz:
        pics = draw_worst(ds, rep, viz, out)
        rep["summary"]["viz"] = [str(p) for p in pics]
        print(f"[eval] drew the {len(pics)} worst instance(s): {', '.join(p.name for p in pics)}")
    atomic_write_text(out, json.dumps(_finite_or_null(rep), indent=1, allow_nan=False))
    print(f"[eval] wrote {out}")
    if not s["evaluated"] and not s["failures_counted"]:
        print("error: expected at least one instance to evaluate, got none (see the skips above; "
              "--all-objects evaluates objects the checkpoint was not trained on)", file=sys.stderr)
        return 1
    return 0
