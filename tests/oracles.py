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


def uncertainty_tail_naive(P, pk, S, B, wrr, wpp, Wsum, n_pos, t, var_sum, eps, ulps=64):
    """numpy twin of geo6d.constraints._uncertainty's algebra after its sums (the implementation
    before the compiled one, issue 20): (cov, rotation_se, translation_se, rotation_bias,
    translation_bias, sigma)."""
    ROUNDING_ULPS = ulps

    def _skew(p):
        return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])

    dof = 3 * n_pos - 6
    e64 = ROUNDING_ULPS * float(np.finfo(np.float64).eps)
    sq = wrr + Wsum * (e64 * (1.0 + float(np.sqrt(wpp / Wsum)))) ** 2
    H = np.trace(P) * np.eye(3) - P
    if t is None:
        B = B[:3, :3]
    else:
        px = _skew(pk)
        H6 = np.zeros((6, 6))
        H6[:3, :3], H6[:3, 3:], H6[3:, :3], H6[3:, 3:] = H, -px, px, S * np.eye(3)
        H = H6
    m = H.shape[0]
    lam = np.linalg.eigvalsh(H)
    cov = np.full((6, 6), np.nan)
    sigma = float(np.sqrt(sq / dof)) if dof > 0 else float("inf")
    if not (lam[0] > 0 and dof > 0):
        cov[:m, :m] = np.inf
        return cov, float("inf"), float("inf") if t is not None else float("nan"), float("inf"), \
            float("inf") if t is not None else float("nan"), sigma
    Hi = np.linalg.inv(H)
    floor = sq - wrr  # the rounding floor's share of sq
    cov[:m, :m] = (Hi @ B @ Hi) * (3 * n_pos / dof) + (floor / dof) * Hi

    def se(*blocks):  # sqrt λmax of each symmetrised block, in one eigvalsh call
        sym = np.stack(blocks)
        top = np.linalg.eigvalsh(0.5 * (sym + sym.transpose(0, 2, 1)))[:, -1]
        return [float(np.sqrt(max(v, 0.0))) for v in top.tolist()]

    if t is None:
        return cov, se(cov[:3, :3])[0], float("nan"), sq / lam[0] + e64 * lam[-1] / lam[0], float("nan"), sigma
    tn = float(np.linalg.norm(t))
    Dg = np.array([1.0, 1.0, 1.0, tn, tn, tn])
    lam = np.linalg.eigvalsh(H * np.outer(Dg, Dg))
    rot_se, t_se = se(cov[:3, :3], cov[3:, 3:])
    if not lam[0] > 0:
        return cov, rot_se, t_se, float("inf"), float("inf"), sigma
    eiv = sq / lam[0]
    rnd = ROUNDING_ULPS * eps * lam[-1] / lam[0]
    rel = eiv + rnd + var_sum * tn * tn / lam[0]
    return cov, rot_se, t_se, rel, rel * tn, sigma
