"""The error models behind every verification tolerance (docs/design.md §10), written independently of geo6d.

Each function returns a bound with the formula that made it (:class:`Bound`), for the report.

* **Float64 rendering** (:func:`position_error`).  The crops are rendered with
  ``float64_hits=True``: every hit is re-intersected with its triangle in float64, so the
  observed point ``x_i`` and its object point ``a_i`` disagree (``x_i ≠ R a_i + t``) by at
  most ``δ_i = C_HIT·ε64·‖x_i‖/|cos θ_i|`` (a ray-triangle intersection is a ratio of triple
  products, each good to a few ε; its position along the ray is ill-conditioned by
  ``1/|cos θ|`` at incidence θ), plus ``log2(N)·ε64·max‖x‖`` for the crop means.  The library's
  chain is then checked against float64 rounding, not against a number fitted to one machine.
* **Float32 distances** (:func:`mesh_distance_bound`): Open3D's ``compute_distance`` is float32,
  and its closest-point test (barycentric regions from products of dot products) loses accuracy
  on slivers: ``C_F32·ε32·max‖a‖·α²`` on top of δ, α the mesh's largest edge / altitude ratio
  (:func:`sliver_ratio`; 20 for the 32-gon cylinder's sides, 3-4 for the other objects).
* **First-order least squares** (:func:`first_order`): a pose fitted to data whose residual
  at the true pose is ``r0`` moves by ``δp = −J⁺ r0`` to first order (J: the problem's Jacobian
  at the true pose, built here with numpy); the solver's error must match it within
  ``FIRST_ORDER_SLACK`` relative plus the second-order term and the solve's rounding
  ``C_SOLVE·ε64·cond(J)``.  ``r0`` is the residual the *added depth noise* makes (the data's
  residual minus that of the same pixels' noise-free depth, both known to the renderer), so no
  statistical margin is needed, the solver's errors-in-variables bias is inside it, and a wrong
  annotation or camera model is not: it must show as an error beyond the bound.  What the
  float64 rendering leaves enters as ``‖J⁺‖·‖b‖`` with ``b_i`` the per-point bounds above.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["EPS64", "EPS32", "Bound", "position_error", "incidence_cos", "identity_residual_bound",
           "targets_bound", "identity_residual_bounds", "projection_bound", "mesh_distance_bound", "first_order", "FirstOrder",
           "identity_jacobian", "registration_jacobian", "sliver_ratio", "C_HIT", "C_EVAL", "C_F32", "C_SOLVE",
           "FIRST_ORDER_SLACK", "kabsch_bound"]

EPS64 = float(np.finfo(np.float64).eps)
EPS32 = float(np.finfo(np.float32).eps)
#: Rounding steps of one float64 ray-triangle intersection (cross and dot products, one division) and of
#: moving the triangle into the camera frame (measured: at most 18.5 ε·‖x‖/|cos θ| over 100 renders).
C_HIT = 32.0
#: Rounding steps of evaluating one of geo6d's per-point formulas (a handful of products and sums each).
C_EVAL = 16.0
#: Rounding steps of Open3D's float32 point-to-triangle distance (the query and vertices cast to float32).
C_F32 = 8.0
#: Rounding steps of a closed-form solve, per unit of the condition number (moments over N points, SVD).
C_SOLVE = 1e3
#: Relative slack between a solver's error and its first-order prediction: the second-order
#: terms of a rotation (|δθ|² |q|) are far below it wherever the prediction is under ~1e-2.
FIRST_ORDER_SLACK = 0.25


class Bound(NamedTuple):
    """A tolerance and the formula it came from."""

    value: float
    formula: str


def incidence_cos(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """|cos θ_i| between each viewing ray (camera centre → point) and the surface normal."""
    ray = points / np.linalg.norm(points, axis=1, keepdims=True)
    return np.abs(np.einsum("ni,ni->n", ray, normals))


def position_error(points: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """(N,) δ_i, metres: how far the float64 hit ``x_i`` may lie from ``R a_i + t`` (module docstring)."""
    norm = np.linalg.norm(points, axis=1)
    n = max(len(points), 2)
    return EPS64 * (C_HIT * norm / np.maximum(cos, 1e-300) + math.log2(n) * norm.max())


def identity_residual_bounds(points: np.ndarray, t: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(N,) bounds on ``|constraint_residual|_i`` at the GT pose: r = R q − κ t − u moves by ``δ/d`` through u
    and q and by ``‖t‖δ/d²`` through κ, and its evaluation rounds at ``C_EVAL·ε64·(1 + ‖t‖/d)`` (|u|, |q|, |κ t| ≲ 1)."""
    d = points[:, 2]
    tn = float(np.linalg.norm(t))
    return delta / d * (2.0 + tn / d) + C_EVAL * EPS64 * (1.0 + tn / d)


def identity_residual_bound(points: np.ndarray, t: np.ndarray, delta: np.ndarray) -> Bound:
    """The largest of :func:`identity_residual_bounds`, with its formula."""
    return Bound(float(np.max(identity_residual_bounds(points, t, delta))),
                 "max_i δ_i/d_i·(2 + ‖t‖/d_i) + C_EVAL·ε64·(1 + ‖t‖/d_i)")


def targets_bound(points: np.ndarray, t: np.ndarray, delta: np.ndarray) -> Bound:
    """Bound on ``|object_targets(GT) − (a_i/d_i − ā/d_0)|``: Rᵀ(x − t)/d differs from a/d by δ/d (and the
    reference term by the mean's δ), plus evaluation rounding ``C_EVAL·ε64·(‖x‖ + ‖t‖)/d``."""
    d = points[:, 2]
    tn = float(np.linalg.norm(t))
    norm = np.linalg.norm(points, axis=1)
    val = float(np.max(2.0 * delta / d + C_EVAL * EPS64 * (norm + tn) / d))
    return Bound(val, "max_i 2δ_i/d_i + C_EVAL·ε64·(‖x_i‖ + ‖t‖)/d_i")


def projection_bound(points: np.ndarray, K: np.ndarray, delta: np.ndarray) -> Bound:
    """Bound on ``|project(R a + t) − (u, v)|`` in pixels: a point error δ moves the pixel by at most
    ``f δ/d·(1 + ‖(x, y)‖/d)``; evaluation rounds at ``C_EVAL·ε64·(f ‖x‖/d + |c|)``."""
    d = points[:, 2]
    f = float(max(K[0, 0], K[1, 1]))
    c = float(max(abs(K[0, 2]), abs(K[1, 2])))
    lateral = np.linalg.norm(points[:, :2], axis=1) / d
    val = float(np.max(f * delta / d * (1.0 + lateral) + C_EVAL * EPS64 * (f * (1.0 + lateral) + c)))
    return Bound(val, "max_i f·δ_i/d_i·(1 + ‖(x_i, y_i)‖/d_i) + C_EVAL·ε64·(f·(1 + ‖(x_i, y_i)‖/d_i) + |c|)")


def sliver_ratio(vertices: np.ndarray, faces: np.ndarray) -> float:
    """α: the largest ratio of a triangle's longest edge to its altitude over it."""
    v = vertices[faces]
    e = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], 1)
    L = np.linalg.norm(e, axis=2).max(1)
    area = 0.5 * np.linalg.norm(np.cross(e[:, 0], e[:, 2]), axis=1)
    return float(np.max(L * L / np.maximum(2 * area, 1e-300)))


def mesh_distance_bound(object_points: np.ndarray, delta: np.ndarray, alpha: float) -> Bound:
    """Bound on Open3D's float32 point-to-mesh distance of a point on the mesh, metres."""
    val = float(C_F32 * EPS32 * np.linalg.norm(object_points, axis=1).max() * alpha**2 + delta.max())
    return Bound(val, "C_F32·ε32·max‖a_i‖·α² + max δ_i, α the mesh's largest edge/altitude ratio")


def _skew_rows(p: np.ndarray) -> np.ndarray:
    """(N, 3, 3) [p_i]×."""
    z = np.zeros(len(p))
    return np.stack([np.stack([z, -p[:, 2], p[:, 1]], 1), np.stack([p[:, 2], z, -p[:, 0]], 1),
                     np.stack([-p[:, 1], p[:, 0], z], 1)], 1)


def identity_jacobian(points: np.ndarray, t0: np.ndarray, dabc: np.ndarray, R: np.ndarray, t: np.ndarray):
    """(J (3N, 6), r0 (3N,)) of ``r_i = exp([θ]×) R q_i − κ_i t − u_i`` at (R, t), θ left-multiplied."""
    d, d0 = points[:, 2], t0[2]
    kappa = (d - d0) / (d * d0)
    u = np.stack([points[:, 0] / d - t0[0] / d0, points[:, 1] / d - t0[1] / d0, np.zeros(len(d))], 1)
    p = dabc @ R.T
    r0 = p - kappa[:, None] * t - u
    J = np.concatenate([-_skew_rows(p), -kappa[:, None, None] * np.eye(3)[None]], axis=2)
    return J.reshape(-1, 6), r0.reshape(-1)


def registration_jacobian(src: np.ndarray, dst: np.ndarray, R: np.ndarray, t: np.ndarray):
    """(J (3N, 6), r0 (3N,)) of ``r_i = exp([θ]×) R a_i + t − x_i`` at (R, t)."""
    p = src @ R.T
    r0 = p + t - dst
    J = np.concatenate([-_skew_rows(p), np.broadcast_to(np.eye(3), (len(p), 3, 3))], axis=2)
    return J.reshape(-1, 6), r0.reshape(-1)


class FirstOrder(NamedTuple):
    """A solver's first-order error prediction: rotation (radians) and translation (metres) bounds."""

    rotation: float
    translation: float
    predicted_rotation: float
    predicted_translation: float
    condition: float


FIRST_ORDER_FORMULA = ("(1 + s)·‖δp₁‖ + ‖δp₁‖²·‖J⁺‖‖J‖ + ‖J⁺‖·‖b‖ + C_SOLVE·ε64·cond(J)·(1 + ‖t‖), "
                       "δp₁ = −J⁺ r_noise (J: the problem at the GT pose, r_noise: the residual the added depth "
                       "noise makes there), b: the rounding model's per-point residual bounds, s = FIRST_ORDER_SLACK")


def first_order(J: np.ndarray, r0: np.ndarray, t: np.ndarray, r_model: float = 0.0) -> FirstOrder:
    """Bounds on the rotation and translation errors of the least-squares fit of ``r0 + J δp``
    (module docstring); the second-order allowance is ``‖δp₁‖²·cond(J)``.  ``r_model`` bounds the
    norm of a residual left out of ``r0`` (rendering rounding: ``sqrt Σ b_i²``), added as ``‖J⁺‖ r_model``."""
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    dp = -(Vt.T @ ((U.T @ r0) / sv)) if sv[-1] > 0 else np.full(6, np.inf)
    rot, tr = float(np.linalg.norm(dp[:3])), float(np.linalg.norm(dp[3:]))
    full = float(np.linalg.norm(dp))
    second = full * full * cond
    floor = C_SOLVE * EPS64 * cond * (1.0 + float(np.linalg.norm(t))) + (r_model / sv[-1] if sv[-1] > 0 else np.inf)
    slack = 1.0 + FIRST_ORDER_SLACK
    return FirstOrder(slack * rot + second + floor, slack * tr + second + floor, rot, tr, cond)


def kabsch_bound(src: np.ndarray, dst: np.ndarray, t: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Rounding bound of a float64 Kabsch / Umeyama solve: ``C_SOLVE·ε64·(σ1/(σ2 + σ3))·(1 + ‖t‖)`` of the
    (weighted) cross-covariance of the centred point sets (Kabsch's sensitivity to a perturbation of it)."""
    w = np.ones(len(src)) if weights is None else weights
    wn = w / w.sum()
    sc, dc = src - wn @ src, dst - wn @ dst
    sv = np.linalg.svd((sc * wn[:, None]).T @ dc, compute_uv=False)
    gap = sv[1] + sv[2]
    cond = float(sv[0] / gap) if gap > 0 else float("inf")
    return C_SOLVE * EPS64 * cond * (1.0 + float(np.linalg.norm(t)))


KABSCH_FORMULA = "C_SOLVE·ε64·σ1/(σ2 + σ3)·(1 + ‖t‖), σ the singular values of the weighted cross-covariance"
