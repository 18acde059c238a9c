"""Tests of geo6d.metrics.bop19 (MSSD, MSPD, VSD, recalls) against independent computations.

Oracles: plain per-point / per-pixel loops written here from the published definitions
(the symmetric GT pose built as a 4×4 product, the projection as ``K X / X_z``, the
distance image from ``K⁻¹ (u, v, 1)``), hand-worked values (identity, a rotation about a
symmetry axis, a pure translation, identical / disjoint depth maps), and the real LM-O
models and GT (``/work/shared/data/lmo``, skipped when absent).
"""
from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geo6d.metrics import bop19 as B

LMO = Path("/work/shared/data/lmo")
needs_lmo = pytest.mark.skipif(not (LMO / "models_eval" / "models_info.json").is_file(),
                               reason="real LM-O data (../shared/data/lmo) not present")
NO_JIT = bool(numba.config.DISABLE_JIT)
DTYPES = (np.float32, np.float64)
K_LM = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- oracles


def _hom(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _slow_mssd(Re, te, Rg, tg, pts, syms):
    """min over symmetries of max over points, one point at a time, in the camera frame."""
    Te, Tg = _hom(Re, te), _hom(Rg, tg)
    best = math.inf
    for S in syms:
        TgS = Tg @ S  # the symmetric copy of the GT: x ↦ R̄ (S_R x + S_t) + t̄
        worst = 0.0
        for p in np.asarray(pts, np.float64):
            ph = np.append(p, 1.0)
            worst = max(worst, float(np.linalg.norm((Te @ ph)[:3] - (TgS @ ph)[:3])))
        best = min(best, worst)
    return best


def _slow_mspd(Re, te, Rg, tg, pts, syms, K):
    Te, Tg = _hom(Re, te), _hom(Rg, tg)
    best = math.inf
    for S in syms:
        TgS = Tg @ S
        worst = 0.0
        for p in np.asarray(pts, np.float64):
            ph = np.append(p, 1.0)
            a, g = K @ (Te @ ph)[:3], K @ (TgS @ ph)[:3]
            worst = max(worst, float(np.hypot(a[0] / a[2] - g[0] / g[2], a[1] / a[2] - g[1] / g[2])))
        best = min(best, worst)
    return best


def _slow_vsd(de, dg, dt, diameter, K, delta, taus):
    """Pixel loop: distance images from K⁻¹ (u, v, 1), BOP19 visibility, step cost."""
    Kinv = np.linalg.inv(K)
    H, W = de.shape
    n_union, n_inter, dists = 0, 0, []
    for v in range(H):
        for u in range(W):
            s = float(np.linalg.norm(Kinv @ np.array([u, v, 1.0])))
            e, g, t = de[v, u] * s, dg[v, u] * s, dt[v, u] * s
            vis_g = g > 0 and (g - t <= delta or t == 0)
            vis_e = (e > 0 and (e - t <= delta or t == 0)) or (vis_g and e > 0)
            if vis_g or vis_e:
                n_union += 1
            if vis_g and vis_e:
                n_inter += 1
                dists.append(abs(g - e) / diameter)
    if n_union == 0:
        return [1.0] * len(taus)
    return [(sum(d >= tau for d in dists) + n_union - n_inter) / n_union for tau in taus]


def _rz(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _prism(n=8, r=0.04, h=0.06):
    """Vertices of a regular n-gon prism about z and its n rotational symmetries (metres)."""
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    pts = np.concatenate([np.c_[ring, np.full(n, -h / 2)], np.c_[ring, np.full(n, h / 2)]])
    syms = np.stack([_hom(_rz(a), np.zeros(3)) for a in ang])
    return pts, syms


def _random_poses(seed, n):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(0.5, 1.5, n)]
    return R, t


def _random_symmetries(seed, n):
    rng = np.random.default_rng(seed)
    Rs = Rotation.random(n, random_state=seed + 1).as_matrix()
    ts = rng.normal(0, 0.01, (n, 3))
    return np.stack([np.eye(4)] + [_hom(R, t) for R, t in zip(Rs, ts)])


# --------------------------------------------------------------------------- MSSD / MSPD


@pytest.mark.parametrize("dtype", DTYPES)
def test_identity_pose_has_zero_error(dtype):
    pts = np.random.default_rng(0).normal(0, 0.05, (200, 3)).astype(dtype)
    R, t = _random_poses(1, 3)
    R, t = R.astype(dtype), t.astype(dtype)
    syms = _random_symmetries(2, 3)
    e = B.mssd(R, t, R, t, pts, syms)
    p = B.mspd(R, t, R, t, pts, syms, K_LM)
    assert e.dtype == dtype and p.dtype == dtype and e.shape == p.shape == (3,)
    np.testing.assert_array_equal(p, 0.0)
    assert np.all(e <= 1e-15)  # the identity symmetry: exactly the same points up to rounding
    assert isinstance(B.mssd(R[0], t[0], R[0], t[0], pts, syms), float)


@pytest.mark.parametrize("dtype", DTYPES)
def test_rotation_about_the_symmetry_axis_has_zero_mssd(dtype):
    pts, syms = _prism()
    Rg, tg = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix(), np.array([0.1, -0.05, 0.9])
    Re = Rg @ _rz(2 * np.pi * 3 / 8)  # three steps of the 8-fold symmetry
    args = [a.astype(dtype) for a in (Re, tg, Rg, tg, pts)]
    assert B.mssd(*args, syms) < 1e-7
    assert B.mspd(*args, syms, K_LM) < 1e-4
    # without the symmetries: every vertex moves by the chord 2 r sin(135°/2) (hand-worked)
    chord = 2 * 0.04 * math.sin(math.radians(135) / 2)
    assert B.mssd(*args, np.eye(4)[None]) == pytest.approx(chord, rel=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
def test_pure_translation_known_mssd_and_mspd(dtype):
    # a planar model (z = 0 in the object frame) facing the camera: every point at depth tz
    g = np.linspace(-0.03, 0.03, 5)
    pts = np.array([[x, y, 0.0] for x in g for y in g])
    tg, dx, dy = np.array([0.05, -0.02, 0.8]), 0.004, -0.003
    te = tg + [dx, dy, 0.0]
    e = B.mssd(np.eye(3, dtype=dtype), te.astype(dtype), np.eye(3, dtype=dtype), tg.astype(dtype),
               pts.astype(dtype), np.eye(4)[None])
    assert e == pytest.approx(math.hypot(dx, dy), rel=1e-5)
    p = B.mspd(np.eye(3, dtype=dtype), te.astype(dtype), np.eye(3, dtype=dtype), tg.astype(dtype),
               pts.astype(dtype), np.eye(4)[None], K_LM)
    # u moves by fx dx / tz, v by fy dy / tz at every point
    assert p == pytest.approx(math.hypot(572.4114 * dx / 0.8, 573.57043 * dy / 0.8), rel=1e-5)


@pytest.mark.parametrize("dtype", DTYPES)
def test_mssd_mspd_match_slow_loops(dtype):
    n_pts = 30 if NO_JIT else 120
    pts = np.random.default_rng(3).normal(0, 0.04, (n_pts, 3))
    Re, te = _random_poses(4, 4)
    Rg, tg = _random_poses(5, 4)
    Rg[1], tg[1] = Re[1], te[1] + [0.002, 0.0, 0.01]  # a near miss next to gross errors
    syms = _random_symmetries(6, 5)
    K = np.stack([K_LM, K_LM * [[1.2], [0.9], [1.0]], K_LM, K_LM])
    cast = [a.astype(dtype) for a in (Re, te, Rg, tg, pts)]
    got_s = B.mssd(*cast, syms)
    got_p = B.mspd(*cast, syms, K)
    c64 = [a.astype(np.float64) for a in cast]  # the oracle sees the very inputs
    want_s = [_slow_mssd(c64[0][k], c64[1][k], c64[2][k], c64[3][k], c64[4], syms) for k in range(4)]
    want_p = [_slow_mspd(c64[0][k], c64[1][k], c64[2][k], c64[3][k], c64[4], syms, K[k]) for k in range(4)]
    rtol = 1e-6 if dtype == np.float32 else 1e-10
    np.testing.assert_allclose(got_s, want_s, rtol=rtol, atol=1e-12)
    np.testing.assert_allclose(got_p, want_p, rtol=rtol, atol=1e-9)


@settings(max_examples=10 if NO_JIT else 25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_mssd_is_min_over_symmetries_of_symmetric_gt(seed):
    # uniform rotations on SO(3): the estimate is one symmetric copy of the GT, perturbed
    pts = np.random.default_rng(seed).normal(0, 0.05, (40, 3))
    syms = _random_symmetries(seed % 1000, 3)
    Rg, tg = _random_poses(seed, 1)
    k = seed % syms.shape[0]
    Te = _hom(Rg[0], tg[0]) @ syms[k]
    d = np.array([1e-3, -2e-3, 5e-4])
    e = B.mssd(Te[:3, :3], Te[:3, 3] + d, Rg[0], tg[0], pts, syms)
    assert e <= np.linalg.norm(d) + 1e-12  # the copy k alone gives exactly |d|
    assert e == pytest.approx(_slow_mssd(Te[:3, :3], Te[:3, 3] + d, Rg[0], tg[0], pts, syms), rel=1e-9)


def test_mspd_point_behind_the_camera():
    pts, syms = _prism()
    R, t = np.eye(3), np.array([0.0, 0.0, 0.5])
    assert B.mspd(R, np.array([0.0, 0.0, 0.01]), R, t, pts, syms, K_LM) == math.inf
    with pytest.raises(ValueError, match="expected the ground truth in front of the camera"):
        B.mspd(R, t, R, np.array([0.0, 0.0, 0.01]), pts, syms, K_LM)


@needs_lmo
def test_lmo_eggbox_symmetry_and_gt_poses():
    from geo6d.readers import BopDataset

    ds = BopDataset(LMO, models_dir="models_eval", mask_dir="mask_visib_derived")
    gts = {g.obj_id: g for g in ds.gt(2, 3)}
    K, _ = ds.camera(2, 3)
    for oid, g in gts.items():
        m = ds.model(oid)
        assert B.mssd(g.R, g.t, g.R, g.t, m.points, m.symmetries) < 1e-12
        assert B.mspd(g.R, g.t, g.R, g.t, m.points, m.symmetries, K) == 0.0
    egg = ds.model(10)
    assert egg.symmetries.shape[0] == 2  # identity + the 180° flip of models_info
    g = gts[10]
    S = egg.symmetries[1]
    Re, te = g.R @ S[:3, :3], g.R @ S[:3, 3] + g.t  # the GT seen through its symmetry
    assert B.mssd(Re, te, g.R, g.t, egg.points, egg.symmetries) < 1e-9
    assert B.mssd(Re, te, g.R, g.t, egg.points, egg.symmetries[:1]) > 0.5 * egg.diameter
    assert B.mspd(Re, te, g.R, g.t, egg.points, egg.symmetries, K) < 1e-6
    # a 1 cm shift of the duck (obj 9): the slow loop on the real model agrees
    duck, gd = ds.model(9), gts[9]
    te = gd.t + [0.01, 0.0, 0.0]
    sub = duck.points[::20]
    assert B.mssd(gd.R, te, gd.R, gd.t, sub, duck.symmetries) == pytest.approx(0.01, rel=1e-9)
    assert B.mspd(gd.R, te, gd.R, gd.t, sub, duck.symmetries, K) == pytest.approx(
        _slow_mspd(gd.R, te, gd.R, gd.t, sub, duck.symmetries, K), rel=1e-9)


# --------------------------------------------------------------------------- VSD


def _blob(H, W, cx, cy, r, depth):
    v, u = np.mgrid[0:H, 0:W]
    return np.where((u - cx) ** 2 + (v - cy) ** 2 <= r * r, depth, 0.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_vsd_identical_maps_zero_and_disjoint_one(dtype):
    d = _blob(20, 30, 10, 10, 5, 0.8).astype(dtype)
    test = d.copy()
    e = B.vsd(d, d, test, 0.1, K=K_LM)
    assert e.dtype == dtype and e.shape == (10,)
    np.testing.assert_array_equal(e, 0.0)
    far = _blob(20, 30, 24, 10, 4, 0.8).astype(dtype)  # no pixel shared with d
    np.testing.assert_array_equal(B.vsd(far, d, test, 0.1, K=K_LM), 1.0)
    z = np.zeros_like(d)
    np.testing.assert_array_equal(B.vsd(z, z, test, 0.1), 1.0)  # nothing visible: 1 as in BOP


def test_vsd_hand_worked():
    # 1 × 4 image, no K (maps are distances); diameter 1 so taus are metres
    gt = np.array([[1.0, 1.0, 1.0, 0.0]])
    est = np.array([[1.0, 1.2, 0.0, 1.0]])
    test = np.array([[1.0, 0.0, 0.5, 0.0]])
    # V̄: p0 (1-1 ≤ δ), p1 (no measurement), p2 occluded (1-0.5 > δ) → {0, 1}
    # V̂: p0, p1 (no meas.), p3 (no meas.) → {0, 1, 3}; ∩ = {0, 1}, ∪ = {0, 1, 3}
    # d = |Ḡ − Ê| on ∩ = [0, 0.2]
    e = B.vsd(est, gt, test, 1.0, delta=0.015, taus=[0.1, 0.3])
    np.testing.assert_allclose(e, [(1 + 1) / 3, (0 + 1) / 3])
    ve, vg = B.vsd_visibility(est, gt, test, 0.015)
    assert ve.tolist() == [[True, True, False, True]] and vg.tolist() == [[True, True, False, False]]
    # the estimate hidden behind the test surface where the GT is visible is not blamed
    est2 = np.array([[1.0, 1.0, 0.0, 0.0]])
    test2 = np.array([[0.9, 0.0, 0.0, 0.0]])
    gt2 = np.array([[0.9, 0.0, 0.0, 0.0]])
    ve, vg = B.vsd_visibility(est2, gt2, test2, 0.015)
    assert ve.tolist() == [[True, True, False, False]] and vg.tolist() == [[True, False, False, False]]


@pytest.mark.parametrize("dtype", DTYPES)
def test_vsd_matches_pixel_loop(dtype):
    rng = np.random.default_rng(7)
    H, W = 12, 16
    K = np.array([[30.0, 0.0, 7.5], [0.0, 32.0, 6.0], [0.0, 0.0, 1.0]])
    gt = _blob(H, W, 6, 6, 4, 0.0) + _blob(H, W, 6, 6, 4, 1.0) * rng.uniform(0.95, 1.05, (H, W))
    est = _blob(H, W, 8, 5, 4, 1.0) * rng.uniform(0.9, 1.1, (H, W))
    test = np.where(rng.random((H, W)) < 0.15, 0.0, rng.uniform(0.9, 1.1, (H, W)))  # holes: no measurement
    args = [a.astype(dtype) for a in (est, gt, test)]
    got = B.vsd(*args, 0.3, K=K, delta=0.02)
    want = _slow_vsd(*[a.astype(np.float64) for a in args], 0.3, K, 0.02, B.VSD_TAUS)
    np.testing.assert_allclose(got, want, atol=1e-6 if dtype == np.float32 else 1e-12)
    assert 0 < got[0] < 1 and np.all(np.diff(got) <= 0)  # looser τ, smaller error
    # batched: (B, H, W) maps with a shared test image and per-pose diameters
    got_b = B.vsd(np.stack([args[0], args[1]]), np.stack([args[1], args[1]]), args[2], [0.3, 0.3], K=K,
                  delta=0.02)
    assert got_b.shape == (2, 10)
    np.testing.assert_allclose(got_b[0], got)
    np.testing.assert_array_equal(got_b[1], 0.0)


def test_depth_to_distance_against_back_projection():
    K = np.array([[30.0, 0.5, 7.5], [0.0, 32.0, 6.0], [0.0, 0.0, 1.0]])
    d = np.random.default_rng(1).uniform(0.5, 1.5, (5, 6))
    out = B.depth_to_distance(d, K)
    for v in range(5):
        for u in range(6):
            X = np.linalg.solve(K, [u, v, 1.0]) * d[v, u]
            assert out[v, u] == pytest.approx(np.linalg.norm(X), rel=1e-12)


# --------------------------------------------------------------------------- recalls


def test_bop_recall_hand_worked():
    e = [0.0, 0.01, 0.03, math.inf]
    assert B.bop_recall(e, [0.02, 0.04]) == pytest.approx((2 / 4 + 3 / 4) / 2)
    assert B.bop_recall(e, [0.01]) == 0.25  # strictly below
    # per-target thresholds (two objects of different diameter)
    th = np.stack([B.mssd_thresholds(0.1), B.mssd_thresholds(0.1), B.mssd_thresholds(0.4), B.mssd_thresholds(0.4)])
    want = np.mean([[x < t for t in row] for x, row in zip(e, th)])
    assert B.bop_recall(e, th) == pytest.approx(want)
    # VSD: (N, T_tau) errors, mean over τ × θ
    ev = np.array([[0.0, 0.0], [0.2, 0.1], [1.0, 1.0]])
    # hits per target over (τ, θ) pairs: 4 of 4; 0.2 < 0.3, 0.1 < 0.15, 0.1 < 0.3 → 3; none
    assert B.bop_recall(ev, [0.15, 0.3]) == pytest.approx((4 + 3 + 0) / 12)
    assert B.bop_recall(np.zeros(0), B.VSD_THRESHOLDS) == 0.0
    assert B.average_recall(0.3, 0.6, 0.9) == pytest.approx(0.6)


def test_threshold_sets():
    np.testing.assert_allclose(B.mssd_thresholds(0.2), 0.2 * np.arange(0.05, 0.51, 0.05))
    np.testing.assert_allclose(B.mspd_thresholds(640), np.arange(5, 51, 5))
    np.testing.assert_allclose(B.mspd_thresholds(1280), 2 * np.arange(5, 51, 5))
    np.testing.assert_allclose(B.VSD_TAUS, B.VSD_THRESHOLDS)
    assert B.VSD_DELTA == 0.015 and B.VSD_TAUS.size == 10
    with pytest.raises(ValueError):
        B.VSD_TAUS[0] = 1.0  # read-only constants


# --------------------------------------------------------------------------- validation


def test_error_messages():
    pts, syms = _prism()
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"expected 'symmetries' of shape \(S, 4, 4\)"):
        B.mssd(R, t, R, t, pts, np.eye(4))
    bad = syms.copy()
    bad[1, :3, :3] *= 2
    with pytest.raises(ValueError, match="expected 'symmetries' to be rotation matrices"):
        B.mssd(R, t, R, t, pts, bad)
    bad = syms.copy()
    bad[0, 3, 0] = 1
    with pytest.raises(ValueError, match=r"expected 'symmetries' with last rows \[0, 0, 0, 1\]"):
        B.mssd(R, t, R, t, pts, bad)
    with pytest.raises(ValueError, match=r"expected 'model_points' of shape \(N, 3\)"):
        B.mssd(R, t, R, t, pts[:, :2], syms)
    with pytest.raises(ValueError, match="expected the same batch size B"):
        B.mssd(np.stack([R, R]), t, np.stack([R, R, R]), t, pts, syms)
    with pytest.raises(ValueError, match=r"expected 'R_est' to be a rotation matrix|rotation matrices"):
        B.mssd(2 * R, t, R, t, pts, syms)
    with pytest.raises(ValueError, match=r"expected 'K' of shape \(3, 3\) or \(2, 3, 3\)"):
        B.mspd(np.stack([R, R]), t, R, t, pts, syms, np.stack([K_LM] * 3))
    with pytest.raises(ValueError, match="expected 'K' as"):
        B.mspd(R, t, R, t, pts, syms, np.diag([1.0, 1.0, 2.0]))
    d = np.ones((4, 5))
    with pytest.raises(ValueError, match="expected depth maps of one size"):
        B.vsd(d, d, np.ones((4, 6)), 0.1)
    with pytest.raises(ValueError, match="expected non-negative depths in 'depth_test'"):
        B.vsd(d, d, -d, 0.1)
    with pytest.raises(ValueError, match="expected finite depths in 'depth_gt'"):
        B.vsd(d, d * np.nan, d, 0.1)
    with pytest.raises(TypeError, match="expected a float32 or float64 array for 'depth_est'"):
        B.vsd(d.astype(np.uint16), d, d, 0.1)
    with pytest.raises(ValueError, match="expected finite positive 'diameter'"):
        B.vsd(d, d, d, 0.0)
    with pytest.raises(ValueError, match="expected finite positive 'taus'"):
        B.vsd(d, d, d, 0.1, taus=[0.1, -1.0])
    with pytest.raises(ValueError, match="expected a finite positive 'delta'"):
        B.vsd(d, d, d, 0.1, delta=0)
    with pytest.raises(TypeError, match="expected a bool for 'normalized_by_diameter'"):
        B.vsd(d, d, d, 0.1, normalized_by_diameter=1)
    with pytest.raises(ValueError, match="expected no NaN in 'errors'"):
        B.bop_recall([0.1, np.nan], [0.2])
    with pytest.raises(ValueError, match="expected non-negative 'errors'"):
        B.bop_recall([-0.1], [0.2])
    with pytest.raises(ValueError, match=r"expected 'thresholds' of shape \(T,\) or \(2, T\)"):
        B.bop_recall([0.1, 0.2], np.ones((3, 2)))
    with pytest.raises(ValueError, match="expected finite positive 'thresholds'"):
        B.bop_recall([0.1], [0.0])
    with pytest.raises(TypeError, match="expected an integer for 'image_width'"):
        B.mspd_thresholds(640.5)
    with pytest.raises(ValueError, match=r"expected 'recall_mspd' in \[0, 1\]"):
        B.average_recall(0.1, 0.2, 1.5)


def test_vsd_takes_one_tau_and_mspd_names_a_bad_camera():
    # boundaries of the validation: a single misalignment tolerance is a valid (T,) = (1,) input;
    # a (3, 4) camera matrix is refused by name
    d = np.zeros((8, 8))
    d[2:6, 2:6] = 0.8
    e = B.vsd(d, d, d, 0.1, taus=[0.05])
    assert np.shape(e) == (1,) and float(np.asarray(e)[0]) == 0.0
    with pytest.raises(ValueError, match="expected finite positive 'taus'"):
        B.vsd(d, d, d, 0.1, taus=[0.0])  # a tolerance of exactly 0 is refused
    R, t = np.eye(3), np.array([0.0, 0.0, 0.8])
    pts = np.random.default_rng(0).normal(size=(20, 3)) * 0.02
    with pytest.raises(ValueError, match=r"expected 'K' of shape \(3, 3\) or \(B, 3, 3\)"):
        B.mspd(R, t, R, t, pts, np.eye(4)[None], np.zeros((3, 4)))
