"""MSPD with a skewed camera (K[0, 1] ≠ 0, issue 23), against a projection written here:
``π(K, X) = (K X)_{1,2} / (K X)_3``, a min over the symmetric GT poses of a max over the points."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geo6d.metrics import bop19


def _project(K, X):
    h = X @ K.T
    return h[:, :2] / h[:, 2:3]


def _mspd_oracle(Re, te, Rg, tg, pts, syms, K):
    est = _project(K, pts @ Re.T + te)
    return min(np.linalg.norm(est - _project(K, pts @ (Rg @ S[:3, :3]).T + Rg @ S[:3, 3] + tg), axis=1).max()
               for S in syms)


def test_skew_moves_u_by_s_y_over_z_hand_worked():
    # one point at the origin, GT at t = (0, 0, 1), the estimate 1 cm lower (y): the pixel moves by
    # (s·0.01, fy·0.01)/1, so MSPD = 0.01·sqrt(s² + fy²): 5 px with s = 300, fy = 400 (a 3-4-5 triangle)
    K = np.array([[500.0, 300.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    p = np.zeros((1, 3))
    e = bop19.mspd(np.eye(3), [0.0, 0.01, 1.0], np.eye(3), [0.0, 0.0, 1.0], p, np.eye(4)[None], K)
    assert e == pytest.approx(5.0, rel=1e-12)
    # an x offset is not touched by the skew: fx·0.01 = 5 px
    e = bop19.mspd(np.eye(3), [0.01, 0.0, 1.0], np.eye(3), [0.0, 0.0, 1.0], p, np.eye(4)[None], K)
    assert e == pytest.approx(5.0, rel=1e-12)
    # without skew the y offset is fy·0.01 = 4 px: the skew is read
    K0 = K.copy()
    K0[0, 1] = 0.0
    e = bop19.mspd(np.eye(3), [0.0, 0.01, 1.0], np.eye(3), [0.0, 0.0, 1.0], p, np.eye(4)[None], K0)
    assert e == pytest.approx(4.0, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_skewed_batch_with_symmetries_against_the_projection_written_here(seed):
    """A batch of poses, one skewed K per pose, a two-fold symmetry: every MSPD is the oracle's.
    Error model: a few float64 roundings of pixel coordinates ≲ 1e3 px: 1e-9 px."""
    rng = np.random.default_rng(seed)
    B = 5
    pts = rng.uniform(-0.04, 0.04, (60, 3))
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    flip[:3, 3] = [0.0, 0.0, 0.002]
    syms = np.stack([np.eye(4), flip])
    Rg = Rotation.random(B, random_state=seed).as_matrix()
    tg = np.c_[rng.uniform(-0.1, 0.1, (B, 2)), rng.uniform(0.6, 1.2, B)]
    Re = (Rotation.from_rotvec(rng.normal(0.0, 0.05, (B, 3))) * Rotation.from_matrix(Rg)).as_matrix()
    te = tg + rng.normal(0.0, 0.01, (B, 3))
    Re[1] = Rg[1] @ flip[:3, :3]  # one estimate is the GT seen through its symmetry
    te[1] = Rg[1] @ flip[:3, 3] + tg[1]
    K = np.stack([np.array([[rng.uniform(450, 650), rng.uniform(-80, 80), rng.uniform(300, 340)],
                            [0.0, rng.uniform(450, 650), rng.uniform(220, 260)], [0.0, 0.0, 1.0]]) for _ in range(B)])
    got = bop19.mspd(Re, te, Rg, tg, pts, syms, K)
    want = [_mspd_oracle(Re[b], te[b], Rg[b], tg[b], pts, syms, K[b]) for b in range(B)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert got[1] < 1e-9 and min(np.delete(got, 1)) > 1.0
    # one (3, 3) K for the whole batch is that K for every pose
    one = bop19.mspd(Re, te, Rg, tg, pts, syms, K[2])
    np.testing.assert_allclose(one, [_mspd_oracle(Re[b], te[b], Rg[b], tg[b], pts, syms, K[2]) for b in range(B)],
                               rtol=0, atol=1e-9)
