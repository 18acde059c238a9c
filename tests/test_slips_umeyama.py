"""verification.umeyama's weights (issue 23): zero weights are points left out (whatever they hold),
unequal weights minimise E = Σ w ‖dst − (c R src + t)‖² / Σ w (scipy's least squares of the weighted
residuals), per problem of a batch."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from verification.umeyama import umeyama


def _problem(seed, n=25, noise=0.01):
    rng = np.random.default_rng(seed)
    src = rng.normal(0.0, 0.1, (n, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    dst = 1.3 * src @ R.T + [0.1, -0.2, 0.9] + rng.normal(0.0, noise, (n, 3))
    return src, dst


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zero_weights_are_points_left_out(seed):
    src, dst = _problem(seed)
    rng = np.random.default_rng(seed)
    drop = rng.random(len(src)) < 0.3
    dst_b = dst.copy()
    dst_b[drop] = rng.normal(0.0, 10.0, (drop.sum(), 3))  # garbage where the weight is 0
    w = np.where(drop, 0.0, rng.uniform(0.5, 2.0, len(src)))
    for scale in (False, True):
        a = umeyama(src, dst_b, weights=w, with_scale=scale)
        b = umeyama(src[~drop], dst[~drop], weights=w[~drop], with_scale=scale)
        np.testing.assert_allclose(a.R, b.R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-12)
        assert a.scale == pytest.approx(b.scale, rel=1e-12, abs=0) and a.rms == pytest.approx(b.rms, rel=1e-9, abs=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unequal_weights_minimise_the_weighted_error(seed):
    """Tolerance: scipy's stopping rule (xtol 1e-14) on a well-conditioned 7-parameter problem."""
    src, dst = _problem(seed, noise=0.03)
    w = np.random.default_rng(seed + 5).uniform(0.0, 3.0, len(src))
    w[:3] = 0.0

    def res(p):
        return (np.sqrt(w)[:, None] * (dst - p[6] * src @ Rotation.from_rotvec(p[:3]).as_matrix().T - p[3:6])).ravel()

    fit = least_squares(res, np.r_[np.zeros(3), np.zeros(3), 1.0], xtol=1e-14, ftol=1e-15, gtol=1e-15)
    got = umeyama(src, dst, weights=w, with_scale=True)
    np.testing.assert_allclose(got.R, Rotation.from_rotvec(fit.x[:3]).as_matrix(), rtol=0, atol=1e-8)
    np.testing.assert_allclose(got.t, fit.x[3:6], rtol=0, atol=1e-8)
    assert got.scale == pytest.approx(fit.x[6], rel=1e-8, abs=0)
    assert got.rms == pytest.approx(np.sqrt(2 * fit.cost / w.sum()), rel=1e-8, abs=0)
    # a batch: each problem with its own weights, zero patterns included
    src2, dst2 = _problem(seed + 10)
    w2 = np.r_[np.zeros(5), np.ones(len(src2) - 5)]
    bat = umeyama(np.stack([src, src2]), np.stack([dst, dst2]), weights=np.stack([w, w2]), with_scale=True)
    one = umeyama(src2[5:], dst2[5:], with_scale=True)
    np.testing.assert_allclose(bat.R[0], got.R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bat.R[1], one.R, rtol=0, atol=1e-12)
    assert bat.rms[1] == pytest.approx(one.rms, rel=1e-9, abs=0)
