"""Slips in solve_pose_robust's verdicts and prior weights (issue 23): ``supported`` against the
median-residual ratio computed here from the returned pose (``r_i = ‖R q_i − κ_i t − u_i‖``
written out), and zero prior weights against the solve without those points."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geo6d import object_targets, reference_point
from geo6d.robust import solve_pose_robust


def _residual_norms(x, t0, q, R, t):
    d, d0 = x[:, 2], t0[2]
    kappa = (d - d0) / (d * d0)
    u = np.stack([x[:, 0] / d - t0[0] / d0, x[:, 1] / d - t0[1] / d0, np.zeros(len(d))], 1)
    return np.linalg.norm(q @ np.asarray(R, np.float64).T - kappa[:, None] * t - u, axis=1)


def _crop(seed, sigma, n=300):
    """A slab (16 × 16 × 4 cm) at 0.8 m, exact ΔABC plus Gaussian noise σ: the noise sets how much of
    the residual the translation explains (κ t is about 1 cm/0.8 m, i.e. 0.02, per point)."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0.0, 0.2, 3)).as_matrix()
    t = np.array([0.03, -0.02, 0.8])
    x = (rng.uniform(-1.0, 1.0, (n, 3)) * [0.08, 0.08, 0.02]) @ R.T + t
    t0 = reference_point(x)
    return x, t0, object_targets(x, R, t, t0) + rng.normal(0.0, sigma, (n, 3))


def _ratio(x, t0, q, rob):
    t = np.asarray(rob.t, np.float64)
    return float(np.median(_residual_norms(x, t0, q, rob.R, t)) / np.median(_residual_norms(x, t0, q, rob.R, 0 * t)))


@pytest.mark.parametrize("seed", range(4))
def test_a_translation_that_explains_little_is_not_supported(seed):
    """``supported`` asks the translation to explain the depth variation of most points: median
    r(R, t) well below median r(R, 0).  The module measured ≤ 0.49 for every accurate fit and
    ≥ 0.91 for every collapsed one.  Noise 3× κ t puts the ratio at the collapsed ones' (0.85-1.1: the
    median of 300 residuals scatters by a few per cent), and such a pose is never vouched for; at
    σ = 0.002 it is in the accurate range and is (gate=False: the ratio alone decides, t is kept,
    every point an inlier)."""
    x, t0, q = _crop(seed, 0.06)
    rob = solve_pose_robust(x, t0, q, gate=False, n_starts=20)
    assert rob.t is not None and rob.inlier_fraction > 0.5
    assert 0.85 <= _ratio(x, t0, q, rob) < 1.1
    assert not rob.supported
    x, t0, q = _crop(seed, 0.002)
    rob = solve_pose_robust(x, t0, q, gate=False, n_starts=20)
    assert _ratio(x, t0, q, rob) <= 0.49 and rob.supported


@pytest.mark.parametrize("seed", range(3))
def test_zero_prior_weights_are_points_left_out(seed):
    """A point of prior weight 0 takes no part: not in the subsets, the scale, the fit or the inlier
    fraction; it is never an inlier.  The LMedS subsets are drawn over the positively weighted points
    in order, so the result is the robust solve of the other points alone, bit for bit up to the
    order of float sums (1e-12)."""
    x, t0, q = _crop(seed, 0.003)
    rng = np.random.default_rng(seed)
    q[:30] += rng.normal(0.0, 0.3, (30, 3))  # gross outliers among the kept points
    drop = np.zeros(len(x), bool)
    drop[rng.choice(np.arange(30, len(x)), 60, replace=False)] = True
    xb, qb = x.copy(), q.copy()
    qb[drop] = rng.normal(0.0, 1.0, (drop.sum(), 3))  # what a zero-weight point holds does not matter
    a = solve_pose_robust(xb, t0, qb, np.where(drop, 0.0, 1.0), gate=False, n_starts=20)
    b = solve_pose_robust(x[~drop], t0, q[~drop], gate=False, n_starts=20)
    assert np.abs(np.asarray(a.R) - b.R).max() < 1e-12 and np.abs(a.t - b.t).max() < 1e-12
    assert a.scale == pytest.approx(b.scale, rel=1e-12) and a.inlier_fraction == b.inlier_fraction
    assert not a.inliers[drop].any() and np.array_equal(a.inliers[~drop], b.inliers)
    assert np.all(a.weights[drop] == 0.0) and a.supported == b.supported
    np.testing.assert_allclose(a.weights[~drop], b.weights, rtol=0, atol=1e-12)
