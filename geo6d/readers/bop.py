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
:attr:`BopDataset.skipped` (and logged at INFO level on ``geo6d.readers``), when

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
from dataclasses import dataclass
from typing import Any, Iterable, Iterator

import numpy as np

from .. import metrics
from .._progress import progress_bar
from .images import DataFileError, UnitSlipError, numeric, read_depth, read_mask, read_rgb, require_key
from .bop_results import Result, read_results, write_results  # noqa: F401  (re-exported)
from .instances import (DIAMETER_RANGE_M, SKIP_REASONS, TZ_RANGE_M, UNIT_CHECK_TOLERANCES,  # noqa: F401
                        Instance, ObjectModel, Skip, check_diameter, check_instance_units, check_tz,
                        make_instance, mask_roi, validate_options)  # shared with ycbv; re-exported
from .symmetry import is_symmetric, symmetry_transforms
from .protocol import ReaderOption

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

log = logging.getLogger("geo6d.readers")

MM = 1e-3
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
class GroundTruth:
    """One annotated instance of an image, converted to metres.

    ``R`` is the re-orthonormalised ``cam_R_m2c``, ``R_stored`` the matrix as stored (what
    BOP's evaluation scores against); ``raw_deviation`` is max |RᵀR − I| of the stored matrix.
    Boxes are [x, y, w, h] px or None.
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
    R_stored: np.ndarray | None = None


#: LineMOD's object names by id (the display names of LM / LM-O, whose models_info has none).
LINEMOD_NAMES = {1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
                 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}

_FRAME = re.compile(r"^(?P<split>.+)/(?P<scene>\d+)/(?P<image>\d+)$")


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
        validate_options(self, min_points, strategy, kind, dtype, on_bad_file)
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

    def obj_ids(self) -> list[int]:
        """Every object id of ``models_info.json``."""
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
            out.append(GroundTruth(g, int(oid), orthonormalize(R_raw), t, dev, R_stored=R_raw, **extra))
        return out

    # ---------------------------------------------------------------- frames
    def image_path(self, scene_id: int, folder: str, im_id: int) -> str | None:
        """``<scene>/<folder>/IIIIII.png|jpg|tif`` when present (e.g. ``folder=ds.depth_dir`` or
        ``ds.rgb_dir``), else None."""
        base = os.path.join(self.scene_dir(scene_id), folder, f"{int(im_id):06d}")
        for ext in (".png", ".jpg", ".tif"):
            if os.path.isfile(base + ext):
                return base + ext
        return None

    def mask_path(self, scene_id: int, im_id: int, gt_index: int) -> str:
        """``<scene>/<mask_dir>/IIIIII_GGGGGG.png`` of one GT instance (whether or not it exists)."""
        return os.path.join(self.scene_dir(scene_id), self.mask_dir, f"{int(im_id):06d}_{int(gt_index):06d}.png")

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

        depth_path = self.image_path(scene_id, self.depth_dir, im_id)
        if depth_path is None:
            for g in gts:
                self._skip(Skip(**ids(g), reason="no depth", detail=f"no {self.depth_dir}/{im_id:06d}.png",
                                frame=frame))
            return []
        mask_root = os.path.join(self.scene_dir(scene_id), self.mask_dir)
        if not os.path.isdir(mask_root):
            raise DataFileError(mask_root, f"expected a mask folder '{self.mask_dir}' in the scene, got none; "
                                "pass the mask folder (mask_dir=, --mask-dir on the command line; e.g. 'mask_visib_derived')")
        K, depth_scale = self.camera(scene_id, im_id)
        try:
            depth = read_depth(depth_path, depth_scale * MM, "depth_scale (scene_camera.json)")
            rgb_path = self.image_path(scene_id, self.rgb_dir, im_id) if self.with_rgb else None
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
            mpath = self.mask_path(scene_id, im_id, g.gt_index)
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

    # ---------------------------------------------------------------- the reader protocol
    # (geo6d.readers.protocol.Reader: what geo6d eval, PoseDataset and the command line use)
    name = "bop"
    report_style = "linemod"
    symmetry_source = "models_info"
    root_flag, root_help = "--bop-root", "a BOP dataset folder (e.g. LM-O)"
    bop_results = True
    OPTIONS = (
        ReaderOption("split", "test", "--bop-split", "BOP split folder"),
        ReaderOption("scenes", None, "--scene", "BOP scene ids (default: every scene of the split)", int, many=True),
        ReaderOption("images", None, "--image", "BOP image ids in each scene (default: every annotated one)", int,
                     many=True),
        ReaderOption("mask_dir", "mask_visib", "--mask-dir", "BOP visible-mask folder (e.g. mask_visib_derived)"),
        ReaderOption("models_dir", "models", "--models-dir", "BOP models folder inside the root (e.g. models_eval)"),
    )

    @classmethod
    def from_options(cls, root, options: dict, **common) -> "BopDataset":
        return cls(root, options["split"], mask_dir=options["mask_dir"], models_dir=options["models_dir"], **common)

    @staticmethod
    def selection(options: dict) -> dict:
        return {"scenes": options["scenes"], "images": options["images"]}

    def frame_name(self, scene_id: int, im_id: int) -> str:
        """``"split/scene/image"`` (six digits each), the name :class:`Instance` records carry."""
        return f"{self.split}/{int(scene_id):06d}/{int(im_id):06d}"

    def frame_ids(self, frame: str) -> tuple[int, int]:
        """``(scene_id, im_id)`` of a frame name of this split."""
        m = _FRAME.match(frame) if isinstance(frame, str) else None
        if m is None or m["split"] != self.split:
            raise ValueError(f"expected a frame name '{self.split}/SCENE/IMAGE' of this dataset's split, got {frame!r}")
        return int(m["scene"]), int(m["image"])

    def select_frames(self, *, scenes=None, images=None, frames=None) -> list[str]:
        """Frame names: ``frames`` as given, else every image (or ``images``) of every scene (or ``scenes``)."""
        if frames is not None:
            if scenes is not None or images is not None:
                raise ValueError("expected frame names or scenes / images, got both")
            return [self.frame_name(*self.frame_ids(f)) for f in frames]
        return [self.frame_name(s, i) for s in (self.scene_ids() if scenes is None else [int(x) for x in scenes])
                for i in (self.image_ids(s) if images is None else [int(x) for x in images])]

    def index_instances(self, frames, *, obj_ids=None, targets=None, min_visib_fract: float = 0.0):
        """The instances of ``frames`` with a depth image, a mask file, ``visib_fract`` ≥
        ``min_visib_fract`` and ``px_count_visib`` ≥ :attr:`min_points` (where scene_gt_info gives
        them), of ``obj_ids`` and among ``targets`` (``(scene_id, im_id, obj_id)``s); the others counted by reason."""
        from .protocol import IndexEntry

        objs = None if obj_ids is None else {int(o) for o in obj_ids}
        wanted = None if targets is None else {tuple(int(v) for v in x) for x in targets}
        entries, counts = [], {}

        def count(reason):
            counts[reason] = counts.get(reason, 0) + 1

        for frame in frames:
            s, im = self.frame_ids(frame)
            gts = [g for g in self.gt(s, im) if (objs is None or g.obj_id in objs)
                   and (wanted is None or (s, im, g.obj_id) in wanted)]
            if gts and self.image_path(s, self.depth_dir, im) is None:
                for _ in gts:
                    count("no depth")
                continue
            for g in gts:
                if g.visib_fract is not None and float(g.visib_fract) < min_visib_fract:
                    count("visib_fract")
                elif g.px_count_visib is not None and int(g.px_count_visib) < self.min_points:
                    count("too few points")
                elif not os.path.isfile(self.mask_path(s, im, g.gt_index)):
                    count("no mask")
                else:
                    entries.append(IndexEntry(s, im, g.gt_index, g.obj_id, frame, g.R, g.t))
        return entries, counts

    def frame_annotations(self, frame: str) -> list[tuple[int, int]]:
        return [(g.gt_index, g.obj_id) for g in self.gt(*self.frame_ids(frame))]

    def frame_instances(self, frame: str, obj_ids=None) -> list[Instance]:
        return self._frame_instances(*self.frame_ids(frame), None if obj_ids is None else {int(o) for o in obj_ids})

    def diameter(self, obj_id: int) -> float:
        info = self.models_info.get(int(obj_id))
        if info is None:
            raise DataFileError(self.models_info_path, f"expected an entry for obj_id {obj_id}, got none",
                                key=str(obj_id))
        return float(info["diameter"]) * MM

    def is_symmetric(self, obj_id: int) -> bool:
        return bool(is_symmetric(self.models_info[int(obj_id)]))

    def display_name(self, obj_id: int) -> str:
        return self.display_names.get(int(obj_id), f"obj {int(obj_id)}")

    @functools.cached_property
    def display_names(self) -> dict[int, str]:
        """``{obj_id: "id name"}``: the ``name`` of ``models_info.json`` where it has one, else LineMOD's
        (:data:`LINEMOD_NAMES`) when ``dataset_info.md`` or the folder's name says LineMOD / LM-O,
        else the id alone (``"obj 7"``)."""
        info_md = os.path.join(self.root, "dataset_info.md")
        linemod = os.path.basename(os.path.normpath(self.root)).lower() in ("lm", "lmo", "linemod")
        if not linemod and os.path.isfile(info_md):
            with open(info_md, encoding="utf-8", errors="replace") as f:
                linemod = "linemod" in f.readline().lower()
        out = {}
        for oid, info in self.models_info.items():
            name = info.get("name") if isinstance(info, dict) else None
            if isinstance(name, str) and name.strip():
                out[oid] = f"{oid} {name.strip()}"
            elif linemod and oid in LINEMOD_NAMES:
                out[oid] = f"{oid} {LINEMOD_NAMES[oid]}"
            else:
                out[oid] = f"obj {oid}"
        return out
