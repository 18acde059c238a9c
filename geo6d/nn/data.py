"""Torch datasets over real frames: a map-style :class:`PoseDataset` over the instances of a
:class:`geo6d.readers.BopDataset` or :class:`geo6d.readers.YcbvDataset`, and its :func:`collate`.

The index — one ``(scene, image, gt_index, obj_id)`` key per instance — is built once from the
annotation files alone (``scene_gt.json`` / ``scene_gt_info.json``, or YCB-V's ``-meta.mat``);
frames are decoded lazily in ``__getitem__``, so memory is bounded by the batch (and the
DataLoader's prefetch), never by the split.  Filters at index time (BOP's own conventions):

* ``min_visib_fract`` (BOP's 0.1 by default): instances less visible are not indexed (BOP
  frames only: YCB-V's native files carry no visible fraction);
* ``targets``: a ``test_targets_bop19.json`` (read by :func:`geo6d.readers.targets.read_targets`); only
  its ``(scene, image, obj)`` are kept;
* a frame without its depth file, an instance without its mask file, and (when
  ``scene_gt_info.json`` gives it) one with fewer than ``min_points`` visible pixels are not indexed.

An indexed instance that the reader still skips when decoded (e.g. fewer than ``min_points``
pixels with *valid* depth) comes back with ``valid = False``; :func:`collate` drops it.

One item is the network input of the model's host, cut by the rule the synthetic benchmarks use:

* ``host="global"``: ``n_points`` of the instance's back-projected points, drawn without
  replacement (:func:`geo6d.sim.synthetic.build_crop`), padded with ``mask = False``;
* ``host="dense"``: the ``grid_side × grid_side`` resized crop around the visible mask's box
  (:func:`geo6d.sim.grid.crop_to_grid`, the LM-O-like benchmark's rule), as ``S²`` points in
  row-major order.  Only the mask's pixels are rebuilt (the model zeroes every input outside
  the mask), so the crop equals the one cut from the full image on every valid pixel.

The draw of item ``i`` is seeded by ``(seed, epoch, scene, image, gt_index)`` — not by its
position — so a subset or a worker count never changes a crop; :meth:`PoseDataset.set_epoch`
gives every epoch new draws.  Per item also the object's ``model_points`` (a fixed, seeded,
random-order subset of ``n_model_points`` points of the model, for the ADD loss), ``symmetric``,
``diameter``, the ground truth ``R``, ``t`` (metres) and the intrinsics ``K``.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import ClassVar, Iterable, NamedTuple, Sequence

import numpy as np
import torch

from .. import _validate as V
from .._config import DictConfig
from ..readers.registry import READERS, check_options, reader_class
from ..readers.registry import open_reader as registry_open
from .options import host_spec

__all__ = ["RealDataConfig", "PoseDataset", "InstanceKey", "collate", "instance_input", "open_reader"]


@dataclass
class RealDataConfig(DictConfig):
    """Which real frames to read and how to cut the crops (``TrainConfig.data`` of a real benchmark).

    ``reader`` a name of :data:`geo6d.readers.registry.READERS` ("bop": ``root`` a BOP dataset
    folder; "ycbv": a YCB-Video folder) and ``options`` that reader's own
    (:class:`geo6d.readers.protocol.ReaderOption`: BOP's ``split``, ``scenes``, ``images``,
    ``mask_dir``, ``models_dir``; YCB-V's ``frames``, ``image_set``, ``symmetric``), completed with
    their defaults.  ``obj_ids`` None = every object; ``targets`` a ``test_targets_bop19.json``;
    ``n_points`` (global host) / ``grid_side`` and ``margin`` (dense host), ``n_model_points`` per
    object for the loss, ``min_points`` the reader's fewest valid pixels, ``seed`` of the draws.
    """

    reader: str = "bop"
    root: str = ""
    options: dict = field(default_factory=dict)
    obj_ids: list | None = None
    min_visib_fract: float = 0.1
    targets: str | None = None
    n_points: int = 256
    grid_side: int = 32
    margin: float = 1.25
    n_model_points: int = 512
    min_points: int = 32
    seed: int = 0

    #: issue 21's renames, for configs saved before them
    RENAMED_KEYS: ClassVar[dict[str, str]] = {"kind": "reader", "model_points": "n_model_points",
                                              "visib_fract_min": "min_visib_fract"}

    @classmethod
    def migrate(cls, d: dict) -> dict:
        """Also moves the reader options of configs saved before the reader registry (top-level
        ``split``, ``mask_dir``, ``frames`` …) into ``options``; another reader's option is dropped
        where it holds that reader's default and refused otherwise."""
        out = super().migrate(d)
        reader = out.get("reader", cls.reader)
        if reader not in READERS:
            return out  # __post_init__ names the readers
        own = {o.name for o in reader_class(reader).OPTIONS}
        options = dict(out.get("options") or {})
        for other in READERS:
            for o in reader_class(other).OPTIONS:
                if o.name not in out or o.name in own:
                    continue
                if out[o.name] != o.default:
                    raise ValueError(f"expected no {other!r} option {o.name!r} with reader {reader!r}, got "
                                     f"{out[o.name]!r}")
                del out[o.name]
        for k in own & set(out):
            if k in options:
                raise ValueError(f"expected the reader option {k!r} once, got it in 'options' and at the top level")
            options[k] = out.pop(k)
        if options or "options" in out:
            out["options"] = options
        return out

    def __post_init__(self):
        if self.reader not in READERS:
            raise ValueError(f"expected 'reader' in {tuple(READERS)}, got {self.reader!r}")
        if not self.root:
            raise ValueError("expected 'root', the dataset folder, got none")
        self.options = check_options(self.reader, self.options)
        self.min_points = V.positive_int(self.min_points, "min_points")
        (self.n_points, self.grid_side, self.margin, self.n_model_points,
         self.min_visib_fract) = _crop_options(self.n_points, self.grid_side, self.margin, self.n_model_points,
                                               self.min_visib_fract)
        if self.obj_ids is not None:
            self.obj_ids = [int(x) for x in self.obj_ids]


def _crop_options(n_points, grid_side, margin, n_model_points, min_visib_fract) -> tuple:
    """The validated crop and selection numbers (one rule for :class:`RealDataConfig` and :class:`PoseDataset`)."""
    n_points, n_model_points = V.positive_int(n_points, "n_points"), V.positive_int(n_model_points, "n_model_points")
    grid_side = V.positive_int(grid_side, "grid_side")
    if grid_side < 4:
        raise ValueError(f"expected 'grid_side' ≥ 4, got {grid_side}")
    if isinstance(margin, bool) or not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 1):
        raise ValueError(f"expected a finite 'margin' ≥ 1, got {margin!r}")
    if isinstance(min_visib_fract, bool) or not (isinstance(min_visib_fract, (int, float))
                                                 and 0 <= min_visib_fract <= 1):
        raise ValueError(f"expected 'min_visib_fract' in [0, 1], got {min_visib_fract!r}")
    return n_points, grid_side, float(margin), n_model_points, float(min_visib_fract)


def open_reader(cfg: RealDataConfig, *, strategy: str = "mean", with_rgb: bool = True):
    """The reader of ``cfg`` (:func:`geo6d.readers.registry.open_reader`)."""
    return registry_open(cfg.reader, cfg.root, cfg.options, min_points=int(cfg.min_points), strategy=strategy,
                         with_rgb=with_rgb)


class InstanceKey(NamedTuple):
    """One indexed instance: ``frame`` is the reader's frame name (:mod:`geo6d.readers.protocol`)."""

    scene_id: int | None
    im_id: int
    gt_index: int
    obj_id: int
    frame: str


def _check_host(host: str) -> None:
    host_spec(host)  # raises naming the hosts


def instance_input(inst, host: str, rng, *, n_points: int = 256, grid_side: int = 32, margin: float = 1.25,
                   with_rgb: bool = True) -> dict:
    """The network input of one :class:`geo6d.readers.Instance` for ``host`` (see the module docstring).

    Returns ``points`` (N, 3) float32, ``mask`` (N,) bool, ``rgb`` (N, 3) float32 in [0, 1],
    ``roi`` (4,) float64 ``(u_min, v_min, u_max, v_max)`` end-inclusive box of the visible mask
    (pixels of ``inst.K``); N = ``n_points`` (global) or ``grid_side²`` (dense).
    """
    from geo6d.sim.grid import crop_to_grid
    from geo6d.sim.synthetic import build_crop

    _check_host(host)
    rgb = inst.rgb if with_rgb else None
    if host_spec(host).layout == "points":
        c = build_crop(inst.sample.points, int(n_points), rng, rgb, inst.roi)
        return {"points": c["points"], "mask": c["mask"], "rgb": c["rgb"], "roi": c["roi"]}
    x, y, w, h = (int(v) for v in inst.roi)
    roi = np.array([x, y, x + w - 1, y + h - 1], dtype=np.float64)
    # the mask's own pixels on a canvas covering the crop window: crop_to_grid back-projects them
    # with K again (the same points) and reads nothing else that the model keeps
    side = int(math.ceil(float(margin) * max(w, h)))
    u, v = inst.sample.pixels[:, 0], inst.sample.pixels[:, 1]
    H, W = int(y + h + side + 1), int(x + w + side + 1)
    depth = np.zeros((H, W))
    depth[v, u] = inst.sample.points[:, 2]
    mask = np.zeros((H, W), bool)
    mask[v, u] = True
    img = None
    if rgb is not None:
        img = np.zeros((H, W, 3), np.uint8)
        img[v, u] = np.round(np.asarray(rgb, np.float64) * 255.0).astype(np.uint8)
    g = crop_to_grid(depth, img, mask, inst.K, roi, int(grid_side), float(margin))
    n = int(grid_side) ** 2
    pts = g["points"].reshape(n, 3)
    return {"points": pts, "mask": g["mask"].reshape(n) & (pts[:, 2] > 0),
            "rgb": (g["rgb"].reshape(n, 3).astype(np.float32) / np.float32(255.0)), "roi": roi}


class PoseDataset(torch.utils.data.Dataset):
    """Map-style dataset of the instances of a BOP / YCB-V reader (see the module docstring).

    Parameters
    ----------
    reader : BopDataset or YcbvDataset, or a :class:`RealDataConfig` (then :func:`open_reader`, and the
        config's fields replace the keyword arguments below, which must then be left at their defaults)
    host : "global" or "dense", which network input an item holds
    scenes, images : BOP scene / image ids (None = all); frames : YCB-V frame names (None = keyframes)
    obj_ids : objects to keep (None = all)
    min_visib_fract, targets, n_points, grid_side, margin, n_model_points, seed : see the module docstring
    with_rgb : read colour (False: ``rgb`` is 0)
    frame_cache : frames whose decoded instances are kept (least recently used first out; 0: none).
        A frame is decoded once for all of its indexed instances (images, masks and the per-instance
        unit checks), so the items of one frame cost one decode while it stays in the cache; each
        DataLoader worker holds its own.

    Items are dicts of numpy arrays: ``points``, ``mask``, ``rgb``, ``roi``, ``K`` (3, 3),
    ``R`` (3, 3), ``t`` (3,), ``model_points`` (n_model_points, 3), ``symmetric``, ``symmetries``
    (S, 4, 4) metres (identity first; BOP's discretised symmetries, YCB-V: the identity), ``diameter``,
    ``obj_id``, ``scene_id`` (−1 when None), ``im_id``, ``gt_index``, ``index`` and ``valid``
    (False when the reader skipped the instance; then ``skip`` says why).
    """

    def __init__(self, reader, host: str = "global", *, scenes: Iterable[int] | None = None,
                 images: Iterable[int] | None = None, frames: Sequence[str] | None = None,
                 obj_ids: Iterable[int] | None = None, min_visib_fract: float = 0.1, targets=None,
                 n_points: int = 256, grid_side: int = 32, margin: float = 1.25, n_model_points: int = 512,
                 seed: int = 0, with_rgb: bool = True, frame_cache: int = 8):
        from geo6d.readers.protocol import Reader
        from geo6d.readers.targets import read_targets

        if isinstance(reader, RealDataConfig):
            given = [k for k, v in (("scenes", scenes), ("images", images), ("frames", frames), ("obj_ids", obj_ids),
                                    ("targets", targets)) if v is not None]
            if given:
                raise ValueError(f"expected the selection in the RealDataConfig, got {given} as keywords too")
            cfg = reader
            reader = open_reader(cfg, with_rgb=with_rgb)
            selection, obj_ids = reader.selection(cfg.options), cfg.obj_ids
            min_visib_fract, targets = cfg.min_visib_fract, cfg.targets
            n_points, grid_side, margin, n_model_points, seed = (cfg.n_points, cfg.grid_side, cfg.margin,
                                                               cfg.n_model_points, cfg.seed)
        else:
            selection = {"scenes": scenes, "images": images, "frames": frames}
        if not isinstance(reader, Reader):
            raise TypeError(f"expected 'reader' as a geo6d.readers.protocol.Reader (BopDataset, YcbvDataset) or a "
                            f"RealDataConfig, got {type(reader).__name__}")
        _check_host(host)
        n_points, grid_side, margin, n_model_points, min_visib_fract = _crop_options(
            n_points, grid_side, margin, n_model_points, min_visib_fract)
        self.reader, self.host = reader, host
        self.n_points, self.grid_side, self.margin = int(n_points), int(grid_side), float(margin)
        self.n_model_points, self.seed, self.with_rgb = int(n_model_points), int(seed), bool(with_rgb)
        self.min_visib_fract = float(min_visib_fract)
        self.epoch = 0
        objs = None if obj_ids is None else {int(o) for o in obj_ids}
        wanted = None if targets is None else {(t.scene_id, t.im_id, t.obj_id) for t in read_targets(targets)}
        entries, self.not_indexed = reader.index_instances(
            reader.select_frames(**selection), obj_ids=objs, targets=wanted,
            min_visib_fract=self.min_visib_fract)
        self.keys: list[InstanceKey] = [InstanceKey(*e[:5]) for e in entries]
        self.R = np.asarray([e.R for e in entries], np.float64).reshape(-1, 3, 3)
        self.t = np.asarray([e.t for e in entries], np.float64).reshape(-1, 3)
        self.obj_ids = sorted({k.obj_id for k in self.keys})
        self._model_cache: dict[int, np.ndarray] = {}
        if isinstance(frame_cache, bool) or not isinstance(frame_cache, (int, np.integer)) or frame_cache < 0:
            raise ValueError(f"expected 'frame_cache' an integer ≥ 0 (frames kept), got {frame_cache!r}")
        self.frame_cache = int(frame_cache)
        self._frame_objs: dict[str, set[int]] = {}  # frame -> the objects indexed there
        for k in self.keys:
            self._frame_objs.setdefault(k.frame, set()).add(k.obj_id)
        self._frames: collections.OrderedDict = collections.OrderedDict()

    # ---------------------------------------------------------------- index
    # ---------------------------------------------------------------- items
    def __len__(self) -> int:
        return len(self.keys)

    def set_epoch(self, epoch: int) -> None:
        """New draws for epoch ``epoch`` (call before the DataLoader of that epoch starts its workers)."""
        self.epoch = int(epoch)

    def model_points(self, obj_id: int) -> np.ndarray:
        """(n_model_points, 3) float32: a seeded random-order subset of the model (with replacement when smaller)."""
        if obj_id not in self._model_cache:
            pts = np.asarray(self.reader.model(obj_id).points, np.float64)
            rng = np.random.default_rng([self.seed, int(obj_id), 7])
            n = self.n_model_points
            sel = rng.permutation(len(pts))[:n] if len(pts) >= n else rng.choice(len(pts), n, replace=True)
            self._model_cache[obj_id] = pts[sel].astype(np.float32)
        return self._model_cache[obj_id]

    def _frame(self, key: InstanceKey) -> tuple[dict, dict]:
        """({gt_index: Instance}, {gt_index: skip reason}) of the key's frame: every indexed object of
        the frame is built from one decode, kept in an LRU of :attr:`frame_cache` frames."""
        hit = self._frames.get(key.frame)
        if hit is not None:
            self._frames.move_to_end(key.frame)
            return hit
        r = self.reader
        objs = self._frame_objs[key.frame]
        before = len(r.skipped)
        insts = r.frame_instances(key.frame, objs)
        skips = {s.gt_index: s.reason for s in r.skipped[before:]}
        del r.skipped[before:]  # an epoch's skips are the same every epoch: do not grow the list
        entry = ({i.gt_index: i for i in insts}, skips)
        if self.frame_cache:
            self._frames[key.frame] = entry
            while len(self._frames) > self.frame_cache:
                self._frames.popitem(last=False)
        return entry

    def __getitem__(self, i: int) -> dict:
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"expected an integer index, got {type(i).__name__}")
        n = len(self.keys)
        if not -n <= i < n:
            raise IndexError(f"expected an index in [{-n}, {n}), got {i}")
        i = int(i) % n
        key = self.keys[i]
        insts, skips = self._frame(key)
        inst = insts.get(key.gt_index)
        model = self.reader.model(key.obj_id)
        item = {"R": self.R[i].copy(), "t": self.t[i].copy(), "model_points": self.model_points(key.obj_id),
                "symmetric": bool(model.symmetric), "symmetries": np.asarray(model.symmetries, np.float32),
                "diameter": float(model.diameter), "obj_id": key.obj_id,
                "scene_id": -1 if key.scene_id is None else int(key.scene_id), "im_id": int(key.im_id),
                "gt_index": int(key.gt_index), "index": i}
        if inst is None:
            return {**item, "valid": False, "skip": skips.get(key.gt_index, "not returned by the reader")}
        rng = np.random.default_rng([self.seed, self.epoch, item["scene_id"] + 1, key.im_id, key.gt_index])
        x = instance_input(inst, self.host, rng, n_points=self.n_points, grid_side=self.grid_side,
                           margin=self.margin, with_rgb=self.with_rgb and inst.rgb is not None)
        return {**item, **x, "K": np.asarray(inst.K, np.float64), "valid": bool(x["mask"].any()), "skip": ""}


_PADDING = {"points": 1.0, "rgb": 0.0, "mask": False}


def collate(items: Sequence[dict]) -> dict | None:
    """Stack the valid items into the batch layout of :mod:`geo6d.nn.batches` (None when none is valid).

    ``points`` (B, N, 3) / ``rgb`` (B, N, 3) / ``mask`` (B, N) padded to the largest N (points with
    1.0, colour 0, ``mask = False``), ``roi`` (B, 4), ``K`` (B, 3, 3), ``R`` (B, 3, 3), ``t`` (B, 3),
    ``model_points`` (B, M, 3) float32; ``symmetries`` (B, S, 4, 4) float32 padded with the identity
    (a min over symmetries is unchanged by it) and ``n_symmetries`` (B,); ``diameter`` (B,) float64;
    ``symmetric`` (B,) bool; ``obj_id``,
    ``scene_id``, ``im_id``, ``gt_index``, ``index`` (B,) int64; ``dropped`` the number of invalid items.
    """
    keep = [it for it in items if it["valid"]]
    if not keep:
        return None
    N = max(it["points"].shape[0] for it in keep)

    def pad(name, it):
        a = it[name]
        if a.shape[0] == N:
            return a
        fill = np.full((N - a.shape[0],) + a.shape[1:], _PADDING[name], dtype=a.dtype)
        return np.concatenate([a, fill])

    f32 = lambda name: torch.as_tensor(np.stack([np.asarray(it[name], np.float32) for it in keep]))  # noqa: E731
    out = {name: torch.as_tensor(np.stack([pad(name, it) for it in keep])) for name in ("points", "rgb", "mask")}
    out["points"], out["rgb"] = out["points"].float(), out["rgb"].float()
    out.update({name: f32(name) for name in ("roi", "K", "R", "t", "model_points")})
    S = max(it["symmetries"].shape[0] for it in keep)
    eye = np.eye(4, dtype=np.float32)
    out["symmetries"] = torch.as_tensor(np.stack([np.concatenate([it["symmetries"], np.broadcast_to(
        eye, (S - it["symmetries"].shape[0], 4, 4))]) for it in keep]))
    out["n_symmetries"] = torch.tensor([it["symmetries"].shape[0] for it in keep], dtype=torch.int64)
    out["diameter"] = torch.tensor([it["diameter"] for it in keep], dtype=torch.float64)
    out["symmetric"] = torch.tensor([it["symmetric"] for it in keep], dtype=torch.bool)
    for name in ("obj_id", "scene_id", "im_id", "gt_index", "index"):
        out[name] = torch.tensor([it[name] for it in keep], dtype=torch.int64)
    out["dropped"] = len(items) - len(keep)
    return out
