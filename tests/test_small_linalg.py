"""The solver's compiled 3×3 / 6×6 linear algebra (geo6d._small_linalg) against numpy's LAPACK, and
the compiled uncertainty algebra of solve_pose against its numpy twin (tests/oracles.py), JIT on and
off (``make test`` runs this module again with NUMBA_DISABLE_JIT=1)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geo6d._small_linalg import _inverse, _sym_eigvals
from geo6d.constraints import ROUNDING_ULPS, _uncertainty_sums, _uncertainty_tail, object_targets
from oracles import uncertainty_tail_naive

EPS = np.finfo(np.float64).eps


def _symmetric(rng, n, lo=-8, hi=4, signs=True):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = 10.0 ** rng.uniform(lo, hi, n) * (rng.choice([-1.0, 1.0], n) if signs else 1.0)
    A = (Q * lam) @ Q.T
    return 0.5 * (A + A.T)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_sym_eigvals_backward_stable_like_lapack(seed, n):
    """Both are backward stable: each eigenvalue within c·eps·‖A‖₂ of the exact one, so the two
    within 2c·eps·‖A‖₂ of each other; c = 4n (Jacobi's rotations: a few roundings per entry and
    sweep), graded spectra over 12 decades, both signs, ascending order."""
    rng = np.random.default_rng(seed)
    for _ in range(50):
        A = _symmetric(rng, n)
        got = np.empty(n)
        _sym_eigvals(A, got)
        want = np.linalg.eigvalsh(A)
        assert np.all(np.diff(got) >= 0)
        assert np.max(np.abs(got - want)) <= 8 * n * EPS * np.linalg.norm(A, 2)


def test_sym_eigvals_hand_worked_and_leaves_its_input():
    A = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, -1.0]])  # eigenvalues −1, 1, 3
    keep = A.copy()
    out = np.empty(3)
    _sym_eigvals(A, out)
    assert np.allclose(out, [-1.0, 1.0, 3.0], rtol=0, atol=4 * EPS) and np.array_equal(A, keep)
    _sym_eigvals(np.diag([3.0, -2.0, 0.0]), out)  # already diagonal: no rotation
    assert np.array_equal(out, [-2.0, 0.0, 3.0])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n", [1, 3, 6])
def test_inverse_equals_lapack_to_its_conditioning(seed, n):
    """Gauss–Jordan with partial pivoting and LAPACK's LU both have forward error ≲ c·eps·cond(A)
    relative to ‖A⁻¹‖; c = 8n."""
    rng = np.random.default_rng(seed)
    for _ in range(50):
        A = _symmetric(rng, n, -4, 4) + (rng.normal(size=(n, n)) if n > 1 else 0.0)  # not symmetric
        got = np.empty((n, n))
        assert _inverse(A, got)
        want = np.linalg.inv(A)
        assert np.max(np.abs(got - want)) <= 8 * n * EPS * np.linalg.cond(A) * np.max(np.abs(want))
    assert not _inverse(np.array([[1.0, 2.0], [2.0, 4.0]]), np.empty((2, 2)))  # singular: a 0 pivot


def _sums(seed, n=300, noise=1e-3):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.4, 2.0)])
    x = t + rng.uniform(-0.1, 0.1, (n, 3))
    t0 = x.mean(0)
    q = object_targets(x, R, t, t0) + rng.normal(0, noise, (n, 3))
    w = rng.uniform(0.5, 2, n)
    return _uncertainty_sums(x, t0, q, w, R, t), float(w.sum()), t


def _both(sums, Wsum, n_pos, t, var_sum=0.0, eps=EPS):
    P, pk, S, B, wrr, wpp = sums
    cov = np.empty((6, 6))
    tn = 0.0 if t is None else float(np.linalg.norm(t))
    got = _uncertainty_tail(P, pk, S, B, wrr, wpp, Wsum, n_pos, t is not None, tn, var_sum, eps,
                            ROUNDING_ULPS * EPS, float(ROUNDING_ULPS), cov)
    want = uncertainty_tail_naive(P, pk, S, B, wrr, wpp, Wsum, n_pos, t, var_sum, eps, ROUNDING_ULPS)
    return (cov, *got), want


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("with_t", [True, False])
def test_uncertainty_tail_equals_its_numpy_twin(seed, with_t):
    """The compiled algebra against the numpy implementation it replaced, on the sums of real
    problems: the covariance, the standard errors and sigma within 1e3·eps·cond(H) relative (an
    inverse's forward error; both sides backward stable), the bias bounds (which divide by λmin)
    within 1e3·eps·cond(H) relative too, the NaN / inf pattern exactly."""
    sums, Wsum, t = _sums(seed)
    (cov, *got), (cov_w, *want) = _both(sums, Wsum, 300, t if with_t else None, var_sum=1e-7 * seed)
    assert np.array_equal(np.isnan(cov), np.isnan(cov_w))
    m = 6 if with_t else 3
    P, pk, S, B = sums[:4]
    H = np.trace(P) * np.eye(3) - P
    if with_t:
        px = np.array([[0.0, -pk[2], pk[1]], [pk[2], 0.0, -pk[0]], [-pk[1], pk[0], 0.0]])
        H = np.block([[H, -px], [px, S * np.eye(3)]])
    tol = 1e3 * EPS * np.linalg.cond(H)
    assert np.allclose(cov[:m, :m], cov_w[:m, :m], rtol=0, atol=tol * np.abs(cov_w[:m, :m]).max())
    for g, w in zip(got, want):
        assert (np.isnan(g) and np.isnan(w)) or g == pytest.approx(w, rel=tol)


def test_uncertainty_tail_refuses_like_its_twin():
    """Too few points (dof ≤ 0) and a singular H (every point on one line through the reference:
    P of rank 1) give inf where the numpy twin does, and the same sigma."""
    sums, Wsum, t = _sums(0)
    for n_pos in (2, 1):
        (cov, *got), (cov_w, *want) = _both(sums, Wsum, n_pos, t)
        assert np.array_equal(cov, cov_w, equal_nan=True) and np.isinf(cov[:6, :6]).all()
        assert [str(v) for v in got] == [str(v) for v in want]
    P, pk, S, B, wrr, wpp = sums
    line = (np.diag([1.0, 0.0, 0.0]), pk, S, B, wrr, wpp)
    for tt in (None, t):
        (cov, *got), (cov_w, *want) = _both(line, Wsum, 300, tt)
        assert np.array_equal(cov, cov_w, equal_nan=True)
        assert [str(v) for v in got[:4]] == [str(v) for v in want[:4]] and got[4] == pytest.approx(want[4])
