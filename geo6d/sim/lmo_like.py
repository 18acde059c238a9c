"""An LM-O-like synthetic RGB-D benchmark stored as S × S image grids (for dense CNN hosts).

Every sample is one object crop: a square window around the visible mask of
the target, resampled (nearest neighbour) to an ``S × S`` grid of camera-frame
points ``points``, the target's visible ``mask`` and the (unmasked) colour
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
``min_points`` valid pixels.  (Far off-axis ``gap_lateral`` poses leave the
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
import json
import math
import os
import shutil
import time
import uuid
import warnings
from pathlib import Path

import numpy as np

from .._io import cache_folder
from .._progress import progress_bar
from ..camera import LINEMOD_IMAGE_SIZE, LINEMOD_K
from .grid import FIELDS, TABLE, GridData, crop_to_grid, crop_window, empty_grids
from .lmo_config import FORMAT, SPLITS, LmoLikeConfig
from .poses import pose_stats, ray_rotation, sample_pose

__all__ = ["SPLITS", "LmoLikeConfig", "GridData", "crop_to_grid", "sample_pose", "pose_stats", "generate",
           "save", "load", "load_or_generate", "LINEMOD_K"]

# Re-exported, the benchmark's one entry point: SPLITS, LmoLikeConfig (geo6d.sim.lmo_config), GridData,
# crop_to_grid (geo6d.sim.grid), sample_pose, pose_stats (geo6d.sim.poses), LINEMOD_K (geo6d.camera, the
# full-image LineMOD intrinsics, those of lmo/camera.json, with the image size LINEMOD_IMAGE_SIZE).

#: Consecutive rejected draws after which a split is declared impossible to fill.
_MAX_REJECTS = 2000
#: Sideways shift of an occluder, in units of the sum of the two objects' radii.
_OCCLUDER_SHIFT = (0.3, 0.6)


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
    ids = sorted(by_id) if cfg.obj_ids is None else list(cfg.obj_ids)
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise ValueError(f"expected 'obj_ids' from {sorted(by_id)}, got unknown {missing}")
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
    x0, y0, side = crop_window(roi.tolist(), cfg.margin)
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
    g = crop_to_grid(depth, rgb, (res.labels == 0) & inside, K2, roi - shift, cfg.grid_side, cfg.margin)
    if g["crop"][0] != 0 or g["crop"][1] != 0 or g["crop"][2] != side:
        raise RuntimeError(f"expected the crop window to be reproduced by crop_to_grid, got {g['crop']}")
    if int((g["mask"] & (g["points"][..., 2] > 0)).sum()) < cfg.min_points:
        return "few pixels"
    g["crop"][:2] = (x0, y0)
    g.update(roi=roi, visib_fract=visib, K=K)
    return g


def _put(out, i, g, R, t, k):
    for name in ("points", "mask", "rgb", "crop", "roi", "K", "visib_fract"):
        out[name][i] = g[name]
    out["R"][i], out["t"][i], out["obj"][i] = R, t, k


def _render_split(cfg, split, n, meshes, K, W, H, rng, bar=None, stats=None):
    from .poses import random_rotation

    out = empty_grids(n, cfg.grid_side)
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
            shift = ray_rotation(t) @ np.array([s * math.cos(psi), s * math.sin(psi), 0.0])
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


#: LM-O's annotated scene: scene 2 of the BOP test split (21 images with GT, one with depth).
_LMO_SPLIT, _LMO_SCENE = "test", 2
#: LM-O's visible masks in ../shared/data (derived from the GT renders; BOP's own are ``mask_visib``).
_LMO_MASKS = "mask_visib_derived"


def _lmo_dataset(cfg: LmoLikeConfig):
    """LM-O through the one BOP reader, :class:`geo6d.readers.BopDataset`, and so with its checks
    (K, depth_scale, GT rotations and units, each instance's pose against its depth and mask)."""
    from ..readers.bop import BopDataset

    return BopDataset(cfg.lmo_root, _LMO_SPLIT, mask_dir=_LMO_MASKS)


def _lmo_scene(ds, image_id: int):
    """``[(obj_id, mesh, R, t)]`` of every GT instance of LM-O scene-2 image ``image_id`` and its K
    (``R`` the nearest rotation to the stored one: LM-O's are off SO(3) by up to 1e-2)."""
    by_id = _bop_meshes(os.fspath((Path(ds.root) / ds.models_dir).resolve()))
    K, _ = ds.camera(_LMO_SCENE, image_id)
    return [(g.obj_id, by_id[g.obj_id], g.R, g.t) for g in ds.gt(_LMO_SCENE, image_id)], K


def _lmo_rgb(ds, image_id: int) -> np.ndarray:
    from ..readers.images import DataFileError, read_rgb

    path = ds.image_path(_LMO_SCENE, ds.rgb_dir, image_id)
    if path is None:
        raise DataFileError(os.path.join(ds.scene_dir(_LMO_SCENE), ds.rgb_dir),
                            f"expected the RGB image {image_id:06d}.png or .jpg, got none")
    return read_rgb(path)


def _render_lmo_poses(cfg, ids, W, H, rng, stats=None):
    ds = _lmo_dataset(cfg)
    table = {oid: k for k, oid in enumerate(ids)}
    rows, reasons = [], {}
    for im in ds.image_ids(_LMO_SCENE):
        insts, K = _lmo_scene(ds, im)
        rgb = _lmo_rgb(ds, im)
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
    return _grids(rows, cfg, stats, "lmo_poses", reasons)


def _read_real(cfg, ids, stats=None):
    """The real RGB-D crops: every instance the BOP reader keeps (its skip reasons and unit checks),
    then this benchmark's rules (``min_visib_fract``, ``min_points`` on the grid)."""
    from ..readers.bop import MM
    from ..readers.images import read_depth, read_mask

    ds = _lmo_dataset(cfg)
    table = {oid: k for k, oid in enumerate(ids)}
    rows, reasons = [], {}
    for im in ds.image_ids(_LMO_SCENE):
        depth_path = ds.image_path(_LMO_SCENE, ds.depth_dir, im)
        if depth_path is None:
            continue  # RGB-only frame: no real depth to crop
        n_skipped = len(ds.skipped)
        kept = {inst.gt_index for inst in ds.instances(_LMO_SCENE, im)}  # the reader's checks and skips
        skipped = {s.gt_index: s.reason for s in ds.skipped[n_skipped:]}
        K, depth_scale = ds.camera(_LMO_SCENE, im)
        depth = read_depth(depth_path, depth_scale * MM)
        rgb = _lmo_rgb(ds, im)
        for g in ds.gt(_LMO_SCENE, im):
            if g.obj_id not in table:
                continue
            if g.visib_fract < cfg.min_visib_fract:
                reasons["occluded"] = reasons.get("occluded", 0) + 1
                continue
            if g.gt_index not in kept:
                why = skipped.get(g.gt_index, "not kept by the reader")
                reasons[why] = reasons.get(why, 0) + 1
                continue
            mask = read_mask(ds.mask_path(_LMO_SCENE, im, g.gt_index), depth.shape)
            rr, cc = np.nonzero(mask)
            roi = np.array([cc.min(), rr.min(), cc.max(), rr.max()], dtype=np.float64)
            res = crop_to_grid(depth, rgb, mask, K, roi, cfg.grid_side, cfg.margin)
            if int((res["mask"] & (res["points"][..., 2] > 0)).sum()) < cfg.min_points:
                reasons["few pixels"] = reasons.get("few pixels", 0) + 1
                continue
            res.update(roi=roi, visib_fract=float(g.visib_fract), K=K)
            rows.append((res, g.R, g.t, table[g.obj_id]))
    return _grids(rows, cfg, stats, "real", reasons)


def _grids(rows, cfg, stats, split: str, reasons: dict) -> dict:
    """The split's arrays from its accepted ``(crop, R, t, table index)`` rows; its counts into ``stats``."""
    out = empty_grids(len(rows), cfg.grid_side)
    for i, (res, R, t, k) in enumerate(rows):
        _put(out, i, res, R, t, k)
    if stats is not None:
        stats[split] = {"accepted": len(rows), **reasons}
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
        for k in TABLE:
            put(f"table.{k}", getattr(first, k))
        for name, d in splits.items():
            for k in FIELDS:
                put(f"{name}.{k}", getattr(d, k))
        meta = {"format": FORMAT, "config": cfg.to_dict() if cfg is not None else None,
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

    table = {k: get(f"table.{k}", False) for k in TABLE}  # small: kept in memory
    out = {}
    for name in SPLITS:
        if name not in split_n:
            continue
        per = {k: get(f"{name}.{k}", mmap) for k in FIELDS}
        if len(per["points"]) != split_n[name]:
            raise ValueError(f"expected {split_n[name]} samples in split '{name}', got {len(per['points'])}")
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
    folder = cache_folder(cache_dir) / f"lmo_like-{cfg.key()}"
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
