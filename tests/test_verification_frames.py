"""The pieces of the split verification runner: the real frames come from the readers,
the shared ICP start, the checks' own formulas, the typed rows, the re-exports."""
import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from verification.checks.rows import PoseError, icp_fit_rows, max_finite, measure, pose_rows
from verification.formulas import dabc_from_object_points
from verification.real_frames import lmo_frames, real_frames, ycbv_frames

K_ROW = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]


def _png16(path, shape=(48, 64), value=700):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full(shape, value, dtype=np.uint16)).save(path)


def _bop(root, scenes):
    """A BOP folder: ``scenes`` = {scene_id: (annotated image ids, image ids with a depth file)}, no instances."""
    (root / "models_eval").mkdir(parents=True)
    (root / "models_eval" / "models_info.json").write_text(json.dumps({"1": {"diameter": 100.0}}))
    for s, (annotated, with_depth) in scenes.items():
        d = root / "test" / f"{s:06d}"
        d.mkdir(parents=True)
        (d / "scene_gt.json").write_text(json.dumps({str(i): [] for i in annotated}))
        (d / "scene_camera.json").write_text(json.dumps({str(i): {"cam_K": K_ROW, "depth_scale": 1.0}
                                                         for i in annotated}))
        for i in with_depth:
            _png16(d / "depth" / f"{i:06d}.png")


def test_lmo_frames_are_the_images_with_a_depth_file(tmp_path):
    from geo6d.readers import BopDataset

    _bop(tmp_path / "lmo", {2: ([3, 8, 62], [3])})
    ds = BopDataset(tmp_path / "lmo", mask_dir="mask_visib_derived", models_dir="models_eval")
    assert [f.name for f in lmo_frames(ds)] == ["LM-O im 3"]


def test_lmo_frames_name_the_scene_when_there_are_several(tmp_path):
    from geo6d.readers import BopDataset

    _bop(tmp_path / "lmo", {2: ([3, 8], [8]), 5: ([1, 4], [1, 4])})
    ds = BopDataset(tmp_path / "lmo", models_dir="models_eval")
    assert [f.name for f in lmo_frames(ds)] == ["LM-O scene 2 im 8", "LM-O scene 5 im 1", "LM-O scene 5 im 4"]


def test_ycbv_frames_are_those_present_with_depth(tmp_path):
    from geo6d.readers import YcbvDataset

    root = tmp_path / "ycbv_original"
    for frame, depth in (("data/0000/000001", True), ("data/0000/000002", False), ("data/0007/000010", True),
                         ("data_syn/000004", True), ("data_syn/000005", False)):
        (root / frame).parent.mkdir(parents=True, exist_ok=True)
        (root / f"{frame}-meta.mat").write_bytes(b"")  # listed by name: not parsed
        if depth:
            _png16(root / f"{frame}-depth.png")
    (root / "data" / "notes").mkdir()  # not a video folder
    real, syn = ycbv_frames(YcbvDataset(root))
    assert [f.name for f in real] == ["YCB-V real 0000/000001", "YCB-V real 0007/000010"]
    assert [f.name for f in syn] == ["YCB-V syn 000004"]


def test_missing_data_is_named_per_part(tmp_path):
    parts = real_frames(str(tmp_path))
    assert [p.part for p in parts] == ["LM-O", "YCB-V real", "YCB-V syn"]
    assert all(not p.frames and "not found" in p.missing for p in parts)
    _bop(tmp_path / "lmo", {2: ([3], [])})
    lmo = real_frames(str(tmp_path))[0]
    assert not lmo.frames and "no test image with a depth file" in lmo.missing


def test_check_real_caps_frames_and_skips_empty_frames(tmp_path):
    from verification.checks.real import check_real

    _bop(tmp_path / "lmo", {2: ([1, 2, 3, 4, 5], [1, 2, 3, 4, 5])})
    rows = check_real(str(tmp_path), np.random.default_rng(0), max_frames=3)
    assert [r.check for r in rows] == ["LM-O im 1: instances", "LM-O im 2: instances", "LM-O im 3: instances",
                                       "LM-O: frames not checked", "YCB-V real: data", "YCB-V syn: data"]
    assert all(r.skipped and r.passed for r in rows)
    assert rows[3].cases == 2 and "LM-O im 4, LM-O im 5" in rows[3].detail


def test_dabc_from_object_points_is_the_pose_free_form():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.01, -0.02, 0.7])
    a = rng.normal(0, 0.03, (50, 3))
    x = a @ R.T + t
    t0 = x.mean(axis=0)
    # a_0 = mean a_i = Rᵀ(t0 − t) because x = R a + t is affine
    np.testing.assert_allclose(dabc_from_object_points(x, a, t0), a / x[:, 2:3] - (R.T @ (t0 - t)) / t0[2],
                               atol=1e-15)


def test_icp_start_is_perturbed_by_10_deg_and_2_cm():
    from geo6d.sim.objects import procedural_object
    from verification.checks.icp import MAX_ICP_POINTS, MODEL_SAMPLES, PERTURB_DEG, PERTURB_M, icp_start

    R = Rotation.random(random_state=3).as_matrix()
    t = np.array([0.0, 0.0, 0.6])
    pts = np.random.default_rng(4).normal(0, 0.02, (2500, 3)) + t
    start = icp_start(procedural_object("box"), pts, R, t, np.random.default_rng(5))
    assert start.model_points.shape == start.model_normals.shape == (MODEL_SAMPLES, 3)
    assert start.observed.shape == (MAX_ICP_POINTS, 3)
    assert math.degrees(Rotation.from_matrix(start.R @ R.T).magnitude()) == pytest.approx(PERTURB_DEG)
    assert np.linalg.norm(start.t - t) == pytest.approx(PERTURB_M)
    again = icp_start(procedural_object("box"), pts, R, t, np.random.default_rng(5))
    assert np.array_equal(again.R, start.R) and np.array_equal(again.observed, start.observed)


def test_typed_rows():
    e = measure(np.eye(3), np.array([0.0, 0.0, 0.003]), np.eye(3), np.zeros(3), rotation_defined=False)
    assert math.isnan(e.rotation) and e.translation == pytest.approx(0.003)
    rot, tr = pose_rows("g", "x", [PoseError(1.0, 0.002), PoseError(0.5, 0.004)], 2.0, 3.0)
    assert (rot.check, rot.worst, rot.unit, rot.passed) == ("x: rotation", 1.0, "deg", True)
    assert (tr.check, tr.worst, tr.unit, tr.passed, tr.cases) == ("x: translation", 4.0, "mm", False, 2)
    assert max_finite([1.0, float("nan"), 3.0]) == (3.0, 2)
    assert math.isnan(max_finite([float("nan")])[0])
    fit, rmse = icp_fit_rows("g", "p: ", [0.95, 0.91], [0.001, 0.0025], 0.9, 1.0)
    assert fit.comparison == ">=" and fit.worst == 0.91 and rmse.tolerance == 4.0 and rmse.worst == 2.5


def test_pipeline_reexports_every_public_name():
    import verification.pipeline as p
    from verification import cases
    from verification.checks import icp, identity, pipeline, real, render, umeyama

    for name in p.__all__:
        assert hasattr(p, name), name
    assert p.synthetic_cases is cases.synthetic_cases and p.FAULTS is cases.FAULTS
    for mod, fn in ((umeyama, "check_umeyama"), (identity, "check_identity"), (render, "check_render"),
                    (pipeline, "check_pipeline"), (icp, "check_icp"), (real, "check_real")):
        assert getattr(p, fn) is getattr(mod, fn)
