"""geo6d.readers.instances (issue 23): the mask-box scan and the unit checks at their documented
thresholds, hand-worked on a cube whose projection and distances are written here."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from geo6d.readers.images import UnitSlipError
from geo6d.readers.instances import _unit_findings, check_diameter, check_tz, mask_roi

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def test_mask_roi_hand_worked():
    m = np.zeros((6, 9), bool)
    m[4, 7] = True
    assert mask_roi(m) == (7, 4, 1, 1)  # one pixel: w = h = 1 (counted inclusively)
    m[1, 2] = True
    assert mask_roi(m) == (2, 1, 6, 4)  # columns 2…7, rows 1…4
    m[:] = False
    m[0, 0] = m[5, 8] = True  # the corners: the whole image
    assert mask_roi(m) == (0, 0, 9, 6)
    m[:] = False
    m[2:4, 3] = True  # a column segment
    assert mask_roi(m) == (3, 2, 1, 2)


def test_plausible_ranges_are_closed():
    for d in (0.005, 2.0, 0.1):
        assert check_diameter(d, "info.json", "1") == d
    for d in (0.00499, 2.01, math.nan, math.inf):
        with pytest.raises(UnitSlipError, match="expected an object diameter in"):
            check_diameter(d, "info.json", "1")
    for z in (0.05, 20.0):
        check_tz(np.array([0.0, 0.0, z]), "gt.json", "0")
    for z in (0.0499, 20.01, -1.0):
        with pytest.raises(UnitSlipError, match="expected an object distance t_z in"):
            check_tz(np.array([0.0, 0.0, z]), "gt.json", "0")


def _cube(half):
    return np.array([(sx, sy, sz) for sx in (-half, half) for sy in (-half, half) for sz in (-half, half)])


def _project(X, Km=K):
    return X[:, :2] / X[:, 2:3] * [Km[0, 0], Km[1, 1]] + [Km[0, 2], Km[1, 2]]


def _findings(pts_cam, box, t, model, diameter, R=np.eye(3), Km=K):
    """_unit_findings of visible points ``pts_cam`` (camera frame), given as pixels and depths."""
    return _unit_findings(_project(pts_cam, Km), pts_cam[:, 2], box, R, np.asarray(t, float), Km, cKDTree(model),
                          float(np.linalg.norm(model, axis=1).max()), diameter)


def _model_box(model, t):
    uv = _project(model + t)
    return uv.min(0), uv.max(0)


@pytest.mark.parametrize("tz, slack", [(0.2, 0.02), (1.0, 0.05)])
def test_depth_check_at_its_tolerance(tz, slack):
    """|median depth − t_z| ≤ r + max(2 cm, 5 % t_z), r = max ‖p‖: slack 2 cm at 0.2 m, 5 cm at 1 m.
    Depths just inside pass, just outside fail (the other checks do not look at d's median)."""
    model = _cube(0.01)
    r = math.sqrt(3) * 0.01
    t = np.array([0.0, 0.0, tz])
    lo, hi = _model_box(model, t)
    box = (*np.ceil(lo), *np.floor(hi))
    for off, fails in ((r + slack - 1e-4, False), (r + slack + 1e-4, True), (-(r + slack + 1e-4), True)):
        pts = np.c_[np.zeros((5, 2)), np.full(5, tz + off)]
        got = [f for f in _findings(pts, box, t, model, 0.035) if "median masked depth" in f]
        assert bool(got) == fails, (tz, off)


def test_projection_check_at_its_tolerance():
    """The mask's box may stick out of the projected model's box by 10 % of its size + 2 px."""
    model = _cube(0.05)
    t = np.array([0.0, 0.0, 1.0])
    lo, hi = _model_box(model, t)
    size = float(max(hi - lo))
    allowed = 0.10 * size + 2.0
    pts = model[:4] + t  # visible points on the model: the depth and surface checks pass
    for side in range(4):
        for extra, fails in ((-0.01, False), (0.01, True)):
            box = [lo[0], lo[1], hi[0], hi[1]]
            box[side] += (-1 if side < 2 else 1) * (allowed + extra)
            got = [f for f in _findings(pts, tuple(box), t, model, 0.17) if "sticks out" in f]
            assert bool(got) == fails, (side, extra)
    assert _findings(pts, (lo[0], lo[1], hi[0], hi[1]), t, model, 0.17) == []


@pytest.mark.parametrize("half, diameter, tol", [(0.0144, 0.05, 0.005), (0.0577, 0.2, 0.01)])
def test_surface_check_at_its_tolerance(half, diameter, tol):
    """Median distance of the visible points to the GT-posed model ≤ max(5 % diameter, 5 mm): the
    cube's corners moved by s (less than half their spacing: the nearest model point stays the corner)."""
    model = _cube(half)
    t = np.array([0.0, 0.0, 0.8])
    lo, hi = _model_box(model, t)
    e = np.array([1.0, 2.0, 2.0]) / 3.0  # a unit direction
    for s, fails in ((tol - 2e-4, False), (tol + 2e-4, True)):
        pts = model + t + s * e
        got = [f for f in _findings(pts, (lo[0], lo[1], hi[0], hi[1]), t, model, diameter) if "surface" in f]
        assert bool(got) == fails, s


def test_a_model_behind_the_camera_is_named():
    model = _cube(0.01)
    t = np.array([0.0, 0.0, -0.5])
    pts = np.array([[0.0, 0.0, 0.5]] * 3)
    got = _findings(pts, (0, 0, 10, 10), t, model, 0.035)
    assert any("behind the camera" in f for f in got)


def test_the_surface_tolerance_is_inclusive():
    # "median distance ≤ max(5 % diameter, 5 mm)": a distance of exactly 5 mm passes.  With K = I, the
    # pose (I, (0, 0, 1)) and depth 1 every step of the check is exact in binary: the points sit
    # 0.005 m (as a float) from the model point at the origin, and sqrt(x²) = x
    Ki = np.eye(3)
    model = np.vstack([np.zeros(3), _cube(0.02)])
    t = np.array([0.0, 0.0, 1.0])
    lo, hi = (model[:, :2] / (model[:, 2:3] + 1.0)).min(0), (model[:, :2] / (model[:, 2:3] + 1.0)).max(0)
    pts = np.array([[0.005, 0.0, 1.0]] * 5)
    assert _findings(pts, (lo[0], lo[1], hi[0], hi[1]), t, model, 0.08, Km=Ki) == []
    pts = np.array([[np.nextafter(0.005, 1.0), 0.0, 1.0]] * 5)
    assert any("surface" in f for f in _findings(pts, (lo[0], lo[1], hi[0], hi[1]), t, model, 0.08, Km=Ki))


# ------------------------------------------------------------------ check_instance_units on a rendered square


class _Reader:
    """What check_instance_units needs of a reader: a place for its per-model index."""


def _square_frame(t=(0.01, -0.005, 0.6), W=640, H=480):
    """A 4 cm square (object plane z = 0, 0.5 mm grid of model points) facing the camera at ``t``:
    its depth image (every pixel whose ray hits the square, at depth t_z) and mask, written here."""
    from geo6d.readers.instances import ObjectModel

    g = np.arange(-0.02, 0.02 + 1e-9, 0.0005)
    pts = np.array([(x, y, 0.0) for x in g for y in g])
    model = ObjectModel(1, "square", pts, float(np.linalg.norm(pts.max(0) - pts.min(0))), False,
                        np.eye(4)[None], path="square.ply")
    t = np.asarray(t)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    X, Y = (u - K[0, 2]) / K[0, 0] * t[2], (v - K[1, 2]) / K[1, 1] * t[2]
    mask = (np.abs(X - t[0]) <= 0.02) & (np.abs(Y - t[1]) <= 0.02)
    return model, np.where(mask, t[2], 0.0), mask, t


def _check(model, depth, mask, R, t, Km, valid=None):
    from geo6d.readers.instances import check_instance_units

    check_instance_units(_Reader(), depth_m=depth, K=Km, mask=mask, valid=mask if valid is None else valid,
                         R=R, t=t, model=model, where=("scene_gt.json", "3[0]"),
                         names=dict(depth="depth scale", t="cam_t", R="cam_R", K="cam_K"))


def test_unit_slips_are_caught_and_named():
    """The true square passes; each slip fails, and the message names the one that explains it:
    K given × 2 → 'cam_K × 2', K × 0.5 → 'cam_K × 0.5', t × 10 / × 0.1, depth × 10 / × 0.1 (for a
    fronto-parallel face a depth × 10 and a t × 0.1 explain the data alike: both are named)."""
    model, depth, mask, t = _square_frame()
    R = np.eye(3)
    _check(model, depth, mask, R, t, K)
    K2, K05 = K.copy(), K.copy()
    K2[:2] *= 2.0
    K05[:2] *= 0.5
    for kw, cause in ((dict(Km=K2), r"cam_K × 2 "), (dict(Km=K05), r"cam_K × 0\.5 "),
                      (dict(t=t * 10), r"cam_t × 10 "), (dict(t=t * 0.1), r"cam_t × 0\.1 "),
                      (dict(depth=depth * 10), r"depth scale off by × 10 "),
                      (dict(depth=depth * 0.1), r"depth scale off by × 0\.1 ")):
        args = dict(model=model, depth=depth, mask=mask, R=R, t=t, Km=K)
        args.update(kw)
        with pytest.raises(UnitSlipError, match=r"likely cause: [^;]*" + cause):  # among those named
            _check(**args)


def test_every_pixel_of_a_small_mask_is_looked_at():
    """Below _SURFACE_POINTS (1000) valid pixels the checks see all of them (an even stride of 1): a
    mask of three pixels, one of them far behind (1.5 m for 1 m), passes on the medians of all three;
    every other pixel would leave the far one in half of the medians' votes."""
    model = np.vstack([[[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.004, 0.0, 0.0]], _cube(0.02)])
    from geo6d.readers.instances import ObjectModel

    om = ObjectModel(1, "dots", model, 0.07, False, np.eye(4)[None], path="dots.ply")
    mask = np.zeros((480, 640), bool)
    mask[240, 320:323] = True
    depth = np.zeros((480, 640))
    depth[240, 320:323] = (1.0, 1.0, 1.5)
    _check(om, depth, mask, np.eye(3), np.array([0.0, 0.0, 1.0]), K)
    depth[240, 321] = 1.5  # the majority far: the depth check fails
    with pytest.raises(UnitSlipError, match="median masked depth"):
        _check(om, depth, mask, np.eye(3), np.array([0.0, 0.0, 1.0]), K)
