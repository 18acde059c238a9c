"""Symmetry discretisation (bop_toolkit's rule), units, composition and the real LM-O symmetries."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from geo6d.readers.images import DataFileError
from geo6d.readers.symmetry import continuous_steps, is_symmetric, symmetric_poses, symmetry_transforms

LMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"


@settings(max_examples=40, deadline=None)
@given(st.floats(min_value=0.003, max_value=1.0))
def test_step_count_is_the_smallest_meeting_the_travel_bound(step):
    # A vertex at half the diameter from the axis travels (2π/n)(D/2) per step; it must be ≤ step·D.
    n = continuous_steps(step)
    assert (2 * math.pi / n) * 0.5 <= step + 1e-12
    assert n == 1 or (2 * math.pi / (n - 1)) * 0.5 > step - 1e-12


def test_step_validated():
    for bad in (0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="max_sym_disc_step"):
            continuous_steps(bad)


def test_no_symmetry_gives_identity_only():
    T = symmetry_transforms({"diameter": 100.0})
    assert T.shape == (1, 4, 4)
    np.testing.assert_array_equal(T[0], np.eye(4))
    assert not is_symmetric({"diameter": 100.0})
    assert is_symmetric({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})


def test_discrete_translation_converted_to_metres():
    sym = [-1, 0, 0, 2.0, 0, -1, 0, -4.0, 0, 0, 1, 6.0, 0, 0, 0, 1]  # 180° about z, t in mm
    T = symmetry_transforms({"symmetries_discrete": [sym]})
    assert T.shape == (2, 4, 4)
    np.testing.assert_allclose(T[1, :3, 3], [0.002, -0.004, 0.006], rtol=1e-15)
    np.testing.assert_allclose(T[1, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)


def test_continuous_matches_scipy_rotations_about_an_offset_axis():
    axis, offset_mm = np.array([1.0, 2.0, 2.0]), np.array([10.0, -5.0, 3.0])
    T = symmetry_transforms({"symmetries_continuous": [{"axis": axis.tolist(), "offset": offset_mm.tolist()}]},
                            max_sym_disc_step=0.1)
    n = math.ceil(math.pi / 0.1)
    assert T.shape == (n, 4, 4)
    o = offset_mm * 1e-3
    for i in range(n):
        R = Rotation.from_rotvec(axis / 3.0 * (2 * math.pi * i / n)).as_matrix()
        np.testing.assert_allclose(T[i, :3, :3], R, atol=1e-14)
        np.testing.assert_allclose(T[i, :3, 3], o - R @ o, atol=1e-15)
        # the axis line through the offset is fixed point-wise
        np.testing.assert_allclose(T[i, :3, :3] @ (o + 0.3 * axis) + T[i, :3, 3], o + 0.3 * axis, atol=1e-14)


def _cylinder(n=4000, r=0.04, h=0.1, seed=0):
    rng = np.random.default_rng(seed)
    phi, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, h, n)
    return np.c_[r * np.cos(phi), r * np.sin(phi), z]


def test_discrete_times_continuous_maps_a_cylinder_onto_itself():
    # Cylinder about z, z ∈ [0, h]: flip (180° about x, then +h in z) × continuous turns about z.
    h = 0.1
    info = {"symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, h * 1e3, 0, 0, 0, 1]],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    T = symmetry_transforms(info, max_sym_disc_step=0.2)
    n = math.ceil(math.pi / 0.2)
    assert T.shape == (2 * n, 4, 4)
    np.testing.assert_array_equal(T[0], np.eye(4))
    pts = _cylinder(h=h)
    for Tk in T:
        q = pts @ Tk[:3, :3].T + Tk[:3, 3]
        np.testing.assert_allclose(np.hypot(q[:, 0], q[:, 1]), 0.04, atol=1e-12)
        assert q[:, 2].min() > -1e-12 and q[:, 2].max() < h + 1e-12
    # the set is the product {C_j ∘ D_i} computed independently with scipy
    flip = Rotation.from_euler("x", 180, degrees=True)
    expect = [Rotation.from_euler("z", 360.0 * j / n, degrees=True) * d
              for d in (Rotation.identity(), flip) for j in range(n)]
    for Tk, E in zip(T, expect):
        np.testing.assert_allclose(Tk[:3, :3], E.as_matrix(), atol=1e-12)
    # all are proper rotations
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)


def test_symmetric_poses_compose_with_the_gt():
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=4).as_matrix()
    t = np.array([0.1, -0.05, 0.8])
    T = symmetry_transforms({"symmetries_continuous": [{"axis": [0, 1, 0], "offset": [5, 0, 0]}]}, 0.3)
    Rs, ts = symmetric_poses(R, t, T)
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R, t
    pts = rng.normal(size=(20, 3))
    for k in range(len(T)):
        M = G @ T[k]
        np.testing.assert_allclose(Rs[k], M[:3, :3], atol=1e-14)
        np.testing.assert_allclose(ts[k], M[:3, 3], atol=1e-14)
        np.testing.assert_allclose(pts @ Rs[k].T + ts[k], (pts @ T[k, :3, :3].T + T[k, :3, 3]) @ R.T + t,
                                   atol=1e-13)
    Rs32, ts32 = symmetric_poses(R.astype(np.float32), t.astype(np.float32), T)
    assert Rs32.dtype == np.float32 and ts32.dtype == np.float32
    with pytest.raises(ValueError, match="symmetries"):
        symmetric_poses(R, t, np.eye(3))


@pytest.mark.parametrize("info, match", [
    ({"symmetries_discrete": [[1, 0, 0]]}, r"symmetries_discrete\[0\].*16"),
    ({"symmetries_discrete": [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]]}, "last row"),
    ({"symmetries_discrete": [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}, "proper rotation"),
    ({"symmetries_discrete": [[-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}, "proper rotation"),
    ({"symmetries_continuous": [{"axis": [0, 0, 1]}]}, r"symmetries_continuous\[0\].*offset"),
    ({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}, "non-zero axis"),
])
def test_malformed_symmetries_named(info, match):
    with pytest.raises(DataFileError, match=match):
        symmetry_transforms(info, path="models_info.json", obj_id=7)


@pytest.mark.skipif(not (LMO / "models_eval" / "models_info.json").is_file(), reason="real LM-O data absent")
def test_lmo_symmetries_map_the_models_onto_themselves():
    from geo6d.readers.bop import BopDataset

    ds = BopDataset(LMO, models_dir="models_eval", mask_dir="mask_visib_derived")
    for oid in (10, 11):  # eggbox, glue: one discrete 180° symmetry each
        m = ds.model(oid)
        assert m.symmetric and m.symmetries.shape == (2, 4, 4)
        S = m.symmetries[1]
        assert np.max(np.abs(S[:3, :3].T @ S[:3, :3] - np.eye(3))) < 1e-12
        raw = np.reshape(ds.models_info[oid]["symmetries_discrete"][0], (4, 4))
        np.testing.assert_allclose(S[:3, 3], raw[:3, 3] * 1e-3, rtol=1e-12)  # mm → m
        tree = cKDTree(m.points)
        d_sym, _ = tree.query(m.points @ S[:3, :3].T + S[:3, 3])
        # nearest-vertex distances after the symmetry: 95th percentile 4.4 / 3.8 mm (≈2 mm vertex spacing);
        # controls that are not symmetries (both are ≈180° about z): 180° about x, 90° about z
        assert np.rad2deg(Rotation.from_matrix(S[:3, :3]).magnitude()) > 175
        p95 = np.percentile(d_sym, 95)
        assert np.median(d_sym) < 2.5e-3 and p95 < 6e-3, (oid, p95)
        for ctrl in (Rotation.from_euler("x", 180, degrees=True), Rotation.from_euler("z", 90, degrees=True)):
            d_ctrl, _ = tree.query(m.points @ ctrl.as_matrix().T)
            assert np.percentile(d_ctrl, 95) > 2 * p95
    for oid in (1, 5, 6, 8, 9, 12):
        assert not ds.model(oid).symmetric and ds.model(oid).symmetries.shape == (1, 4, 4)
