"""geo6d.robust: IRLS with gross outliers, the errors-in-variables correction, validation, dtypes."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from scipy.spatial.transform import Rotation

import geo6d
from conftest import scenes
from geo6d.constraints import PoseSolution
from geo6d.robust import (LOSSES, MIN_RELIABILITY, TUNING, RobustPoseSolution, kappa_variance, loss_weights,
                          solve_pose_debiased, solve_pose_robust)


def bumpy_crop(seed, n=1500, depth=0.65):
    """Visible half of a bumpy sphere (radius ~4 cm) at ``depth``: (a, R, t, clean points)."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.normal(0, 0.03), rng.normal(0, 0.03), depth])
    v = rng.normal(size=(4 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    rad = 0.04 * (1 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]))
    a = v * rad[:, None]
    x = a @ R.T + t
    facing = np.einsum("ij,ij->i", v @ R.T, x) < 0  # outward direction points to the camera
    a, x = a[facing][:n], x[facing][:n]
    return a, R, t, x


def along_ray(x, d_new):
    return x * (d_new / x[:, 2])[:, None]


def errors(sol, R, t):
    """(rotation error in degrees, translation error in metres); a pose the solver would not
    vouch for (``t`` None: its uncertainty too large) has an infinite translation error."""
    ang = np.degrees(np.linalg.norm(Rotation.from_matrix(sol.R.astype(np.float64).T @ R).as_rotvec()))
    return ang, float("inf") if sol.t is None else float(np.linalg.norm(sol.t.astype(np.float64) - t))


def outlier_problem(seed, frac, sigma=0.0):
    """Depth noise σ on every point, then ``frac`` of them moved along their ray by ×U(0.7, 1.3)
    (background / occluder pixels); ΔABC from the surface coordinates and the consistent a_0."""
    a, R, t, x = bumpy_crop(seed)
    rng = np.random.default_rng(seed + 100)
    obs = along_ray(x, x[:, 2] + rng.normal(0, sigma, len(x))) if sigma else x.copy()
    bad = rng.choice(len(x), int(frac * len(x)), replace=False)
    obs[bad] = along_ray(obs[bad], obs[bad, 2] * rng.uniform(0.7, 1.3, len(bad)))
    t0 = geo6d.reference_point(obs)
    dabc = a / obs[:, 2:3] - ((t0 - t) @ R) / t0[2]
    return obs, t0, dabc, R, t, bad


# ------------------------------------------------------------------ losses and the noise model

@pytest.mark.parametrize("loss", LOSSES)
def test_weights_are_rho_prime_over_z(loss):
    # textbook ρ, differentiated numerically: w(z) = ρ'(z)/z
    c = TUNING[loss]
    rho = {
        "huber": lambda z: np.where(np.abs(z) <= c, z**2 / 2, c * np.abs(z) - c**2 / 2),
        "cauchy": lambda z: c**2 / 2 * np.log1p((z / c) ** 2),
        "tukey": lambda z: np.where(np.abs(z) <= c, c**2 / 6 * (1 - (1 - (z / c) ** 2) ** 3), c**2 / 6),
    }[loss]
    z = np.concatenate([np.linspace(-12, -0.05, 200), np.linspace(0.05, 12, 200)])
    z = z[np.abs(np.abs(z) - c) > 1e-3]  # away from the kinks
    h = 1e-6
    np.testing.assert_allclose(loss_weights(z, loss), (rho(z + h) - rho(z - h)) / (2 * h) / z, atol=1e-6)
    assert loss_weights(np.array([0.0]), loss)[0] == 1.0


def test_kappa_variance_matches_monte_carlo():
    rng = np.random.default_rng(0)
    pts = np.array([[0.01, 0.0, 0.5], [0.0, 0.02, 0.8], [0.0, 0.0, 1.2]])
    sigma = np.array([0.001, 0.002, 0.003])
    d = pts[:, 2] + rng.normal(0, sigma, (200_000, 3))
    mc = np.var(1.0 / d, axis=0)  # κ = 1/d0 − 1/d: var κ = var(1/d)
    np.testing.assert_allclose(kappa_variance(pts, sigma), mc, rtol=0.02)
    np.testing.assert_allclose(kappa_variance(pts, 0.002), 0.002**2 / pts[:, 2] ** 4)


# ------------------------------------------------------------------ the corrected closed form

@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_debiased_with_zero_noise_is_solve_pose(dtype):
    # numpy moments + orthonormalize against the library's numba kernel
    obs, t0, dabc, *_ = outlier_problem(3, 0.0, sigma=0.001)
    obs, t0, dabc = obs.astype(dtype), t0.astype(dtype), dabc.astype(dtype)
    w = np.random.default_rng(1).uniform(0.2, 1.0, len(obs))
    ref = geo6d.solve_pose(obs, t0, dabc, w)
    sol = solve_pose_debiased(obs, t0, dabc, w, depth_sigma=0.0)
    assert sol.R.dtype == dtype and sol.t.dtype == dtype
    tol = 1e-10 if dtype == np.float64 else 2e-5
    np.testing.assert_allclose(sol.R, ref.R, atol=tol)
    np.testing.assert_allclose(sol.t, ref.t, atol=tol * 10, rtol=tol)
    assert sol.rms == pytest.approx(ref.rms, rel=1e-4)


def monte_carlo_bias(seed, sigma, runs, q_clean):
    a, R, t, x = bumpy_crop(seed)
    rng = np.random.default_rng(seed + 7)
    t0c = geo6d.reference_point(x)
    # "t only": t rescaled by S/S' with the least-squares R (what the public PoseSolution allows
    # without M'); on this near-isotropic surface it is as good as the full correction, on the
    # rendered prisms it is not (the rotation is biased too) -- reported, not asserted.
    out = {"plain": [], "t only": [], "corrected": []}
    for _ in range(runs):
        obs = along_ray(x, x[:, 2] + rng.normal(0, sigma, len(x)))
        t0 = geo6d.reference_point(obs)
        # q from the noise-free surface coordinates: divided by the true depth (the derivation's
        # assumption) or by the observed one (as object_targets defines ΔABC)
        dabc = geo6d.object_targets(x, R, t, t0c) if q_clean else a / obs[:, 2:3] - ((t0 - t) @ R) / t0[2]
        # the raw estimators (gate=False): this is a study of their bias, not of the answers they vouch for
        plain = geo6d.solve_pose(obs, t0, dabc, gate=False)
        cor = solve_pose_debiased(obs, t0, dabc, depth_sigma=sigma, gate=False)
        S = (plain.depth_spread / t0[2]) ** 2 * len(obs)  # depth_spread = sqrt(S/W)·d0
        S_c = S - kappa_variance(obs, sigma).sum()
        out["plain"].append(plain.t - t)
        out["t only"].append(plain.t * S / S_c - t)  # correcting t with the least-squares rotation
        out["corrected"].append(cor.t - t)
    return {k: float(np.linalg.norm(np.mean(v, axis=0))) for k, v in out.items()}


@pytest.mark.parametrize("q_clean", [True, False])
def test_noise_correction_shrinks_the_bias(q_clean):
    sigma, runs = 0.002, 60
    worst_factor = np.inf
    for seed in (0, 1):
        b = monte_carlo_bias(seed, sigma, runs, q_clean)
        # the plain solver's attenuation is real and of the predicted order σ²|t|/var(d)
        assert b["plain"] > 5e-3, b
        worst_factor = min(worst_factor, b["plain"] / b["corrected"])
        print(f"seed {seed}, q_clean={q_clean}: |mean Δt| plain {b['plain'] * 1e3:.2f} mm, t-only correction "
              f"{b['t only'] * 1e3:.2f} mm, full correction {b['corrected'] * 1e3:.2f} mm")
    # measured: 14× and 140× (q_clean), 9× and 23× (q over the noisy depth); spread of the
    # Monte-Carlo mean ≈ 0.4 mm at 60 runs
    assert worst_factor > (5.0 if q_clean else 4.0), worst_factor


def test_kappa_variance_of_one_point_by_hand():
    # σ²/d⁴ for a single point (a crop of one pixel is a valid input to the noise model)
    np.testing.assert_allclose(kappa_variance(np.array([[0.1, 0.0, 0.5]]), 0.002), [0.002**2 / 0.5**4], rtol=1e-15)


def test_noise_larger_than_depth_spread_gives_no_translation():
    # a fronto-parallel-ish patch: depth spread ~1 mm, noise 5 mm → S' < MIN_RELIABILITY·S
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(-0.05, 0.05, 300), rng.uniform(-0.05, 0.05, 300),
                         0.7 + rng.uniform(-0.001, 0.001, 300)])
    R, t = np.eye(3), np.array([0.0, 0.0, 0.72])
    t0 = geo6d.reference_point(x)
    dabc = geo6d.object_targets(x, R, t, t0)
    assert geo6d.solve_pose(x, t0, dabc).observable
    sol = solve_pose_debiased(x, t0, dabc, depth_sigma=0.005)
    assert sol.t is None and not sol.observable
    assert MIN_RELIABILITY > 0
    rob = solve_pose_robust(x, t0, dabc, depth_sigma=0.005, n_starts=5)
    assert rob.t is None and not rob.observable


# ------------------------------------------------------------------ IRLS with gross outliers

@pytest.mark.parametrize("frac", [0.2, 0.3])
def test_irls_recovers_the_pose_where_least_squares_fails(frac):
    for seed in (0, 1, 2):
        obs, t0, dabc, R, t, bad = outlier_problem(seed, frac)
        plain = errors(geo6d.solve_pose(obs, t0, dabc), R, t)
        rob = solve_pose_robust(obs, t0, dabc)
        assert isinstance(rob, RobustPoseSolution) and isinstance(rob, PoseSolution)
        got = errors(rob, R, t)
        # measured: plain 1-5° / 0.6 m off (t collapses towards 0); robust exact to rounding
        assert plain[1] > 0.05, plain
        assert got[0] < 1e-6 and got[1] < 1e-8, got
        assert rob.converged and rob.iterations >= 1
        good = np.setdiff1d(np.arange(len(obs)), bad)
        assert rob.inliers[good].all() and not rob.inliers[bad].any()
        assert rob.inlier_fraction == pytest.approx(1 - frac, abs=2 / len(obs))
        assert np.all(rob.weights[bad] == 0)


def test_irls_with_noise_and_outliers_and_the_correction():
    sigma = 0.001
    e_plain, e_rob, e_cor = [], [], []
    for seed in range(4):
        obs, t0, dabc, R, t, _ = outlier_problem(seed, 0.25, sigma)
        e_plain.append(errors(geo6d.solve_pose(obs, t0, dabc), R, t))
        e_rob.append(errors(solve_pose_robust(obs, t0, dabc), R, t))
        e_cor.append(errors(solve_pose_robust(obs, t0, dabc, depth_sigma=sigma), R, t))
    worst = lambda e: max(x[1] for x in e)  # noqa: E731
    assert worst(e_plain) > 0.05
    assert worst(e_rob) < 0.02 and max(x[0] for x in e_rob) < 1.0
    assert worst(e_cor) < worst(e_rob)  # the attenuation of t removed as well


def test_huber_is_not_enough_for_leverage_outliers():
    # documented limitation: a bounded ψ does not bound the influence of the regressor κ
    # (exact data hide it: the MAD scale → 0 makes every loss reject); measured at σ = 1 mm:
    # Huber ≈ 0.6 m, Cauchy 0.04-0.6 m, Tukey 5-7 mm (the attenuation of t, see the next test)
    obs, t0, dabc, R, t, _ = outlier_problem(0, 0.25, 0.001)
    assert errors(solve_pose_robust(obs, t0, dabc, loss="huber"), R, t)[1] > 0.1
    assert errors(solve_pose_robust(obs, t0, dabc, loss="cauchy"), R, t)[1] > 0.02
    assert errors(solve_pose_robust(obs, t0, dabc, loss="tukey"), R, t)[1] < 0.01


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtypes_kept(dtype):
    obs, t0, dabc, R, t, _ = outlier_problem(4, 0.2, 0.0005)
    sol = solve_pose_robust(obs.astype(dtype), t0.astype(dtype), dabc.astype(dtype), depth_sigma=0.0005)
    assert sol.R.dtype == dtype and sol.t.dtype == dtype and sol.weights.dtype == np.float64
    ang, dt = errors(sol, R, t)
    assert ang < 0.5 and dt < 0.01


def test_fixed_scale_and_prior_weights():
    obs, t0, dabc, R, t, bad = outlier_problem(5, 0.2)
    w0 = np.ones(len(obs))
    w0[:10] = 0.0
    sol = solve_pose_robust(obs, t0, dabc, w0, scale=1e-4)
    assert sol.scale == 1e-4 and np.all(sol.weights[:10] == 0) and not sol.inliers[:10].any()
    assert errors(sol, R, t)[1] < 1e-8


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize("kwargs, match", [
    ({"loss": "l1"}, "loss"),
    ({"scale": -1.0}, "scale"),
    ({"scale": 0.0}, "scale"),
    ({"max_iter": 0}, "max_iter"),
    ({"max_iter": 2.5}, "max_iter"),
    ({"tol": 0.0}, "tol"),
    ({"depth_sigma": -0.001}, "depth_sigma"),
    ({"depth_sigma": np.ones(5)}, "depth_sigma"),
    ({"depth_sigma": np.nan}, "depth_sigma"),
    ({"n_starts": -1}, "n_starts"),
    ({"subset_size": 2}, "subset_size"),
])
def test_bad_options_raise(kwargs, match):
    obs, t0, dabc, *_ = outlier_problem(6, 0.0)
    with pytest.raises(ValueError, match=match):
        solve_pose_robust(obs, t0, dabc, **kwargs)


def test_bad_arrays_raise():
    obs, t0, dabc, *_ = outlier_problem(6, 0.0)
    with pytest.raises(ValueError, match="weights"):
        solve_pose_robust(obs, t0, dabc, np.ones(3))
    with pytest.raises(ValueError, match="dabc"):
        solve_pose_robust(obs, t0, dabc[:-1])
    bad = obs.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        solve_pose_robust(bad, t0, dabc)
    with pytest.raises(ValueError, match="depth_sigma"):
        solve_pose_debiased(obs, t0, dabc, depth_sigma=-1)
    with pytest.raises(ValueError, match="loss"):
        loss_weights([1.0], "l2")
    with pytest.raises(ValueError, match="positive weight"):
        # a tiny fixed scale with Tukey rejects everything but the exact points: none here
        solve_pose_robust(obs + 1e-3, t0, dabc, scale=1e-12, n_starts=0)


# ------------------------------------------------------------------ honest diagnostics past the breakdown point

@pytest.mark.parametrize("frac", [0.0, 0.2, 0.4, 0.6, 0.8])
def test_diagnostics_are_true_at_any_outlier_fraction(frac):
    # Below the 50 % breakdown point the pose is right, flagged supported, and the inlier set is the
    # true one; past it the pose may be wrong (measured: t collapses to ~0, 0.6 m off), and then it
    # must say so (supported False): never wrong-and-claims-success.
    n_supported = 0
    for seed in range(4):
        for sigma in (0.0, 0.001, 0.006):
            obs, t0, dabc, R, t, bad = outlier_problem(seed, frac, sigma)
            rob = solve_pose_robust(obs, t0, dabc)
            ang, dt = errors(rob, R, t)
            # the inlier fraction is measured at the final pose with the final scale
            t_rep = np.zeros(3) if rob.t is None else rob.t  # withheld t: κ terms dropped
            r = np.linalg.norm(geo6d.constraint_residual(obs, t0, dabc, rob.R, t_rep), axis=1)
            s = 1.4826 * np.median(r)
            assert rob.scale == pytest.approx(s, rel=1e-4)
            np.testing.assert_array_equal(rob.inliers, r <= 3.0 * s)
            # σ = 6 mm shrinks t by up to 0.2 m (the attenuation) and tilts R by up to 2°; collapsed: 0.6 m
            accurate = ang < 5.0 and dt < 0.25
            if rob.supported:
                n_supported += 1
                assert accurate, (seed, sigma, ang, dt)
                assert rob.inlier_fraction > 0.5
                # and within the bounds it states
                assert dt <= rob.translation_bound and np.radians(ang) <= rob.rotation_bound, (seed, sigma)
            if frac <= 0.4 and sigma <= 0.001:
                assert rob.supported and accurate, (seed, sigma, ang, dt)
            if sigma == 0.006:  # the attenuation bound alone is ~0.2 m: never vouched for
                assert not rob.supported and rob.t is None
            if sigma == 0.0 and frac <= 0.4:  # exact inliers: the inlier set is the true one
                good = np.setdiff1d(np.arange(len(obs)), bad)
                assert rob.inliers[good].all() and not rob.inliers[bad].any()
                assert rob.inlier_fraction == pytest.approx(1 - frac, abs=2 / len(obs))
            if frac >= 0.6:
                assert not accurate and not rob.supported  # measured: every one of them collapses
    if frac <= 0.4:
        assert n_supported == 8


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@settings(max_examples=15)
@given(scene=scenes(n_points=200))
def test_outlier_free_crops_are_supported(dtype, scene):
    # uniform random rotations, any depth and size: exact ΔABC gives the exact pose, supported
    x, R, t, _ = scene
    x = x.astype(dtype)
    t0 = geo6d.reference_point(x)
    dabc = geo6d.object_targets(x, R.astype(dtype), t.astype(dtype), t0)
    rob = solve_pose_robust(x, t0, dabc, n_starts=10)
    assume(rob.t is not None)
    tol = 1e-6 if dtype == np.float64 else 5e-2
    assert np.linalg.norm(rob.t.astype(np.float64) - t) < tol * np.linalg.norm(t)
    assert rob.supported and rob.converged


def test_withheld_answer_reports_diagnostics_of_the_pose_it_reports():
    """A noisy plane with outliers: the gate withholds t, and inliers / inlier_fraction / scale then
    describe the reported pose (R alone): r_i = ‖R q_i − u_i‖ written out here, the scale its MAD,
    inliers r ≤ INLIER_THRESHOLD · scale."""
    from geo6d.robust import INLIER_THRESHOLD

    rng = np.random.default_rng(4)
    a = np.c_[rng.uniform(-0.06, 0.06, (400, 2)), np.zeros(400)]
    R = Rotation.from_rotvec([0.4, -0.2, 0.3]).as_matrix()
    t = np.array([0.02, -0.01, 0.8])
    x = a @ R.T + t
    d = x[:, 2] + rng.normal(0.0, 1e-3, len(x))
    d[:60] *= rng.uniform(0.8, 1.2, 60)  # outliers along their rays
    obs = x / x[:, 2:3] * d[:, None]
    t0 = geo6d.reference_point(obs)
    q = a / d[:, None] - ((t0 - t) @ R) / t0[2]
    rob = solve_pose_robust(obs, t0, q, n_starts=10)
    assert rob.t is None and not rob.observable and not rob.supported
    assert solve_pose_robust(obs, t0, q, n_starts=10, gate=False).t is not None  # withheld by the gate
    u = np.c_[obs[:, 0] / obs[:, 2] - t0[0] / t0[2], obs[:, 1] / obs[:, 2] - t0[1] / t0[2], np.zeros(len(obs))]
    r = np.linalg.norm(q @ np.asarray(rob.R).T - u, axis=1)
    assert rob.scale == pytest.approx(1.4826 * np.median(r), rel=1e-3)
    np.testing.assert_array_equal(rob.inliers, r <= INLIER_THRESHOLD * rob.scale)
    assert rob.inlier_fraction == pytest.approx(rob.inliers.mean())


@pytest.mark.parametrize("loss", LOSSES)
def test_tuning_constants_give_95_percent_gaussian_efficiency(loss):
    """The constants' definition (Huber 1964; Holland & Welsch 1977): the M-estimator of location with
    ψ(z) = z·w(z) has asymptotic efficiency (E ψ')² / E ψ² = 0.95 at the standard normal.  Integrated
    here with scipy over ψ from loss_weights, not read back from TUNING."""
    from scipy import integrate, stats

    def psi(z):
        return z * loss_weights(np.atleast_1d(z), loss)[0]

    h = 1e-6
    dpsi = lambda z: (psi(z + h) - psi(z - h)) / (2 * h)  # noqa: E731
    pts = [-TUNING[loss], TUNING[loss]]  # the kinks of Huber's and Tukey's ψ
    e1 = integrate.quad(lambda z: dpsi(z) * stats.norm.pdf(z), -12, 12, points=pts, limit=200)[0]
    e2 = integrate.quad(lambda z: psi(z) ** 2 * stats.norm.pdf(z), -12, 12, points=pts, limit=200)[0]
    assert e1 * e1 / e2 == pytest.approx(0.95, abs=1.5e-3)


def test_kappa_variance_refuses_zero_depth():
    with pytest.raises(ValueError, match="expected positive depth d in 'points', got 1 points with d <= 0"):
        kappa_variance(np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.0]]), 0.001)


def test_documented_defaults_are_the_signature():
    """The docstring's promises about defaults (reproducible subsets: rng 0) hold for the signature."""
    import inspect

    sig = inspect.signature(solve_pose_robust).parameters
    assert "default 0: reproducible" in solve_pose_robust.__doc__ and sig["rng"].default == 0
    obs, t0, dabc, *_ = outlier_problem(5, 0.3)
    a, b = solve_pose_robust(obs, t0, dabc), solve_pose_robust(obs, t0, dabc, rng=0)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.weights, b.weights)
