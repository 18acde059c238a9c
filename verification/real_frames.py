"""The real frames of the ``real`` checks: which ones (from geo6d.readers's readers) and their instances.

* LM-O (``DATA/lmo``, BOP format, read with :class:`geo6d.readers.BopDataset`):
  every image of every test scene (``scene_ids()``, ``image_ids(scene)``)
  that has a depth file.
* YCB-Video (``DATA/ycbv_original``, native format, read with
  :class:`geo6d.readers.YcbvDataset`): every frame present, i.e. every
  ``data/<video>/<frame>-meta.mat`` (real) and ``data_syn/<frame>-meta.mat``
  (synthetic) that has its ``-depth.png``.

Each frame's annotated instances become :class:`RealItem` s: the observed
points (back-projected depth of the instance's visible mask, metres), the GT
pose (poses and intrinsics from the readers: metres, rotations
re-orthonormalised) and the model (LM-O: the ``models_eval`` mesh with its
discrete symmetries; YCB-V: ``points.xyz``).  Instances with ``visib_fract <
0.5`` (BOP) or fewer than 100 points are left out and named.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

from geo6d.metrics import YCBV_BOP_SYMMETRIC

__all__ = ["RealItem", "FrameItems", "RealFrame", "FrameList", "lmo_frames", "ycbv_frames", "real_frames",
           "MIN_VISIB", "MIN_POINTS", "YCB_SHAPE_SYMMETRIC", "LMO_MASK_DIR", "LMO_MODELS_DIR"]

#: Instances less visible than this (BOP ``visib_fract``) are left out of the
#: ICP / (e) rows: LM-O's ape in image 3 is 20 % visible (213 points), too few
#: for ICP from a 10° start (fitness 0.64, 27-108° off).  Stated, not tuned:
#: "at least half of the object visible"; the half-occluded eggbox (0.507) stays in.
MIN_VISIB = 0.5
#: Instances with fewer observed points are left out.
MIN_POINTS = 100
#: YCB-V classes (1-based, ``classes.txt``) whose *shape* is symmetric: BOP's
#: ``symmetric_obj_ids`` for ycbv [1, 13, 14, 16, 18, 19, 20, 21] plus the cans 4
#: and 6, symmetric in shape (BOP lists only what texture leaves symmetric; ICP
#: and the identity see shape only).  No symmetry transforms are in the data,
#: so their rotation error is not defined: they enter the translation rows only.
YCB_SHAPE_SYMMETRIC = frozenset(YCBV_BOP_SYMMETRIC) | {4, 6}
#: The visible-mask and model folders of the LM-O copy in ``shared/data``.
LMO_MASK_DIR, LMO_MODELS_DIR = "mask_visib_derived", "models_eval"


@dataclass(frozen=True)
class RealItem:
    """One annotated instance of a real frame."""

    name: str
    model: Any  # Mesh (LM-O) or (M, 3) points (YCB-V)
    symmetries: Any  # (S, 4, 4) or None
    rotation_defined: bool
    points: np.ndarray
    R: np.ndarray
    t: np.ndarray


class FrameItems(NamedTuple):
    """A frame's kept instances and a note for each one left out."""

    items: list[RealItem]
    left_out: list[str]


@dataclass(frozen=True)
class RealFrame:
    """One real frame: its name in the report's rows and how to read its instances."""

    name: str
    read: Callable[[], FrameItems]


class FrameList(NamedTuple):
    """The frames of one part of the data ("LM-O", "YCB-V real", "YCB-V syn"), or why there are none."""

    part: str
    frames: list[RealFrame]
    missing: str = ""


# --------------------------------------------------------------------------- LM-O (BOP)
def _lmo_items(ds, scene_id: int, im_id: int) -> FrameItems:
    import geo6d
    from geo6d.readers.images import read_mask, read_png
    from geo6d.sim.objects import load_mesh

    K, depth_scale = ds.camera(scene_id, im_id)
    scale = depth_scale * 1e-3  # BOP depth × depth_scale = mm
    depth = read_png(ds.image_path(scene_id, ds.depth_dir, im_id), "depth")
    items, left_out = [], []
    for g in ds.gt(scene_id, im_id):
        oid = g.obj_id
        sym = ds.models_info[oid].get("symmetries_discrete")
        mesh = load_mesh(os.path.join(ds.root, ds.models_dir, f"obj_{oid:06d}.ply"), "mm", symmetries=sym)
        mask = read_mask(ds.mask_path(scene_id, im_id, g.gt_index))
        pts, _ = geo6d.backproject(depth, K, mask=mask, depth_scale=scale)
        visib = 1.0 if g.visib_fract is None else float(g.visib_fract)
        if visib < MIN_VISIB or len(pts) < MIN_POINTS:
            left_out.append(f"obj {oid} (visib_fract {visib:.2f}, {len(pts)} points)")
            continue
        items.append(RealItem(f"obj {oid}", mesh, mesh.symmetries, True, pts, g.R, g.t))
    return FrameItems(items, left_out)


def lmo_frames(ds) -> list[RealFrame]:
    """Every image with a depth file (``<depth_dir>/IIIIII.png``) of every scene of a
    :class:`geo6d.readers.BopDataset`, in (scene, image) order, named "LM-O im I" (with the
    scene, "LM-O scene S im I", when the split has several)."""
    scenes = ds.scene_ids()
    frames = []
    for s in scenes:
        for im in ds.image_ids(s):
            if ds.image_path(s, ds.depth_dir, im) is not None:
                name = f"LM-O im {im}" if len(scenes) == 1 else f"LM-O scene {s} im {im}"
                frames.append(RealFrame(name, lambda s=s, im=im: _lmo_items(ds, s, im)))
    return frames


# --------------------------------------------------------------------------- YCB-Video (native)
def _ycb_items(ds, frame: str) -> FrameItems:
    import geo6d
    from geo6d.readers.images import read_png

    meta = ds.meta(frame)
    base = os.path.join(ds.root, frame)
    depth = read_png(base + "-depth.png", "depth")
    label = read_png(base + "-label.png", "label")
    items, left_out = [], []
    for k, cls in enumerate(int(c) for c in meta["cls"]):
        name = ds.classes[cls - 1]
        pts, _ = geo6d.backproject(depth, meta["K"], mask=label == cls, depth_scale=1.0 / meta["factor_depth"])
        if len(pts) < MIN_POINTS:
            left_out.append(f"{name} ({len(pts)} points)")
            continue
        items.append(RealItem(name, ds.model(cls).points, None, cls not in YCB_SHAPE_SYMMETRIC, pts,
                              meta["R"][k], meta["t"][k]))
    return FrameItems(items, left_out)


def ycbv_frames(ds) -> tuple[list[RealFrame], list[RealFrame]]:
    """(real, synthetic) frames present in a :class:`geo6d.readers.YcbvDataset`'s folder, with a depth file:
    ``data/<video>/<frame>`` named "YCB-V real <video>/<frame>", ``data_syn/<frame>`` named "YCB-V syn <frame>"."""
    real, syn = ds.frames(synthetic=False), ds.frames(synthetic=True)

    def frame(name: str, f: str) -> RealFrame:
        return RealFrame(name, lambda: _ycb_items(ds, f))

    return ([frame(f"YCB-V real {f.removeprefix('data/')}", f) for f in real],
            [frame(f"YCB-V syn {f.removeprefix('data_syn/')}", f) for f in syn])


# --------------------------------------------------------------------------- both
def real_frames(data_dir: str) -> list[FrameList]:
    """The frames of ``data_dir/lmo`` and ``data_dir/ycbv_original``: three parts, LM-O, YCB-V real, YCB-V syn."""
    from geo6d.readers import BopDataset, DataFileError, YcbvDataset

    lmo = os.path.join(data_dir, "lmo")
    if not os.path.isdir(lmo):
        parts = [FrameList("LM-O", [], f"{lmo} not found")]
    else:
        try:
            frames = lmo_frames(BopDataset(lmo, mask_dir=LMO_MASK_DIR, models_dir=LMO_MODELS_DIR))
            parts = [FrameList("LM-O", frames, "" if frames else f"no test image with a depth file in {lmo}")]
        except DataFileError as exc:
            parts = [FrameList("LM-O", [], str(exc))]
    ycb = os.path.join(data_dir, "ycbv_original")
    if not os.path.isdir(ycb):
        return parts + [FrameList(p, [], f"{ycb} not found") for p in ("YCB-V real", "YCB-V syn")]
    real, syn = ycbv_frames(YcbvDataset(ycb))
    folders = (os.path.join(ycb, "data", "<video>"), os.path.join(ycb, "data_syn"))
    return parts + [FrameList(p, f, "" if f else f"no frame with a -meta.mat and a -depth.png in {folder}")
                    for p, f, folder in (("YCB-V real", real, folders[0]), ("YCB-V syn", syn, folders[1]))]
