"""verification.umeyama against exact answers, scipy's Kabsch, Open3D, and brute force."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from verification import umeyama


def _problem(seed, n, scale=1.0, noise=0.0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0, 0.5, 3)
    src = rng.normal(0, 0.1, (n, 3))
    dst = scale * src @ R.T + t + rng.normal(0, noise, (n, 3))
    return src, dst, R, t


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 40), scale=st.floats(0.2, 5.0))
def test_exact_similarity_recovered(seed, n, scale):
    src, dst, R, t = _problem(seed, n, scale)
    res = umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(res.R, R, atol=1e-9)
    np.testing.assert_allclose(res.t, t, atol=1e-9)
    assert abs(res.scale - scale) < 1e-9
    assert res.rms < 1e-9 and not res.degenerate


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(4, 30))
def test_matches_scipy_align_vectors_weighted_noisy(seed, n):
    src, dst, _, _ = _problem(seed, n, noise=0.03)
    w = np.random.default_rng(seed + 1).uniform(0.1, 2.0, n)
    res = umeyama(src, dst, weights=w)
    wn = w / w.sum()
    Rs = Rotation.align_vectors(dst - wn @ dst, src - wn @ src, weights=w)[0].as_matrix()
    np.testing.assert_allclose(res.R, Rs, atol=1e-9)
    np.testing.assert_allclose(res.t, wn @ dst - res.R @ (wn @ src), atol=1e-12)


def test_integer_weights_equal_duplicated_points():
    src, dst, _, _ = _problem(3, 12, noise=0.02)
    w = np.arange(1, 13)
    res_w = umeyama(src, dst, weights=w.astype(float), with_scale=True)
    res_d = umeyama(np.repeat(src, w, axis=0), np.repeat(dst, w, axis=0), with_scale=True)
    np.testing.assert_allclose(res_w.R, res_d.R, atol=1e-12)
    np.testing.assert_allclose(res_w.t, res_d.t, atol=1e-12)
    assert abs(res_w.scale - res_d.scale) < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_reflected_data_give_the_best_proper_rotation(seed):
    src, dst, _, _ = _problem(seed, 20)
    dst = dst * np.array([1.0, -1.0, 1.0])  # a mirror image: the best orthogonal map is a reflection
    res = umeyama(src, dst)
    assert abs(np.linalg.det(res.R) - 1) < 1e-12
    Rs = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))[0].as_matrix()
    np.testing.assert_allclose(res.R, Rs, atol=1e-9)
    # brute force: no nearby proper rotation does better
    cost = lambda R: np.sum((dst - src @ R.T - (dst.mean(0) - src.mean(0) @ R.T)) ** 2)  # noqa: E731
    best = cost(res.R)
    for q in Rotation.random(300, random_state=seed).as_matrix():
        assert cost(q) >= best - 1e-12
    for q in (Rotation.from_rotvec(np.random.default_rng(seed).normal(0, 0.01, (50, 3))).as_matrix()):
        assert cost(q @ res.R) >= best - 1e-12


def test_coplanar_points_are_not_degenerate():
    src, _, R, t = _problem(1, 10)
    src[:, 2] = 0.0
    dst = src @ R.T + t
    res = umeyama(src, dst)
    np.testing.assert_allclose(res.R, R, atol=1e-10)
    assert not res.degenerate


def test_float32_kept_and_close():
    src, dst, R, t = _problem(2, 50)
    res = umeyama(src.astype(np.float32), dst.astype(np.float32))
    assert res.R.dtype == np.float32 and res.t.dtype == np.float32
    np.testing.assert_allclose(res.R, R, atol=1e-5)


def test_batched_equals_loop_and_shapes():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(7, 15, 3))
    dst = rng.normal(size=(7, 15, 3))
    w = rng.uniform(0.1, 1, (7, 15))
    bat = umeyama(src, dst, with_scale=True, weights=w)
    assert bat.R.shape == (7, 3, 3) and bat.t.shape == (7, 3) and bat.scale.shape == (7,)
    for b in range(7):
        one = umeyama(src[b], dst[b], with_scale=True, weights=w[b])
        np.testing.assert_allclose(one.R, bat.R[b], atol=1e-13)
        np.testing.assert_allclose(one.t, bat.t[b], atol=1e-13)
    assert np.allclose(np.linalg.det(bat.R), 1.0)
    R, t, s = bat  # unpacks as a triple
    assert bat.matrix.shape == (7, 4, 4)


def test_one_problem_result_is_the_same_frozen_record():
    # the single-problem path builds its result without the dataclass __init__: same fields, still frozen
    import dataclasses

    rng = np.random.default_rng(1)
    src = rng.normal(size=(9, 3))
    one = umeyama(src, src + 1.0)
    assert type(one) is type(umeyama(src[None], src[None] + 1.0))
    assert list(vars(one)) == [f.name for f in dataclasses.fields(one)]
    assert one.degenerate is False and np.allclose(one.t, 1.0) and np.allclose(one.R, np.eye(3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        one.R = np.eye(3)
    assert "UmeyamaResult(R=" in repr(one)


def test_parallel_batch_equals_problems_one_by_one():
    # A batch large enough for the threaded loop gives each problem's own bits,
    # and a non-finite point in one problem of it is still reported.
    from verification.umeyama import _PARALLEL_MIN

    B, N = 64, 500
    assert B * N >= _PARALLEL_MIN
    rng = np.random.default_rng(3)
    src = rng.normal(size=(B, N, 3))
    dst = src @ Rotation.random(B, random_state=3).as_matrix().transpose(0, 2, 1) + rng.normal(0, 0.01, (B, N, 3))
    bat = umeyama(src, dst, with_scale=True)
    for b in (0, 17, B - 1):
        one = umeyama(src[b], dst[b], with_scale=True)
        assert np.array_equal(one.R, bat.R[b]) and np.array_equal(one.t, bat.t[b])
        assert one.scale == bat.scale[b] and one.rms == bat.rms[b]
        resid = dst[b] - (one.scale * src[b] @ one.R.T + one.t)
        assert one.rms == pytest.approx(np.sqrt(np.mean(np.sum(resid**2, axis=1))), rel=1e-12)
    src[40, 7, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        umeyama(src, dst)


@pytest.mark.parametrize("where", ["src", "dst"])
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "both infs", "zero weight"])
@pytest.mark.parametrize("batched", [False, True])
def test_non_finite_input_is_reported_without_a_check_of_its_own(where, bad, batched):
    # The kernel checks only the moments: a non-finite coordinate must make them non-finite in
    # every case (+inf and -inf in one column sum to NaN; a zero weight gives 0·inf = NaN), and the
    # error names the argument and counts its bad entries.
    rng = np.random.default_rng(11)
    src = rng.normal(size=(3, 40, 3))
    dst = src @ Rotation.random(3, random_state=11).as_matrix().transpose(0, 2, 1)
    arr = src if where == "src" else dst
    weights = None
    if bad == "both infs":
        arr[1, 5, 2], arr[1, 9, 2] = np.inf, -np.inf
    elif bad == "zero weight":
        arr[1, 5, 0] = np.inf
        weights = np.ones((3, 40))
        weights[1, 5] = 0.0
    else:
        arr[1, 5, 1] = float(bad)
    args = (src, dst) if batched else (src[1], dst[1])
    if weights is not None:
        weights = weights if batched else weights[1]
    with pytest.raises(ValueError, match=f"finite values in '{where}'"):
        umeyama(*args, weights=weights)


def test_matches_open3d_point_to_point():
    pytest.importorskip("open3d")
    from verification.icp import o3d_point_to_point

    for seed in range(5):
        src, dst, _, _ = _problem(seed, 30, scale=1.7, noise=0.01)
        for with_scale in (False, True):
            Ro, to, so = o3d_point_to_point(src, dst, with_scale=with_scale)
            res = umeyama(src, dst, with_scale=with_scale)
            np.testing.assert_allclose(res.R, Ro, atol=1e-9)
            np.testing.assert_allclose(res.t, to, atol=1e-9)
            assert abs(res.scale - so) < 1e-9


P = np.random.default_rng(5).normal(size=(10, 3))
LINE = np.outer(np.linspace(-1, 1, 10), [0.2, 0.5, -0.8])


@pytest.mark.parametrize(
    "src,dst,weights,match",
    [
        (P[:2], P[:2] + 1, None, "fewer than 3"),
        (LINE, LINE + 1, None, "collinear"),
        (np.ones((10, 3)), P, None, "coincident|collinear"),
        (P, np.zeros((10, 3)), None, "coincident|collinear"),
        (P, P, np.r_[1.0, 1.0, np.zeros(8)], "fewer than 3"),
    ],
)
def test_degenerate_inputs_raise_or_flag(src, dst, weights, match):
    with pytest.raises(ValueError, match=match):
        umeyama(src, dst, weights=weights, with_scale=True)
    res = umeyama(src, dst, weights=weights, with_scale=True, allow_degenerate=True)
    assert res.degenerate
    assert np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t)) and np.isfinite(res.scale)
    assert abs(np.linalg.det(res.R) - 1) < 1e-12


def test_degenerate_problem_named_in_batch():
    src = np.stack([P, LINE])
    with pytest.raises(ValueError, match=r"problem 1"):
        umeyama(src, src + 1)
    res = umeyama(src, src + 1, allow_degenerate=True)
    assert res.degenerate.tolist() == [False, True]


@pytest.mark.parametrize(
    "kwargs,exc,match",
    [
        (dict(src=P, dst=P[:5]), ValueError, "same shape"),
        (dict(src=P[:, :2], dst=P[:, :2]), ValueError, r"shape \(N, 3\)"),
        (dict(src=P.astype(int), dst=P.astype(int)), TypeError, "float32 or float64"),
        (dict(src=np.where(P > 1, np.nan, P), dst=P), ValueError, "finite"),
        (dict(src=P, dst=P, weights=-np.ones(10)), ValueError, "non-negative"),
        (dict(src=P, dst=P, weights=np.ones(3)), ValueError, "'weights' of shape"),
        (dict(src=P, dst=P, weights=np.zeros(10)), ValueError, "positive weight"),
        (dict(src=P, dst=P.astype(np.float32)), TypeError, "same dtype"),
        (dict(src=P * 1e200, dst=P), ValueError, r"squares fit in float64, got \|src\| up to .*e\+200"),
    ],
)
def test_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        umeyama(**kwargs)


@pytest.mark.parametrize("kind", ["general", "rank2", "rank1", "zero", "diagonal", "orthogonal", "scaled"])
def test_svd3_is_a_backward_stable_svd(kind):
    """The 3×3 Jacobi SVD behind umeyama, against numpy's LAPACK SVD.  Error model of a backward
    stable SVD: A = U Σ Vᵀ + ΔA with ‖ΔA‖ ≤ c·ε·‖A‖, U and V orthogonal to c·ε, and (Weyl) each σ
    within ‖ΔA‖ of LAPACK's; c = 16 (a few ulps per rotation over a handful of sweeps; 7 seen)."""
    from verification.umeyama import _svd3

    eps, c = np.finfo(np.float64).eps, 16
    rng = np.random.default_rng(["general", "rank2", "rank1", "zero", "diagonal", "orthogonal", "scaled"].index(kind))
    for _ in range(300):
        A = rng.normal(size=(3, 3))
        if kind == "rank2":
            A[:, 2] = rng.normal() * A[:, 0] + rng.normal() * A[:, 1]
        elif kind == "rank1":
            A = np.outer(rng.normal(size=3), rng.normal(size=3))
        elif kind == "zero":
            A = np.zeros((3, 3))
        elif kind == "diagonal":
            A = np.diag(rng.normal(size=3) * 10.0 ** rng.uniform(-8, 8, 3))
        elif kind == "orthogonal":  # three equal singular values
            A = Rotation.random(random_state=rng.integers(2 ** 31)).as_matrix() * rng.choice([-1.0, 1.0])
        elif kind == "scaled":
            A = A * 10.0 ** rng.uniform(-150, 150)
        U, s, V = _svd3(A)
        norm = max(np.linalg.norm(A, 2), np.finfo(np.float64).tiny)
        assert s[0] >= s[1] >= s[2] >= 0
        np.testing.assert_allclose(U.T @ U, np.eye(3), rtol=0, atol=c * eps)
        np.testing.assert_allclose(V.T @ V, np.eye(3), rtol=0, atol=c * eps)
        np.testing.assert_allclose((U * s) @ V.T, A, rtol=0, atol=c * eps * norm)
        np.testing.assert_allclose(s, np.linalg.svd(A, compute_uv=False), rtol=0, atol=c * eps * norm)
