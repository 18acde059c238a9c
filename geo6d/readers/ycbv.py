"""Reader for YCB-Video in its native (PoseCNN) format, yielding Geo6D samples.

Layout read::

    ROOT/image_sets/classes.txt            21 class names, 1-based index order (optional:
                                           the classic list :data:`YCBV_CLASSES` otherwise)
    ROOT/models/<class>/points.xyz         "x y z" per line, metres, object frame of the poses
    ROOT/<frame>-color.png                 RGB(A) 8-bit
    ROOT/<frame>-depth.png                 uint16; metres = value / factor_depth
    ROOT/<frame>-label.png                 uint8 class index per pixel (0 = background):
                                           the visible mask of class c is ``label == c``
    ROOT/<frame>-meta.mat                  cls_indexes (N), poses (3, 4, N) [R|t] model → camera
                                           (t in m), intrinsic_matrix (3, 3), factor_depth

``frame`` is e.g. ``"data/0048/000001"`` or ``"data_syn/000000"``; the
``keyframe.txt`` form ``"0048/000001"`` means ``"data/0048/000001"``.

Units are metres already; rotations are re-orthonormalised; the same sanity
checks and skip policy as :mod:`geo6d.readers.bop` apply (both readers take them from
:mod:`geo6d.readers.instances`; a class present in ``cls_indexes`` with fewer than ``min_points`` labelled pixels with depth is
skipped with reason ``"too few points"``; no depth file → ``"no depth"``).

Symmetric classes: the *classic* YCB-Video list used by PoseCNN and
DenseFusion for ADD-S (:data:`YCBV_SYMMETRIC_CLASSIC`: bowl, wood block,
large and extra-large clamp, foam brick) is the default; BOP's list for its
ycbv release (:data:`YCBV_SYMMETRIC_BOP`, from ``bop_toolkit_lib/dataset_params.py``)
can be chosen with ``symmetric="bop"``.  The native format has no symmetry
transforms, so ``Instance.symmetries`` is the identity alone: use the
nearest-neighbour ADD-S for these objects.
"""
from __future__ import annotations

import logging
import os
import re
from typing import Iterable, Iterator

import numpy as np

from .. import metrics
from .._progress import progress_bar
from .images import DataFileError, UnitSlipError, numeric, read_depth, read_png, read_rgb
from .instances import Instance, ObjectModel, Skip, check_diameter, check_tz, make_instance, validate_options
from .protocol import ReaderOption

__all__ = ["YcbvDataset", "YCBV_CLASSES", "YCBV_SYMMETRIC_CLASSIC", "YCBV_SYMMETRIC_BOP", "read_xyz", "read_image_set"]

log = logging.getLogger("geo6d.readers")
_YCB_NAMES = dict(depth="factor_depth (-meta.mat)", depth_x10="; e.g. 1000 for YCB-V's 10000",
                  t="the translation poses[:, 3]", R="the rotation poses[:, :3]", K="intrinsic_matrix (-meta.mat)")

#: The 21 YCB-Video classes; class index = position + 1 (``cls_indexes`` and label values).
YCBV_CLASSES = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
    "006_mustard_bottle", "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box",
    "010_potted_meat_can", "011_banana", "019_pitcher_base", "021_bleach_cleanser",
    "024_bowl", "025_mug", "035_power_drill", "036_wood_block", "037_scissors",
    "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)
#: 1-based class indices treated as symmetric by PoseCNN / DenseFusion (``symmetry_obj_idx`` 12, 15, 18, 19, 20);
#: the ids of :data:`geo6d.metrics.YCBV_POSECNN_SYMMETRIC` (their one owner), sorted.
YCBV_SYMMETRIC_CLASSIC = tuple(sorted(metrics.YCBV_POSECNN_SYMMETRIC))
#: BOP's ycbv ``symmetric_obj_ids`` (bop_toolkit dataset_params.py); BOP obj_id = class index here.
#: The ids of :data:`geo6d.metrics.YCBV_BOP_SYMMETRIC`, sorted.
YCBV_SYMMETRIC_BOP = tuple(sorted(metrics.YCBV_BOP_SYMMETRIC))


def read_xyz(path: str | os.PathLike) -> np.ndarray:
    """(M, 3) float64 points of an ASCII "x y z" file, or a :class:`DataFileError` naming it."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFileError(path, "expected a points.xyz file, got no such file")
    with open(path, "rb") as f:
        text = f.read()
    rows = [r for r in text.split(b"\n") if r.strip()]
    try:
        vals = np.array(b" ".join(rows).split(), dtype=np.float64)
    except ValueError as exc:
        raise DataFileError(path, f"expected numeric 'x y z' lines, got {exc}") from exc
    if len(rows) < 2 or vals.size != 3 * len(rows):
        raise DataFileError(path, f"expected ≥ 2 lines of 3 numbers, got {vals.size} numbers on {len(rows)} lines")
    pts = vals.reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise DataFileError(path, "expected finite coordinates, got NaN/inf")
    return pts


def read_image_set(path) -> list[str]:
    """Frame names, one per line (YCB-V ``image_sets/*.txt``); blank lines ignored."""
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"expected an image-set file (one frame per line), got no such file: {p}")
    with open(p, encoding="utf-8") as f:
        frames = [line.strip() for line in f if line.strip()]
    if not frames:
        raise ValueError(f"expected at least one frame name in {p}, got an empty file")
    return frames


class YcbvDataset:
    """Geo6D samples from YCB-Video's native files (metres throughout).

    Parameters
    ----------
    root : path
        The YCB-Video folder holding ``models/``, ``image_sets/`` and the frames.
    min_points, strategy, kind, exact, dtype, with_rgb, on_bad_file, check_units
        As in :class:`geo6d.readers.BopDataset` (the per-instance unit check names
        ``factor_depth``, ``poses`` and ``intrinsic_matrix`` of the -meta.mat file).
    symmetric : "classic" or "bop"
        Which list decides ``Instance.symmetric`` (see the module notes).

    Notes
    -----
    ``Instance.scene_id`` is the video number (None for ``data_syn``),
    ``im_id`` the frame number, ``obj_id`` the 1-based class index and
    ``gt_index`` the position in ``cls_indexes``.
    """

    def __init__(self, root, *, min_points: int = 32, strategy: str = "mean", kind: str = "geo6d",
                 exact: bool = False, dtype=np.float64, with_rgb: bool = True, on_bad_file: str = "raise",
                 symmetric: str = "classic", check_units: bool = True):
        self.root = os.fspath(root)
        if not os.path.isdir(self.root):
            raise DataFileError(self.root, "expected a YCB-Video folder, got no such folder")
        self.check_units = bool(check_units)
        if symmetric not in ("classic", "bop"):
            raise ValueError(f"expected 'symmetric' 'classic' or 'bop', got {symmetric!r}")
        self.symmetric_ids = frozenset(YCBV_SYMMETRIC_CLASSIC if symmetric == "classic" else YCBV_SYMMETRIC_BOP)
        self.symmetry_source = f"reader ({'classic PoseCNN' if symmetric == 'classic' else 'BOP'} list)"
        self.exact, self.with_rgb = bool(exact), bool(with_rgb)
        validate_options(self, min_points, strategy, kind, dtype, on_bad_file)
        self.skipped: list[Skip] = []
        self._models: dict[int, ObjectModel] = {}
        self.classes = self._read_classes()

    def _read_classes(self) -> tuple[str, ...]:
        path = os.path.join(self.root, "image_sets", "classes.txt")
        if not os.path.isfile(path):
            return YCBV_CLASSES
        with open(path, encoding="utf-8", errors="replace") as f:
            names = tuple(line.strip() for line in f if line.strip())
        if not names:
            raise DataFileError(path, "expected one class name per line, got an empty file")
        return names

    def class_index(self, name: str) -> int:
        """1-based class index of a class name."""
        if name not in self.classes:
            raise ValueError(f"expected a YCB-Video class name, got {name!r}")
        return self.classes.index(name) + 1

    def model(self, cls: int) -> ObjectModel:
        """Points (m), diameter (computed from the points, m) of a 1-based class; cached."""
        cls = int(cls)
        if not 1 <= cls <= len(self.classes):
            raise ValueError(f"expected a class index in 1..{len(self.classes)}, got {cls}")
        if cls not in self._models:
            name = self.classes[cls - 1]
            path = os.path.join(self.root, "models", name, "points.xyz")
            pts = read_xyz(path)
            diameter = check_diameter(metrics.diameter(pts), path, "points", unit="metres")
            self._models[cls] = ObjectModel(cls, name, pts, diameter, cls in self.symmetric_ids,
                                            np.eye(4)[None], None, path)
        return self._models[cls]

    # ---------------------------------------------------------------- frames
    def _prefix(self, frame: str) -> str:
        frame = frame.strip().strip("/")
        if re.fullmatch(r"\d{4}/\d{6}", frame):
            frame = "data/" + frame
        return frame

    def frame_ids(self, frame: str) -> tuple[int | None, int]:
        """``(scene_id, im_id)`` of a frame name: the video and frame numbers (``data/0048/000001`` → (48, 1));
        scene None for ``data_syn`` frames."""
        prefix = self._prefix(frame)
        mt = re.search(r"(?:^|/)(\d+)/(\d+)$", prefix)
        last = re.search(r"(\d+)$", prefix)
        if last is None:
            raise ValueError(f"expected a frame name ending in its frame number, got {frame!r}")
        return (int(mt.group(1)) if mt and prefix.startswith("data/") else None), int(last.group(1))

    def frames(self, *, synthetic: bool | None = None) -> list[str]:
        """The frames present in the folder with their ``-meta.mat`` and ``-depth.png``, sorted:
        ``data/<video>/<frame>`` (real captures) then ``data_syn/<frame>`` (rendered).
        ``synthetic``: None both, False the real ones only, True the rendered ones only."""
        def present(folder: str) -> list[str]:
            d = os.path.join(self.root, folder)
            if not os.path.isdir(d):
                return []
            stems = sorted(m.group(1) for m in (re.fullmatch(r"(\d+)-meta\.mat", f) for f in os.listdir(d)) if m)
            return [f"{folder}/{s}" for s in stems if os.path.isfile(os.path.join(d, f"{s}-depth.png"))]

        if synthetic not in (None, True, False):
            raise ValueError(f"expected 'synthetic' None, True or False, got {synthetic!r}")
        data = os.path.join(self.root, "data")
        videos = sorted(v for v in os.listdir(data) if re.fullmatch(r"\d+", v)) if os.path.isdir(data) else []
        real = [f for v in videos for f in present(f"data/{v}")] if synthetic is not True else []
        syn = present("data_syn") if synthetic is not False else []
        return real + syn

    def keyframes(self) -> list[str]:
        """Frames listed in ``image_sets/keyframe.txt`` (the test keyframes), as given there."""
        path = os.path.join(self.root, "image_sets", "keyframe.txt")
        if not os.path.isfile(path):
            raise DataFileError(path, "expected the keyframe list, got no such file")
        with open(path, encoding="utf-8") as f:
            return [line.strip() for line in f if line.strip()]

    def meta(self, frame: str) -> dict:
        """Parsed ``-meta.mat``: ``cls`` (N,) int, ``R`` (N, 3, 3) re-orthonormalised,
        ``t`` (N, 3) m, ``K`` (3, 3), ``factor_depth`` float, ``raw_deviation`` (N,)."""
        import scipy.io

        from geo6d import orthonormalize
        from geo6d._validate import rotation_deviation

        path = os.path.join(self.root, self._prefix(frame) + "-meta.mat")
        if not os.path.isfile(path):
            raise DataFileError(path, "expected a -meta.mat file, got no such file")
        keys = ["cls_indexes", "poses", "intrinsic_matrix", "factor_depth"]
        try:
            m = scipy.io.loadmat(path, variable_names=keys)
        except Exception as exc:  # scipy raises ValueError, TypeError, OSError, … on broken files
            raise DataFileError(path, f"expected a readable MATLAB file, got {type(exc).__name__}: {exc}") from exc
        for k in keys:
            if k not in m:
                raise DataFileError(path, "expected the variable, got none", key=k)
        cls_f = np.asarray(m["cls_indexes"], dtype=np.float64).ravel()
        if cls_f.size == 0 or np.any(cls_f != np.round(cls_f)) or np.any(cls_f < 1) or np.any(cls_f > len(self.classes)):
            raise DataFileError(path, f"expected class indices in 1..{len(self.classes)}, got {cls_f.tolist()}",
                                key="cls_indexes")
        n = cls_f.size
        poses = np.asarray(m["poses"], dtype=np.float64)
        if poses.ndim == 2 and n == 1:
            poses = poses[:, :, None]
        if poses.shape != (3, 4, n):
            raise DataFileError(path, f"expected shape (3, 4, {n}), got {poses.shape}", key="poses")
        if not np.all(np.isfinite(poses)):
            raise DataFileError(path, "expected finite numbers, got NaN/inf", key="poses")
        K = numeric(m["intrinsic_matrix"], (3, 3), path, "intrinsic_matrix")
        factor = float(numeric(m["factor_depth"], (1,), path, "factor_depth")[0])
        if not factor > 0:
            raise DataFileError(path, f"expected a positive depth factor, got {factor}", key="factor_depth")
        R_raw = np.transpose(poses[:, :3, :], (2, 0, 1))
        dev = np.array([rotation_deviation(r) for r in R_raw])
        if np.any(dev > 0.1):
            raise DataFileError(path, f"expected rotation matrices, got max |RᵀR − I| = {dev.max():.3g}", key="poses")
        t = np.ascontiguousarray(poses[:, 3, :].T)
        for i in range(n):
            check_tz(t[i], path, f"poses[:, 3, {i}]", unit="metres")
        return dict(cls=cls_f.astype(np.int64), R=orthonormalize(R_raw), t=t, K=K, factor_depth=factor,
                    raw_deviation=dev, path=path)

    def instances(self, frame: str) -> list[Instance]:
        """All kept instances of one frame; skips go to :attr:`skipped`."""
        return self._frame_instances(frame)

    def iter_instances(self, frames: Iterable[str] | None = None, *,
                       progress: bool | str = False) -> Iterator[Instance]:
        """Iterate kept instances over frames (default: :meth:`keyframes`).

        ``progress``: a tqdm bar over the frames on stderr — ``False`` (default) off,
        ``True`` on when stderr is a terminal, ``"force"`` on always.
        """
        frames = self.keyframes() if frames is None else list(frames)
        for fr in progress_bar(frames, total=len(frames), desc=os.path.basename(self.root), unit="frame",
                               progress=progress):
            yield from self._frame_instances(fr)

    def _skip(self, rec: Skip) -> None:
        self.skipped.append(rec)
        log.info("skipped %s instance %s (class %s): %s %s", rec.frame, rec.gt_index, rec.obj_id, rec.reason,
                 rec.detail)

    def _frame_instances(self, frame: str) -> list[Instance]:
        prefix = self._prefix(frame)
        meta = self.meta(prefix)
        scene_id, im_id = self.frame_ids(prefix)
        base = os.path.join(self.root, prefix)

        def ids(i):
            return dict(scene_id=scene_id, im_id=im_id, gt_index=i, obj_id=int(meta["cls"][i]))

        if not os.path.isfile(base + "-depth.png"):
            for i in range(len(meta["cls"])):
                self._skip(Skip(**ids(i), reason="no depth", detail=f"no {prefix}-depth.png", frame=prefix))
            return []
        try:
            depth = read_depth(base + "-depth.png", 1.0 / meta["factor_depth"], "factor_depth (-meta.mat)")
            label = read_png(base + "-label.png", "label")
            if label.ndim != 2 or label.shape != depth.shape:
                raise DataFileError(base + "-label.png", f"expected a single-channel label image of size "
                                    f"{depth.shape}, got {label.shape}")
            rgb = read_rgb(base + "-color.png") if self.with_rgb else None
            if rgb is not None and rgb.shape[:2] != depth.shape:
                raise DataFileError(base + "-color.png", f"expected the size of the depth image {depth.shape}, "
                                    f"got {rgb.shape[:2]}")
        except DataFileError as exc:
            if self.on_bad_file == "raise" or isinstance(exc, UnitSlipError):
                raise
            for i in range(len(meta["cls"])):
                self._skip(Skip(**ids(i), reason="bad file", detail=str(exc), frame=prefix))
            return []
        out = []
        for i, c in enumerate(meta["cls"]):
            res = make_instance(self, depth_m=depth, K=meta["K"], mask=label == c, R=meta["R"][i], t=meta["t"][i],
                                rgb_img=rgb, model=self.model(int(c)), ids=ids(i), frame=prefix,
                                where=(meta["path"], f"poses[:, :, {i}]"), names=_YCB_NAMES)
            if isinstance(res, Skip):
                self._skip(res)
            else:
                out.append(res)
        return out

    # ---------------------------------------------------------------- the reader protocol
    # (geo6d.readers.protocol.Reader: what geo6d eval, PoseDataset and the command line use)
    name = "ycbv"
    report_style = "ycbv"
    root_flag, root_help = "--ycbv-root", "a YCB-Video folder (native format)"
    bop_results = False
    OPTIONS = (
        ReaderOption("frames", None, "--ycbv-frames", "YCB-V frame names, e.g. 0048/000001 (default: the image set)",
                     many=True),
        ReaderOption("image_set", None, "--image-set", "YCB-V: a file of frame names, one per line (default "
                     "image_sets/keyframe.txt)", path=True),
        ReaderOption("symmetric", "classic", "--ycbv-symmetric", "which YCB-V list flags the symmetric objects",
                     choices=("classic", "bop")),
    )

    @classmethod
    def from_options(cls, root, options: dict, **common) -> "YcbvDataset":
        return cls(root, symmetric=options["symmetric"], **common)

    @staticmethod
    def selection(options: dict) -> dict:
        """``frames``, else the frames of the ``image_set`` file, else None (the keyframes)."""
        if options["frames"] is not None and options["image_set"] is not None:
            raise ValueError("expected YCB-V 'frames' or an 'image_set' file, got both")
        if options["image_set"] is not None:
            return {"frames": read_image_set(options["image_set"])}
        return {"frames": options["frames"]}

    def obj_ids(self) -> list[int]:
        """Every object id: the 1-based class indices."""
        return list(range(1, len(self.classes) + 1))

    def select_frames(self, *, scenes=None, images=None, frames=None) -> list[str]:
        """Frame names: ``frames`` as given, else :meth:`keyframes`; BOP's scenes / images do not apply."""
        if scenes is not None or images is not None:
            raise ValueError("expected 'frames' (names) for a YCB-V reader, got BOP scenes / images")
        return [str(f) for f in frames] if frames is not None else self.keyframes()

    def index_instances(self, frames, *, obj_ids=None, targets=None, min_visib_fract: float = 0.0):
        """Every annotated instance of ``frames`` (of ``obj_ids``): YCB-V's files carry no visible
        fraction, so ``min_visib_fract`` filters nothing here; BOP ``targets`` do not apply."""
        from .protocol import IndexEntry

        if targets is not None:
            raise ValueError("expected 'frames' (names) for a YCB-V reader, got BOP targets")
        objs = None if obj_ids is None else {int(o) for o in obj_ids}
        entries = []
        for fr in frames:
            meta = self.meta(fr)
            scene_id, im_id = self.frame_ids(fr)
            for i, c in enumerate(meta["cls"]):
                if objs is None or int(c) in objs:
                    entries.append(IndexEntry(scene_id, im_id, i, int(c), str(fr), meta["R"][i], meta["t"][i]))
        return entries, {}

    def frame_annotations(self, frame: str) -> list[tuple[int, int]]:
        return [(i, int(c)) for i, c in enumerate(self.meta(frame)["cls"])]

    def frame_instances(self, frame: str, obj_ids=None) -> list[Instance]:
        """The kept instances of ``frame`` of ``obj_ids``; the frame is decoded whole (one -meta.mat for
        every class), and only the skips of ``obj_ids`` are recorded."""
        before = len(self.skipped)
        insts = self._frame_instances(frame)
        if obj_ids is None:
            return insts
        objs = {int(o) for o in obj_ids}
        self.skipped[before:] = [k for k in self.skipped[before:] if k.obj_id in objs]
        return [i for i in insts if i.obj_id in objs]

    def diameter(self, obj_id: int) -> float:
        return float(self.model(obj_id).diameter)

    def is_symmetric(self, obj_id: int) -> bool:
        return int(obj_id) in self.symmetric_ids

    def display_name(self, obj_id: int) -> str:
        return f"{int(obj_id)} {self.model(obj_id).name}"
