import numpy as np
import pytest
from hypothesis import given, strategies as st

import geo6d
from geo6d import Intrinsics, backproject, project
from geo6d.camera import camera_args
from oracles import backproject_naive
from conftest import LINEMOD_K, DTYPES


def test_linemod_camera_is_bops():
    # the one owner of the LineMOD camera, against the literal values (conftest's LINEMOD_K)
    # and, when present, the shared copy of BOP's lmo/camera.json
    import json

    from conftest import DATA_DIR
    from geo6d.camera import LINEMOD_IMAGE_SIZE, LINEMOD_K as K

    assert np.array_equal(K, LINEMOD_K) and K.dtype == np.float64 and LINEMOD_IMAGE_SIZE == (640, 480)
    with pytest.raises(ValueError, match="read-only"):
        K[0, 0] = 1.0
    path = DATA_DIR / "lmo" / "camera.json"
    if path.is_file():
        cam = json.loads(path.read_text())
        assert np.array_equal(K, [[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
        assert (cam["width"], cam["height"]) == LINEMOD_IMAGE_SIZE


def test_cameras_derived_from_linemod():
    # the data modules derive their cameras from geo6d.camera.LINEMOD_K, to the bit
    from geo6d.camera import LINEMOD_K as K
    from geo6d.sim import lmo_like, synthetic

    assert lmo_like.LINEMOD_K is K
    base = np.array([[572.4114 / 4, 0.0, 325.2611 / 4], [0.0, 573.57043 / 4, 242.04899 / 4], [0.0, 0.0, 1.0]])
    assert np.array_equal(synthetic.BASE_K, base) and synthetic.BASE_K.dtype == np.float64


def test_intrinsics_roundtrip_matrix():
    cam = Intrinsics.from_matrix(LINEMOD_K)
    assert cam.fx == 572.4114 and cam.cy == 242.04899
    np.testing.assert_array_equal(cam.matrix, LINEMOD_K)


@pytest.mark.parametrize("bad, match", [
    (np.eye(2), r"shape \(3, 3\)"),
    (np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "zero skew"),
    (np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, 1]]), "positive 'fx'"),
    (np.array([[1.0, 0, np.nan], [0, 1, 0], [0, 0, 1]]), "finite"),
    (np.array([[1.0, 0, np.inf], [0, 1, -np.inf], [0, 0, 1]]), "finite"),  # a sum of inf and -inf is NaN
    (np.array([[1.0, 0, 0], [0, 1, 0], [0, np.inf, 1]]), "finite"),
    (np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 2]]), "zero skew"),
    (np.array([[1.0, 0, 0], [0.5, 1, 0], [0, 0, 1]]), "zero skew"),
    (np.array([[1.0, 0, 0], [0, 0.0, 0], [0, 0, 1]]), "positive 'fy'"),
])
def test_intrinsics_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        Intrinsics.from_matrix(bad)
    with pytest.raises(ValueError, match=match):
        camera_args(bad)


def test_intrinsics_accept_huge_finite_entries():
    """The finiteness check sums the nine entries: a sum that overflows to inf while every entry is
    finite is still accepted (then tested entry by entry)."""
    K = np.array([[1e308, 0, 1e308], [0, 1e308, 1e308], [0, 0, 1]])
    assert camera_args(K) == (1e308, 1e308, 1e308, 1e308)


def test_backproject_hand_worked_pixel():
    # One valid pixel (u=3, v=1) of depth 2 m with fx=fy=100, cx=cy=1: x = (3-1)*2/100, y = 0
    depth = np.zeros((3, 5))
    depth[1, 3] = 2.0
    K = Intrinsics(100.0, 100.0, 1.0, 1.0)
    pts, pix = backproject(depth, K)
    np.testing.assert_allclose(pts, [[0.04, 0.0, 2.0]])
    np.testing.assert_array_equal(pix, [[3, 1]])


def test_backproject_uint16_mm_depth_scale():
    depth = np.array([[1000, 0], [65535, 500]], dtype=np.uint16)
    pts, pix = backproject(depth, LINEMOD_K, depth_scale=1e-3)
    assert pts.dtype == np.float64
    np.testing.assert_allclose(pts[:, 2], [1.0, 65.535, 0.5])
    np.testing.assert_array_equal(pix, [[0, 0], [0, 1], [1, 1]])


@pytest.mark.parametrize("dtype", DTYPES)
def test_backproject_matches_oracle_and_drops_invalid(dtype):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 2.0, (24, 32)).astype(dtype)
    depth[rng.random(depth.shape) < 0.2] = 0
    depth[3, 4] = np.nan
    depth[5, 6] = np.inf
    depth[7, 8] = -1.0
    mask = rng.random(depth.shape) < 0.7
    pts, pix = backproject(depth, LINEMOD_K, mask)
    ref_pts, ref_pix = backproject_naive(depth, LINEMOD_K, mask, 1.0)
    assert pts.dtype == dtype
    np.testing.assert_array_equal(pix, ref_pix)
    rtol = 1e-6 if dtype == np.float32 else 1e-14
    np.testing.assert_allclose(pts, ref_pts, rtol=rtol, atol=0)
    assert np.all(np.isfinite(pts)) and np.all(pts[:, 2] > 0)


@given(st.integers(0, 2**31), st.sampled_from(DTYPES))
def test_backproject_then_project_roundtrips_pixels(seed, dtype):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 10.0, (12, 16)).astype(dtype)
    pts, pix = backproject(depth, LINEMOD_K)
    uv = project(pts, LINEMOD_K)
    assert uv.dtype == dtype
    atol = 1e-3 if dtype == np.float32 else 1e-9
    np.testing.assert_allclose(uv, pix, atol=atol)


def test_backproject_rejects_bad_input():
    with pytest.raises(ValueError, match=r"'depth' of shape \(H, W\)"):
        backproject(np.zeros(5), LINEMOD_K)
    with pytest.raises(ValueError, match="'mask' of the depth's shape"):
        backproject(np.ones((4, 4)), LINEMOD_K, np.ones((3, 4), bool))
    with pytest.raises(TypeError, match="complex"):
        backproject(np.ones((4, 4), complex), LINEMOD_K)
    with pytest.raises(TypeError, match="boolean"):
        backproject(np.ones((4, 4)), LINEMOD_K, np.ones((4, 4), np.float64))
    with pytest.raises(ValueError, match="depth_scale"):
        backproject(np.ones((4, 4)), LINEMOD_K, depth_scale=0)


def test_project_rejects_points_behind_camera():
    with pytest.raises(ValueError, match="z > 0"):
        project(np.array([[0.0, 0.0, -1.0]]), LINEMOD_K)
    with pytest.raises(TypeError, match="float32 or float64"):
        project(np.array([[0, 0, 1]]), LINEMOD_K)


@pytest.mark.parametrize("dtype", DTYPES)
def test_millimetre_depth_under_depth_scale_1_is_refused(dtype):
    # a BOP depth image (mm) read with depth_scale=1: the crop would sit 500-900 m away
    depth = np.full((20, 30), 650.0, dtype=dtype)
    depth[5:10] = 900.0
    mask = np.zeros(depth.shape, bool)
    mask[2:15, 3:20] = True
    match = r"expected 'depth' in metres after depth_scale=1 .* got a typical depth of 650 m.*depth_scale=0\.001"
    with pytest.raises(ValueError, match=match):
        geo6d.backproject(depth, LINEMOD_K, mask)
    with pytest.raises(ValueError, match=r"typical depth of 746\.2 m: millimetres"):  # fused path: the mean
        geo6d.sample(depth, LINEMOD_K, mask)
    with pytest.raises(ValueError, match="millimetres read as metres"):  # the step-by-step path
        geo6d.sample(depth, LINEMOD_K, mask, strategy="median")
    with pytest.raises(ValueError, match=r"expected 'depths\[1\]' in metres"):
        geo6d.sample_batch([depth * dtype(1e-3), depth], LINEMOD_K, [mask, mask])
    # the same image with depth_scale = 0.001, and a crop just inside 20 m, are fine
    assert np.median(geo6d.backproject(depth, LINEMOD_K, mask, depth_scale=1e-3)[0][:, 2]) == pytest.approx(0.65)
    far = np.full(depth.shape, 19.5, dtype=dtype)
    assert geo6d.sample(far, LINEMOD_K, mask).t0[2] == pytest.approx(19.5)
