"""Slow, readable numpy twins (``_naive``) of the numba kernels: the test oracles.

Each is written straight from the formula in docs/design.md, independently of the
library's kernels, and used only to check them.
"""
from __future__ import annotations

import numpy as np


def backproject_naive(depth, K, mask, scale):
    pts, pix = [], []
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for v in range(depth.shape[0]):
        for u in range(depth.shape[1]):
            d = float(depth[v, u]) * scale
            if mask[v, u] and np.isfinite(d) and d > 0:
                pts.append(((u - cx) * d / fx, (v - cy) * d / fy, d))
                pix.append((u, v))
    return np.array(pts, dtype=np.float64).reshape(-1, 3), np.array(pix, dtype=np.int64).reshape(-1, 2)


def features_naive(x, t0, exact=False):
    x = x.astype(np.float64)
    d = x[:, 2:3]
    d0 = t0[2]
    cols = [x[:, 0:1] / d - t0[0] / d0, x[:, 1:2] / d - t0[1] / d0, d - d0, d * d0,
            t0[0] / (d * d0), t0[1] / (d * d0), t0[2] / (d * d0)]
    if exact:
        cols.append((d - d0) / (d * d0))
    return np.hstack(cols)


def targets_naive(x, R, t, t0):
    x = x.astype(np.float64)
    a = np.array([R.T @ (xi - t) for xi in x])
    a0 = R.T @ (t0 - t)
    return a / x[:, 2:3] - a0 / t0[2]


def residual_naive(x, t0, q, R, t):
    x = x.astype(np.float64)
    out = []
    for xi, qi in zip(x, q):
        u = np.array([xi[0] / xi[2] - t0[0] / t0[2], xi[1] / xi[2] - t0[1] / t0[2], 0.0])
        kappa = (xi[2] - t0[2]) / (xi[2] * t0[2])
        out.append(u - (R @ qi - kappa * t))
    return np.array(out)


def solve_pose_naive(x, t0, q, w=None, kappa_variance=None):
    """Brute-force check of the closed form: minimise over R by SVD of the
    t-eliminated normal equations, written with explicit stacked matrices.

    With ``kappa_variance`` the corrected score ``Σ w ‖R q − κ t − u‖² − ‖t‖² Σ w var κ``
    (geo6d.robust): the same elimination with ``S' = S − Σ w var κ`` in M and in t."""
    x = x.astype(np.float64)
    n = len(x)
    w = np.ones(n) if w is None else w
    kappa = (x[:, 2] - t0[2]) / (x[:, 2] * t0[2])
    u = np.stack([x[:, 0] / x[:, 2] - t0[0] / t0[2], x[:, 1] / x[:, 2] - t0[1] / t0[2], np.zeros(n)], 1)
    S = np.sum(w * kappa**2)
    if kappa_variance is not None:
        S = S - sum(w[i] * kappa_variance[i] for i in range(n))
    M = sum(w[i] * np.outer(q[i], u[i]) for i in range(n))
    M -= np.outer((w * kappa) @ q, (w * kappa) @ u) / S
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1, 1, np.linalg.det(Vt.T @ U.T)])
    R = Vt.T @ D @ U.T
    t = sum(w[i] * kappa[i] * (R @ q[i] - u[i]) for i in range(n)) / S
    return R, t


def uncertainty_sums_naive(x, t0, q, w, R, t):
    """The sums of the solver's uncertainty (docs/design.md §5), point by point with explicit
    Jacobians: p = R q, r = p − κ t − u, J = [−[p]×, −κ I], g = Jᵀ r; returns
    (Σ w p pᵀ, Σ w κ p, Σ w κ², Σ w² g gᵀ, Σ w ‖r‖², Σ w ‖p‖²)."""
    P, pk, B = np.zeros((3, 3)), np.zeros(3), np.zeros((6, 6))
    S = wrr = wpp = 0.0
    for xi, qi, wi in zip(x.astype(np.float64), q.astype(np.float64), w):
        kappa = (xi[2] - t0[2]) / (xi[2] * t0[2])
        u = np.array([xi[0] / xi[2] - t0[0] / t0[2], xi[1] / xi[2] - t0[1] / t0[2], 0.0])
        p = R @ qi
        r = p - kappa * t - u
        px = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
        J = np.hstack([-px, -kappa * np.eye(3)])
        g = J.T @ r
        P += wi * np.outer(p, p)
        pk += wi * kappa * p
        S += wi * kappa**2
        B += wi**2 * np.outer(g, g)
        wrr += wi * r @ r
        wpp += wi * p @ p
    return P, pk, S, B, wrr, wpp
