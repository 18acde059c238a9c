"""YCB-Video native reader: classes, units, skip policy, robustness, and the real frames."""
from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import Image
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

import geo6d
from geo6d.readers.images import DataFileError, UnitSlipError
from geo6d.readers.ycbv import YCBV_CLASSES, YCBV_SYMMETRIC_BOP, YCBV_SYMMETRIC_CLASSIC, YcbvDataset, read_xyz

YCB = Path(__file__).resolve().parents[2] / "shared" / "data" / "ycbv_original"
needs_ycb = pytest.mark.skipif(not (YCB / "data" / "0000" / "000001-meta.mat").is_file(),
                               reason="real YCB-Video data (../shared/data/ycbv_original) not present")

# Published YCB-V diameters in mm (BOP ids 1–21 = classes.txt order), as listed in ../shared/data/README.md
# (GDR-Net ref/ycbv.py); points.xyz is sparser, so its diameters lie slightly below.
PUBLISHED_DIAMETER_MM = [172.063, 269.573, 198.377, 120.543, 196.463, 89.797, 142.543, 114.053, 129.540,
                         197.796, 259.534, 259.566, 161.922, 124.990, 226.170, 237.299, 203.973, 121.365,
                         174.746, 217.094, 102.903]

FX, CX, CY, W, H = 1000.0, 80.0, 60.0, 160, 120
CLS = 8  # 009_gelatin_box


def make_synthetic_ycbv(root: Path) -> dict:
    """One frame data/0001/000005 showing a 60×60×10 mm plate (as class 8) at 0.5 m, depth in 0.1 mm."""
    g = np.linspace(-0.03, 0.03, 13)
    xx, yy = np.meshgrid(g, g)
    face = np.stack([xx.ravel(), yy.ravel()], 1)
    pts = np.concatenate([np.c_[face, np.full(len(face), -0.005)], np.c_[face, np.full(len(face), 0.005)]])
    (root / "models" / YCBV_CLASSES[CLS - 1]).mkdir(parents=True)
    np.savetxt(root / "models" / YCBV_CLASSES[CLS - 1] / "points.xyz", pts, fmt="%.6f")
    d = root / "data" / "0001"
    d.mkdir(parents=True)
    R = Rotation.from_euler("zx", [25, 5], degrees=True).as_matrix()
    t = np.array([0.002, -0.001, 0.5])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    # front face (object z = −5 mm): ray-plane intersection gives the exact depth of every pixel
    n, p0 = R[:, 2], t - 0.005 * R[:, 2]
    rays = np.stack([(u - CX) / FX, (v - CY) / FX, np.ones_like(u, float)], -1)
    z = (p0 @ n) / (rays @ n)
    a = np.einsum("ji,hwj->hwi", R, rays * z[..., None] - t)
    inside = (np.abs(a[..., 0]) <= 0.03) & (np.abs(a[..., 1]) <= 0.03)
    depth = np.where(inside, np.round(z * 10000), 9000).astype(np.uint16)
    Image.fromarray(depth).save(d / "000005-depth.png")
    Image.fromarray((inside * CLS).astype(np.uint8)).save(d / "000005-label.png")
    Image.fromarray(np.full((H, W, 4), 200, np.uint8)).save(d / "000005-color.png")  # RGBA like data_syn
    K = np.array([[FX, 0, CX], [0, FX, CY], [0, 0, 1]])
    poses = np.concatenate([R + 1e-4, t[:, None]], 1)[:, :, None]  # slightly off SO(3)
    meta = dict(cls_indexes=np.array([[CLS]], np.uint8), poses=poses, intrinsic_matrix=K,
                factor_depth=np.array([[10000]], np.uint16))
    scipy.io.savemat(d / "000005-meta.mat", meta)
    return dict(R=R, t=t, inside=inside, meta=meta, frame_dir=d, pts=pts)


@pytest.fixture()
def ysynth(tmp_path):
    info = make_synthetic_ycbv(tmp_path / "ycb")
    info["root"] = tmp_path / "ycb"
    return info


def test_classic_class_list_and_symmetry_lists():
    assert len(YCBV_CLASSES) == 21 and YCBV_CLASSES[12] == "024_bowl" and YCBV_CLASSES[20] == "061_foam_brick"
    assert [YCBV_CLASSES[i - 1] for i in YCBV_SYMMETRIC_CLASSIC] == [
        "024_bowl", "036_wood_block", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick"]
    assert set(YCBV_SYMMETRIC_CLASSIC) < set(YCBV_SYMMETRIC_BOP)


def test_synthetic_frame(ysynth):
    ds = YcbvDataset(ysynth["root"])
    (inst,) = ds.instances("0001/000005")
    assert (inst.scene_id, inst.im_id, inst.obj_id, inst.gt_index) == (1, 5, CLS, 0)
    assert inst.sample.n_points == int(ysynth["inside"].sum())
    # depth quantised to 0.1 mm: observed points lie on the GT-posed front face within 0.1 mm
    a = (inst.sample.points - ysynth["t"]) @ ysynth["R"]
    assert np.max(np.abs(a[:, 2] + 0.005)) < 1.5e-4
    np.testing.assert_allclose(inst.R, Rotation.from_matrix(ysynth["R"] + 1e-4).as_matrix(), atol=1e-6)
    assert inst.diameter == pytest.approx(pdist(ysynth["pts"]).max(), rel=1e-12)
    assert not inst.symmetric and inst.symmetries.shape == (1, 4, 4)
    np.testing.assert_allclose(inst.rgb, 200 / 255.0)
    res = geo6d.constraint_residual(inst.sample.points, inst.sample.t0, inst.sample.targets, inst.R, inst.t)
    assert np.max(np.abs(res)) < 1e-12


def test_synthetic_skips(ysynth):
    d = ysynth["frame_dir"]
    Image.fromarray(np.zeros((H, W), np.uint8)).save(d / "000005-label.png")
    ds = YcbvDataset(ysynth["root"])
    assert ds.instances("data/0001/000005") == []
    assert [s.reason for s in ds.skipped] == ["too few points"]
    os.remove(d / "000005-depth.png")
    assert ds.instances("data/0001/000005") == []
    assert ds.skipped[-1].reason == "no depth"


def test_broken_meta_named(ysynth):
    p = ysynth["frame_dir"] / "000005-meta.mat"
    good = p.read_bytes()
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(DataFileError, match=r"000005-meta\.mat.*readable MATLAB"):
        YcbvDataset(ysynth["root"]).instances("0001/000005")
    meta = dict(ysynth["meta"])
    meta.pop("poses")
    scipy.io.savemat(p, meta)
    with pytest.raises(DataFileError, match=r"000005-meta\.mat \(key 'poses'\)"):
        YcbvDataset(ysynth["root"]).meta("0001/000005")
    meta = dict(ysynth["meta"], cls_indexes=np.array([[30]]), poses=ysynth["meta"]["poses"])
    scipy.io.savemat(p, meta)
    with pytest.raises(DataFileError, match="cls_indexes"):
        YcbvDataset(ysynth["root"]).meta("0001/000005")


def test_truncated_label_png(ysynth):
    p = ysynth["frame_dir"] / "000005-label.png"
    p.write_bytes(p.read_bytes()[:70])
    with pytest.raises(DataFileError, match=r"000005-label\.png"):
        YcbvDataset(ysynth["root"]).instances("0001/000005")
    ds = YcbvDataset(ysynth["root"], on_bad_file="skip")
    assert ds.instances("0001/000005") == [] and ds.skipped[0].reason == "bad file"


def test_unit_slips(ysynth):
    root, p = ysynth["root"], ysynth["frame_dir"] / "000005-meta.mat"
    scipy.io.savemat(p, dict(ysynth["meta"], factor_depth=np.array([[10]])))  # 0.1 mm read as 0.1 m
    with pytest.raises(UnitSlipError, match=r"000005-depth\.png.*factor_depth"):
        YcbvDataset(root).instances("0001/000005")
    poses = ysynth["meta"]["poses"].copy()
    poses[:, 3] *= 1000  # t in mm
    scipy.io.savemat(p, dict(ysynth["meta"], poses=poses))
    with pytest.raises(UnitSlipError, match=r"poses.*unit slip"):
        YcbvDataset(root).meta("0001/000005")
    xyz = root / "models" / YCBV_CLASSES[CLS - 1] / "points.xyz"
    np.savetxt(xyz, ysynth["pts"] * 1000)
    with pytest.raises(UnitSlipError, match=r"points\.xyz.*metres"):
        YcbvDataset(root).model(CLS)
    xyz.write_text("0.1 0.2\n0.3 0.4 0.5\n")
    with pytest.raises(DataFileError, match="3 numbers"):
        read_xyz(xyz)


@needs_ycb
def test_real_classes_file_is_the_classic_list():
    assert YcbvDataset(YCB).classes == YCBV_CLASSES
    assert len(YcbvDataset(YCB).keyframes()) == 2949


@needs_ycb
def test_real_point_diameters_match_published_values():
    ds = YcbvDataset(YCB)
    for c in range(1, 22):
        if not (YCB / "models" / YCBV_CLASSES[c - 1] / "points.xyz").is_file():
            continue
        gap = PUBLISHED_DIAMETER_MM[c - 1] - ds.model(c).diameter * 1e3
        assert 0 <= gap < 1.5, (YCBV_CLASSES[c - 1], gap)  # sparser point sets: 0.2–1.3 mm below


@needs_ycb
@pytest.mark.parametrize("frame, classes", [("0000/000001", [8, 14, 21]), ("data_syn/000000", [20, 6, 2, 16, 8, 4])])
def test_real_frames_model_against_depth_and_identity(frame, classes):
    ds = YcbvDataset(YCB)
    insts = ds.instances(frame)
    assert [i.obj_id for i in insts] == classes and ds.skipped == []
    for inst in insts:
        d, _ = cKDTree(inst.model_points @ inst.R.T + inst.t).query(inst.sample.points)
        assert np.median(d) < 4e-3, (frame, inst.obj_id, np.median(d))  # measured 1.1–3.0 mm
        s = inst.sample
        assert np.max(np.abs(geo6d.constraint_residual(s.points, s.t0, s.targets, inst.R, inst.t))) < 1e-12
        assert inst.symmetric == (inst.obj_id in YCBV_SYMMETRIC_CLASSIC)
    # GT translation projects onto the meta file's `center` (independent field of the same file)
    meta = scipy.io.loadmat(str(YCB / ds._prefix(frame)) + "-meta.mat", variable_names=["center"])
    proj = geo6d.project(np.stack([i.t for i in insts]), insts[0].K)
    np.testing.assert_allclose(proj, meta["center"], atol=1e-2)


# --------------------------------------------------------------------------- unit slips on a copy of a real frame


def _ycb_copy(root: Path) -> Path:
    """data/0000/000001 in ``root``: the frame's files copied (to be edited), models and classes linked."""
    (root / "data" / "0000").mkdir(parents=True)
    os.symlink(YCB / "models", root / "models")
    os.symlink(YCB / "image_sets", root / "image_sets")
    for ext in ("color.png", "depth.png", "label.png", "meta.mat"):
        (root / "data" / "0000" / f"000001-{ext}").write_bytes((YCB / "data" / "0000" / f"000001-{ext}").read_bytes())
    return root / "data" / "0000" / "000001-meta.mat"


def _meta_slip(slip):
    def edit(m):
        m = dict(m)
        if slip == "factor_depth 1000":
            m["factor_depth"] = np.array([[1000.0]])
        elif slip.startswith("t x"):
            poses = m["poses"].copy()
            poses[:, 3] *= float(slip[3:])
            m["poses"] = poses
        elif slip == "R transposed":  # class 8 (gelatin box), instance 0: a rotation far from a half-turn
            poses = m["poses"].copy()
            poses[:, :3, 0] = poses[:, :3, 0].T
            m["poses"] = poses
        elif slip == "K x2":
            K = m["intrinsic_matrix"].copy()
            K[:2] *= 2
            m["intrinsic_matrix"] = K
        return m
    return edit


YCB_SLIPS = {"factor_depth 1000": r"factor_depth \(-meta\.mat\) off by × 10 .*1000 for YCB-V's 10000",
             "t x0.1": r"likely cause: the translation poses\[:, 3\] × 0\.1",
             "t x10": r"likely cause: the translation poses\[:, 3\] × 10 ",
             "R transposed": r"likely cause: the rotation poses\[:, :3\] transposed",
             "K x2": r"likely cause: intrinsic_matrix \(-meta\.mat\) × 2 "}


@needs_ycb
@pytest.mark.parametrize("slip", sorted(YCB_SLIPS))
def test_real_frame_unit_slips_named(tmp_path, slip):
    meta_path = _ycb_copy(tmp_path / "ycb")
    assert [i.obj_id for i in YcbvDataset(tmp_path / "ycb", with_rgb=False).instances("0000/000001")] == [8, 14, 21]
    keys = ["cls_indexes", "poses", "intrinsic_matrix", "factor_depth"]
    meta = {k: v for k, v in scipy.io.loadmat(meta_path, variable_names=keys).items() if not k.startswith("__")}
    scipy.io.savemat(meta_path, _meta_slip(slip)(meta))
    with pytest.raises(UnitSlipError, match=r"000001-meta\.mat \(key 'poses\[:, :, 0\]'\).*" + YCB_SLIPS[slip]):
        YcbvDataset(tmp_path / "ycb", with_rgb=False).instances("0000/000001")


@needs_ycb
def test_real_frame_8bit_depth(tmp_path):
    _ycb_copy(tmp_path / "ycb")
    p = tmp_path / "ycb" / "data" / "0000" / "000001-depth.png"
    Image.fromarray((np.asarray(Image.open(p)) // 256).astype(np.uint8)).save(p)  # the high byte only
    with pytest.raises(UnitSlipError, match=r"000001-depth\.png.*expected a 16-bit depth PNG, got an 8-bit one"):
        YcbvDataset(tmp_path / "ycb", with_rgb=False).instances("0000/000001")


def test_iter_instances_progress(ysynth, monkeypatch, capsys):
    ds = YcbvDataset(ysynth["root"])
    frames = ["0001/000005", "data/0001/000005"]
    for progress in (False, True):  # True: off, stderr is not a terminal under pytest
        assert len(list(ds.iter_instances(frames, progress=progress))) == 2
        assert capsys.readouterr().err == ""
    assert len(list(ds.iter_instances(frames, progress="force"))) == 2
    assert "2/2" in capsys.readouterr().err

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert len(list(ds.iter_instances(frames[:1], progress=True))) == 1 and "1/1" in tty.getvalue()
    with pytest.raises(ValueError, match="expected 'progress' False, True or 'force', got 1"):
        list(ds.iter_instances(frames, progress=1))


def test_frames_lists_what_is_present():
    if not (YCB / "data" / "0000" / "000001-depth.png").is_file():
        pytest.skip("real YCB-Video data (../shared/data/ycbv_original) not present")
    ds = YcbvDataset(YCB)
    assert ds.frames() == ["data/0000/000001", "data_syn/000000"]
    assert ds.frames(synthetic=False) == ["data/0000/000001"] and ds.frames(synthetic=True) == ["data_syn/000000"]
    with pytest.raises(ValueError, match="expected 'synthetic' None, True or False"):
        ds.frames(synthetic="yes")
