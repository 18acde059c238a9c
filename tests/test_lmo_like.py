"""Tests of the LM-O-like grid benchmark (:mod:`geo6d.sim.lmo_like`).

Configs are tiny (a few samples, 16 × 16 grids) and each is rendered once per
module (fixtures), so the file runs in well under a minute on one core.  The LM-O
tests use ``shared/data/lmo`` and skip when it is absent.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from geo6d import orthonormalize
from geo6d.sim import lmo_like as L
from geo6d.sim.grid import FIELDS, TABLE

LMO = Path(os.environ.get("GEO6D_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")) / "lmo"
SCENE = LMO / "test" / "000002"
TINY = dict(n_train=12, n_val=3, n_test=3, n_gap=5, grid_side=16, n_model_points=128)


def _need_lmo():
    if not (LMO / "models" / "models_info.json").is_file() or not (SCENE / "scene_gt.json").is_file():
        pytest.skip(f"LM-O data not found at {LMO}")


@pytest.fixture(scope="module")
def proc():
    cfg = L.LmoLikeConfig(**TINY)
    return cfg, L.generate(cfg)


@pytest.fixture(scope="module")
def lmo():
    _need_lmo()
    cfg = L.LmoLikeConfig(lmo_root=str(LMO), **{**TINY, "n_train": 8, "n_gap": 3})
    stats: dict = {}
    return cfg, L.generate(cfg, stats=stats), stats


def _surface_distance(mesh, pts):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def _grid_pixels(crop, S):
    """Full-image (cols (S,), rows (S,)) that the grid samples, from the documented rule."""
    x0, y0, side, _ = crop
    k = np.arange(S)
    return (x0 + np.floor((k + 0.5) * side / S)).astype(int), (y0 + np.floor((k + 0.5) * side / S)).astype(int)


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize("kwargs, match", [
    (dict(gap_lateral_deg=(4.0, 20.0)), "gap_lateral_deg"),
    (dict(train_offaxis_deg=15.0), "gap_lateral_deg"),
    (dict(gap_z=(1.0, 1.4)), "gap_z"),
    (dict(train_z=(1.2, 0.7)), "train_z"),
    (dict(grid_side=3), "grid_side"),
    (dict(grid_side=8, min_points=65), "min_points"),
    (dict(margin=0.9), "margin"),
    (dict(objects=("lblock", "teapot")), "objects"),
    (dict(obj_ids=(1, 1)), "obj_ids"),
    (dict(n_train=-1), "n_train"),
    (dict(n_val=True), "n_val"),
    (dict(missing_fraction=1.0), "missing_fraction"),
    (dict(elevation_deg=(10.0, 95.0)), "elevation_deg"),
    (dict(inplane_deg=(-200.0, 0.0)), "inplane_deg"),
    (dict(occluder_prob=1.5), "occluder_prob"),
    (dict(min_visib_fract=float("nan")), "min_visib_fract"),
    (dict(lmo_root=3), "lmo_root"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        L.LmoLikeConfig(**kwargs)


def test_config_key_round_trip():
    cfg = L.LmoLikeConfig(n_train=10, train_z=[0.7, 1.0], margin=1)
    back = L.LmoLikeConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.key() == cfg.key() and len(cfg.key()) == 16
    assert L.LmoLikeConfig(n_train=10, train_z=(0.7, 1.0), margin=1.0).key() == cfg.key()  # 1 vs 1.0, list vs tuple
    assert L.LmoLikeConfig(n_train=10, train_z=(0.7, 1.0), seed=1).key() != cfg.key()
    with pytest.raises(ValueError, match="unknown"):
        L.LmoLikeConfig.from_dict({"n_points": 3})


# ----------------------------------------------------------------------------- poses
def _draws(cfg, split, n=2000):
    rng = np.random.default_rng(123)
    R, t = zip(*(L.sample_pose(cfg, split, rng) for _ in range(n)))
    return np.stack(R), np.stack(t)


def test_sample_pose_ranges_and_gaps():
    cfg = L.LmoLikeConfig()
    z0, z1 = cfg.train_z
    for split in ("train", "val", "test", "gap_lateral", "gap_depth"):
        R, t = _draws(cfg, split)
        assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-12
        assert np.linalg.det(R).min() > 1 - 1e-12
        s = L.pose_stats(R, t)
        lo = {"depth": cfg.gap_z[0] if split == "gap_depth" else z0,
              "offaxis_deg": cfg.gap_lateral_deg[0] if split == "gap_lateral" else 0.0,
              "elevation_deg": cfg.elevation_deg[0], "azimuth_deg": 0.0, "inplane_deg": cfg.inplane_deg[0]}
        hi = {"depth": cfg.gap_z[1] if split == "gap_depth" else z1,
              "offaxis_deg": cfg.gap_lateral_deg[1] if split == "gap_lateral" else cfg.train_offaxis_deg,
              "elevation_deg": cfg.elevation_deg[1], "azimuth_deg": 360.0, "inplane_deg": cfg.inplane_deg[1]}
        for k in lo:
            v, span = s[k], hi[k] - lo[k]
            assert v.min() >= lo[k] - 1e-9 and v.max() <= hi[k] + 1e-9, (split, k, v.min(), v.max())
            assert v.min() < lo[k] + 0.05 * span and v.max() > hi[k] - 0.05 * span, (split, k, v.min(), v.max())
        if split == "gap_lateral":  # disjoint in off-axis, overlapping (same range) in depth
            assert s["offaxis_deg"].min() > cfg.train_offaxis_deg
            assert z0 <= s["depth"].min() and s["depth"].max() <= z1
        if split == "gap_depth":  # disjoint in depth, off-axis as in training
            assert s["depth"].min() > z1
            assert s["offaxis_deg"].max() <= cfg.train_offaxis_deg + 1e-9
    with pytest.raises(ValueError, match="split"):
        L.sample_pose(cfg, "real", 0)


def _hand_pose(elev, azim, inplane, offaxis, phi, depth):
    """An independent construction of the documented pose model (degrees, metres)."""
    e, a, g = np.radians([elev, azim, inplane])
    c = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])  # camera direction, object frame
    z = -c                                          # optical axis looks at the object centre
    y = -(np.array([0, 0, 1.0]) - np.sin(e) * c)   # image "down" = object −z, in the image plane
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R_allo = Rotation.from_rotvec([0, 0, g]).as_matrix() @ np.stack([x, y, z])
    th, ph = np.radians([offaxis, phi])
    t = depth * np.array([np.tan(th) * np.cos(ph), np.tan(th) * np.sin(ph), 1.0])
    axis = np.cross([0, 0, 1.0], t / np.linalg.norm(t))
    R_ray = Rotation.from_rotvec(axis / max(np.linalg.norm(axis), 1e-300) * th).as_matrix()
    return R_ray @ R_allo, t


def test_pose_stats_inverts_hand_built_pose():
    R, t = _hand_pose(30.0, 120.0, 20.0, 15.0, 40.0, 0.9)
    s = L.pose_stats(R, t)
    for k, want in (("elevation_deg", 30), ("azimuth_deg", 120), ("inplane_deg", 20), ("offaxis_deg", 15),
                    ("depth", 0.9)):
        assert abs(float(s[k]) - want) < 1e-9, (k, s[k])
    # and the camera centre c = −Rᵀt really sits at that elevation (object z-up)
    c = -R.T @ t
    assert math.degrees(math.asin(c[2] / np.linalg.norm(c))) == pytest.approx(30.0, abs=1e-9)
    # a batch of hand-built poses, including θ = 0 and negative in-plane angles
    rows = [(10, 5, -60, 0, 0, 0.65), (88, 359, 59, 5, 300, 1.15), (45, 200, -1, 28, 170, 1.5)]
    Rb, tb = map(np.stack, zip(*(_hand_pose(*r) for r in rows)))
    sb = L.pose_stats(Rb, tb)
    want = np.array(rows, dtype=float)
    for col, k in enumerate(("elevation_deg", "azimuth_deg", "inplane_deg", "offaxis_deg")):
        np.testing.assert_allclose(sb[k], want[:, col], atol=1e-8)
    np.testing.assert_allclose(sb["depth"], want[:, 5])


def test_sample_pose_matches_the_documented_model():
    # replay the generator: sample_pose draws elevation, azimuth, in-plane, depth, tan²θ, direction
    cfg = L.LmoLikeConfig()
    rng = np.random.default_rng(7)
    state = rng.bit_generator.state
    R, t = L.sample_pose(cfg, "gap_lateral", rng)
    rep = np.random.default_rng(0)
    rep.bit_generator.state = state
    e, a, g = rep.uniform(*cfg.elevation_deg), rep.uniform(0, 360), rep.uniform(*cfg.inplane_deg)
    z = rep.uniform(*cfg.train_z)
    tan = math.sqrt(rep.uniform(*(math.tan(math.radians(x)) ** 2 for x in cfg.gap_lateral_deg)))
    phi = math.degrees(rep.uniform(0, 2 * math.pi))
    R2, t2 = _hand_pose(e, a, g, math.degrees(math.atan(tan)), phi, z)
    np.testing.assert_allclose(R, R2, atol=1e-12)
    np.testing.assert_allclose(t, t2, atol=1e-12)


# ----------------------------------------------------------------------------- crop rule
def test_crop_to_grid_hand_worked():
    H, W = 8, 10
    v, u = np.mgrid[0:H, 0:W]
    depth = 1.0 + 0.1 * u + 0.01 * v
    depth[4, 6] = 0.0          # a missing measurement at a sampled pixel
    depth[6, 8] = np.nan       # and a non-finite one
    rgb = np.stack([u, v, np.full_like(u, 7)], axis=-1).astype(np.uint8)
    mask = np.zeros((H, W), bool)
    mask[4:8, 6:10] = True
    K = np.array([[100.0, 0, 4.5], [0, 200.0, 3.5], [0, 0, 1]])
    # roi 6..9 × 4..7: w = h = 4, side = ceil(1.25·4) = 5, x0 = ⌊(6+9+1−5)/2⌋ = 5, y0 = ⌊(4+7+1−5)/2⌋ = 3
    g = L.crop_to_grid(depth, rgb, mask, K, (6, 4, 9, 7), 4, 1.25)
    np.testing.assert_array_equal(g["crop"], [5, 3, 5, 0.8])
    cols, rows = [5, 6, 8, 9], [3, 4, 6, 7]    # x0 + ⌊(j+½)·5/4⌋ = 5 + [0, 1, 3, 4]
    assert g["points"].dtype == np.float32 and g["mask"].dtype == bool and g["rgb"].dtype == np.uint8
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            d = depth[r, c]
            want = [0, 0, 0] if not (np.isfinite(d) and d > 0) else [(c - 4.5) * d / 100, (r - 3.5) * d / 200, d]
            np.testing.assert_allclose(g["points"][i, j], want, rtol=1e-6, atol=1e-7)
            assert g["mask"][i, j] == mask[r, c]
            np.testing.assert_array_equal(g["rgb"][i, j], [c, r, 7])
    assert g["points"][1, 1, 2] == 0 and g["points"][2, 2, 2] == 0 and g["mask"][1, 1] and g["mask"][2, 2]

    # a window leaving the image: roi 8..9 × 6..7, margin 2 → side 4, x0 = 7, y0 = 5; S = side: identity
    g = L.crop_to_grid(depth, rgb, mask, K, (8, 6, 9, 7), 4, 2.0)
    np.testing.assert_array_equal(g["crop"], [7, 5, 4, 1.0])
    inside = np.zeros((4, 4), bool)
    inside[:3, :3] = True
    assert np.all(g["points"][~inside] == 0) and np.all(g["rgb"][~inside] == 0) and not g["mask"][~inside].any()
    np.testing.assert_allclose(g["points"][0, 0, 2], depth[5, 7], rtol=1e-6)
    np.testing.assert_array_equal(g["rgb"][2, 1], [8, 7, 7])

    with pytest.raises(ValueError, match="roi"):
        L.crop_to_grid(depth, rgb, mask, K, (6, 4, 5, 7), 4)
    with pytest.raises(ValueError, match="rgb"):
        L.crop_to_grid(depth, rgb.astype(np.float32), mask, K, (6, 4, 9, 7), 4)
    with pytest.raises(ValueError, match="mask"):
        L.crop_to_grid(depth, None, mask[:4], K, (6, 4, 9, 7), 4)


# ----------------------------------------------------------------------------- generated grids
def _check_grids(cfg, splits, meshes, names):
    S = cfg.grid_side
    for name in names:
        d = splits[name]
        n = len(d)
        assert d.points.shape == (n, S, S, 3) and d.points.dtype == np.float32
        assert d.mask.shape == (n, S, S) and d.rgb.dtype == np.uint8 and d.obj.dtype == np.int64
        valid = d.valid
        assert valid.sum(axis=(1, 2)).min() >= cfg.min_points
        assert np.all(d.visib_fract >= cfg.min_visib_fract - 1e-12) and np.all(d.visib_fract <= 1)
        dists = []
        for i in range(n):
            x0, y0, side, scale = d.crop[i]
            assert scale == pytest.approx(S / side)
            u0, v0, u1, v1 = d.roi[i]
            assert x0 <= u0 <= u1 <= x0 + side - 1 and y0 <= v0 <= v1 <= y0 + side - 1
            assert side == math.ceil(cfg.margin * max(u1 - u0 + 1, v1 - v0 + 1) - 1e-9)
            R, t = d.R[i], d.t[i]
            assert np.abs(R.T @ R - np.eye(3)).max() < 1e-9
            # every valid point projects back to the pixel the crop rule names
            cols, rows = _grid_pixels(d.crop[i], S)
            ii, jj = np.nonzero(valid[i])
            p = d.points[i][ii, jj].astype(np.float64)
            K = d.K[i]
            np.testing.assert_allclose(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], cols[jj], atol=2e-3)
            np.testing.assert_allclose(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2], rows[ii], atol=2e-3)
            # and lies on the model surface (up to the depth noise)
            dists.append(_surface_distance(meshes[d.obj[i]], (p - t) @ R))
            assert d.rgb[i][d.mask[i]].max(axis=-1).min() > 0 or name in ("lmo_poses", "real")
        dists = np.concatenate(dists)
        noise = cfg.depth_noise
        assert np.median(dists) < noise + 1e-3, (name, np.median(dists))
        assert np.quantile(dists, 0.99) < 4 * noise + 1e-3, (name, np.quantile(dists, 0.99))


def test_procedural_grids_match_gt(proc):
    cfg, splits = proc
    from geo6d.sim.objects import procedural_object

    assert tuple(splits) == L.SPLITS[:5]  # no lmo_poses / real without lmo_root
    assert [len(splits[s]) for s in splits] == [12, 3, 3, 5, 5]
    d = splits["train"]
    np.testing.assert_array_equal(d.obj_ids, [-1] * 5)
    assert list(d.names) == list(cfg.objects) and d.symmetric.tolist() == [False, False, False, True, True]
    meshes = [procedural_object(n) for n in cfg.objects]
    assert max(_surface_distance(m, mp).max() for m, mp in zip(meshes, d.model_points)) < 1e-6
    _check_grids(cfg, splits, meshes, L.SPLITS[:5])
    s = L.pose_stats(splits["gap_depth"].R, splits["gap_depth"].t)
    assert s["depth"].min() >= cfg.gap_z[0] and s["offaxis_deg"].max() <= cfg.train_offaxis_deg + 1e-9


def test_determinism_subset_save_load(proc, tmp_path):
    cfg, splits = proc
    again = L.generate(cfg)
    for name in splits:
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(splits[name], k), getattr(again[name], k), err_msg=f"{name}.{k}")
    folder = L.save(splits, tmp_path / "grids", cfg)
    assert (folder / "config.json").is_file() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    back = L.load(folder, mmap=True)
    assert tuple(back) == tuple(splits)
    for name in splits:
        assert isinstance(back[name].points, np.memmap) and not back[name].points.flags.writeable
        for k in FIELDS + TABLE:
            np.testing.assert_array_equal(getattr(back[name], k), getattr(splits[name], k), err_msg=f"{name}.{k}")
    sub = back["train"].subset([3, 0])
    assert len(sub) == 2 and type(sub.points) is np.ndarray and sub.points.flags.writeable
    np.testing.assert_array_equal(sub.points[1], splits["train"].points[0])
    np.testing.assert_array_equal(sub.valid, splits["train"].valid[[3, 0]])
    assert sub.model_points is back["train"].model_points
    assert type(L.load(folder, mmap=False)["val"].points) is np.ndarray
    # saving again over the folder replaces it atomically
    L.save({"val": splits["val"]}, folder, cfg)
    assert tuple(L.load(folder)) == ("val",)


def test_load_or_generate_repairs_damaged_cache(tmp_path):
    cfg = L.LmoLikeConfig(n_train=3, n_val=1, n_test=1, n_gap=1, grid_side=8, min_points=8, n_model_points=16,
                          objects=("rock", "box"))
    first = L.load_or_generate(cfg, cache_dir=tmp_path)
    folder = tmp_path / f"lmo_like-{cfg.key()}"
    assert folder.is_dir()
    hit = L.load_or_generate(cfg, cache_dir=tmp_path)
    assert isinstance(hit["train"].points, np.memmap)
    target = folder / "train.points.npy"
    for damage in ("truncate", "drop config", "garbage config", "drop file"):
        if damage == "truncate":
            target.write_bytes(target.read_bytes()[:200])
        elif damage == "drop config":
            (folder / "config.json").unlink()
        elif damage == "garbage config":
            (folder / "config.json").write_text("{not json")
        else:
            (folder / "gap_depth.roi.npy").unlink()
        with pytest.raises(ValueError, match="expected"):
            L.load(folder)
        with pytest.warns(RuntimeWarning, match="damaged render cache"):
            again = L.load_or_generate(cfg, cache_dir=tmp_path)
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(again["train"], k), getattr(first["train"], k))
        L.load(folder)  # repaired on disk too


# ----------------------------------------------------------------------------- LM-O
def _lmo_meshes():
    return L._bop_meshes(os.fspath((LMO / "models").resolve()))


def test_lmo_table_and_synthetic_splits(lmo):
    cfg, splits, stats = lmo
    assert tuple(splits) == L.SPLITS
    d = splits["train"]
    info = json.loads((LMO / "models" / "models_info.json").read_text())
    ids = sorted(int(k) for k in info)
    assert d.obj_ids.tolist() == ids and list(d.names) == [f"obj_{i:06d}" for i in ids]
    assert [i for i, s in zip(ids, d.symmetric) if s] == [10, 11]
    np.testing.assert_allclose(d.diameter, [info[str(i)]["diameter"] * 1e-3 for i in ids], atol=1e-5)
    by_id = _lmo_meshes()
    meshes = [by_id[i] for i in ids]
    _check_grids(cfg, splits, meshes, ("train", "gap_lateral", "gap_depth", "lmo_poses"))
    print(f"\n[lmo_like] lmo_poses N = {len(splits['lmo_poses'])}, real N = {len(splits['real'])}, stats {stats}")


def test_lmo_poses_follow_gt(lmo):
    cfg, splits, _ = lmo
    d = splits["lmo_poses"]
    S = cfg.grid_side
    assert 100 <= len(d) <= 159
    gt = json.loads((SCENE / "scene_gt.json").read_text())
    # order: image id, then GT index (a subsequence of the GT instances)
    seq = [(orthonormalize(np.reshape(g["cam_R_m2c"], (3, 3))), np.array(g["cam_t_m2c"]) * 1e-3, g["obj_id"])
           for im in sorted(gt, key=int) for g in gt[im]]
    pos = 0
    for i in range(len(d)):
        while not np.allclose(seq[pos][1], d.t[i], atol=1e-12):
            pos += 1
        np.testing.assert_allclose(d.R[i], seq[pos][0], atol=1e-12)
        assert d.obj_ids[d.obj[i]] == seq[pos][2]
        pos += 1
    by_id = _lmo_meshes()
    images = {}
    ious, cover = [], []
    for i in range(len(d)):
        mesh = by_id[int(d.obj_ids[d.obj[i]])]
        v = mesh.vertices @ d.R[i].T + d.t[i]
        u = d.K[i][0, 0] * v[:, 0] / v[:, 2] + d.K[i][0, 2]
        w = d.K[i][1, 1] * v[:, 1] / v[:, 2] + d.K[i][1, 2]
        # footprint: grid pixels whose sampled image pixel lies within 1.5 px of a projected
        # vertex (a dilated point footprint of the full silhouette, at the grid's own samples)
        cols, rows = _grid_pixels(d.crop[i], S)
        near, _ = cKDTree(np.stack([u, w], axis=1)).query(
            np.stack(np.broadcast_arrays(cols[None, :], rows[:, None]), axis=-1).reshape(-1, 2))
        foot = (near <= 1.5).reshape(S, S)
        m = d.mask[i]
        cover.append((m & foot).sum() / max(m.sum(), 1))
        if d.visib_fract[i] > 0.9:
            ious.append((m & foot).sum() / (m | foot).sum())
        # the colour is the real image's at the crop mapping
        t_key = None
        for im in sorted(gt, key=int):
            for g in gt[im]:
                if np.allclose(np.array(g["cam_t_m2c"]) * 1e-3, d.t[i], atol=1e-12):
                    t_key = im
        if t_key not in images:
            from geo6d.readers.images import read_rgb

            images[t_key] = read_rgb(SCENE / "rgb" / f"{int(t_key):06d}.png")
        img = images[t_key]
        inside = ((rows >= 0) & (rows < img.shape[0]))[:, None] & ((cols >= 0) & (cols < img.shape[1]))[None]
        want = img[np.clip(rows, 0, img.shape[0] - 1)][:, np.clip(cols, 0, img.shape[1] - 1)]
        np.testing.assert_array_equal(d.rgb[i], np.where(inside[..., None], want, 0))
    cover, ious = np.array(cover), np.array(ious)
    assert cover.min() > 0.97 and np.median(cover) > 0.99, (cover.min(), np.median(cover))
    print(f"\n[lmo_like] lmo_poses footprint: mask coverage min {cover.min():.3f} median {np.median(cover):.3f}; "
          f"IoU (visib > 0.9, n={len(ious)}) min {ious.min():.3f} median {np.median(ious):.3f}")
    assert ious.min() > 0.6 and len(ious) > 50, (ious.min(), len(ious))


def test_lmo_amodal_render_matches_derived_masks():
    _need_lmo()
    from geo6d.readers.images import read_mask
    from geo6d.sim.render import render

    insts, K = L._lmo_scene(L._lmo_dataset(L.LmoLikeConfig(lmo_root=str(LMO))), 3)
    res = render([m for _, m, _, _ in insts], [(R, t) for _, _, R, t in insts], K, 640, 480, amodal=True)
    for g in range(len(insts)):
        ref = read_mask(SCENE / "mask_derived" / f"000003_{g:06d}.png", (480, 640))
        iou = (ref & res.amodal[g]).sum() / (ref | res.amodal[g]).sum()
        assert iou > 0.95, (g, iou)


def test_lmo_real_split(lmo):
    cfg, splits, _ = lmo
    from geo6d.readers.images import read_depth, read_mask, read_rgb

    d = splits["real"]
    S = cfg.grid_side
    assert 5 <= len(d) <= 8
    gt = json.loads((SCENE / "scene_gt.json").read_text())["3"]
    rgb = read_rgb(SCENE / "rgb" / "000003.png")
    depth = read_depth(SCENE / "depth" / "000003.png", 1e-3)
    by_id = _lmo_meshes()
    dists = []
    for i in range(len(d)):
        g = next(k for k, inst in enumerate(gt) if np.allclose(np.array(inst["cam_t_m2c"]) * 1e-3, d.t[i]))
        mask = read_mask(SCENE / "mask_visib_derived" / f"000003_{g:06d}.png", (480, 640))
        rr, cc = np.nonzero(mask)
        np.testing.assert_array_equal(d.roi[i], [cc.min(), rr.min(), cc.max(), rr.max()])
        cols, rows = _grid_pixels(d.crop[i], S)
        inside = ((rows >= 0) & (rows < 480))[:, None] & ((cols >= 0) & (cols < 640))[None]
        assert inside.all()  # image-3 instances are well inside the frame
        np.testing.assert_array_equal(d.rgb[i], rgb[rows][:, cols])
        np.testing.assert_array_equal(d.mask[i], mask[rows][:, cols])
        np.testing.assert_allclose(d.points[i][..., 2], depth[rows][:, cols], rtol=1e-6)
        p = d.points[i][d.valid[i]].astype(np.float64)
        dists.append(_surface_distance(by_id[int(d.obj_ids[d.obj[i]])], (p - d.t[i]) @ d.R[i]))
    # real depth against the GT model surface: a few mm (see shared/data/README.md)
    assert np.median(np.concatenate(dists)) < 0.006


def _lmo_copy(tmp_path, edit_gt=None):
    """A BOP LM-O folder beside the shared one: its JSON copied (and edited), models and images linked."""
    root = tmp_path / "lmo"
    scene = root / "test" / "000002"
    scene.mkdir(parents=True)
    os.symlink(LMO / "models", root / "models")
    (root / "camera.json").write_text((LMO / "camera.json").read_text())
    for entry in SCENE.iterdir():
        if entry.is_dir():
            os.symlink(entry, scene / entry.name)
        else:
            (scene / entry.name).write_text(entry.read_text())
    if edit_gt is not None:
        gt = json.loads((scene / "scene_gt.json").read_text())
        edit_gt(gt)
        (scene / "scene_gt.json").write_text(json.dumps(gt))
    return root


def test_real_split_reads_lmo_through_the_bop_reader(tmp_path):
    """Issue 21: the LM-O frames come through BopDataset, with its unit checks and skip reasons: a
    cam_t × 10 slip in the one frame with depth raises its UnitSlipError naming the slip (the
    benchmark's former private reader cropped such a frame silently), and the intact copy gives the
    shared folder's crops bit for bit."""
    _need_lmo()
    from geo6d.readers import UnitSlipError

    cfg = L.LmoLikeConfig(lmo_root=str(_lmo_copy(tmp_path / "ok")))
    _, ids, _ = L._objects(cfg)
    stats: dict = {}
    same = L._read_real(cfg, ids, stats)
    want = L._read_real(L.LmoLikeConfig(lmo_root=str(LMO)), ids)
    assert stats["real"]["accepted"] == len(same["obj"]) == 8
    for k in FIELDS:
        np.testing.assert_array_equal(same[k], want[k])

    def slip(gt):
        gt["3"][0]["cam_t_m2c"] = [10 * v for v in gt["3"][0]["cam_t_m2c"]]

    bad = L.LmoLikeConfig(lmo_root=str(_lmo_copy(tmp_path / "slip", slip)))
    with pytest.raises(UnitSlipError, match=r"cam_t"):
        L._read_real(bad, ids)
