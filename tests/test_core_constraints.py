import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

import geo6d
from geo6d import (camera_features, constraint_residual, feature_names, object_targets,
                   paper_eq3_residual, recover_translation, reference_point, solve_pose,
                   translation_target)
from geo6d.constraints import MIN_RELIABILITY
from conftest import DTYPES, scenes
from oracles import features_naive, residual_naive, solve_pose_naive, targets_naive, uncertainty_sums_naive


def rot_err_deg(R_est, R):
    # rotation vector of R̂ᵀR: stable for tiny angles, unlike arccos((tr − 1)/2)
    return np.rad2deg(np.linalg.norm(Rotation.from_matrix(R_est.astype(np.float64).T @ R).as_rotvec()))


def terms_scale(x, q, R, t, t0):
    d = x[:, 2:3].astype(np.float64)
    kappa = (d - t0[2]) / (d * t0[2])
    return max(np.abs(x[:, :2] / d).max(), np.abs(q @ R.T).max(), np.abs(kappa * t).max(), 1e-300)


# ------------------------------------------------------------------ the identity and its erratum

@given(scenes(), st.sampled_from(DTYPES), st.sampled_from(geo6d.STRATEGIES[:1] + ("median", "trimmed_mean")))
def test_corrected_identity_holds(scene, dtype, strategy):
    x, R, t, _ = scene
    x = x.astype(dtype)
    t0 = reference_point(x, strategy)
    q = object_targets(x, R, t, t0)
    r = constraint_residual(x, t0, q, R, t)
    assert r.dtype == dtype and np.all(np.isfinite(r))
    if dtype == np.float64:
        assert np.abs(r).max() <= 1e-12
    else:
        assert np.abs(r).max() <= 1e-5 * terms_scale(x, q, R, t, t0)


def _box_crop(seed: int, t, half: float, n: int):
    """A uniform random rotation, points uniform in a cube of half-side ``half`` around ``t`` (m),
    their mean as t0 and the exact ΔABC: ``(R, t, x, t0, q)``."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.asarray(t, dtype=np.float64)
    x = rng.uniform(-half, half, (n, 3)) @ R.T + t
    t0 = reference_point(x)
    return R, t, x, t0, object_targets(x, R, t, t0)


def test_printed_eq3_does_not_hold_but_corrected_does():
    # the erratum: the paper's printed t0/(d d0) term must be Δd·t0/(d d0)
    R, t, x, t0, q = _box_crop(7, [0.12, -0.08, 0.9], 0.06, 400)
    printed = np.abs(paper_eq3_residual(x, t0, q, R, t)).max()
    corrected = np.abs(constraint_residual(x, t0, q, R, t)).max()
    assert printed > 1e-3 and printed > 0.5   # order one, as docs/design.md §3 says (≈1.6 there)
    assert corrected <= 1e-12
    # and the printed residual is exactly the missing-factor term (1 − Δd)·t0/(d d0)
    d = x[:, 2:3]
    np.testing.assert_allclose(paper_eq3_residual(x, t0, q, R, t) - constraint_residual(x, t0, q, R, t),
                               (1 - (d - t0[2])) * t0 / (d * t0[2]), rtol=1e-12)


def test_identity_on_hand_worked_point():
    # R = I, t = (0, 0, 2); point a = (0.1, 0, 0.5) → x = (0.1, 0, 2.5); t0 = (0, 0, 2).
    x = np.array([[0.1, 0.0, 2.5], [0.0, 0.0, 2.0], [0.0, 0.1, 1.5]])
    t0 = np.array([0.0, 0.0, 2.0])
    R, t = np.eye(3), np.array([0.0, 0.0, 2.0])
    f = camera_features(x, t0, exact=True)
    # Δx = 0.1/2.5 − 0 = 0.04, Δd = 0.5, d·d0 = 5, t0/(d d0) = (0, 0, 0.4), κ = 0.5/5 = 0.1
    np.testing.assert_allclose(f[0], [0.04, 0.0, 0.5, 5.0, 0.0, 0.0, 0.4, 0.1])
    q = object_targets(x, R, t, t0)
    # a = (0.1, 0, 0.5), a0 = (0, 0, 0) → ΔABC = a/2.5 = (0.04, 0, 0.2)
    np.testing.assert_allclose(q[0], [0.04, 0.0, 0.2])
    # right side: R q − κ t = (0.04, 0, 0.2 − 0.1·2) = (0.04, 0, 0) = [Δx, Δy, 0]
    np.testing.assert_allclose(constraint_residual(x, t0, q, R, t), 0.0, atol=1e-15)


# ------------------------------------------------------------------ kernels against numpy oracles

@given(scenes(n_points=50), st.sampled_from(DTYPES), st.booleans())
def test_kernels_match_naive_oracles(scene, dtype, exact):
    x, R, t, _ = scene
    x = x.astype(dtype)
    t0 = reference_point(x)
    tol = dict(rtol=2e-5, atol=1e-6) if dtype == np.float32 else dict(rtol=1e-12, atol=1e-14)
    f = camera_features(x, t0, exact=exact)
    assert f.shape == (50, len(feature_names("geo6d", exact))) and f.dtype == dtype
    np.testing.assert_allclose(f, features_naive(x, t0.astype(np.float64), exact), **tol)
    q = object_targets(x, R, t, t0)
    np.testing.assert_allclose(q, targets_naive(x, R, t, t0.astype(np.float64)),
                               rtol=tol["rtol"], atol=tol["atol"] * max(1.0, np.abs(q).max()))
    qn = np.random.default_rng(0).normal(size=q.shape).astype(dtype)
    np.testing.assert_allclose(constraint_residual(x, t0, qn, R, t),
                               residual_naive(x, t0.astype(np.float64), qn, R, t),
                               rtol=tol["rtol"], atol=tol["atol"] * 100)


def test_ablation_kinds():
    rng = np.random.default_rng(2)
    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.0, 0.1, 1.0])
    a = rng.uniform(-0.05, 0.05, (20, 3))
    x = a @ R.T + t
    t0 = reference_point(x)
    np.testing.assert_allclose(camera_features(x, t0, "absolute"), x)
    np.testing.assert_allclose(camera_features(x, t0, "offset"), x - t0)
    np.testing.assert_allclose(object_targets(x, R, t, t0, "absolute"), a, atol=1e-15)
    np.testing.assert_allclose(object_targets(x, R, t, t0, "offset"), a - R.T @ (t0 - t), atol=1e-15)
    assert feature_names("offset") == ("x-x0", "y-y0", "d-d0")
    assert feature_names("geo6d", exact=True)[-1] == "kappa"
    with pytest.raises(ValueError, match="exact=True adds the κ channel of kind 'geo6d' only"):
        camera_features(x, t0, "offset", exact=True)


@given(st.lists(st.floats(-10, 10), min_size=3, max_size=3), st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_translation_roundtrip(t, t0):
    t, t0 = np.array(t), np.array(t0)
    np.testing.assert_array_equal(recover_translation(translation_target(t, t0), t0), (t - t0) + t0)
    np.testing.assert_allclose(recover_translation(translation_target(t, t0), t0), t, atol=1e-14)


# ------------------------------------------------------------------ closed-form pose

@given(scenes(n_points=64), st.sampled_from(DTYPES))
def test_solve_pose_recovers_ground_truth(scene, dtype):
    x, R, t, _ = scene
    x = x.astype(dtype)
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0)
    sol = solve_pose(x, t0, q)
    assert sol.observable and sol.R.dtype == dtype and sol.t.dtype == dtype
    assert abs(np.linalg.det(sol.R.astype(np.float64)) - 1) < 1e-5
    if dtype == np.float64:
        assert rot_err_deg(sol.R, R) < 1e-5
        assert np.linalg.norm(sol.t - t) <= 1e-8 * np.linalg.norm(t)
        assert sol.rms < 1e-12
    else:
        # float32 inputs carry ~1e-7 relative rounding; small far objects amplify it
        assert rot_err_deg(sol.R, R) < 0.5
        assert np.linalg.norm(sol.t - t) <= 1e-2 * np.linalg.norm(t)


def test_solve_pose_error_grows_smoothly_with_noise():
    rng = np.random.default_rng(11)
    R = Rotation.random(random_state=11).as_matrix()
    t = np.array([0.05, -0.1, 1.2])
    x = rng.uniform(-0.08, 0.08, (500, 3)) @ R.T + t
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0)
    direction = rng.normal(size=q.shape) * np.abs(q).mean()
    sigmas = [1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3]
    errs = []
    for s in sigmas:
        sol = solve_pose(x, t0, q + s * direction)
        errs.append((rot_err_deg(sol.R, R), np.linalg.norm(sol.t - t)))
    errs = np.array(errs)
    assert np.all(np.diff(errs[:, 0]) > 0) and np.all(np.diff(errs[:, 1]) > 0)
    # first-order regime: error / noise stays constant within a factor 3
    ratio = errs / np.array(sigmas)[:, None]
    assert np.all(ratio.max(0) / ratio.min(0) < 3)


def test_solve_pose_is_the_least_squares_minimum():
    # independent check: a generic optimiser started nearby finds no lower objective
    rng = np.random.default_rng(5)
    R = Rotation.random(random_state=5).as_matrix()
    t = np.array([-0.1, 0.05, 0.7])
    x = rng.uniform(-0.05, 0.05, (80, 3)) @ R.T + t
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0) + rng.normal(0, 1e-3, (80, 3))
    w = rng.uniform(0.2, 2.0, 80)
    kappa = (x[:, 2] - t0[2]) / (x[:, 2] * t0[2])
    u = np.c_[x[:, 0] / x[:, 2] - t0[0] / t0[2], x[:, 1] / x[:, 2] - t0[1] / t0[2], np.zeros(80)]

    def objective(p):
        Rp = Rotation.from_rotvec(p[:3]).as_matrix()
        r = q @ Rp.T - kappa[:, None] * p[3:] - u
        return np.sum(w * np.sum(r * r, 1))

    sol = solve_pose(x, t0, q, w)
    p0 = np.r_[Rotation.from_matrix(sol.R).as_rotvec(), sol.t]
    best = minimize(objective, p0 + rng.normal(0, 1e-2, 6), method="BFGS", options=dict(gtol=1e-14))
    assert objective(p0) <= best.fun * (1 + 1e-9)
    np.testing.assert_allclose(sol.rms, np.sqrt(objective(p0) / w.sum()), rtol=1e-9)
    Rn, tn = solve_pose_naive(x, t0, q, w)
    np.testing.assert_allclose(sol.R, Rn, atol=1e-12)
    np.testing.assert_allclose(sol.t, tn, atol=1e-10)


def test_solve_pose_reliability_margin_band(monkeypatch):
    # S' = S − Σ var κ must keep more than MIN_RELIABILITY = 5 % of S (not merely stay > 0).  The
    # variance claimed here is not in the (exact) data, so the corrected pose is off and its
    # uncertainty says so: the uncertainty rule is switched off to isolate the reliability rule.
    import geo6d.constraints as C

    monkeypatch.setattr(C, "TRANSLATION_RTOL", np.inf)
    monkeypatch.setattr(C, "ROTATION_TOL", np.inf)
    R, t, x, t0, q = _box_crop(8, [0.01, -0.02, 0.9], 0.05, 200)
    kappa = (x[:, 2] - t0[2]) / (x[:, 2] * t0[2])
    S = np.sum(kappa**2)
    assert MIN_RELIABILITY == 0.05
    for kept, observable in ((0.02, False), (0.04, False), (0.06, True), (0.5, True)):
        kv = np.full(200, (1 - kept) * S / 200)  # S' = kept · S
        sol = solve_pose(x, t0, q, kappa_variance=kv)
        assert sol.observable is observable and (sol.t is None) is (not observable), kept
        if observable:  # and then the corrected closed form, as the oracle has it
            np.testing.assert_allclose(sol.t, solve_pose_naive(x, t0, q, kappa_variance=kv)[1], atol=1e-9)


def test_solve_pose_reports_unobservable_translation():
    # a fronto-parallel plane at constant depth: κ = 0 for every point, t undetermined
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-0.05, 0.05, (100, 2)), np.full(100, 0.8)]
    R, t = Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([0.0, 0.0, 0.8])
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0) + rng.normal(0, 1e-3, (100, 3))
    sol = solve_pose(x, t0, q)
    assert not sol.observable and sol.t is None
    assert sol.depth_spread < 1e-12
    # rms with the κ terms dropped: ‖R q − u‖, u = [x/d − x0/d0, y/d − y0/d0, 0]
    u = np.c_[x[:, :2] / x[:, 2:] - t0[:2] / t0[2], np.zeros(100)]
    r = q @ sol.R.T - u
    np.testing.assert_allclose(sol.rms, np.sqrt(np.mean(np.sum(r * r, 1))), rtol=1e-12)
    assert 1e-4 < sol.rms < 1e-2


def test_solve_pose_degenerate_and_bad_weights():
    x = np.c_[np.linspace(-0.1, 0.1, 10), np.zeros(10), np.linspace(0.9, 1.1, 10)]  # collinear
    t0 = reference_point(x)
    q = object_targets(x, np.eye(3), np.array([0, 0, 1.0]), t0)
    with pytest.raises(ValueError, match="degenerate configuration: rank"):
        solve_pose(x, t0, q)
    good = np.random.default_rng(1).uniform(-0.1, 0.1, (10, 3)) + [0, 0, 1.0]
    t0 = reference_point(good)
    q = object_targets(good, np.eye(3), np.array([0, 0, 1.0]), t0)
    with pytest.raises(ValueError, match="at least 3 points with positive weight, got 2"):
        solve_pose(good, t0, q, np.r_[1.0, 1.0, np.zeros(8)])
    with pytest.raises(ValueError, match="non-negative 'weights'"):
        solve_pose(good, t0, q, -np.ones(10))
    with pytest.raises(ValueError, match=r"'weights' of shape \(10,\)"):
        solve_pose(good, t0, q, np.ones(9))
    tiny = good.copy()
    tiny[3, 2] = 1e-300  # κ ~ 1e300: S overflows (LAPACK would fail to converge)
    with pytest.raises(ValueError, match=r"moments fit in float64 .* got min depth 1e-300"):
        solve_pose(tiny, reference_point(good), q)


def test_solve_pose_kappa_variance_option():
    rng = np.random.default_rng(4)
    R = Rotation.random(random_state=4).as_matrix()
    t = np.array([0.02, 0.01, 0.8])
    x = rng.uniform(-0.06, 0.06, (300, 3)) @ R.T + t
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0)
    plain = solve_pose(x, t0, q)
    zero = solve_pose(x, t0, q, kappa_variance=np.zeros(300))
    np.testing.assert_array_equal(zero.R, plain.R)
    np.testing.assert_array_equal(zero.t, plain.t)
    # depth noise that explains all the depth variation: t is reported unobservable, not made up
    kappa = (x[:, 2] - t0[2]) / (x[:, 2] * t0[2])
    swamped = solve_pose(x, t0, q, kappa_variance=np.full(300, 2 * np.mean(kappa**2)))
    assert not swamped.observable and swamped.t is None
    # bias correction: κ from noisy depth, q from the clean surface → plain t shrinks, corrected does not
    sigma = 0.002
    errs_plain, errs_corr = [], []
    for k in range(200):
        noisy = x.copy()
        noisy[:, 2] += np.random.default_rng(100 + k).normal(0, sigma, 300)
        noisy[:, :2] *= (noisy[:, 2] / x[:, 2])[:, None]  # noise along the viewing ray
        t0n = reference_point(noisy)
        a = (x - t) @ R
        qn = a / noisy[:, 2:3] - R.T @ (t0n - t) / t0n[2]
        # the estimators' statistics, before the confidence gate (a few draws are not vouched for)
        errs_plain.append(solve_pose(noisy, t0n, qn, gate=False).t - t)
        errs_corr.append(solve_pose(noisy, t0n, qn, kappa_variance=sigma**2 / noisy[:, 2] ** 4, gate=False).t - t)
    bias_plain = np.linalg.norm(np.mean(errs_plain, 0))
    bias_corr = np.linalg.norm(np.mean(errs_corr, 0))
    assert bias_corr < 0.3 * bias_plain
    # the correction enters M (so R) and t alike: the naive oracle with the same S'
    rng2 = np.random.default_rng(7)
    x_aniso = rng2.uniform(-1, 1, (300, 3)) * [0.08, 0.02, 0.01] @ R.T + t  # an elongated crop
    t0a = reference_point(x_aniso)
    qa = object_targets(x_aniso, R, t, t0a) + rng2.normal(0, 2e-3, (300, 3))
    kappa_a = (x_aniso[:, 2] - t0a[2]) / (x_aniso[:, 2] * t0a[2])
    kv = np.full(300, 0.4 * np.mean(kappa_a**2))  # S' = 0.6 S
    got = solve_pose(x_aniso, t0a, qa, kappa_variance=kv, gate=False)  # the closed form, before the gate
    Rn, tn = solve_pose_naive(x_aniso, t0a, qa, kappa_variance=kv)
    np.testing.assert_allclose(got.R, Rn, atol=1e-12)
    np.testing.assert_allclose(got.t, tn, atol=1e-10)
    Rp, _ = solve_pose_naive(x_aniso, t0a, qa)  # the correction does move R here
    assert np.max(np.abs(Rp - Rn)) > 1e-4
    with pytest.raises(ValueError, match=r"'kappa_variance' of shape \(300,\)"):
        solve_pose(x, t0, q, kappa_variance=np.zeros(3))
    with pytest.raises(ValueError, match="non-negative 'kappa_variance'"):
        solve_pose(x, t0, q, kappa_variance=-np.ones(300))


@pytest.mark.parametrize("tilt_deg", [2.0, 30.0, 60.0])
@pytest.mark.parametrize("precision", [np.float64, np.float32])
def test_solve_pose_refuses_a_planar_surface(tilt_deg, precision):
    # On a plane n·a = c the solver's regressor κ is a linear function of q: n·q_i = c/d_i − c/d0 = −c κ_i
    # (hand-derived), so R q − κ t = (R + t nᵀ/c) q and only that matrix is identifiable: R and t are
    # confounded at every tilt.  Float32-rounded points (a ray caster's) lift M's second singular value
    # to ~1e-9 of the first; the old 1e-12 rank test then returned a pose half a metre off.
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(-0.04, 0.04, (1500, 2)), np.full(1500, 0.01)]  # the face n·a = c: n = e_z, c = 0.01 m
    R = Rotation.from_euler("xz", [tilt_deg, 25.0], degrees=True).as_matrix()
    t = np.array([0.01, -0.02, 0.6])
    x = (a @ R.T + t).astype(precision).astype(np.float64)
    t0 = reference_point(x)
    q = object_targets(x, R, t, t0)
    kappa = (x[:, 2] - t0[2]) / (x[:, 2] * t0[2])
    np.testing.assert_allclose(q @ np.array([0.0, 0.0, 1.0]), -0.01 * kappa, atol=1e-6)
    with pytest.raises(geo6d.DegenerateConfiguration,
                       match=r"degenerate configuration: rank\(M\) < 2 \(σ2/σ1 ≤ RANK_RTOL"):
        solve_pose(x, t0, q)
    torch = pytest.importorskip("torch")
    from geo6d.nn import functional as F

    T = lambda v: torch.as_tensor(v)[None]  # noqa: E731
    with pytest.raises(geo6d.DegenerateConfiguration, match=r"degenerate configuration in rows \[0\]"):  # torch alike
        F.solve_pose(T(x), T(t0), T(q))
    # two faces (a box corner) are not planar: the same crop plus a side face solves to rounding
    side = np.c_[rng.uniform(-0.04, 0.04, 1500), np.full(1500, -0.04), rng.uniform(-0.02, 0.01, 1500)]
    x2 = (np.r_[a, side] @ R.T + t).astype(precision).astype(np.float64)
    t02 = reference_point(x2)
    sol = solve_pose(x2, t02, object_targets(x2, R, t, t02))
    assert np.linalg.norm(sol.t - t) < (1e-6 if precision is np.float64 else 1e-3)


def test_z_se_is_the_chi3_quantile_of_four_standard_errors():
    from scipy.stats import chi2, norm

    from geo6d.constraints import Z_SE

    assert Z_SE == pytest.approx(np.sqrt(chi2.isf(2 * norm.sf(4.0), 3)), abs=5e-4)


@pytest.mark.parametrize("seed", [0, 1])
def test_stated_standard_errors_match_a_monte_carlo(seed):
    """rotation_se / translation_se are the worst direction's standard error: against the spread of
    400 noisy re-draws of one curved crop (σ = 0.5 mm; the Monte Carlo std is good to ~4 %), and the
    error norms stay within the stated bounds."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    v = rng.normal(size=(2400, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    a = v * (0.05 * (1 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1])))[:, None]
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.03, -0.02, 0.9])
    x = a @ R.T + t
    keep = np.einsum("ij,ij->i", v @ R.T, x) < 0
    a, x = a[keep][:400], x[keep][:400]
    sig = 0.5e-3
    th, tr, se_r, se_t, out = [], [], [], [], 0
    for _ in range(400):
        d = x[:, 2] + rng.normal(0.0, sig, len(x))
        pts = x / x[:, 2:3] * d[:, None]
        t0 = pts.mean(axis=0)
        q = a / d[:, None] - ((t0 - t) @ R) / t0[2]  # a perfect network's ΔABC over the noisy depth
        s = geo6d.solve_pose(pts, t0, q, gate=False)
        th.append(Rotation.from_matrix(s.R @ R.T).as_rotvec())
        tr.append(s.t - t)
        se_r.append(s.rotation_se)
        se_t.append(s.translation_se)
        out += (np.linalg.norm(th[-1]) > s.rotation_bound) or (np.linalg.norm(tr[-1]) > s.translation_bound)
    worst = [np.sqrt(np.linalg.eigvalsh(np.cov(np.array(e).T))[-1]) for e in (th, tr)]
    assert worst[0] == pytest.approx(np.median(se_r), rel=0.15)
    assert worst[1] == pytest.approx(np.median(se_t), rel=0.15)
    assert out == 0


@settings(deadline=None)  # examples: the profile of conftest.py (GEO6D_HYPOTHESIS_EXAMPLES)
@given(tilt=st.floats(2.0, 60.0), dist=st.floats(0.4, 1.5), half=st.floats(0.03, 0.12),
       sagitta=st.sampled_from([0.0, 0.05e-3, 0.5e-3, 3e-3]), sigma=st.sampled_from([0.0, 0.5e-3, 1e-3, 2e-3]),
       f32=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_no_confident_wrong_pose_on_planes_and_near_planes(tilt, dist, half, sagitta, sigma, f32, seed):
    """A perfect network's ΔABC over the noisy depth of a plane or a shallow cap: solve_pose either
    withholds t (observable False), refuses the crop as degenerate, or is within the bounds it states."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-half, half, (400, 2))
    a = np.c_[xy, sagitta * (xy**2).sum(1) / half**2]
    ax = rng.normal(size=3)
    ax[2] = 0.0
    R = (Rotation.from_rotvec(np.radians(tilt) * ax / np.linalg.norm(ax))
         * Rotation.from_euler("z", rng.uniform(0, 2 * np.pi))).as_matrix()
    t = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), dist])
    x = a @ R.T + t
    d = x[:, 2] + rng.normal(0.0, sigma, len(x))
    pts = x / x[:, 2:3] * d[:, None]
    t0 = pts.mean(axis=0)
    q = a / d[:, None] - ((t0 - t) @ R) / t0[2]
    dtype = np.float32 if f32 else np.float64
    try:
        sol = solve_pose(pts.astype(dtype), t0.astype(dtype), q.astype(dtype))
    except geo6d.DegenerateConfiguration:
        return
    if not sol.observable:
        assert sol.t is None
        return
    err_r = np.linalg.norm(Rotation.from_matrix(np.asarray(sol.R, np.float64) @ R.T).as_rotvec())
    err_t = np.linalg.norm(np.asarray(sol.t, np.float64) - t)
    assert err_r <= sol.rotation_bound and err_t <= sol.translation_bound, (err_r, sol.rotation_bound, err_t,
                                                                            sol.translation_bound)
    if sagitta == 0.0 and sigma > 0:
        pytest.fail("a noisy plane was answered")  # R and t are confounded there: never an answer


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_uncertainty_sums_match_the_explicit_jacobians(seed):
    # Each sum has n terms; two float64 summations of them differ by at most 2·n·eps·Σ|term|.  Σ|term|
    # is bounded by AM-GM, |a·b| ≤ (a² + b²)/2: by the largest diagonal entry for Σ w p pᵀ and Σ w² g gᵀ,
    # by (S + Σ w‖p‖²)/2 for Σ w κ p; the other three sums have non-negative terms.
    from geo6d.constraints import _uncertainty_sums

    rng = np.random.default_rng(seed)
    n = 257
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.4, 2.0)])
    x = t + rng.uniform(-0.1, 0.1, (n, 3))
    t0 = x.mean(0)
    q = object_targets(x, R, t, t0) + rng.normal(0, 1e-3, (n, 3))  # residuals r ≠ 0
    w = rng.uniform(0, 2, n)
    w[::5] = 0.0  # skipped points
    got = _uncertainty_sums(x, t0, q, w, R, t)
    want = uncertainty_sums_naive(x, t0, q, w, R, t)
    P, pk, S, B, wrr, wpp = want
    scales = (P.diagonal().max(), (S + wpp) / 2, S, B.diagonal().max(), wrr, wpp)
    for g, w_, m in zip(got, want, scales):
        g, w_ = np.asarray(g), np.asarray(w_)
        assert g.shape == w_.shape
        assert np.all(np.abs(g - w_) <= 2 * n * np.finfo(np.float64).eps * m)
    B = got[3]
    assert np.array_equal(B, B.T) and np.array_equal(got[0], got[0].T)  # symmetric by construction


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_det3_against_numpy(seed):
    """The solver's 3×3 determinant (Python floats, for the sign of V Uᵀ) equals LU's to rounding on
    random, orthogonal (±1) and singular matrices."""
    from geo6d.constraints import _det3

    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    for A in (rng.normal(size=(3, 3)), Q, -Q, np.outer(rng.normal(size=3), rng.normal(size=3))):
        scale = float(np.prod(np.linalg.norm(A, axis=1)))  # Hadamard's bound on |det|
        assert abs(_det3(A) - np.linalg.det(A)) <= 16 * np.finfo(float).eps * scale
    assert np.sign(_det3(Q)) == np.sign(np.linalg.det(Q)) and abs(abs(_det3(Q)) - 1) < 1e-14
