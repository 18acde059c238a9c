"""verification.bounds (issue 23): each error model against its documented formula evaluated by
hand, and against what it bounds — a point moved by δ, a finite-difference Jacobian, a nonlinear
least-squares fit, a weighted point set written out (zero weights are absent points, integer
weights repeated points)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from verification import bounds as B

E64, E32 = float(np.finfo(np.float64).eps), float(np.finfo(np.float32).eps)


def test_incidence_cos_hand_worked():
    normals = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    points = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 1.0], [0.0, 3.0, 4.0]])
    np.testing.assert_allclose(B.incidence_cos(normals, points), [1.0, 1 / math.sqrt(2), 0.0], atol=1e-15)


def test_position_error_hand_worked():
    # δ_i = ε64·(C_HIT·‖x_i‖/|cos θ_i| + log2(N)·max‖x‖) with C_HIT = 32; N = 1 counts as 2 (log2 = 1)
    x = np.array([[0.0, 0.6, 0.8]])  # ‖x‖ = 1
    assert B.position_error(x, np.array([0.5]))[0] == pytest.approx(E64 * (32 / 0.5 + 1.0), rel=1e-12, abs=0)
    # N = 4: log2 = 2, max ‖x‖ = 5
    x = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [3.0, 0.0, 4.0], [0.0, 0.0, 0.5]])
    cos = np.array([1.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(B.position_error(x, cos), E64 * (np.array([32.0, 256.0, 320.0, 16.0]) + 10.0),
                               rtol=1e-12)


def test_identity_residual_bounds_hand_worked():
    # δ/d·(2 + ‖t‖/d) + C_EVAL·ε64·(1 + ‖t‖/d), C_EVAL = 16; ‖t‖ = 1
    pts = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 2.0]])
    t = np.array([0.0, 0.6, 0.8])
    delta = np.array([1e-9, 4e-9])
    want = [1e-9 / 0.5 * (2 + 2) + 16 * E64 * 3, 4e-9 / 2 * (2 + 0.5) + 16 * E64 * 1.5]
    np.testing.assert_allclose(B.identity_residual_bounds(pts, t, delta), want, rtol=1e-12)
    b = B.identity_residual_bound(pts, t, delta)
    assert b.value == pytest.approx(max(want), rel=1e-12, abs=0) and "C_EVAL" in b.formula


def test_targets_and_mesh_distance_bounds_hand_worked():
    pts = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 0.4]])  # ‖x‖ = 0.5, 0.5
    t = np.array([0.0, 0.0, 0.5])
    delta = np.array([1e-9, 2e-9])
    # max_i 2δ_i/d_i + 16 ε64 (‖x_i‖ + ‖t‖)/d_i
    want = max(2e-9 / 0.5 + 16 * E64 * 1.0 / 0.5, 4e-9 / 0.4 + 16 * E64 * 1.0 / 0.4)
    assert B.targets_bound(pts, t, delta).value == pytest.approx(want, rel=1e-12, abs=0)
    # C_F32 ε32 max‖a‖ α² + max δ, C_F32 = 8
    a = np.array([[0.03, 0.04, 0.0], [0.0, 0.01, 0.0]])
    assert B.mesh_distance_bound(a, delta, 3.0).value == pytest.approx(8 * E32 * 0.05 * 9 + 2e-9, rel=1e-12, abs=0)


def test_sliver_ratio_hand_worked():
    # longest edge / its altitude: a right isosceles triangle 2, an equilateral 2/√3, a 10:1 sliver 10/0.5·…
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, math.sqrt(3) / 2, 0.0],
                  [0.5, 0.05, 0.0]])
    assert B.sliver_ratio(v, np.array([[0, 1, 2]])) == pytest.approx(2.0, rel=1e-12, abs=0)
    assert B.sliver_ratio(v, np.array([[0, 1, 3]])) == pytest.approx(2 / math.sqrt(3), rel=1e-12, abs=0)
    # base 1, apex height 0.05: longest edge 1 (the base), altitude 0.05 → 20; the max over the faces
    assert B.sliver_ratio(v, np.array([[0, 1, 3], [0, 1, 4]])) == pytest.approx(20.0, rel=1e-12, abs=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_bound_covers_a_point_moved_by_delta(seed):
    """A point moved by δ in any direction moves its pixel by at most f δ/d (1 + ‖(x, y)‖/d) to first
    order (δ/d ≤ 1e-6 here: the second order is 1e-6 of it): the bound holds for 2000 random moves,
    and is tight to within a factor 3 for the worst of them."""
    rng = np.random.default_rng(seed)
    Km = np.array([[520.0, 0.0, 310.0], [0.0, 500.0, 250.0], [0.0, 0.0, 1.0]])
    x = np.c_[rng.uniform(-0.3, 0.3, (2000, 2)), rng.uniform(0.4, 1.5, 2000)]
    delta = rng.uniform(1e-8, 1e-7, 2000)
    e = rng.normal(size=(2000, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)

    def proj(p):
        h = p @ Km.T
        return h[:, :2] / h[:, 2:3]

    moved = np.linalg.norm(proj(x + delta[:, None] * e) - proj(x), axis=1)
    per = np.array([B.projection_bound(x[i:i + 1], Km, delta[i:i + 1]).value for i in range(len(x))])
    assert np.all(moved <= per)
    assert np.max(moved / per) > 1 / 3
    d = x[:, 2]
    lateral = np.linalg.norm(x[:, :2], axis=1) / d
    want = 520.0 * delta / d * (1 + lateral) + 16 * E64 * (520.0 * (1 + lateral) + 310.0)
    np.testing.assert_allclose(per, want, rtol=1e-12)


def _numeric_jacobian(f, n=6, h=1e-6):
    # central differences: truncation h²·|f'''| ≈ 1e-12, rounding ε/h ≈ 1e-10
    cols = []
    for k in range(n):
        dp = np.zeros(n)
        dp[k] = h
        cols.append((f(dp) - f(-dp)) / (2 * h))
    return np.stack(cols, 1)


@pytest.mark.parametrize("seed", [0, 1])
def test_jacobians_are_the_derivatives_of_their_residuals(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.02, -0.01, 0.7])
    a = rng.uniform(-0.05, 0.05, (20, 3))
    x = a @ R.T + t + rng.normal(0.0, 1e-3, (20, 3))
    t0 = x.mean(axis=0)
    q = rng.normal(0.0, 0.05, (20, 3))
    d, d0 = x[:, 2], t0[2]
    kappa = (d - d0) / (d * d0)
    u = np.c_[x[:, 0] / d - t0[0] / d0, x[:, 1] / d - t0[1] / d0, np.zeros(20)]

    def identity(dp):  # r_i = exp([θ]×) R q_i − κ_i t − u_i
        Rp = Rotation.from_rotvec(dp[:3]).as_matrix() @ R
        return (q @ Rp.T - kappa[:, None] * (t + dp[3:]) - u).ravel()

    J, r0 = B.identity_jacobian(x, t0, q, R, t)
    np.testing.assert_allclose(r0, identity(np.zeros(6)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, _numeric_jacobian(identity), rtol=0, atol=1e-8)

    def registration(dp):  # r_i = exp([θ]×) R a_i + t − x_i
        Rp = Rotation.from_rotvec(dp[:3]).as_matrix() @ R
        return (a @ Rp.T + t + dp[3:] - x).ravel()

    J, r0 = B.registration_jacobian(a, x, R, t)
    np.testing.assert_allclose(r0, registration(np.zeros(6)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(J, _numeric_jacobian(registration), rtol=0, atol=1e-8)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_first_order_bounds_a_nonlinear_registration_fit(seed):
    """The fitted pose of noisy correspondences moves from the truth by −J⁺ r0 to first order: scipy's
    nonlinear least squares stays within first_order's bounds, its predictions are the linear
    least-squares step (numpy's lstsq) and its condition σ1/σ6 of J."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.05, 0.02, 0.8])
    a = rng.uniform(-0.05, 0.05, (50, 3))
    x = a @ R.T + t + rng.normal(0.0, 2e-4, (50, 3))
    J, r0 = B.registration_jacobian(a, x, R, t)
    fo = B.first_order(J, r0, t)
    step = np.linalg.lstsq(J, -r0, rcond=None)[0]
    sv = np.linalg.svd(J, compute_uv=False)
    assert fo.predicted_rotation == pytest.approx(np.linalg.norm(step[:3]), rel=1e-9, abs=0)
    assert fo.predicted_translation == pytest.approx(np.linalg.norm(step[3:]), rel=1e-9, abs=0)
    assert fo.condition == pytest.approx(sv[0] / sv[-1], rel=1e-12, abs=0)
    full = np.linalg.norm(step)
    floor = 1e3 * E64 * fo.condition * (1 + np.linalg.norm(t))
    second = full**2 * fo.condition
    assert fo.rotation == pytest.approx(1.25 * np.linalg.norm(step[:3]) + second + floor, rel=1e-9, abs=0)
    assert fo.translation == pytest.approx(1.25 * np.linalg.norm(step[3:]) + second + floor, rel=1e-9, abs=0)

    def res(p):
        return (a @ Rotation.from_rotvec(p[:3]).as_matrix().T + p[3:] - x).ravel()

    fit = least_squares(res, np.r_[Rotation.from_matrix(R).as_rotvec(), t], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    err_r = np.linalg.norm((Rotation.from_rotvec(fit.x[:3]) * Rotation.from_matrix(R).inv()).as_rotvec())
    assert err_r <= fo.rotation and np.linalg.norm(fit.x[3:] - t) <= fo.translation
    # r_model adds ‖J⁺‖·r_model = r_model/σ6 to both
    with_model = B.first_order(J, r0, t, r_model=1e-6)
    assert with_model.rotation - fo.rotation == pytest.approx(1e-6 / sv[-1], rel=1e-6, abs=0)


@pytest.mark.filterwarnings("error")  # a rank-deficient J is a case of its own, not a division by zero
def test_first_order_of_a_rank_deficient_jacobian_bounds_nothing():
    # every source point at the origin: the rotation columns of J are exactly 0 (σ4…σ6 = 0)
    R, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    Jd, rd = B.registration_jacobian(np.zeros((5, 3)), np.random.default_rng(0).normal(size=(5, 3)), R, t)
    assert np.linalg.svd(Jd, compute_uv=False)[-1] == 0.0
    fo = B.first_order(Jd, rd, t)
    assert fo.rotation == fo.translation == fo.condition == fo.predicted_rotation == math.inf


def _kabsch_oracle(src, dst, w, t):
    # C_SOLVE ε64 σ1/(σ2 + σ3) (1 + ‖t‖) of Σ w (s − s̄)(d − d̄)ᵀ / Σw, the centroids weighted
    wn = w / w.sum()
    sc, dc = src - wn @ src, dst - wn @ dst
    sv = np.linalg.svd(np.einsum("n,ni,nj->ij", wn, sc, dc), compute_uv=False)
    return 1e3 * E64 * sv[0] / (sv[1] + sv[2]) * (1 + np.linalg.norm(t))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kabsch_bound_weights_zero_and_unequal(seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1.0, 1.0, (30, 3)) * [0.1, 0.05, 0.02]
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([0.1, 0.0, 0.9])
    dst = src @ R.T + t
    w = rng.uniform(0.0, 3.0, 30)
    assert B.kabsch_bound(src, dst, t, w) == pytest.approx(_kabsch_oracle(src, dst, w, t), rel=1e-9, abs=0)
    assert B.kabsch_bound(src, dst, t) == pytest.approx(_kabsch_oracle(src, dst, np.ones(30), t), rel=1e-9, abs=0)
    # zero weights: the points are absent; integer weights: the points repeated
    k = rng.integers(0, 4, 30)
    k[:4] = (0, 1, 2, 3)
    rep = np.repeat(np.arange(30), k)
    assert B.kabsch_bound(src, dst, t, k.astype(float)) == pytest.approx(B.kabsch_bound(src[rep], dst[rep], t),
                                                                         rel=1e-9, abs=0)
    # the weights matter: unequal weights change the cross-covariance's conditioning
    assert abs(B.kabsch_bound(src, dst, t, w) / B.kabsch_bound(src, dst, t) - 1) > 1e-3
    # collinear points: σ2 + σ3 is rounding, and the bound claims no precision at all (> 1)
    line = np.outer(np.linspace(-1, 1, 5), [1.0, 2.0, 3.0])
    assert B.kabsch_bound(line, line, t) > 1.0
