"""A synthetic RGB-D pose benchmark rendered with :mod:`geo6d.sim.render`.

Each sample is one object crop of a scene with the target object and (most of
the time) an occluder in front of it, rendered with depth noise and missing
depth, back-projected to camera-frame points and subsampled to
``n_points`` per crop (padded + masked when fewer are visible).

Splits (all from one :class:`SyntheticConfig`, one seed):

* ``train``: translations in the *training box* ``train_xy × train_z``;
* ``test``: same distribution as ``train`` (disjoint scenes);
* ``gap``: the paper's "translation distribution gap": every translation
  outside the training box (``gap_xy`` in |x|, |y| and ``gap_z`` in depth).

The paper's second stress, "10 % of the training data", is a training option
(``train_fraction`` of :class:`geo6d.nn.train.TrainConfig`) on the same data.

Objects are the procedural ones by default (:data:`geo6d.sim.objects.PROCEDURAL_OBJECTS`:
three asymmetric, ``box`` and ``cylinder`` symmetric); with ``models_dir`` the
real BOP models of that folder (e.g. LM-O's, millimetres, with
``models_info.json`` and its ``symmetries_discrete``) are used instead.

Rendering is done once: :func:`load_or_generate` writes an ``.npz`` cache
(atomically; keyed by a hash of the config) so training is never
renderer-bound.  This module needs no torch.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .objects import load_bop_models  # noqa: F401 - re-exported: its old home
from .poses import random_rotation  # noqa: F401 - re-exported: its old home

from .._config import DictConfig
from .._io import cache_folder
from .._progress import progress_bar
from ..camera import LINEMOD_K

__all__ = ["build_crop", "SyntheticConfig", "PoseData", "generate", "load_or_generate", "load", "save", "SPLITS",
           "BENCHMARKS", "load_benchmark",
           "BASE_K", "load_bop_models", "random_rotation"]

SPLITS = ("train", "test", "gap")

#: :data:`geo6d.camera.LINEMOD_K` scaled by 1/4 (a 160 × 120 image): small crops, fast renders.
BASE_K = LINEMOD_K.copy()
BASE_K[:2] /= 4

_FIELDS = ("points", "mask", "rgb", "R", "t", "obj", "roi")
_TABLE = ("model_points", "diameter", "symmetric", "names")


@dataclass
class SyntheticConfig(DictConfig):
    """What to render.

    Attributes
    ----------
    objects : names of procedural objects (ignored with ``models_dir``)
    models_dir : BOP ``models`` folder (``obj_XXXXXX.ply`` + ``models_info.json``), optional
    obj_ids : BOP object ids to use from ``models_dir`` (default: all)
    n_train, n_test, n_gap : samples per split
    n_points : points per crop; n_model_points : model points per object (for ADD)
    train_xy, train_z : training box, metres: x, y uniform in ``train_xy``, depth in ``train_z``
    gap_xy, gap_z : the gap split: |x|, |y| uniform in ``gap_xy`` (random signs), depth in
        ``gap_z`` — every coordinate outside the training box
    rotation_range : largest rotation angle (degrees) from the object's canonical pose;
        ≥ 180 draws uniformly on SO(3).  The default (60°) keeps the rotation learnable by a
        CPU-sized network in minutes, so that the benchmark resolves the translation effects.
    occluder_prob : probability of an occluder in front of the target
    depth_noise : Gaussian depth noise std (m); missing_fraction : random missing depth
    min_points : fewest visible valid points a crop must keep (else it is redrawn)
    crop : rendered crop size (pixels) around the object centre
    seed : the one seed everything is drawn from
    """

    objects: tuple = ("lblock", "wedge", "rock", "box", "cylinder")
    models_dir: str | None = None
    obj_ids: tuple | None = None
    n_train: int = 2000
    n_test: int = 400
    n_gap: int = 400
    n_points: int = 128
    n_model_points: int = 256
    train_xy: tuple = (-0.08, 0.08)
    train_z: tuple = (0.6, 0.9)
    gap_xy: tuple = (0.10, 0.18)
    gap_z: tuple = (0.95, 1.25)
    rotation_range: float = 60.0
    occluder_prob: float = 0.7
    depth_noise: float = 0.002
    missing_fraction: float = 0.1
    min_points: int = 48
    crop: int = 56
    seed: int = 0

    #: issue 21's renames, for configs saved before them
    RENAMED_KEYS: ClassVar[dict[str, str]] = {"object_ids": "obj_ids", "min_visible": "min_points"}

    def __post_init__(self):
        for name in ("n_train", "n_test", "n_gap", "n_points", "n_model_points", "min_points", "crop"):
            v = getattr(self, name)
            least = 0 if name in ("n_train", "n_test", "n_gap") else 1
            if not isinstance(v, (int, np.integer)) or v < least:
                raise ValueError(f"expected an integer '{name}' ≥ {least}, got {v!r}")
        if self.min_points < 3:
            raise ValueError(f"expected 'min_points' ≥ 3, got {self.min_points}")
        lo, hi = self.train_xy
        g0, g1 = self.gap_xy
        if not (lo < hi and 0 <= g0 < g1 and g0 > max(abs(lo), abs(hi))):
            raise ValueError(f"expected gap_xy {self.gap_xy} beyond the training range {self.train_xy}")
        if not (0 < self.train_z[0] < self.train_z[1] < self.gap_z[0] < self.gap_z[1]):
            raise ValueError(f"expected 0 < train_z < gap_z (disjoint), got {self.train_z} and {self.gap_z}")
        if not 0 <= self.missing_fraction < 1 or self.depth_noise < 0 or not 0 <= self.occluder_prob <= 1:
            raise ValueError("expected missing_fraction in [0, 1), depth_noise ≥ 0, occluder_prob in [0, 1]")
        self.objects = tuple(self.objects)
        self.train_xy, self.train_z = tuple(self.train_xy), tuple(self.train_z)
        self.gap_xy, self.gap_z = tuple(self.gap_xy), tuple(self.gap_z)
        if self.obj_ids is not None:
            self.obj_ids = tuple(int(i) for i in self.obj_ids)


    def key(self) -> str:
        """A short hash of everything that changes the rendered data."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class PoseData:
    """One split: padded crops plus the object table (numpy only).

    Per sample (S samples, P points): ``points`` (S,P,3) float32 metres, ``mask`` (S,P)
    bool, ``rgb`` (S,P,3) float32 in [0,1], ``R`` (S,3,3) float64, ``t`` (S,3) float64,
    ``obj`` (S,) int64 index into the table, ``roi`` (S,4) float64 ``(u0, v0, u1, v1)``
    in the pixels of ``K``.  Table (O objects): ``model_points`` (O,M,3) metres,
    ``diameter`` (O,) metres, ``symmetric`` (O,) bool, ``names`` (O,) str.
    """

    points: np.ndarray
    mask: np.ndarray
    rgb: np.ndarray
    R: np.ndarray
    t: np.ndarray
    obj: np.ndarray
    roi: np.ndarray
    K: np.ndarray
    model_points: np.ndarray
    diameter: np.ndarray
    symmetric: np.ndarray
    names: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def subset(self, index) -> "PoseData":
        index = np.asarray(index)
        per = {k: getattr(self, k)[index] for k in _FIELDS}
        return PoseData(**per, K=self.K, **{k: getattr(self, k) for k in _TABLE})


# ----------------------------------------------------------------------------- objects
def _objects(cfg: SyntheticConfig):
    if cfg.models_dir is not None:
        return load_bop_models(cfg.models_dir, cfg.obj_ids)
    from .objects import procedural_object

    return [procedural_object(n) for n in cfg.objects]


# ----------------------------------------------------------------------------- rendering
def _translation(cfg: SyntheticConfig, split: str, rng) -> np.ndarray:
    if split == "gap":
        z = rng.uniform(*cfg.gap_z)
        xy = rng.uniform(*cfg.gap_xy, size=2) * rng.choice([-1.0, 1.0], size=2)
    else:
        z = rng.uniform(*cfg.train_z)
        xy = rng.uniform(*cfg.train_xy, size=2)
    return np.array([xy[0], xy[1], z])


def build_crop(points, n_points: int, rng, rgb=None, mask_box=None) -> dict:
    """One network input: the crop rule of the training data, also used for real frames.

    Parameters
    ----------
    points : (m, 3) camera-frame points of the instance (metres), m ≥ 1
    n_points : P, points per crop
    rng : numpy Generator — draws ``min(P, m)`` of the points without replacement
    rgb : (m, 3) colours in [0, 1], optional
    mask_box : (x, y, w, h) box of the visible mask (w, h counted inclusively), optional

    Returns
    -------
    dict with ``points`` (P, 3) float32 (padding ``1.0``), ``mask`` (P,) bool,
    ``rgb`` (P, 3) float32 (padding 0), ``index`` (k,) the kept rows of ``points``,
    ``roi`` (4,) float64 ``(u_min, v_min, u_max, v_max) = (x, y, x + w − 1, y + h − 1)``
    or None.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1:
        raise ValueError(f"expected 'points' of shape (m, 3) with m ≥ 1, got shape {pts.shape}")
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise ValueError(f"expected a positive integer 'n_points', got {n_points!r}")
    m = pts.shape[0]
    sel = rng.choice(m, size=min(int(n_points), m), replace=False)
    out_pts = np.ones((n_points, 3), np.float32)
    out_mask = np.zeros(n_points, bool)
    out_rgb = np.zeros((n_points, 3), np.float32)
    out_pts[: sel.size] = pts[sel]
    out_mask[: sel.size] = True
    if rgb is not None:
        c = np.asarray(rgb)
        if c.shape != pts.shape:
            raise ValueError(f"expected 'rgb' of shape {pts.shape} like 'points', got shape {c.shape}")
        out_rgb[: sel.size] = c[sel]
    roi = None
    if mask_box is not None:
        x, y, w, h = (float(v) for v in mask_box)
        roi = np.array([x, y, x + w - 1.0, y + h - 1.0])
    return {"points": out_pts, "mask": out_mask, "rgb": out_rgb, "index": sel, "roi": roi}


def _render_split(cfg: SyntheticConfig, split: str, n: int, meshes, model_points, rng, progress=None):
    from geo6d import backproject, project

    from .render import crop_intrinsics, render

    P = cfg.n_points
    out = {
        "points": np.ones((n, P, 3), np.float32), "mask": np.zeros((n, P), bool),
        "rgb": np.zeros((n, P, 3), np.float32), "R": np.zeros((n, 3, 3)), "t": np.zeros((n, 3)),
        "obj": np.zeros(n, np.int64), "roi": np.zeros((n, 4)),
    }
    O = len(meshes)
    i = 0
    while i < n:
        k = int(rng.integers(O))
        R, t = random_rotation(rng, cfg.rotation_range), _translation(cfg, split, rng)
        scene, poses = [meshes[k]], [(R, t)]
        if O > 1 and rng.uniform() < cfg.occluder_prob:
            j = int(rng.choice([m for m in range(O) if m != k]))
            # in front of the target, shifted sideways by about one object radius
            direction = rng.normal(size=2)
            direction /= np.linalg.norm(direction)
            shift = direction * rng.uniform(0.3, 0.6) * 0.5 * (meshes[k].diameter + meshes[j].diameter)
            tj = t * rng.uniform(0.7, 0.8) + np.array([shift[0], shift[1], 0.0])
            scene.append(meshes[j])
            poses.append((random_rotation(rng), tj))
        uc, vc = project(t[None], BASE_K)[0]
        x0, y0 = np.floor(uc - cfg.crop / 2), np.floor(vc - cfg.crop / 2)
        Kc = crop_intrinsics(BASE_K, x0, y0)
        res = render(scene, poses, Kc, cfg.crop, cfg.crop, depth_noise=cfg.depth_noise,
                     missing_fraction=cfg.missing_fraction, rng=rng)
        vis = res.mask(0) & res.valid
        if int(vis.sum()) < cfg.min_points:
            continue  # too occluded / missing: redraw
        pts, pix = backproject(res.depth, Kc, vis)
        vv, uu = np.nonzero(res.mask(0))
        box = (uu.min() + x0, vv.min() + y0, uu.max() - uu.min() + 1, vv.max() - vv.min() + 1)
        crop = build_crop(pts, P, rng, rgb=res.rgb[pix[:, 1], pix[:, 0]], mask_box=box)
        out["points"][i], out["mask"][i], out["rgb"][i], out["roi"][i] = (
            crop["points"], crop["mask"], crop["rgb"], crop["roi"])
        out["R"][i], out["t"][i], out["obj"][i] = R, t, k
        i += 1
        if progress is not None:
            progress.update(1)
    return out


def generate(cfg: SyntheticConfig | None = None, *, progress: bool = False) -> dict[str, PoseData]:
    """Render every split of ``cfg`` (deterministic in ``cfg.seed``)."""
    cfg = cfg or SyntheticConfig()
    meshes = _objects(cfg)
    rng = np.random.default_rng(cfg.seed)
    model_points = np.stack([m.sample_points(cfg.n_model_points, rng) for m in meshes])
    table = dict(
        model_points=model_points.astype(np.float64),
        diameter=np.array([m.diameter for m in meshes], dtype=np.float64),
        symmetric=np.array([bool(m.symmetric) for m in meshes]),
        names=np.array([m.name for m in meshes]),
    )
    bar = progress_bar(None, total=cfg.n_train + cfg.n_test + cfg.n_gap, desc="render", unit="crop",
                       progress=progress, leave=False)
    splits = {}
    for split, n in (("train", cfg.n_train), ("test", cfg.n_test), ("gap", cfg.n_gap)):
        arrays = _render_split(cfg, split, n, meshes, model_points, np.random.default_rng([cfg.seed, len(split), n]), bar)
        splits[split] = PoseData(**arrays, K=BASE_K.copy(), **table)
    if bar is not None:
        bar.close()
    return splits


def save(splits: dict[str, PoseData], path: str | os.PathLike, cfg: SyntheticConfig | None = None) -> Path:
    """Write ``splits`` to one ``.npz`` atomically (tmp file + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {}
    first = next(iter(splits.values()))
    for k in _TABLE:
        arrays[f"table.{k}"] = getattr(first, k)
    arrays["K"] = first.K
    for name, d in splits.items():
        for k in _FIELDS:
            arrays[f"{name}.{k}"] = getattr(d, k)
    arrays["config"] = np.array(json.dumps(cfg.to_dict() if cfg else {}, default=list))
    import io

    from .._io import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load(path: str | os.PathLike) -> dict[str, PoseData]:
    """Read a file written by :func:`save` (no pickle).

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a damaged or foreign one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            table = {k: z[f"table.{k}"] for k in _TABLE}
            K = z["K"]
            names = sorted({k.split(".")[0] for k in z.files if "." in k and not k.startswith("table.")})
            return {s: PoseData(**{k: z[f"{s}.{k}"] for k in _FIELDS}, K=K, **table) for s in names}
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, KeyError, ValueError, EOFError, OSError) as exc:
        raise ValueError(f"expected an .npz written by geo6d.sim.synthetic.save, got {path}, which is damaged "
                         f"or another file ({type(exc).__name__}: {exc})") from exc


def load_or_generate(cfg: SyntheticConfig | None = None, cache_dir: str | os.PathLike | None = None,
                     *, progress: bool = False, verbose: bool = False) -> dict[str, PoseData]:
    """The cached splits of ``cfg``, rendering (once) when the cache lacks them.

    ``cache_dir`` defaults to ``$GEO6D_CACHE`` or ``~/.cache/geo6d``; the file is
    ``synthetic-<config hash>.npz``.
    """
    cfg = cfg or SyntheticConfig()
    path = cache_folder(cache_dir) / f"synthetic-{cfg.key()}.npz"
    if path.is_file():
        try:
            return load(path)
        except ValueError as exc:  # e.g. truncated by a full disk or a copy: render it again
            warnings.warn(f"damaged render cache {path}, rendering it again ({exc})", RuntimeWarning, stacklevel=2)
    t0 = time.perf_counter()
    splits = generate(cfg, progress=progress)
    save(splits, path, cfg)
    if verbose:
        print(f"[synthetic] rendered {sum(len(s) for s in splits.values())} crops in "
              f"{time.perf_counter() - t0:.1f} s -> {path}")
    return splits


#: The benchmarks by name: the point-subset one of this module and the image-grid,
#: LM-O-like one of :mod:`geo6d.sim.lmo_like` (the dense host needs grids).
BENCHMARKS = ("points", "lmo_like")


def load_benchmark(name: str, config: dict | None = None, cache_dir: str | os.PathLike | None = None, *,
                   progress: bool = False, verbose: bool = False, workers: int = 1) -> dict:
    """The cached splits of benchmark ``name`` (:data:`BENCHMARKS`) with config fields ``config``
    (``workers``: rendering processes, lmo_like only)."""
    if name not in BENCHMARKS:
        raise ValueError(f"expected a benchmark in {BENCHMARKS}, got {name!r}")
    if name == "points":
        return load_or_generate(SyntheticConfig.from_dict(config or {}), cache_dir, progress=progress, verbose=verbose)
    from . import lmo_like

    return lmo_like.load_or_generate(lmo_like.LmoLikeConfig.from_dict(config or {}), cache_dir, progress=progress,
                                     verbose=verbose, workers=workers)
