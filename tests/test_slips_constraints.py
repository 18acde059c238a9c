"""Slips in solve_pose's stated uncertainty and its weights (issue 23), checked against quantities
built here from docs/design.md §5: the Jacobians ``J_i = [−[R q_i]×, −κ_i I]``, their Hessian, the
weighted objective minimised by scipy, and points repeated or removed in place of weights."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from geo6d import object_targets, reference_point, solve_pose

SEEDS = (0, 1, 2)
# half-sizes (m) of the point boxes: cubic, elongated, flattened; their Hessians' two largest
# eigenvalues differ by 3-50 %, which is what tells cond(H') = λmax/λmin from λ2/λmin
SHAPES = ((0.05, 0.05, 0.05), (0.1, 0.03, 0.02), (0.02, 0.08, 0.06))


def _crop(seed, half, n=300, t=(0.05, -0.03, 0.8)):
    """Points uniform in a box about ``t`` under a uniform random rotation, their mean as t0, exact ΔABC."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.asarray(t, np.float64)
    x = (rng.uniform(-1.0, 1.0, (n, 3)) * np.asarray(half)) @ R.T + t
    t0 = reference_point(x)
    return R, t, x, t0, object_targets(x, R, t, t0)


def _terms(x, t0, q):
    d, d0 = x[:, 2], t0[2]
    kappa = (d - d0) / (d * d0)
    u = np.stack([x[:, 0] / d - t0[0] / d0, x[:, 1] / d - t0[1] / d0, np.zeros(len(d))], 1)
    return kappa, u


def _hessian(x, t0, q, R, w, t_scale=1.0):
    """Σ w J_iᵀ J_i with J_i = [−[R q_i]×, −κ_i·t_scale·I] (t_scale = ‖t‖: the relative parameters
    t/‖t‖)."""
    kappa, _ = _terms(x, t0, q)
    p = q @ R.T
    z = np.zeros(len(p))
    skew = np.stack([np.stack([z, -p[:, 2], p[:, 1]], 1), np.stack([p[:, 2], z, -p[:, 0]], 1),
                     np.stack([-p[:, 1], p[:, 0], z], 1)], 1)
    J = np.concatenate([-skew, -(kappa * t_scale)[:, None, None] * np.eye(3)[None]], axis=2)
    return np.einsum("n,nai,naj->ij", w, J, J)


@pytest.mark.parametrize("seed, half", list(zip(SEEDS, SHAPES)))
def test_exact_data_covariance_is_sigma_squared_times_the_inverse_hessian(seed, half):
    """On exact data the residuals are rounding only, so the stated covariance is the textbook
    least-squares one, σ̂²·H⁻¹, with the σ̂ the solution reports (the rounding floor is its whole
    residual).  Error model: the float64 residuals of exact data are a few ε64 per component
    against the floor's 64 ε64, so the sandwich term and Σw‖r‖² add ≤ (8/64)² ≈ 1.6 % (2 % allowed)."""
    R, t, x, t0, q = _crop(seed, half)
    sol = solve_pose(x, t0, q, gate=False)
    assert np.linalg.norm(sol.t - t) < 1e-12  # exact data: the exact pose
    H = _hessian(x, t0, q, sol.R, np.ones(len(x)))
    want = sol.sigma ** 2 * np.linalg.inv(H)
    assert np.abs(sol.covariance - want).max() <= 0.02 * np.abs(want).max()
    assert sol.rotation_se == pytest.approx(np.sqrt(np.linalg.eigvalsh(want[:3, :3])[-1]), rel=0.02)
    assert sol.translation_se == pytest.approx(np.sqrt(np.linalg.eigvalsh(want[3:, 3:])[-1]), rel=0.02)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_exact_data_bias_bound_is_the_solves_rounding_times_cond(dtype):
    """On exact data the bias bound is the solve's forward rounding, ROUNDING_ULPS·ε·cond(H') with
    ε of the input dtype and cond(H') = λmax/λmin of the Hessian in (θ, t/‖t‖) (docs/design.md §5):
    one constant times cond(H') for crops of any conditioning, that constant 64 ε (the documented
    64 rounding steps), and translation_bias = rotation_bias·‖t‖.  Error model: the errors-in-
    variables share E/λmin is (residual / (64 ε))² ≤ 1e-6 of it on exact (float32-rounded) data."""
    eps = float(np.finfo(dtype).eps)
    ratios, second = [], []
    for seed, half in zip(SEEDS, SHAPES):
        R, t, x, t0, q = _crop(seed, half)
        x, t0, q = x.astype(dtype), t0.astype(dtype), q.astype(dtype)
        sol = solve_pose(x, t0, q, gate=False)
        x64, t064, q64 = (a.astype(np.float64) for a in (x, t0, q))
        tn = float(np.linalg.norm(np.asarray(sol.t, np.float64)))
        lam = np.linalg.eigvalsh(_hessian(x64, t064, q64, np.asarray(sol.R, np.float64), np.ones(len(x)), tn))
        ratios.append(sol.rotation_bias / (lam[-1] / lam[0]))
        second.append(lam[-2] / lam[-1])
        # ‖t‖ of the returned t, rounded to the dtype: ε32 relative at most
        assert sol.translation_bias == pytest.approx(sol.rotation_bias * tn, rel=4 * eps)
    assert min(second) < 0.8  # the crops tell λmax from λ2
    np.testing.assert_allclose(np.array(ratios) / eps, 64.0, rtol=1e-5)


# ------------------------------------------------------------------ weights


def _noisy(seed, n=200, sigma=2e-3):
    R, t, x, t0, q = _crop(seed, (0.05, 0.04, 0.05), n)
    return R, t, x, t0, q + np.random.default_rng(100 + seed).normal(0.0, sigma, q.shape)


@pytest.mark.parametrize("seed", SEEDS)
def test_unequal_weights_minimise_the_weighted_objective(seed):
    """solve_pose minimises Σ w_i ‖R q_i − κ_i t − u_i‖² (docs/design.md §5): against scipy's
    least squares of the weighted residuals over (rotation vector, t) from the true pose.
    Tolerance: scipy's stopping rule (xtol 1e-14) on a problem with cond ≲ 1e3."""
    R, t, x, t0, q = _noisy(seed)
    w = np.random.default_rng(seed).uniform(0.05, 3.0, len(x))
    kappa, u = _terms(x, t0, q)

    def res(p):
        Rp = Rotation.from_rotvec(p[:3]).as_matrix()
        return (np.sqrt(w)[:, None] * (q @ Rp.T - kappa[:, None] * p[3:] - u)).ravel()

    fit = least_squares(res, np.r_[Rotation.from_matrix(R).as_rotvec(), t], xtol=1e-14, ftol=1e-15, gtol=1e-15)
    sol = solve_pose(x, t0, q, w, gate=False)
    assert np.abs(sol.R - Rotation.from_rotvec(fit.x[:3]).as_matrix()).max() < 1e-9
    assert np.abs(sol.t - fit.x[3:]).max() < 1e-9
    assert sol.rms == pytest.approx(np.sqrt(2 * fit.cost / w.sum()), rel=1e-9)
    # and the weights matter: the unweighted fit is elsewhere
    assert np.abs(solve_pose(x, t0, q, gate=False).t - sol.t).max() > 1e-6


@pytest.mark.parametrize("seed", SEEDS)
def test_integer_weights_are_repeated_points(seed):
    """A weight of k is the point taken k times: R, t and the weighted rms agree with the solve of the
    repeated points (to float64 rounding of sums over ~400 terms: 1e-12)."""
    R, t, x, t0, q = _noisy(seed)
    k = np.random.default_rng(seed).integers(1, 4, len(x))
    rep = np.repeat(np.arange(len(x)), k)
    a = solve_pose(x, t0, q, k.astype(float), gate=False)
    b = solve_pose(x[rep], t0, q[rep], gate=False)
    assert np.abs(a.R - b.R).max() < 1e-12 and np.abs(a.t - b.t).max() < 1e-12
    assert a.rms == pytest.approx(b.rms, rel=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_zero_weights_are_points_left_out(seed):
    """Points of weight 0 do not exist for the solver, whatever they hold (here: garbage ΔABC and
    depth): pose, rms and the stated uncertainty (n counts the positive weights: 3n − 6 degrees of
    freedom) are those of the solve without them."""
    R, t, x, t0, q = _noisy(seed)
    rng = np.random.default_rng(seed)
    drop = rng.random(len(x)) < 0.3
    xb, qb = x.copy(), q.copy()
    xb[drop, 2] *= rng.uniform(0.5, 2.0, drop.sum())
    qb[drop] = rng.normal(0.0, 1.0, (drop.sum(), 3))
    a = solve_pose(xb, t0, qb, np.where(drop, 0.0, 1.0), gate=False)
    b = solve_pose(x[~drop], t0, q[~drop], gate=False)
    assert np.abs(a.R - b.R).max() < 1e-12 and np.abs(a.t - b.t).max() < 1e-12
    for name in ("rms", "sigma", "rotation_se", "translation_se", "rotation_bias", "translation_bias",
                 "depth_spread"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-9), name
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-9, atol=0)
    with pytest.raises(ValueError, match="at least 3 points with positive weight"):
        solve_pose(x, t0, q, np.r_[1.0, 1.0, np.zeros(len(x) - 2)])
