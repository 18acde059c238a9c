"""geo6d.sample at its smallest crop and with a mask of the wrong shape (issue 23): exactly three
valid pixels (MIN_POINTS), hand-worked through the pinhole back-projection, their mean as t0, and the
inputs / targets of tests/oracles.py's numpy twins."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import geo6d
from oracles import features_naive, targets_naive

K = np.array([[500.0, 0.0, 32.0], [0.0, 510.0, 24.0], [0.0, 0.0, 1.0]])
PIXELS = ((10, 5, 0.8), (40, 30, 0.9), (20, 44, 1.1))  # (u, v, depth m)


def _frame(dtype):
    d = np.zeros((48, 64), dtype)
    m = np.zeros((48, 64), bool)
    for u, v, z in PIXELS:
        d[v, u], m[v, u] = z, True
    return d, m


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_three_valid_pixels_are_a_crop(dtype):
    d, m = _frame(dtype)
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix().astype(dtype)
    t = np.array([0.01, -0.02, 0.9], dtype)
    s = geo6d.sample(d, K.astype(dtype), m, R=R, t=t)
    # ((u − cx) d / fx, (v − cy) d / fy, d), row-major pixel order
    want = np.array([((u - 32.0) * z / 500.0, (v - 24.0) * z / 510.0, z)
                     for u, v, z in sorted(PIXELS, key=lambda p: (p[1], p[0]))])
    rtol = 4 * np.finfo(dtype).eps  # a product and a quotient of rounded inputs
    np.testing.assert_allclose(s.points, want, rtol=rtol, atol=0)
    np.testing.assert_allclose(s.t0, want.mean(axis=0), rtol=4 * rtol, atol=0)
    x = np.asarray(s.points, np.float64)
    t0 = np.asarray(s.t0, np.float64)
    # the features and targets of the crop, by the numpy twins (relative to their largest entry: ε of the dtype)
    f = features_naive(x, t0)
    np.testing.assert_allclose(s.inputs, f, rtol=0, atol=64 * np.finfo(dtype).eps * np.abs(f).max())
    q = targets_naive(x, R.astype(np.float64), t.astype(np.float64), t0)
    np.testing.assert_allclose(s.targets, q, rtol=0, atol=64 * np.finfo(dtype).eps * np.abs(q).max())
    m[PIXELS[1][1], PIXELS[1][0]] = False
    with pytest.raises(ValueError, match="expected at least 3 pixels with valid depth in 'mask', got 2"):
        geo6d.sample(d, K.astype(dtype), m)


@pytest.mark.parametrize("shape", [(48, 63), (47, 64), (64, 48)])
def test_a_bool_mask_of_another_shape_is_refused(shape):
    d, _ = _frame(np.float64)
    m = np.zeros(shape, bool)
    m[:3, :3] = True
    with pytest.raises(ValueError, match=r"expected 'mask' of the depth's shape \(48, 64\)"):
        geo6d.sample(d, K, m)
