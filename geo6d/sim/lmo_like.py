"""An LM-O-like synthetic RGB-D benchmark stored as S × S image grids (for dense CNN hosts).

Every sample is one object crop: a square window around the visible mask of
the target, resampled (nearest neighbour) to an ``S × S`` grid of camera-frame
points ``xyz``, the target's visible ``mask`` and the (unmasked) colour
``rgb``, together with the ground-truth pose and everything needed to map a
grid pixel back to the full image (``K``, ``crop``).  Crops are rendered with
the CPU ray-caster :mod:`geo6d.sim.render` at full LineMOD resolution
(640 × 480, :data:`geo6d.camera.LINEMOD_K`) and cut out
by :func:`crop_to_grid` — the one crop rule, used for rendered and real frames.

Pose model
----------
LineMOD-like training capture: the object stands z-up on a table and the
camera sits on the upper hemisphere looking at it.

* elevation uniform in ``elevation_deg`` (default 10°–88°; the LM-O scene-2 GT
  spans 9°–88°), azimuth uniform in [0°, 360°), in-plane rotation about the
  viewing ray uniform in ``inplane_deg`` (default ±60°; LM-O GT 5th–95th
  percentile −59°…35°; with this module's in-plane convention, :func:`pose_stats`
  gives −51°…42°, range −89°…64°).  This is the *allocentric* rotation ``R_allo`` (the
  camera looking straight at the object): its image x axis is horizontal
  (⟂ the object's z axis), image y points "down" the object's z axis, then
  turned by the in-plane angle.
* the object sits at ``t`` with depth ``t_z`` and off-axis angle ``θ`` (between
  the ray through ``t`` and the optical axis; direction uniform in the image
  plane, ``tan θ`` area-uniform over the disc / annulus of the normalised image
  plane, like a position uniform in the image);
* the egocentric rotation is ``R = R_ray · R_allo``, ``R_ray`` the smallest
  rotation taking the optical axis (0, 0, 1) onto ``t/|t|``.  The camera centre
  in the object frame, ``c = −Rᵀt``, is then at the sampled elevation
  (``asin(c_z/|c|)``) and azimuth, so the object's *appearance* distribution is
  the same in every split and only its position moves.

Splits (:data:`SPLITS`):

* ``train`` / ``val`` / ``test``: ``t_z`` in ``train_z`` (0.65–1.15 m,
  LineMOD-like; LM-O GT 5th–95th percentile 0.67–1.22 m), ``θ ≤ train_offaxis_deg``
  (5°: LineMOD objects sit near the image centre);
* ``gap_lateral``: ``θ`` in ``gap_lateral_deg`` (12°–30°; LM-O GT off-axis median
  13°, 95th percentile 27°, max 36°), depth from ``train_z``;
* ``gap_depth``: ``t_z`` in ``gap_z`` (1.3–1.6 m), off-axis as in training;
* ``lmo_poses`` (semi-real, needs ``lmo_root``): every GT instance of the 21 LM-O
  scene-2 images with GT, rendered in its whole GT scene with the real GT poses
  and the training sensor noise, coloured with the *real* RGB image (pixels outside
  the image 0).  Its ``visib_fract`` comes from this render, so it knows only the
  occlusion by GT objects, not by the scene's un-modelled clutter (the benchvise):
  157 of the 159 instances pass ``min_visib_fract = 0.1`` (BOP's values: 154).
  Instances truncated by the image border are kept (no redraw is possible);
* ``real`` (needs ``lmo_root``): the real RGB-D frames (image 3 — the only one
  with depth), masks ``mask_visib_derived``, through the same crop rule.

Occluder (probability ``occluder_prob``): another object of the set at
0.7–0.8 × ``t`` shifted sideways (⟂ the ray) by 0.3–0.6 × the sum of the two
objects' radii, uniformly random rotation.  Samples are redrawn when the
target's visible fraction is below ``min_visib_fract``, its visible box touches
the image border (``train`` … ``gap_depth`` only) or the grid keeps fewer than
``min_pixels`` valid pixels.  (Far off-axis ``gap_lateral`` poses leave the
480-pixel-high image more often, so that split's accepted off-axis directions
lean towards the image's horizontal axis.)

Rendering of one sample: pass 1 renders, at full resolution, the window of
the target's projected vertex box with the scene objects that can reach it,
plus the target alone (amodal) → visible mask, ``roi`` (end-inclusive) and
``visib_fract``; pass 2 renders the square crop window with the sensor noise
(``depth_noise``, ``missing_fraction``, ``min_incidence``) and hands it to
:func:`crop_to_grid`.  Each split draws from its own generator
``np.random.default_rng([seed, SPLITS.index(split), chunk])`` per chunk of 250
samples (the unit of :func:`generate`'s ``workers``): deterministic.

Everything is in metres.  :func:`load_or_generate` caches the splits as one
``.npy`` per array (memory-mapped on load) in ``lmo_like-<key>``, written
atomically.  This module needs no torch.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import shutil
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path
import numpy as np

from .._config import DictConfig
from .._progress import progress_bar
from ..camera import LINEMOD_IMAGE_SIZE, LINEMOD_K

__all__ = ["SPLITS", "LmoLikeConfig", "GridData", "crop_to_grid", "sample_pose", "pose_stats", "generate",
           "save", "load", "load_or_generate", "LINEMOD_K"]

SPLITS = ("train", "val", "test", "gap_lateral", "gap_depth", "lmo_poses", "real")
_POSE_SPLITS = SPLITS[:5]

# LINEMOD_K (re-exported): the full-image LineMOD intrinsics, those of lmo/camera.json; their owner is
# geo6d.camera, with the image size LINEMOD_IMAGE_SIZE.

_FIELDS = ("xyz", "mask", "rgb", "R", "t", "obj", "roi", "K", "crop", "visib_fract")
_TABLE = ("model_points", "diameter", "symmetric", "names", "obj_ids")
#: Bumped whenever the rendering changes, so that old caches are not reused.
_FORMAT = 1
#: Consecutive rejected draws after which a split is declared impossible to fill.
_MAX_REJECTS = 2000
_SCENE = "test/000002"
#: Sideways shift of an occluder, in units of the sum of the two objects' radii.
_OCCLUDER_SHIFT = (0.3, 0.6)


# ----------------------------------------------------------------------------- config
def _pair(cfg, name: str) -> tuple[float, float]:
    v = getattr(cfg, name)
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"expected '{name}' as a pair of numbers (lo, hi), got {v!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"expected '{name}' as finite (lo, hi) with lo <= hi, got {v!r}")
    setattr(cfg, name, (lo, hi))
    return lo, hi


def _int(cfg, name: str, least: int) -> int:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
        raise ValueError(f"expected an integer '{name}' >= {least}, got {v!r}")
    setattr(cfg, name, int(v))
    return int(v)


def _float(cfg, name: str, lo: float, hi: float, hi_open: bool = False) -> float:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"expected a number '{name}', got {v!r}")
    f = float(v)
    if not (math.isfinite(f) and lo <= f and (f < hi if hi_open else f <= hi)):
        raise ValueError(f"expected '{name}' in [{lo}, {hi}{')' if hi_open else ']'}, got {v!r}")
    setattr(cfg, name, f)  # floats, so that the key does not depend on 1 vs 1.0
    return f


@dataclass
class LmoLikeConfig(DictConfig):
    """What to render (see the module docstring for the pose model).

    Attributes
    ----------
    lmo_root : BOP LM-O folder (``models/``, ``camera.json``, ``test/000002``); None → the
        procedural ``objects`` and no ``lmo_poses`` / ``real`` splits
    object_ids : BOP ids of the object table (default all 8 LM-O objects)
    objects : procedural object names (used without ``lmo_root``)
    n_train, n_val, n_test, n_gap : samples per split (``n_gap`` for each gap split)
    size : S, the grid side; margin : crop side = ``ceil(margin · max(w, h))`` of the visible box
    n_model_points : surface points per object in the table
    train_z : depth range (m) of train/val/test and gap_lateral
    train_offaxis_deg : largest off-axis angle of train/val/test and gap_depth
    gap_lateral_deg : off-axis range of gap_lateral; gap_z : depth range of gap_depth
    elevation_deg, inplane_deg : ranges of the allocentric viewpoint (degrees)
    occluder_prob : probability of an occluder in front of the target
    depth_noise : Gaussian depth std (m); missing_fraction : random missing depth;
        min_incidence : drop depth where ``|n·ω|`` is below it
    min_visib_fract : fewest visible / full-silhouette pixels a sample keeps
    min_pixels : fewest valid (mask and depth) grid pixels a sample keeps
    seed : the one seed everything is drawn from
    """

    lmo_root: str | None = None
    object_ids: tuple | None = None
    objects: tuple = ("lblock", "wedge", "rock", "box", "cylinder")
    n_train: int = 4000
    n_val: int = 400
    n_test: int = 400
    n_gap: int = 400
    size: int = 32
    margin: float = 1.25
    n_model_points: int = 512
    train_z: tuple = (0.65, 1.15)
    train_offaxis_deg: float = 5.0
    gap_lateral_deg: tuple = (12.0, 30.0)
    gap_z: tuple = (1.3, 1.6)
    elevation_deg: tuple = (10.0, 88.0)
    inplane_deg: tuple = (-60.0, 60.0)
    occluder_prob: float = 0.5
    depth_noise: float = 0.002
    missing_fraction: float = 0.05
    min_incidence: float = 0.1
    min_visib_fract: float = 0.1
    min_pixels: int = 24
    seed: int = 0

    def __post_init__(self):
        if self.lmo_root is not None:
            if not isinstance(self.lmo_root, (str, os.PathLike)):
                raise ValueError(f"expected 'lmo_root' as a folder path or None, got {self.lmo_root!r}")
            self.lmo_root = os.fspath(self.lmo_root)
        if self.object_ids is not None:
            ids = self.object_ids if isinstance(self.object_ids, (tuple, list)) else (self.object_ids,)
            if (not ids or any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 1 for i in ids)
                    or len(set(int(i) for i in ids)) != len(ids)):
                raise ValueError(f"expected 'object_ids' as distinct positive BOP ids or None, got {self.object_ids!r}")
            self.object_ids = tuple(int(i) for i in ids)
        from .objects import PROCEDURAL_OBJECTS

        objs = (self.objects,) if isinstance(self.objects, str) else tuple(self.objects)
        if not objs or any(o not in PROCEDURAL_OBJECTS for o in objs) or len(set(objs)) != len(objs):
            raise ValueError(f"expected 'objects' as distinct names from {PROCEDURAL_OBJECTS}, got {self.objects!r}")
        self.objects = objs
        for name in ("n_train", "n_val", "n_test", "n_gap", "seed"):
            _int(self, name, 0)
        _int(self, "size", 4)
        _int(self, "n_model_points", 1)
        _int(self, "min_pixels", 1)
        if self.min_pixels > self.size**2:
            raise ValueError(f"expected 'min_pixels' <= size² = {self.size**2}, got {self.min_pixels}")
        _float(self, "margin", 1.0, 10.0)
        z0, z1 = _pair(self, "train_z")
        g0, g1 = _pair(self, "gap_z")
        if not (0 < z0 < z1 and 0 < g0 < g1):
            raise ValueError(f"expected positive, non-empty depth ranges, got train_z {self.train_z}, "
                             f"gap_z {self.gap_z}")
        if not (g0 > z1 or g1 < z0):
            raise ValueError(f"expected 'gap_z' disjoint from 'train_z' {self.train_z}, got {self.gap_z}")
        off = _float(self, "train_offaxis_deg", 0.0, 90.0, hi_open=True)
        a0, a1 = _pair(self, "gap_lateral_deg")
        if not (off < a0 < a1 < 90.0):
            raise ValueError(f"expected 'gap_lateral_deg' within ({off}, 90) (beyond train_offaxis_deg), "
                             f"got {self.gap_lateral_deg}")
        e0, e1 = _pair(self, "elevation_deg")
        if not (-90.0 < e0 and e1 < 90.0):
            raise ValueError(f"expected 'elevation_deg' within (-90, 90), got {self.elevation_deg}")
        i0, i1 = _pair(self, "inplane_deg")
        if not (-180.0 <= i0 and i1 <= 180.0):
            raise ValueError(f"expected 'inplane_deg' within [-180, 180], got {self.inplane_deg}")
        _float(self, "occluder_prob", 0.0, 1.0)
        _float(self, "depth_noise", 0.0, 1.0)
        _float(self, "missing_fraction", 0.0, 1.0, hi_open=True)
        _float(self, "min_incidence", 0.0, 1.0, hi_open=True)
        _float(self, "min_visib_fract", 0.0, 1.0)

    def key(self) -> str:
        """A short hash of every field (and of the data format version)."""
        blob = json.dumps({"format": _FORMAT, **self.to_dict()}, sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ----------------------------------------------------------------------------- data
@dataclass
class GridData:
    """One split of grid crops plus the object table (numpy; arrays may be read-only memmaps).

    Per sample (n samples, S = grid side): ``xyz`` (n,S,S,3) float32 camera-frame points (m),
    0 where there is no depth or outside the image; ``mask`` (n,S,S) bool visible silhouette
    of the target; ``rgb`` (n,S,S,3) uint8 full crop colour; ``R`` (n,3,3), ``t`` (n,3) float64
    ground truth (``x_cam = R a + t``); ``obj`` (n,) int64 index into the table; ``roi`` (n,4)
    end-inclusive visible box ``(u_min, v_min, u_max, v_max)`` in full-image pixels; ``K``
    (n,3,3) full-image intrinsics; ``crop`` (n,4) ``(x0, y0, side, scale)``: grid pixel
    ``(i, j)`` samples full-image pixel ``(x0 + ⌊(j+½)·side/S⌋, y0 + ⌊(i+½)·side/S⌋)``,
    ``scale = S/side``; ``visib_fract`` (n,).  Table (O objects): ``model_points`` (O,M,3) m,
    ``diameter`` (O,) m, ``symmetric`` (O,) bool, ``names`` (O,) str, ``obj_ids`` (O,) int
    (BOP id, −1 for procedural objects).
    """

    xyz: np.ndarray
    mask: np.ndarray
    rgb: np.ndarray
    R: np.ndarray
    t: np.ndarray
    obj: np.ndarray
    roi: np.ndarray
    K: np.ndarray
    crop: np.ndarray
    visib_fract: np.ndarray
    model_points: np.ndarray
    diameter: np.ndarray
    symmetric: np.ndarray
    names: np.ndarray
    obj_ids: np.ndarray

    def __post_init__(self):
        n = len(self.xyz)
        bad = [k for k in _FIELDS if len(getattr(self, k)) != n]
        if bad:
            raise ValueError(f"expected {n} samples in every per-sample array, got other lengths for {bad}")

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """(n,S,S) bool: target pixels with a depth measurement (``mask & (z > 0)``)."""
        return np.asarray(self.mask) & (np.asarray(self.xyz[..., 2]) > 0)

    def subset(self, index) -> "GridData":
        """An in-memory copy of the samples ``index`` (any numpy index), same object table."""
        index = np.asarray(index)
        per = {k: np.array(getattr(self, k)[index]) for k in _FIELDS}
        return GridData(**per, **{k: getattr(self, k) for k in _TABLE})


def _empty(n: int, S: int) -> dict[str, np.ndarray]:
    return {
        "xyz": np.zeros((n, S, S, 3), np.float32), "mask": np.zeros((n, S, S), bool),
        "rgb": np.zeros((n, S, S, 3), np.uint8), "R": np.zeros((n, 3, 3)), "t": np.zeros((n, 3)),
        "obj": np.zeros(n, np.int64), "roi": np.zeros((n, 4)), "K": np.zeros((n, 3, 3)),
        "crop": np.zeros((n, 4)), "visib_fract": np.zeros(n),
    }


# ----------------------------------------------------------------------------- crop rule
def _window(roi, margin: float) -> tuple[int, int, int]:
    """``(x0, y0, side)`` of the square crop window of an end-inclusive box."""
    u0, v0, u1, v1 = roi
    side = max(1, math.ceil(margin * max(u1 - u0 + 1, v1 - v0 + 1) - 1e-9))  # 1e-9: 1.1·10 is not 11
    # the integer window whose centre is nearest the box centre (ties to the top-left)
    x0 = math.floor((u0 + u1 + 1 - side) / 2)
    y0 = math.floor((v0 + v1 + 1 - side) / 2)
    return x0, y0, side


def _grid_index(x0: int, side: int, size: int) -> np.ndarray:
    # exact integer form of x0 + floor((j + 0.5) * side / S)
    return x0 + ((2 * np.arange(size) + 1) * side) // (2 * size)


def crop_to_grid(depth_m, rgb, mask, K, roi, size: int, margin: float = 1.25) -> dict:
    """Cut the square crop around ``roi`` and resample it (nearest neighbour) to ``size × size``.

    The one crop rule of the benchmark, for rendered and real frames alike: a square window
    of side ``ceil(margin · max(w, h))`` (``w = u_max − u_min + 1``) centred on the roi centre
    (top-left ``x0 = ⌊(u_min + u_max + 1 − side)/2⌋``, same for ``y0``); grid pixel
    ``(i, j)`` (row, column) takes image pixel ``(x0 + ⌊(j+½)·side/S⌋, y0 + ⌊(i+½)·side/S⌋)``.

    Parameters
    ----------
    depth_m : (H, W) depth in metres, 0 / non-finite = no measurement
    rgb : (H, W, 3) uint8 colour image, or None (grid colour 0)
    mask : (H, W) bool visible mask of the target
    K : (3, 3) intrinsics of this image (pixel centres at integer coordinates)
    roi : (u_min, v_min, u_max, v_max) end-inclusive box, pixels of this image
    size : S, the grid side; margin : float ≥ 1

    Returns
    -------
    dict with ``xyz`` (S,S,3) float32 back-projected points ``((u−cx)d/fx, (v−cy)d/fy, d)``
    (0 where the depth is missing or the pixel is outside the image), ``mask`` (S,S) bool,
    ``rgb`` (S,S,3) uint8 (0 outside the image) and ``crop`` (4,) float64
    ``(x0, y0, side, S/side)`` in this image's pixels.
    """
    from geo6d.camera import as_intrinsics

    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.dtype.kind not in "fiu" or depth.size == 0:
        raise ValueError(f"expected 'depth_m' as a non-empty (H, W) numeric image, got shape {depth.shape} "
                         f"dtype {depth.dtype}")
    H, W = depth.shape
    m = np.asarray(mask)
    if m.shape != (H, W) or m.dtype.kind not in "biu":
        raise ValueError(f"expected a boolean 'mask' of shape {(H, W)}, got shape {m.shape} dtype {m.dtype}")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (H, W, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"expected 'rgb' as uint8 of shape {(H, W, 3)}, got shape {rgb.shape} dtype {rgb.dtype}")
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"expected a positive integer 'size', got {size!r}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(margin) and margin >= 1.0):
        raise ValueError(f"expected a finite 'margin' >= 1, got {margin!r}")
    r = np.asarray(roi, dtype=np.float64).reshape(-1)
    if r.shape != (4,) or not np.all(np.isfinite(r)) or r[2] < r[0] or r[3] < r[1]:
        raise ValueError(f"expected 'roi' as finite (u_min, v_min, u_max, v_max) with max >= min, got {roi!r}")
    cam = as_intrinsics(K)
    S = int(size)
    x0, y0, side = _window(r.tolist(), float(margin))
    cols, rows = _grid_index(x0, side, S), _grid_index(y0, side, S)
    inside = ((rows >= 0) & (rows < H))[:, None] & ((cols >= 0) & (cols < W))[None, :]
    rr, cc = np.clip(rows, 0, H - 1)[:, None], np.clip(cols, 0, W - 1)[None, :]
    d = depth[rr, cc].astype(np.float64)
    ok = inside & np.isfinite(d) & (d > 0)
    d = np.where(ok, d, 0.0)
    xyz = np.stack([(cc - cam.cx) * d / cam.fx, (rr - cam.cy) * d / cam.fy, d], axis=-1)
    xyz[~ok] = 0.0
    out_rgb = np.zeros((S, S, 3), np.uint8)
    if rgb is not None:
        out_rgb = np.where(inside[..., None], rgb[rr, cc], 0).astype(np.uint8)
    return {
        "xyz": xyz.astype(np.float32),
        "mask": (m[rr, cc] != 0) & inside,
        "rgb": out_rgb,
        "crop": np.array([x0, y0, side, S / side], dtype=np.float64),
    }


# ----------------------------------------------------------------------------- poses
def _ray_rotation(t: np.ndarray) -> np.ndarray:
    """(…, 3, 3) smallest rotations taking (0, 0, 1) onto ``t/|t|`` (t_z > 0)."""
    d = t / np.linalg.norm(t, axis=-1, keepdims=True)
    v = np.stack([-d[..., 1], d[..., 0], np.zeros_like(d[..., 0])], axis=-1)  # e_z × d
    Kx = np.zeros(d.shape[:-1] + (3, 3))
    Kx[..., 0, 1], Kx[..., 0, 2] = -v[..., 2], v[..., 1]
    Kx[..., 1, 0], Kx[..., 1, 2] = v[..., 2], -v[..., 0]
    Kx[..., 2, 0], Kx[..., 2, 1] = -v[..., 1], v[..., 0]
    # Rodrigues with |v| = sin θ, e_z·d = cos θ: R = I + K + K²/(1 + cos θ), stable at θ = 0
    return np.eye(3) + Kx + (Kx @ Kx) / (1.0 + d[..., 2])[..., None, None]


def _look_rotation(elev: np.ndarray, azim: np.ndarray) -> np.ndarray:
    """(…, 3, 3) allocentric rotation (no in-plane turn) of a camera at elevation/azimuth (radians).

    Rows are the camera axes in the object frame: z towards the object centre, y along
    the object's −z projected onto the image plane (object "up" is image up), x = y × z.
    """
    ce, se = np.cos(elev), np.sin(elev)
    c = np.stack([ce * np.cos(azim), ce * np.sin(azim), se], axis=-1)
    z = -c
    up = np.zeros_like(c)
    up[..., 2] = 1.0
    y = -(up - se[..., None] * c) / ce[..., None]
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-2)


def _rot_z(gamma: np.ndarray) -> np.ndarray:
    c, s = np.cos(gamma), np.sin(gamma)
    out = np.zeros(np.shape(gamma) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1], out[..., 2, 2] = c, -s, s, c, 1.0
    return out


def _offaxis_tan(rng, lo_deg: float, hi_deg: float) -> float:
    # area-uniform over the disc / annulus of the normalised image plane
    a, b = math.tan(math.radians(lo_deg)) ** 2, math.tan(math.radians(hi_deg)) ** 2
    return math.sqrt(rng.uniform(a, b))


def sample_pose(cfg: LmoLikeConfig, split: str, rng) -> tuple[np.ndarray, np.ndarray]:
    """One ground-truth pose ``(R (3, 3), t (3,))`` of a split (see the module docstring).

    Parameters
    ----------
    cfg : LmoLikeConfig
    split : one of ``train``, ``val``, ``test``, ``gap_lateral``, ``gap_depth``
    rng : numpy Generator (or a seed)
    """
    if split not in _POSE_SPLITS:
        raise ValueError(f"expected 'split' in {_POSE_SPLITS}, got {split!r}")
    rng = np.random.default_rng(rng)
    elev = math.radians(rng.uniform(*cfg.elevation_deg))
    azim = math.radians(rng.uniform(0.0, 360.0))
    gamma = math.radians(rng.uniform(*cfg.inplane_deg))
    z = rng.uniform(*(cfg.gap_z if split == "gap_depth" else cfg.train_z))
    lo, hi = cfg.gap_lateral_deg if split == "gap_lateral" else (0.0, cfg.train_offaxis_deg)
    tan = _offaxis_tan(rng, lo, hi)
    phi = rng.uniform(0.0, 2 * math.pi)
    t = z * np.array([tan * math.cos(phi), tan * math.sin(phi), 1.0])
    R_allo = _rot_z(np.float64(gamma)) @ _look_rotation(np.float64(elev), np.float64(azim))
    return _ray_rotation(t) @ R_allo, t


def pose_stats(R, t) -> dict[str, np.ndarray]:
    """Viewpoint factors of poses, the inverse of :func:`sample_pose`.

    Parameters
    ----------
    R : (n, 3, 3) or (3, 3) rotations; t : (n, 3) or (3,) translations (m), t_z > 0

    Returns
    -------
    dict of arrays of shape (n,) (or () for one pose): ``depth`` (t_z, m), ``offaxis_deg``
    (angle between the ray through t and the optical axis), ``elevation_deg``
    (``asin(c_z/|c|)``, ``c = −Rᵀt`` the camera centre in the object frame),
    ``azimuth_deg`` in [0, 360), ``inplane_deg`` in (−180, 180].
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,) or R.shape[:-2] != t.shape[:-1] or R.ndim > 3:
        raise ValueError(f"expected R (n, 3, 3) and t (n, 3) (or one pose), got shapes {R.shape} and {t.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.all(t[..., 2] > 0)):
        raise ValueError("expected finite poses with t_z > 0, got non-finite values or t_z <= 0")
    norm = np.linalg.norm(t, axis=-1)
    c = -np.einsum("...ji,...j->...i", R, t)
    elev = np.arcsin(np.clip(c[..., 2] / norm, -1.0, 1.0))
    azim = np.arctan2(c[..., 1], c[..., 0])
    R_allo = np.swapaxes(_ray_rotation(t), -1, -2) @ R
    M = R_allo @ np.swapaxes(_look_rotation(elev, azim), -1, -2)  # = Rz(γ)
    return {
        "depth": np.array(t[..., 2]),
        "offaxis_deg": np.degrees(np.arccos(np.clip(t[..., 2] / norm, -1.0, 1.0))),
        "elevation_deg": np.degrees(elev),
        "azimuth_deg": np.degrees(azim) % 360.0,
        "inplane_deg": np.degrees(np.arctan2(M[..., 1, 0], M[..., 0, 0])),
    }


# ----------------------------------------------------------------------------- objects
@functools.lru_cache(maxsize=4)
def _bop_meshes(models_dir: str) -> dict:
    """All meshes of a BOP models folder by id (metres); cached: the PLYs take seconds."""
    from ..readers.bop import read_json
    from .objects import load_bop_models

    ids = sorted(int(k) for k in read_json(Path(models_dir) / "models_info.json"))
    return dict(zip(ids, load_bop_models(models_dir, ids)))


def _objects(cfg: LmoLikeConfig):
    """(table meshes, table BOP ids, every mesh by BOP id for the LM-O scenes)."""
    if cfg.lmo_root is None:
        from .objects import procedural_object

        return [procedural_object(n) for n in cfg.objects], [-1] * len(cfg.objects), {}
    root = Path(cfg.lmo_root)
    if not (root / "models").is_dir():
        raise ValueError(f"expected 'lmo_root' as a BOP LM-O folder with models/, got {cfg.lmo_root!r}")
    by_id = _bop_meshes(os.fspath((root / "models").resolve()))
    ids = sorted(by_id) if cfg.object_ids is None else list(cfg.object_ids)
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise ValueError(f"expected 'object_ids' from {sorted(by_id)}, got unknown {missing}")
    return [by_id[i] for i in ids], ids, by_id


def _camera(cfg: LmoLikeConfig) -> tuple[np.ndarray, int, int]:
    if cfg.lmo_root is None:
        return (LINEMOD_K.copy(), *LINEMOD_IMAGE_SIZE)
    from ..readers.bop import read_json

    cam = read_json(Path(cfg.lmo_root) / "camera.json")
    K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]], dtype=np.float64)
    return K, int(cam["width"]), int(cam["height"])


# ----------------------------------------------------------------------------- rendering
def _box(mesh, R, t, K) -> tuple[int, int, int, int] | None:
    """Integer pixel box (end-inclusive) covering the projected vertices; None if behind the camera."""
    v = mesh.vertices @ R.T + t
    if v[:, 2].min() <= 1e-3:
        return None
    u = K[0, 0] * v[:, 0] / v[:, 2] + K[0, 2]
    w = K[1, 1] * v[:, 1] / v[:, 2] + K[1, 2]
    # rays sample at integer pixel coordinates; floor/ceil keeps one pixel of slack
    return math.floor(u.min()), math.floor(w.min()), math.ceil(u.max()), math.ceil(w.max())


def _cull(meshes, poses, boxes, x0, y0, x1, y1):
    """The target (index 0) and the scene objects whose projection can reach the window."""
    def reaches(b):  # None: partly behind the camera, keep it to be safe
        return b is None or not (b[2] < x0 or b[0] > x1 or b[3] < y0 or b[1] > y1)

    keep = [0] + [k for k in range(1, len(meshes)) if reaches(boxes[k])]
    return [meshes[k] for k in keep], [poses[k] for k in keep]


def _inside(x0: int, y0: int, w: int, h: int, W: int, H: int) -> np.ndarray:
    u = np.arange(x0, x0 + w)
    v = np.arange(y0, y0 + h)
    return ((v >= 0) & (v < H))[:, None] & ((u >= 0) & (u < W))[None, :]


def _render_sample(cfg, meshes, poses, K, W, H, rng, *, real_rgb=None, reject_border=True):
    """Render the target ``meshes[0]`` in its scene; a dict of grid arrays, or a rejection reason."""
    from .render import crop_intrinsics, render

    boxes = [_box(m, R, t, K) for m, (R, t) in zip(meshes, poses)]
    if boxes[0] is None:
        return "behind camera"
    # pass 1: the projected box at full resolution (it may leave the image: the amodal count
    # then includes the truncated part, as BOP's visib_fract does)
    bx0, by0, bx1, by1 = boxes[0]
    bw, bh = bx1 - bx0 + 1, by1 - by0 + 1
    if bw * bh > 4 * W * H:
        return "too close"
    K1 = crop_intrinsics(K, bx0, by0)
    sm, sp = _cull(meshes, poses, boxes, bx0, by0, bx1, by1)
    labels = render(sm, sp, K1, bw, bh).labels
    # the target alone (its full silhouette); the same render when nothing else reaches the window
    amodal = labels == 0 if len(sm) == 1 else render([meshes[0]], [poses[0]], K1, bw, bh).labels == 0
    n_full = int(amodal.sum())
    if n_full == 0:
        return "not in view"
    vis = (labels == 0) & _inside(bx0, by0, bw, bh, W, H)
    visib = float(vis.sum()) / n_full
    if visib < cfg.min_visib_fract or not vis.any():
        return "low visib"
    rows, cols = np.nonzero(vis)
    roi = np.array([cols.min() + bx0, rows.min() + by0, cols.max() + bx0, rows.max() + by0], dtype=np.float64)
    if reject_border and (roi[0] <= 0 or roi[1] <= 0 or roi[2] >= W - 1 or roi[3] >= H - 1):
        return "border"
    # pass 2: the crop window with the sensor model, then the crop rule on that window
    x0, y0, side = _window(roi.tolist(), cfg.margin)
    K2 = crop_intrinsics(K, x0, y0)
    sm, sp = _cull(meshes, poses, boxes, x0, y0, x0 + side - 1, y0 + side - 1)
    res = render(sm, sp, K2, side, side, depth_noise=cfg.depth_noise, missing_fraction=cfg.missing_fraction,
                 min_incidence=cfg.min_incidence, rng=rng)
    inside = _inside(x0, y0, side, side, W, H)
    depth = np.where(inside, res.depth, 0.0)  # nothing is measured outside the real image
    if real_rgb is None:
        rgb = np.round(res.rgb * 255.0).astype(np.uint8)
    else:
        vv = np.clip(np.arange(y0, y0 + side), 0, H - 1)[:, None]
        uu = np.clip(np.arange(x0, x0 + side), 0, W - 1)[None, :]
        rgb = real_rgb[vv, uu]
    rgb = np.where(inside[..., None], rgb, 0).astype(np.uint8)
    shift = np.array([x0, y0, x0, y0], dtype=np.float64)
    g = crop_to_grid(depth, rgb, (res.labels == 0) & inside, K2, roi - shift, cfg.size, cfg.margin)
    if g["crop"][0] != 0 or g["crop"][1] != 0 or g["crop"][2] != side:
        raise RuntimeError(f"expected the crop window to be reproduced by crop_to_grid, got {g['crop']}")
    if int((g["mask"] & (g["xyz"][..., 2] > 0)).sum()) < cfg.min_pixels:
        return "few pixels"
    g["crop"][:2] = (x0, y0)
    g.update(roi=roi, visib_fract=visib, K=K)
    return g


def _put(out, i, g, R, t, k):
    for name in ("xyz", "mask", "rgb", "crop", "roi", "K", "visib_fract"):
        out[name][i] = g[name]
    out["R"][i], out["t"][i], out["obj"][i] = R, t, k


def _render_split(cfg, split, n, meshes, K, W, H, rng, bar=None, stats=None):
    from .poses import random_rotation

    out = _empty(n, cfg.size)
    O = len(meshes)
    radius = [0.5 * m.diameter for m in meshes]
    i, rejects = 0, 0
    reasons: dict[str, int] = {}
    while i < n:
        k = int(rng.integers(O))
        R, t = sample_pose(cfg, split, rng)
        scene, poses = [meshes[k]], [(R, t)]
        if O > 1 and rng.uniform() < cfg.occluder_prob:
            j = int(rng.choice([m for m in range(O) if m != k]))
            psi = rng.uniform(0.0, 2 * math.pi)
            s = rng.uniform(*_OCCLUDER_SHIFT) * (radius[k] + radius[j])
            # sideways = perpendicular to the viewing ray (the first two columns of R_ray)
            shift = _ray_rotation(t) @ np.array([s * math.cos(psi), s * math.sin(psi), 0.0])
            scene.append(meshes[j])
            poses.append((random_rotation(rng), t * rng.uniform(0.7, 0.8) + shift))
        g = _render_sample(cfg, scene, poses, K, W, H, rng)
        if isinstance(g, str):
            reasons[g] = reasons.get(g, 0) + 1
            rejects += 1
            if rejects >= _MAX_REJECTS:
                raise ValueError(f"expected a config whose '{split}' samples can be rendered, got "
                                 f"{rejects} rejected draws in a row ({reasons})")
            continue
        rejects = 0
        _put(out, i, g, R, t, k)
        i += 1
        if bar is not None:
            bar.update(1)
    if stats is not None:
        stats[split] = {"accepted": n, **reasons}
    return out


def _scene_frames(root: Path):
    """Image ids (sorted) and the JSON of LM-O scene 2."""
    from ..readers.bop import read_json

    scene = root / _SCENE
    gt = read_json(scene / "scene_gt.json")
    cam = read_json(scene / "scene_camera.json")
    return scene, sorted(int(k) for k in gt), gt, cam


def _gt_pose(inst) -> tuple[np.ndarray, np.ndarray]:
    from geo6d import orthonormalize

    # LM-O GT rotations are off SO(3) by up to 1e-2: project them back
    R = orthonormalize(np.asarray(inst["cam_R_m2c"], dtype=np.float64).reshape(3, 3))
    return R, np.asarray(inst["cam_t_m2c"], dtype=np.float64) * 1e-3


def _lmo_scene(root, image_id: int):
    """``[(obj_id, mesh, R, t)]`` of every GT instance of LM-O scene-2 image ``image_id`` and its K."""
    root = Path(root)
    _, _, gt, cam = _scene_frames(root)
    by_id = _bop_meshes(os.fspath((root / "models").resolve()))
    insts = [(int(g["obj_id"]), by_id[int(g["obj_id"])], *_gt_pose(g)) for g in gt[str(image_id)]]
    return insts, np.asarray(cam[str(image_id)]["cam_K"], dtype=np.float64).reshape(3, 3)


def _image_path(folder: Path, image_id: int) -> Path:
    for ext in (".png", ".jpg"):
        p = folder / f"{image_id:06d}{ext}"
        if p.is_file():
            return p
    return folder / f"{image_id:06d}.png"  # read_rgb then names the missing file


def _render_lmo_poses(cfg, ids, W, H, rng, stats=None):
    from ..readers.images import read_rgb

    root = Path(cfg.lmo_root)
    scene, images, _, _ = _scene_frames(root)
    table = {oid: k for k, oid in enumerate(ids)}
    rows, reasons = [], {}
    for im in images:
        insts, K = _lmo_scene(root, im)
        rgb = read_rgb(_image_path(scene / "rgb", im))
        if rgb.shape[:2] != (H, W):
            raise ValueError(f"expected {W}×{H} images, got {rgb.shape[1]}×{rgb.shape[0]} for image {im}")
        for g, (oid, _, R, t) in enumerate(insts):
            if oid not in table:
                continue
            order = [g] + [m for m in range(len(insts)) if m != g]  # the target first
            res = _render_sample(cfg, [insts[m][1] for m in order], [insts[m][2:] for m in order], K, W, H, rng,
                                 real_rgb=rgb, reject_border=False)
            if isinstance(res, str):
                reasons[res] = reasons.get(res, 0) + 1
                continue
            rows.append((res, R, t, table[oid]))
    out = _empty(len(rows), cfg.size)
    for i, (res, R, t, k) in enumerate(rows):
        _put(out, i, res, R, t, k)
    if stats is not None:
        stats["lmo_poses"] = {"accepted": len(rows), **reasons}
    return out


def _read_real(cfg, ids, stats=None):
    from ..readers.bop import read_json
    from ..readers.images import read_depth, read_mask, read_rgb

    root = Path(cfg.lmo_root)
    scene, images, gt, cam = _scene_frames(root)

    info = read_json(scene / "scene_gt_info.json")
    table = {oid: k for k, oid in enumerate(ids)}
    rows, reasons = [], {}
    for im in images:
        depth_path = scene / "depth" / f"{im:06d}.png"
        if not depth_path.is_file():
            continue  # RGB-only frame: no real depth to crop
        c = cam[str(im)]
        K = np.asarray(c["cam_K"], dtype=np.float64).reshape(3, 3)
        depth = read_depth(depth_path, float(c.get("depth_scale", 1.0)) * 1e-3)  # mm × depth_scale → m
        rgb = read_rgb(_image_path(scene / "rgb", im))
        for g, inst in enumerate(gt[str(im)]):
            oid = int(inst["obj_id"])
            mask_path = scene / "mask_visib_derived" / f"{im:06d}_{g:06d}.png"
            if oid not in table:
                continue
            visib = float(info[str(im)][g]["visib_fract"])
            if visib < cfg.min_visib_fract:
                reasons["occluded"] = reasons.get("occluded", 0) + 1
                continue
            if not mask_path.is_file():
                reasons["no mask"] = reasons.get("no mask", 0) + 1
                continue
            mask = read_mask(mask_path, depth.shape)
            if not mask.any():
                reasons["empty mask"] = reasons.get("empty mask", 0) + 1
                continue
            rr, cc = np.nonzero(mask)
            roi = np.array([cc.min(), rr.min(), cc.max(), rr.max()], dtype=np.float64)
            res = crop_to_grid(depth, rgb, mask, K, roi, cfg.size, cfg.margin)
            if int((res["mask"] & (res["xyz"][..., 2] > 0)).sum()) < cfg.min_pixels:
                reasons["few pixels"] = reasons.get("few pixels", 0) + 1
                continue
            res.update(roi=roi, visib_fract=visib, K=K)
            rows.append((res, *_gt_pose(inst), table[oid]))
    out = _empty(len(rows), cfg.size)
    for i, (res, R, t, k) in enumerate(rows):
        _put(out, i, res, R, t, k)
    if stats is not None:
        stats["real"] = {"accepted": len(rows), **reasons}
    return out


_CHUNK = 250  # samples per rendering task: the unit of the generators and of the parallelism


def _render_chunk(task):
    """One task of :func:`generate` (top level: picklable for a spawn pool)."""
    cfg_dict, split, chunk, n = task
    cfg = LmoLikeConfig.from_dict(cfg_dict)
    meshes, _, _ = _objects(cfg)
    K, W, H = _camera(cfg)
    rng = np.random.default_rng([cfg.seed, SPLITS.index(split), chunk])
    stats: dict = {}
    return split, chunk, _render_split(cfg, split, n, meshes, K, W, H, rng, None, stats), stats


def generate(cfg: LmoLikeConfig | None = None, *, progress: bool = False, stats: dict | None = None,
             workers: int = 1) -> dict[str, GridData]:
    """Render every split of ``cfg`` (deterministic in ``cfg.seed``, whatever ``workers``).

    Parameters
    ----------
    cfg : LmoLikeConfig (default: the defaults)
    progress : show a tqdm bar over the synthetic splits
    stats : optional dict, filled per split with the accepted count and the rejection reasons
    workers : processes (spawn) rendering the synthetic splits' chunks of 250 samples; each
        chunk draws from ``np.random.default_rng([seed, split index, chunk index])``

    Returns
    -------
    dict split name → GridData, in :data:`SPLITS` order; ``lmo_poses`` and ``real`` only
    with ``cfg.lmo_root``.
    """
    cfg = cfg or LmoLikeConfig()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"expected a positive integer 'workers', got {workers!r}")
    meshes, ids, _ = _objects(cfg)
    K, W, H = _camera(cfg)
    rng = np.random.default_rng(cfg.seed)
    table = dict(
        model_points=np.stack([m.sample_points(cfg.n_model_points, rng) for m in meshes]).astype(np.float64),
        diameter=np.array([m.diameter for m in meshes], dtype=np.float64),
        symmetric=np.array([bool(m.symmetric) for m in meshes]),
        names=np.array([m.name for m in meshes]),
        obj_ids=np.array(ids, dtype=np.int64),
    )
    counts = {"train": cfg.n_train, "val": cfg.n_val, "test": cfg.n_test, "gap_lateral": cfg.n_gap,
              "gap_depth": cfg.n_gap}
    tasks = [(cfg.to_dict(), split, c, min(_CHUNK, n - c * _CHUNK))
             for split, n in counts.items() for c in range(max(1, math.ceil(n / _CHUNK)))]
    bar = progress_bar(None, total=sum(counts.values()), desc="render lmo_like", unit="crop", progress=progress,
                       leave=False)
    parts: dict = {}
    try:
        if workers == 1:
            results = map(_render_chunk, tasks)
            pool = None
        else:
            import multiprocessing as mp

            pool = mp.get_context("spawn").Pool(min(workers, len(tasks)))
            results = pool.imap_unordered(_render_chunk, tasks)
        for split, chunk, arrays, st in results:
            parts.setdefault(split, {})[chunk] = arrays
            if stats is not None:
                agg = stats.setdefault(split, {})
                for k, v in st.get(split, {}).items():
                    agg[k] = agg.get(k, 0) + v
            if bar is not None:
                bar.update(len(arrays["obj"]))
        if pool is not None:
            pool.close()
            pool.join()
    finally:
        if bar is not None:
            bar.close()
    splits = {}
    for split in counts:
        chunks = [parts[split][c] for c in sorted(parts[split])]
        splits[split] = GridData(**{k: np.concatenate([ch[k] for ch in chunks]) for k in chunks[0]}, **table)
    if cfg.lmo_root is not None:
        rng_l = np.random.default_rng([cfg.seed, SPLITS.index("lmo_poses")])
        splits["lmo_poses"] = GridData(**_render_lmo_poses(cfg, ids, W, H, rng_l, stats), **table)
        splits["real"] = GridData(**_read_real(cfg, ids, stats), **table)
    return splits


# ----------------------------------------------------------------------------- cache
def save(splits: dict[str, GridData], folder: str | os.PathLike, cfg: LmoLikeConfig | None = None) -> Path:
    """Write ``splits`` as one ``.npy`` per array plus ``config.json`` into ``folder``, atomically.

    Everything goes into a temporary sibling folder first, which then replaces ``folder``
    with ``os.replace`` (an existing ``folder`` is moved aside first and removed after).
    ``config.json`` records the config, the splits and each file's shape, dtype and size,
    so that :func:`load` can tell a complete folder from a damaged one.
    """
    if not splits:
        raise ValueError("expected at least one split to save, got none")
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    tmp.mkdir()
    try:
        files = {}

        def put(name, arr):
            arr = np.ascontiguousarray(arr)
            path = tmp / f"{name}.npy"
            np.save(path, arr, allow_pickle=False)
            files[name] = {"shape": list(arr.shape), "dtype": arr.dtype.str, "bytes": path.stat().st_size}

        first = next(iter(splits.values()))
        for k in _TABLE:
            put(f"table.{k}", getattr(first, k))
        for name, d in splits.items():
            for k in _FIELDS:
                put(f"{name}.{k}", getattr(d, k))
        meta = {"format": _FORMAT, "config": cfg.to_dict() if cfg is not None else None,
                "splits": {name: len(d) for name, d in splits.items()}, "files": files}
        with open(tmp / "config.json", "w") as fh:  # written last: its presence marks completeness
            json.dump(meta, fh, indent=1, default=list)
        olds = []
        for attempt in range(3):
            # a directory cannot replace a non-empty one: move the old folder aside first (a
            # concurrent writer may put a new one there in between, hence the retries)
            if folder.exists():
                olds.append(folder.with_name(f".{folder.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"))
                os.replace(folder, olds[-1])
            try:
                os.replace(tmp, folder)
                break
            except OSError:
                if attempt == 2:
                    raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for old in olds:
        shutil.rmtree(old, ignore_errors=True)
    return folder


def load(folder: str | os.PathLike, mmap: bool = True) -> dict[str, GridData]:
    """Read a folder written by :func:`save` (memory-mapped, read-only, with ``mmap``).

    Raises
    ------
    ValueError
        If the folder is incomplete or damaged (missing / truncated files, mismatched shapes).
    """
    folder = Path(folder)
    try:
        meta = json.loads((folder / "config.json").read_text())
        files, split_n = meta["files"], meta["splits"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"expected an lmo_like cache folder with a valid config.json, got {folder} ({exc})") from exc

    def get(name, use_mmap):
        spec = files.get(name)
        path = folder / f"{name}.npy"
        if spec is None or not path.is_file() or path.stat().st_size != spec["bytes"]:
            raise ValueError(f"expected a complete {path} as recorded in config.json, got a missing or truncated file")
        try:
            arr = np.load(path, mmap_mode="r" if use_mmap else None, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f"expected a readable {path}, got {exc}") from exc
        if list(arr.shape) != spec["shape"] or arr.dtype.str != spec["dtype"]:
            raise ValueError(f"expected {path} of shape {spec['shape']} {spec['dtype']}, "
                             f"got {arr.shape} {arr.dtype.str}")
        return arr

    table = {k: get(f"table.{k}", False) for k in _TABLE}  # small: kept in memory
    out = {}
    for name in SPLITS:
        if name not in split_n:
            continue
        per = {k: get(f"{name}.{k}", mmap) for k in _FIELDS}
        if len(per["xyz"]) != split_n[name]:
            raise ValueError(f"expected {split_n[name]} samples in split '{name}', got {len(per['xyz'])}")
        out[name] = GridData(**per, **table)
    return out


def load_or_generate(cfg: LmoLikeConfig | None = None, cache_dir: str | os.PathLike | None = None,
                     *, progress: bool = False, verbose: bool = False, workers: int = 1) -> dict[str, GridData]:
    """The cached splits of ``cfg``, rendered (once) when the cache lacks them.

    ``cache_dir`` defaults to ``$GEO6D_CACHE`` or ``~/.cache/geo6d``; the folder is
    ``lmo_like-<cfg.key()>``.  An incomplete or damaged folder (or one written for another
    config) is rendered again and replaced.  Returns memory-mapped arrays when read from the
    cache, in-memory arrays when just rendered.
    """
    cfg = cfg or LmoLikeConfig()
    if cache_dir is None:
        cache_dir = os.environ.get("GEO6D_CACHE", Path.home() / ".cache" / "geo6d")
    folder = Path(cache_dir) / f"lmo_like-{cfg.key()}"
    if folder.exists():
        try:
            saved = json.loads((folder / "config.json").read_text()).get("config")
            if saved is not None and LmoLikeConfig.from_dict(saved).key() != cfg.key():
                raise ValueError(f"expected the config of {cfg.key()}, got another one in {folder}")
            return load(folder, mmap=True)
        except (ValueError, OSError, TypeError, AttributeError) as exc:
            warnings.warn(f"damaged render cache {folder}, rendering it again ({exc})", RuntimeWarning, stacklevel=2)
    t0 = time.perf_counter()
    stats: dict = {}
    splits = generate(cfg, progress=progress, stats=stats, workers=workers)
    save(splits, folder, cfg)
    if verbose:
        n = sum(len(s) for s in splits.values())
        print(f"[lmo_like] rendered {n} crops in {time.perf_counter() - t0:.1f} s -> {folder}; {stats}")
    return splits
