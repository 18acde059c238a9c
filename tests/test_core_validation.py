"""Every public core function rejects bad input with an error that names the argument."""
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.spatial.transform import Rotation

import geo6d
from geo6d import (camera_features, constraint_residual, object_targets, orthonormalize,
                   reference_point, sample, solve_pose)
from conftest import DTYPES, LINEMOD_K

RNG = np.random.default_rng(0)
R = Rotation.random(random_state=0).as_matrix()
T = np.array([0.05, -0.02, 0.9])
X = RNG.uniform(-0.05, 0.05, (30, 3)) @ R.T + T
T0 = X.mean(0)
Q = object_targets(X, R, T, T0)

CALLS = {
    "reference_point": lambda p: reference_point(p),
    "camera_features": lambda p: camera_features(p, T0),
    "object_targets": lambda p: object_targets(p, R, T, T0),
    "constraint_residual": lambda p: constraint_residual(p, T0, Q[: len(p)], R, T),
    "solve_pose": lambda p: solve_pose(p, T0, Q[: len(p)]),
}


@pytest.mark.parametrize("name", CALLS)
def test_points_are_validated(name):
    f = CALLS[name]
    with pytest.raises(TypeError, match="float32 or float64 array for 'points', got dtype int64"):
        f(np.ones((30, 3), dtype=np.int64))
    with pytest.raises(TypeError, match="complex"):
        f(X.astype(complex))
    with pytest.raises(ValueError, match=r"'points' of shape \(N, 3\), got shape \(30, 2\)"):
        f(X[:, :2])
    with pytest.raises(ValueError, match="at least 3 points in 'points', got 2"):
        f(X[:2])
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite values in 'points', got 1 non-finite"):
        f(bad)
    with pytest.raises(ValueError, match="positive depth"):
        f(X * [1, 1, -1])


@pytest.mark.parametrize("name", ["object_targets", "constraint_residual"])
def test_pose_is_validated(name):
    call = {
        "object_targets": lambda R_, t_: object_targets(X, R_, t_, T0),
        "constraint_residual": lambda R_, t_: constraint_residual(X, T0, Q, R_, t_),
    }[name]
    off = R + 1e-2
    with pytest.raises(ValueError, match=r"'R' to be a rotation matrix, got max \|RᵀR − I\| = .*orthonormalize"):
        call(off, T)
    with pytest.raises(ValueError, match="reflection"):
        call(-R, T)
    with pytest.raises(ValueError, match="finite values in 'R'"):
        call(np.full((3, 3), np.nan), T)
    with pytest.raises(ValueError, match="finite values in 't'"):
        call(R, [0, np.inf, 1])
    with pytest.raises(ValueError, match=r"'t' of shape \(3,\)"):
        call(R, [0, 1])
    call(orthonormalize(off), T)  # the pointer in the message works


def test_reference_point_and_lengths_validated():
    with pytest.raises(ValueError, match="d0 > 0 in 't0'"):
        camera_features(X, [0.0, 0.0, -1.0])
    with pytest.raises(ValueError, match="d0 > 0"):
        object_targets(X, R, T, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"'dabc' of shape \(30, 3\) to match 'points', got shape \(29, 3\)"):
        constraint_residual(X, T0, Q[:29], R, T)
    with pytest.raises(ValueError, match=r"'dabc' of shape \(30, 3\)"):
        solve_pose(X, T0, Q[:29])
    with pytest.raises(ValueError, match="'kind' in"):
        camera_features(X, T0, kind="xyz")


def test_sample_end_to_end_and_tiny_masks():
    depth = np.zeros((40, 50), dtype=np.float32)
    depth[10:20, 10:30] = 0.9
    mask = np.zeros(depth.shape, bool)
    mask[10:20, 10:30] = True
    s = sample(depth, LINEMOD_K, mask, R=np.eye(3), t=[0, 0, 0.9])
    assert s.n_points == 200 and s.inputs.shape == (200, 7) and s.inputs.dtype == np.float32
    assert s.targets.shape == (200, 3) and s.feature_names == geo6d.feature_names()
    np.testing.assert_allclose(s.translation_target + s.t0, [0, 0, 0.9], atol=1e-6)
    s2 = sample(depth, LINEMOD_K, mask, strategy="roi_center_nearest_depth", exact=True)
    assert s2.targets is None and s2.inputs.shape[1] == 8 and s2.t0[2] == np.float32(0.9)
    tiny = np.zeros(depth.shape, bool)
    tiny[10, 10:12] = True
    with pytest.raises(ValueError, match="at least 3 pixels with valid depth in 'mask', got 2"):
        sample(depth, LINEMOD_K, tiny)
    holes = np.zeros(depth.shape, bool)
    holes[0:5, 0:5] = True  # 25 mask pixels, all without depth
    with pytest.raises(ValueError, match=r"got 0 \(mask has 25 pixels"):
        sample(depth, LINEMOD_K, holes)
    with pytest.raises(ValueError, match="both 'R' and 't'"):
        sample(depth, LINEMOD_K, mask, R=np.eye(3))


def test_orthonormalize():
    noisy = R + np.random.default_rng(1).normal(0, 1e-2, (3, 3))
    Rn = orthonormalize(noisy)
    np.testing.assert_allclose(Rn.T @ Rn, np.eye(3), atol=1e-14)
    assert np.linalg.det(Rn) > 0
    # nearest in Frobenius: no other rotation among random perturbations is closer
    from scipy.spatial.transform import Rotation as Rot
    for k in range(20):
        other = Rot.from_rotvec(np.random.default_rng(k).normal(0, 1e-3, 3)).as_matrix() @ Rn
        assert np.linalg.norm(other - noisy) >= np.linalg.norm(Rn - noisy)
    batch = orthonormalize(np.stack([noisy, noisy.astype(np.float32).astype(np.float64)]).astype(np.float32))
    assert batch.shape == (2, 3, 3) and batch.dtype == np.float32
    with pytest.raises(ValueError, match="rank >= 2"):
        orthonormalize(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite values in 'R'"):
        orthonormalize(np.full((3, 3), np.inf))


def test_import_geo6d_is_light():
    code = "import sys, geo6d; print(sorted(m for m in ('torch', 'open3d') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_translation_target_and_recovery_validated():
    from geo6d import recover_translation, translation_target

    with pytest.raises(ValueError, match=r"'t0' of shape \(3,\)"):
        translation_target([0.0, 0.0, 1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="finite values in 'dt'"):
        recover_translation([0.0, np.nan, 1.0], [0.0, 0.0, 1.0])
    with pytest.raises(TypeError, match="complex"):
        translation_target(np.array([1j, 0, 0]), [0.0, 0.0, 1.0])
    assert translation_target(np.array([0, 0, 1], np.float32), [0, 0, 0.5]).dtype == np.float32


@given(st.integers(0, 10_000), st.sampled_from(DTYPES), st.floats(0, 0.1))
def test_rotation_check_agrees_with_numpy(seed, dtype, noise):
    # The compiled (finite, max |RᵀR − I|, det) against numpy's float64 product and LAPACK determinant.
    from geo6d._validate import _rotation_check, rotation_deviation

    rng = np.random.default_rng(seed)
    M = (Rotation.random(random_state=seed).as_matrix() + rng.normal(0, noise, (3, 3))).astype(dtype)
    finite, dev, det = _rotation_check(M)
    M64 = M.astype(np.float64)
    assert finite
    assert dev == pytest.approx(np.abs(M64.T @ M64 - np.eye(3)).max(), rel=1e-12, abs=1e-15)
    assert det == pytest.approx(np.linalg.det(M64), rel=1e-12, abs=1e-15)
    assert rotation_deviation(M) == dev
    i, j = rng.integers(3), rng.integers(3)
    for bad in (np.nan, np.inf, -np.inf):  # the finiteness test is x·0 == 0: NaN for these
        M[i, j] = bad
        assert not _rotation_check(M)[0]
    big = np.finfo(dtype).max  # finite, however large: its products overflow, its finiteness does not
    M[i, j] = big
    finite, dev, _ = _rotation_check(M)
    assert finite and dev >= float(big)  # its square, in float64 (inf for float64)


@pytest.mark.parametrize("dtype", DTYPES)
def test_finite3_flags_each_non_finite_entry(dtype):
    # sample()'s kernel and _pose_check test t with it: t·0 summed, 0 for finite entries however large
    from geo6d._validate import _finite3

    big = np.finfo(dtype).max
    assert _finite3(np.array([big, -big, 0.0], dtype))
    for i in range(3):
        for bad in (np.nan, np.inf, -np.inf):
            t = np.array([0.1, -2.0, 3.0], dtype)
            t[i] = bad
            with np.errstate(invalid="ignore"):  # inf·0 warns as numpy scalars (the JIT-off run)
                assert not _finite3(t)


@pytest.mark.parametrize("dtype", DTYPES)
def test_a_valid_pose_passes_in_the_one_compiled_check(dtype, monkeypatch):
    # pose() checks R and t in one compiled call and runs rotation()/vector3() only to raise: a valid
    # pose, with det R on either side of 1 by rounding, must not reach them (a per-crop saving).
    from geo6d import _validate as V

    def refuse(*args, **kwargs):
        raise AssertionError("pose() took the slow path for a valid pose")

    monkeypatch.setattr(V, "rotation", refuse)
    monkeypatch.setattr(V, "vector3", refuse)
    dets = []
    for seed in range(60):
        R = Rotation.random(random_state=seed).as_matrix().astype(dtype)
        t = np.array([0.1, -0.2, 1.0], dtype)
        Rm, tv = V.pose(R, t, np.dtype(dtype))
        np.testing.assert_array_equal(Rm, R)
        np.testing.assert_array_equal(tv, t)
        dets.append(np.linalg.det(R.astype(np.float64)))
    assert min(dets) < 1 < max(dets)


def _outcome(fn):
    try:
        return ("ok", [a.copy() for a in fn()])
    except (TypeError, ValueError) as exc:
        return (type(exc).__name__, str(exc))


@given(seed=st.integers(0, 2 ** 32 - 1), dtype=st.sampled_from(DTYPES),
       r_case=st.sampled_from(["rotation", "off", "barely", "reflection", "nan", "shape", "int", "list"]),
       t_case=st.sampled_from(["ok", "nan", "inf", "shape", "list"]))
def test_pose_check_in_one_call_equals_rotation_then_vector3(seed, dtype, r_case, t_case):
    """sample()'s one-call pose check (geo6d._validate.pose) accepts exactly what rotation() and
    vector3() accept, returns the same arrays, and raises their errors, R's first."""
    from geo6d import _validate as V

    rng = np.random.default_rng(seed)
    dt = np.dtype(dtype)
    tol = V.ROTATION_TOL[dt]
    R = Rotation.random(random_state=seed).as_matrix()
    if r_case == "off":
        R = R * (1 + 3 * tol)
    elif r_case == "barely":  # within the tolerance: accepted by both
        R = R * (1 + 0.3 * tol)
    elif r_case == "reflection":
        R = -R
    elif r_case == "nan":
        R[rng.integers(3), rng.integers(3)] = np.nan
    elif r_case == "shape":
        R = R[:2]
    elif r_case == "int":
        R = np.eye(3, dtype=np.int64)
    elif r_case == "list":
        R = R.tolist()
    t = rng.normal(size=3)
    if t_case in ("nan", "inf"):
        t[rng.integers(3)] = np.nan if t_case == "nan" else np.inf
    elif t_case == "shape":
        t = t[:2]
    elif t_case == "list":
        t = t.tolist()
    one = _outcome(lambda: V.pose(R, t, dt))
    two = _outcome(lambda: (V.rotation(R, "R", dt), V.vector3(t, "t", dt)))
    assert one[0] == two[0] and (one[1] == two[1] if one[0] != "ok" else True)
    if one[0] == "ok":
        for a, b in zip(one[1], two[1]):
            assert a.dtype == b.dtype == dt
            np.testing.assert_array_equal(a, b)
