"""BOP reader: file parsing, units, skip policy, robustness, and checks on the real LM-O frame.

Real-data tests read ``../shared/data/lmo`` (skipped when absent; nothing is copied
into the project).  Robustness tests build a small synthetic BOP tree in
``tmp_path`` so that they run everywhere.
"""
from __future__ import annotations

import io
import json
import sys
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.linalg import polar
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

import geo6d
from geo6d.readers.bop import BopDataset, read_json, read_ply_vertices
from geo6d.metrics import diameter
from geo6d.readers.images import DataFileError, UnitSlipError

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"
needs_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                               reason="real LM-O data (../shared/data/lmo) not present")


# --------------------------------------------------------------------------- synthetic BOP tree

FX, CX, CY, W, H = 500.0, 80.0, 60.0, 160, 120


def _write_ply(path, xyz, binary=False, colors=None):
    n = len(xyz)
    props = "property float x\nproperty float y\nproperty float z\n"
    if colors is not None:
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    fmt = "binary_little_endian" if binary else "ascii"
    header = f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n}\n{props}element face 1\n" \
             "property list uchar int vertex_indices\nend_header\n"
    with open(path, "wb") as f:
        f.write(header.encode())
        if binary:
            fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + ([("r", "u1"), ("g", "u1"), ("b", "u1")]
                                                                  if colors is not None else [])
            rec = np.zeros(n, dtype=fields)
            rec["x"], rec["y"], rec["z"] = xyz.T
            if colors is not None:
                rec["r"], rec["g"], rec["b"] = colors.T
            f.write(rec.tobytes())
            f.write(np.array([3], "u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes())
        else:
            for k, p in enumerate(xyz):
                extra = "" if colors is None else " " + " ".join(str(int(c)) for c in colors[k])
                f.write(f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}{extra}\n".encode())
            f.write(b"3 0 1 2\n")


def _plate_mm():
    g = np.linspace(-30.0, 30.0, 13)
    xx, yy = np.meshgrid(g, g)
    face = np.stack([xx.ravel(), yy.ravel()], 1)
    return np.concatenate([np.c_[face, np.full(len(face), -5.0)], np.c_[face, np.full(len(face), 5.0)]])


def make_synthetic_bop(root: Path, rot_noise: float = 1e-3) -> dict:
    """A one-object BOP tree: a 60×60×10 mm plate at 0.5 m, seen face-on; image 0 has depth,
    image 1 none; instance 1 of image 0 is outside the view (empty mask)."""
    (root / "models").mkdir(parents=True)
    pts = _plate_mm()
    _write_ply(root / "models" / "obj_000001.ply", pts)
    diameter = float(pdist(pts).max())
    (root / "models" / "models_info.json").write_text(json.dumps(
        {"1": {"diameter": diameter, "symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}}))
    scene = root / "test" / "000000"
    for d in ("depth", "rgb", "mask_visib"):
        (scene / d).mkdir(parents=True)
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 500.0])
    R_raw = R + rot_noise * np.array([[0.3, -0.2, 0.1], [0.5, 0.1, -0.4], [-0.1, 0.2, 0.6]])
    K = [FX, 0.0, CX, 0.0, FX, CY, 0.0, 0.0, 1.0]
    cam = {str(i): {"cam_K": K, "depth_scale": 1.0} for i in (0, 1)}
    gts = [{"obj_id": 1, "cam_R_m2c": R_raw.ravel().tolist(), "cam_t_m2c": t.tolist()},
           {"obj_id": 1, "cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": [3000.0, 0.0, 2000.0]}]
    (scene / "scene_camera.json").write_text(json.dumps(cam))
    (scene / "scene_gt.json").write_text(json.dumps({"0": gts, "1": gts}))
    info = [{"bbox_obj": [0, 0, 1, 1], "bbox_visib": [50, 30, 60, 60], "visib_fract": 1.0, "px_count_visib": 10},
            {"bbox_obj": [-1, -1, -1, -1], "bbox_visib": [-1, -1, -1, -1], "visib_fract": 0.0, "px_count_visib": 0}]
    (scene / "scene_gt_info.json").write_text(json.dumps({"0": info, "1": info}))
    # Front face (object z = −5 mm) lies at camera depth 495 mm; the wall behind at 800 mm.
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    z = 495.0
    x, y = (u - CX) * z / FX, (v - CY) * z / FX
    a = np.einsum("ji,hwj->hwi", R, np.stack([x, y, np.full_like(x, z)], -1) - t)
    inside = (np.abs(a[..., 0]) <= 30) & (np.abs(a[..., 1]) <= 30)
    depth = np.where(inside, 495, 800).astype(np.uint16)
    depth[0, :] = 0  # a row of missing depth
    Image.fromarray(depth).save(scene / "depth" / "000000.png")
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = (u * 255 // W).astype(np.uint8)
    rgb[..., 1] = 128
    Image.fromarray(rgb).save(scene / "rgb" / "000000.png")
    Image.fromarray(rgb).save(scene / "rgb" / "000001.png")
    Image.fromarray((inside * 255).astype(np.uint8)).save(scene / "mask_visib" / "000000_000000.png")
    Image.fromarray(np.zeros((H, W), np.uint8)).save(scene / "mask_visib" / "000000_000001.png")
    return dict(R=R, R_raw=R_raw, t=t * 1e-3, inside=inside, diameter=diameter * 1e-3, scene=scene, rgb=rgb)


@pytest.fixture()
def synth(tmp_path):
    info = make_synthetic_bop(tmp_path / "bop")
    info["root"] = tmp_path / "bop"
    return info


# --------------------------------------------------------------------------- synthetic: behaviour


def test_synthetic_frame_units_pose_and_skips(synth):
    ds = BopDataset(synth["root"])
    insts = ds.instances(0, 0)
    assert len(insts) == 1
    inst = insts[0]
    # mm → m, rotation re-orthonormalised to the polar factor (nearest orthogonal matrix, computed independently)
    np.testing.assert_allclose(inst.t, synth["t"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(inst.R, polar(synth["R_raw"])[0], atol=1e-12)
    assert np.max(np.abs(inst.R.T @ inst.R - np.eye(3))) < 1e-12
    # the back-projected points are the inside pixels at 0.495 m
    assert inst.sample.n_points == int(synth["inside"][1:].sum())
    np.testing.assert_allclose(inst.sample.points[:, 2], 0.495, atol=1e-12)
    np.testing.assert_allclose(inst.diameter, synth["diameter"], rtol=1e-12)
    assert inst.symmetric and inst.symmetries.shape == (2, 4, 4)
    # per-point colour = rgb[v, u] / 255
    u, v = inst.sample.pixels[:, 0], inst.sample.pixels[:, 1]
    np.testing.assert_allclose(inst.rgb, synth["rgb"][v, u] / 255.0)
    assert inst.bbox == (50, 30, 60, 60) and inst.visib_fract == 1.0
    # instance 1 (empty mask) skipped by the stated policy; image 1 has no depth
    assert [(s.gt_index, s.reason) for s in ds.skipped] == [(1, "too few points")]
    assert ds.instances(0, 1) == []
    assert [s.reason for s in ds.skipped[1:]] == ["no depth", "no depth"]


def test_synthetic_float32_and_min_points(synth):
    ds = BopDataset(synth["root"], dtype=np.float32, min_points=10 ** 6)
    assert ds.instances(0, 0) == []
    assert {s.reason for s in ds.skipped} == {"too few points"}
    assert "min_points=1000000" in ds.skipped[0].detail
    inst = BopDataset(synth["root"], dtype=np.float32).instances(0, 0)[0]
    assert inst.sample.points.dtype == np.float32 and inst.sample.inputs.dtype == np.float32
    assert inst.rgb.dtype == np.float32


def test_options_validated(synth):
    with pytest.raises(ValueError, match="min_points"):
        BopDataset(synth["root"], min_points=0)
    with pytest.raises(ValueError, match="strategy"):
        BopDataset(synth["root"], strategy="nope")
    with pytest.raises(ValueError, match="on_bad_file"):
        BopDataset(synth["root"], on_bad_file="ignore")
    with pytest.raises(DataFileError, match="no such folder"):
        BopDataset(synth["root"] / "missing")


def _hand_mask(scene):
    """An L-shaped mask: rows 50..59 × columns 70..79 and rows 60..64 × columns 70..74 (125 pixels)."""
    m = np.zeros((H, W), np.uint8)
    m[50:60, 70:80] = 255
    m[60:65, 70:75] = 255
    Image.fromarray(m).save(scene / "mask_visib" / "000000_000000.png")


@pytest.mark.parametrize("strategy", ["roi_center_mean_depth", "roi_center_nearest_depth"])
def test_instance_roi_and_the_roi_centre(synth, strategy):
    _hand_mask(synth["scene"])
    assert synth["inside"][50:65, 70:80].all()  # on the plate's front face: depth 495 mm
    inst = BopDataset(synth["root"], strategy=strategy).instances(0, 0)[0]
    # (x, y, w, h) of the mask, w and h counted inclusively: columns 70..79, rows 50..64
    assert inst.roi == (70, 50, 10, 15) and inst.n_mask == 125 and inst.n_valid == 125
    # the box's centre, both ends inclusive: (74.5, 57), back-projected at d0 = 0.495 m
    np.testing.assert_allclose(inst.sample.t0, [(74.5 - CX) * 0.495 / FX, (57 - CY) * 0.495 / FX, 0.495],
                               rtol=1e-12)
    # the reader's path, geo6d.sample's default box and reference_point with the box agree
    depth = np.asarray(Image.open(synth["scene"] / "depth" / "000000.png")).astype(np.float64) * 1e-3
    mask = np.asarray(Image.open(synth["scene"] / "mask_visib" / "000000_000000.png")) > 0
    s = geo6d.sample(depth, inst.K, mask, strategy=strategy)
    np.testing.assert_array_equal(inst.sample.t0, s.t0)
    np.testing.assert_array_equal(inst.sample.t0, geo6d.reference_point(s.points, strategy, roi=(70, 50, 79, 64),
                                                                        K=inst.K))


def test_depth_scale_applied_once(synth):
    # raw depth in 0.1 mm (× 10) with depth_scale 0.1: the same metres as depth_scale 1
    scene = synth["scene"]
    raw = np.asarray(Image.open(scene / "depth" / "000000.png")).astype(np.uint16)
    Image.fromarray(raw * np.uint16(10)).save(scene / "depth" / "000000.png")
    _edit_json(scene / "scene_camera.json", lambda d: d["0"].update(depth_scale=0.1))
    inst = BopDataset(synth["root"]).instances(0, 0)[0]
    assert inst.sample.n_points == int(synth["inside"][1:].sum())
    np.testing.assert_allclose(inst.sample.points[:, 2], 0.495, rtol=1e-12)


def test_ply_reader_ascii_binary_against_open3d(tmp_path):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(50, 3)).astype(np.float32).astype(np.float64)
    cols = rng.integers(0, 256, size=(50, 3), dtype=np.uint8)
    for binary in (False, True):
        p = tmp_path / f"m{int(binary)}.ply"
        _write_ply(p, xyz, binary=binary, colors=cols)
        got, got_c = read_ply_vertices(p)
        ref = o3d.io.read_point_cloud(str(p))
        np.testing.assert_allclose(got, np.asarray(ref.points), atol=1e-6)
        np.testing.assert_array_equal(got_c, cols)


# --------------------------------------------------------------------------- robustness


def _edit_json(path, fn):
    d = json.loads(Path(path).read_text())
    fn(d)
    Path(path).write_text(json.dumps(d))


def test_malformed_json_names_file(synth):
    p = synth["scene"] / "scene_gt.json"
    p.write_text(p.read_text()[:57])
    with pytest.raises(DataFileError, match=r"scene_gt\.json.*valid JSON"):
        BopDataset(synth["root"]).instances(0, 0)
    with pytest.raises(DataFileError, match="valid JSON"):
        read_json(p)


def test_missing_file_and_missing_keys_named(synth):
    root, scene = synth["root"], synth["scene"]
    _edit_json(scene / "scene_camera.json", lambda d: d["0"].pop("cam_K"))
    with pytest.raises(DataFileError, match=r"scene_camera\.json \(key 'cam_K'\)"):
        BopDataset(root).instances(0, 0)
    _edit_json(scene / "scene_gt.json", lambda d: d["0"][0].pop("cam_t_m2c"))
    with pytest.raises(DataFileError, match=r"scene_gt\.json \(key 'cam_t_m2c'\)"):
        BopDataset(root).gt(0, 0)
    _edit_json(scene / "scene_gt.json", lambda d: d["1"][0].update(cam_R_m2c=[1, 0, 0]))
    with pytest.raises(DataFileError, match=r"1\[0\] → cam_R_m2c.*9 numbers"):
        BopDataset(root).gt(0, 1)
    _edit_json(root / "models" / "models_info.json", lambda d: d["1"].pop("diameter"))
    with pytest.raises(DataFileError, match=r"models_info\.json \(key 'diameter'\)"):
        BopDataset(root).models_info
    os.remove(scene / "scene_camera.json")
    with pytest.raises(DataFileError, match=r"scene_camera\.json: expected a JSON file, got no such file"):
        BopDataset(root).instances(0, 0)


def test_truncated_png_raises_or_is_skipped(synth):
    p = synth["scene"] / "depth" / "000000.png"
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(DataFileError, match=r"depth/000000\.png.*broken file"):
        BopDataset(synth["root"]).instances(0, 0)
    ds = BopDataset(synth["root"], on_bad_file="skip")
    assert ds.instances(0, 0) == []
    assert {s.reason for s in ds.skipped} == {"bad file"} and "000000.png" in ds.skipped[0].detail


def test_truncated_mask_and_missing_masks(synth):
    m = synth["scene"] / "mask_visib" / "000000_000000.png"
    m.write_bytes(m.read_bytes()[:60])
    with pytest.raises(DataFileError, match=r"000000_000000\.png"):
        BopDataset(synth["root"]).instances(0, 0)
    os.remove(m)
    ds = BopDataset(synth["root"])
    assert ds.instances(0, 0) == []
    assert [s.reason for s in ds.skipped] == ["no mask", "too few points"]
    with pytest.raises(DataFileError, match="mask_dir"):
        BopDataset(synth["root"], mask_dir="mask_visib_derived").instances(0, 0)


def test_truncated_and_malformed_ply(synth):
    p = synth["root"] / "models" / "obj_000001.ply"
    text = p.read_bytes()
    p.write_bytes(text[: len(text) // 2])
    with pytest.raises(DataFileError, match=r"obj_000001\.ply.*truncated"):
        BopDataset(synth["root"]).model(1)
    _write_ply(p, _plate_mm(), binary=True)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 400])
    with pytest.raises(DataFileError, match="truncated"):
        read_ply_vertices(p)
    p.write_bytes(b"not a ply")
    with pytest.raises(DataFileError, match="PLY header"):
        read_ply_vertices(p)


def test_unit_slips_caught(synth):
    root, scene = synth["root"], synth["scene"]
    # models_info diameter in metres where mm are expected
    info = root / "models" / "models_info.json"
    orig = info.read_text()
    _edit_json(info, lambda d: d["1"].update(diameter=d["1"]["diameter"] / 1000))
    with pytest.raises(UnitSlipError, match=r"models_info\.json.*unit slip"):
        BopDataset(root).models_info
    info.write_text(orig)
    # model vertices in metres, models_info in mm
    _write_ply(root / "models" / "obj_000001.ply", _plate_mm() / 1000)
    with pytest.raises(UnitSlipError, match=r"obj_000001\.ply.*same unit"):
        BopDataset(root).model(1)
    _write_ply(root / "models" / "obj_000001.ply", _plate_mm())
    # translations in metres
    gt = scene / "scene_gt.json"
    orig = gt.read_text()
    _edit_json(gt, lambda d: d["0"][0].update(cam_t_m2c=[0.0, 0.0, 0.5]))
    with pytest.raises(UnitSlipError, match=r"cam_t_m2c.*unit slip"):
        BopDataset(root).gt(0, 0)
    gt.write_text(orig)
    # depth_scale slip (0.001 where 1 is right) makes the median depth 0.5 mm
    _edit_json(scene / "scene_camera.json", lambda d: d["0"].update(depth_scale=0.001))
    with pytest.raises(UnitSlipError, match=r"depth/000000\.png.*median depth.*depth_scale"):
        BopDataset(root, on_bad_file="skip").instances(0, 0)


# --------------------------------------------------------------------------- real LM-O


@pytest.fixture(scope="module")
def lmo():
    return BopDataset(LMO, mask_dir="mask_visib_derived")


@pytest.fixture(scope="module")
def lmo_insts(lmo):
    return lmo.instances(2, 3)


@needs_lmo
def test_lmo_ply_matches_open3d():
    o3d = pytest.importorskip("open3d")
    for sub in ("models", "models_eval"):  # ASCII with normals + RGBA, and binary
        xyz, rgb = read_ply_vertices(LMO / sub / "obj_000001.ply")
        ref = o3d.io.read_point_cloud(str(LMO / sub / "obj_000001.ply"))
        np.testing.assert_allclose(xyz, np.asarray(ref.points), atol=1e-4)
        if sub == "models":
            np.testing.assert_allclose(rgb / 255.0, np.asarray(ref.colors), atol=1e-6)
        else:
            assert rgb is None


@needs_lmo
def test_lmo_diameters_match_models_info(lmo):
    ev = BopDataset(LMO, models_dir="models_eval", mask_dir="mask_visib_derived")
    for oid in lmo.obj_ids():
        info_mm = lmo.models_info[oid]["diameter"]
        assert lmo.model(oid).diameter == pytest.approx(info_mm * 1e-3, rel=1e-12)
        assert abs(diameter(lmo.model(oid).points) * 1e3 - info_mm) < 0.01  # full models: ≤ 0.01 mm
        assert abs(diameter(ev.model(oid).points) * 1e3 - info_mm) < 0.2  # decimated models_eval


@needs_lmo
def test_lmo_skip_policy_over_the_scene(lmo):
    ds = BopDataset(LMO, mask_dir="mask_visib_derived")
    kept = list(ds.iter_instances(scenes=[2]))
    n_gt = sum(len(ds.gt(2, im)) for im in ds.image_ids(2))
    assert len(kept) == 8 and {i.im_id for i in kept} == {3}
    assert len(ds.skipped) == n_gt - 8 and {s.reason for s in ds.skipped} == {"no depth"}
    # restricting objects reads only those
    ds2 = BopDataset(LMO, mask_dir="mask_visib_derived")
    assert [i.obj_id for i in ds2.iter_instances(scenes=[2], images=[3], obj_ids=[10, 11])] == [10, 11]


@needs_lmo
def test_lmo_rotations_reorthonormalised(lmo):
    worst = 0.0
    for im in lmo.image_ids(2):
        _, gt, _, _, _, _ = lmo._scene(2)
        for g, item in zip(lmo.gt(2, im), gt[str(im)]):
            R_raw = np.reshape(item["cam_R_m2c"], (3, 3))
            worst = max(worst, g.raw_deviation)
            np.testing.assert_allclose(g.R, polar(R_raw)[0], atol=1e-10)
            assert np.max(np.abs(g.R.T @ g.R - np.eye(3))) < 1e-12
            np.testing.assert_allclose(g.t, np.asarray(item["cam_t_m2c"]) * 1e-3, rtol=1e-15)
    assert worst > 1e-3  # LM-O's annotations are really off SO(3): the fix is not a no-op


@needs_lmo
def test_lmo_gt_posed_model_against_observed_depth(lmo_insts):
    assert len(lmo_insts) == 8
    for inst in lmo_insts:
        tree = cKDTree(inst.model_points @ inst.R.T + inst.t)
        d, _ = tree.query(inst.sample.points)
        med = np.median(d)
        assert med < 5e-3, (inst.obj_id, med)  # measured 1.9–3.5 mm
        # control: the GT moved 3 cm away from the camera no longer fits
        d_off, _ = cKDTree(inst.model_points @ inst.R.T + inst.t + [0, 0, 0.03]).query(inst.sample.points)
        assert np.median(d_off) > 2 * med
        assert 0.5 < np.median(inst.sample.points[:, 2]) < 1.5  # metres, not mm
    assert {i.obj_id for i in lmo_insts if i.symmetric} == {10, 11}  # bop_toolkit's LM-O list
    for inst in lmo_insts:
        assert inst.symmetries.shape == ((2, 4, 4) if inst.symmetric else (1, 4, 4))


@needs_lmo
def test_lmo_identity_holds_on_real_crops(lmo_insts):
    for inst in lmo_insts:
        s = inst.sample
        res = geo6d.constraint_residual(s.points, s.t0, s.targets, inst.R, inst.t)
        assert np.max(np.abs(res)) < 1e-12
        # the same identity written out independently (docs/design.md §3)
        x, t0, R, t = s.points, s.t0, inst.R, inst.t
        d, d0 = x[:, 2:3], t0[2]
        a, a0 = (x - t) @ R, R.T @ (t0 - t)
        dabc = a / d - a0 / d0
        np.testing.assert_allclose(s.targets, dabc, atol=1e-13)
        u = np.c_[x[:, :2] / d - t0[:2] / d0, np.zeros(len(x))]
        kappa = (d - d0) / (d * d0)
        np.testing.assert_allclose(dabc @ R.T - kappa * t, u, atol=1e-12)
        np.testing.assert_allclose(s.translation_target, t - t0, atol=1e-15)


@needs_lmo
def test_lmo_rgb_per_point(lmo_insts):
    rgb = np.asarray(Image.open(LMO / "test" / "000002" / "rgb" / "000003.png").convert("RGB"))
    for inst in lmo_insts:
        u, v = inst.sample.pixels[:, 0], inst.sample.pixels[:, 1]
        np.testing.assert_allclose(inst.rgb, rgb[v, u] / 255.0)


@needs_lmo
def test_lmo_icp_from_perturbed_gt_converges():
    o3d = pytest.importorskip("open3d")
    reg = o3d.pipelines.registration
    rng = np.random.default_rng(0)
    ds = BopDataset(LMO, mask_dir="mask_visib_derived")
    n_tested = 0
    for inst in ds.instances(2, 3):
        if inst.n_valid < 1000:  # ape: 213 points of a 20 %-visible object do not constrain ICP
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = inst.R, inst.t
        ax, dirn = rng.normal(size=3), rng.normal(size=3)
        P = np.eye(4)
        P[:3, :3] = Rotation.from_rotvec(ax / np.linalg.norm(ax) * np.deg2rad(5)).as_matrix()
        P[:3, 3] = dirn / np.linalg.norm(dirn) * 0.01  # 5° and 1 cm off
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(inst.sample.points))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(inst.model_points))
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=30))
        crit = reg.ICPConvergenceCriteria(max_iteration=200, relative_fitness=1e-9, relative_rmse=1e-9)

        def icp(init):  # observed points (camera) → model (object frame)
            r = reg.registration_icp(src, tgt, 0.015, np.linalg.inv(init),
                                     reg.TransformationEstimationPointToPlane(), crit)
            return np.linalg.inv(r.transformation), r

        T_ref, _ = icp(T)
        T_est, r = icp(T @ P)
        ang = np.rad2deg(Rotation.from_matrix(T_est[:3, :3].T @ T_ref[:3, :3]).magnitude())
        assert ang < 0.5 and np.linalg.norm(T_est[:3, 3] - T_ref[:3, 3]) < 5e-4, inst.obj_id
        assert np.linalg.norm(T_est[:3, 3] - inst.t) < 0.01  # and lands within 1 cm of the GT
        assert r.inlier_rmse < 5e-3 and r.fitness > 0.9
        n_tested += 1
    assert n_tested == 7


# --------------------------------------------------------------------------- unit slips on a copy of the real frame


def _lmo_copy(root: Path) -> Path:
    """LM-O scene 2 image 3 in ``root``: JSON files and the depth image copied (to be edited),
    models and masks linked; only image 3 annotated."""
    (root / "test" / "000002" / "depth").mkdir(parents=True)
    os.symlink(LMO / "models", root / "models")
    src, dst = LMO / "test" / "000002", root / "test" / "000002"
    os.symlink(src / "mask_visib_derived", dst / "mask_visib_derived")
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        d = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({"3": d["3"]}))
    (dst / "depth" / "000003.png").write_bytes((src / "depth" / "000003.png").read_bytes())
    return dst


def _scale_K(d, k):
    K = np.reshape(d["3"]["cam_K"], (3, 3))
    K[:2] *= k
    d["3"]["cam_K"] = K.ravel().tolist()


def _transpose_R(d, obj_id):
    for g in d["3"]:
        if g["obj_id"] == obj_id:
            g["cam_R_m2c"] = np.reshape(g["cam_R_m2c"], (3, 3)).T.ravel().tolist()


LMO_SLIPS = {
    # name: (file, edit, expected message)
    "depth_scale 0.1": ("scene_camera.json", lambda d: d["3"].update(depth_scale=0.1),
                        r"depth_scale \(scene_camera\.json\) off by × 0\.1"),
    "depth_scale 10": ("scene_camera.json", lambda d: d["3"].update(depth_scale=10.0),
                       r"depth_scale \(scene_camera\.json\) off by × 10 "),
    "cam_t x0.1": ("scene_gt.json", lambda d: [g.update(cam_t_m2c=[v * 0.1 for v in g["cam_t_m2c"]]) for g in d["3"]],
                   r"likely cause: cam_t_m2c × 0\.1"),
    "cam_t x10": ("scene_gt.json", lambda d: [g.update(cam_t_m2c=[v * 10 for v in g["cam_t_m2c"]]) for g in d["3"]],
                  r"likely cause: cam_t_m2c × 10 "),
    "R transposed": ("scene_gt.json", lambda d: _transpose_R(d, 8), r"likely cause: cam_R_m2c transposed"),
    "K x2": ("scene_camera.json", lambda d: _scale_K(d, 2.0), r"likely cause: cam_K \(scene_camera\.json\) × 2 "),
}


@needs_lmo
@pytest.mark.parametrize("slip", sorted(LMO_SLIPS))
def test_lmo_unit_slips_named(tmp_path, slip):
    scene = _lmo_copy(tmp_path / "lmo")
    ds = BopDataset(tmp_path / "lmo", mask_dir="mask_visib_derived", with_rgb=False)
    assert len(ds.instances(2, 3)) == 8  # the unaltered copy reads, like the real frame
    name, edit, match = LMO_SLIPS[slip]
    _edit_json(scene / name, edit)
    ds = BopDataset(tmp_path / "lmo", mask_dir="mask_visib_derived", with_rgb=False)
    with pytest.raises(UnitSlipError, match=r"scene_gt\.json \(key '3\[\d\]'\).*" + match):
        # R transposed: the driller (obj 8), whose GT rotation is far from a half-turn
        list(ds.iter_instances(scenes=[2], images=[3], obj_ids=[8] if slip == "R transposed" else None))
    # the check can be switched off (for data known to break its tolerances)
    BopDataset(tmp_path / "lmo", mask_dir="mask_visib_derived", with_rgb=False, check_units=False).instances(2, 3)


@needs_lmo
def test_lmo_8bit_depth_png(tmp_path):
    scene = _lmo_copy(tmp_path / "lmo")
    raw = np.asarray(Image.open(scene / "depth" / "000003.png"))
    Image.fromarray(np.clip(raw, 0, 255).astype(np.uint8)).save(scene / "depth" / "000003.png")
    with pytest.raises(UnitSlipError, match=r"000003\.png.*expected a 16-bit depth PNG, got an 8-bit one"):
        BopDataset(tmp_path / "lmo", mask_dir="mask_visib_derived", with_rgb=False).instances(2, 3)


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_iter_instances_progress(synth, monkeypatch, capsys):
    ds = BopDataset(synth["root"])
    want = [(i.scene_id, i.im_id, i.gt_index) for i in ds.iter_instances()]
    # default off; True is off too when stderr is not a terminal (pytest's capture is not)
    for progress in (False, True):
        got = [(i.scene_id, i.im_id, i.gt_index) for i in ds.iter_instances(progress=progress)]
        assert got == want and capsys.readouterr().err == ""
    # forced: a tqdm bar over the 2 images of the split
    assert [(i.scene_id, i.im_id, i.gt_index) for i in ds.iter_instances(progress="force")] == want
    assert "2/2" in capsys.readouterr().err
    # True on a terminal
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert len(list(ds.iter_instances(images=[0], progress=True))) == 1
    assert "1/1" in tty.getvalue()
    with pytest.raises(ValueError, match="expected 'progress' False, True or 'force', got 'yes'"):
        list(ds.iter_instances(progress="yes"))


def test_projected_box_of_the_hull_is_the_box_of_every_point():
    """The unit check's projected-model box uses the hull's vertices: a pinhole projection's
    extremes over a polytope in front of the camera lie at vertices (u = x/z is linear-fractional)."""
    from scipy.spatial import ConvexHull
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    for k in range(50):
        pts = rng.normal(size=(3000, 3)) * rng.uniform(0.01, 0.1, 3)
        hull = pts[ConvexHull(pts).vertices]
        R = Rotation.random(random_state=k).as_matrix()
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.3, 1.5)])

        def box(p):
            x = p @ R.T + t
            uv = x[:, :2] / x[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            return np.r_[uv.min(0), uv.max(0)]

        np.testing.assert_allclose(box(hull), box(pts), rtol=0, atol=1e-9)
        assert len(hull) < len(pts) / 5


@needs_lmo
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_lmo_full_frame_masks_equal_their_crops(lmo, dtype):
    """Issue 20, on what users have: on the real frame's 640×480 masks the word scan finds np.nonzero's
    box and count, and sample() on the full frame gives its bounding-box crop's result bit for bit
    (principal point moved, pixels shifted), with and without a pose."""
    import importlib

    from geo6d.readers.images import read_depth, read_mask

    sample_module = importlib.import_module("geo6d.sample")
    K, scale = lmo.camera(2, 3)
    frame = LMO / "test" / "000002"
    depth = read_depth(frame / "depth" / "000003.png", scale * 1e-3, "depth_scale").astype(dtype)
    n = 0
    for g in lmo.gt(2, 3):
        path = frame / "mask_visib_derived" / f"000003_{g.gt_index:06d}.png"
        if not path.is_file():
            continue
        m = read_mask(path, depth.shape)
        vs, us = np.nonzero(m)
        if vs.size == 0:
            continue
        box, count = sample_module._mask_box_count(m)
        assert box == (vs.min(), vs.max() + 1, us.min(), us.max() + 1) and count == vs.size
        m &= depth > 0
        vs, us = np.nonzero(m)
        if vs.size < 3:
            continue
        y0, y1, x0, x1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
        Kc = np.array(K, dtype=float)
        Kc[0, 2] -= x0
        Kc[1, 2] -= y0
        dc, mc = np.ascontiguousarray(depth[y0:y1, x0:x1]), np.ascontiguousarray(m[y0:y1, x0:x1])
        for pose in ((g.R, g.t), (None, None)):
            full, crop = geo6d.sample(depth, K, m, *pose), geo6d.sample(dc, Kc, mc, *pose)
            np.testing.assert_array_equal(full.pixels, crop.pixels + [x0, y0])
            for name in ("points", "t0", "inputs", "targets"):
                a, b = getattr(full, name), getattr(crop, name)
                assert (a is None and b is None) or np.array_equal(a, b), name
        n += 1
    assert n >= 6  # the frame's 8 instances, less any without valid depth
