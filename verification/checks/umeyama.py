"""Check group ``umeyama``: the closed form against exact answers and independent solvers.

Exact similarity recovery (batched, weighted), coplanar points, scipy's
``Rotation.align_vectors`` (an independent Kabsch) on noisy weighted and on
mirrored data, batch = loop, degenerate inputs (raise, or flag with finite
values and det +1), and Open3D's ``TransformationEstimationPointToPoint``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..bounds import KABSCH_FORMULA, Bound, kabsch_bound
from ..icp import o3d_point_to_point
from ..report import Row
from ..umeyama import umeyama
from .rows import bounded_row

__all__ = ["check_umeyama", "random_problems", "Problems"]


class Problems(NamedTuple):
    """B similarity problems ``dst_b = s_b R_b src_b + t_b`` (exact: no noise added)."""

    src: np.ndarray  # (B, N, 3)
    dst: np.ndarray  # (B, N, 3)
    R: np.ndarray  # (B, 3, 3)
    t: np.ndarray  # (B, 3)
    s: np.ndarray  # (B,)


def random_problems(rng, B: int, N: int, scale: bool = False, planar: bool = False) -> Problems:
    """B random problems of N points: rotations uniform on SO(3), ``t ~ N(0, 0.5 m)``, ``src ~ N(0, 10 cm)``,
    ``s ~ U(0.5, 2)`` with ``scale`` (else 1), ``src`` in the plane z = 0 with ``planar``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.random(B, random_state=int(rng.integers(2**31))).as_matrix()
    t = rng.normal(0, 0.5, (B, 3))
    s = rng.uniform(0.5, 2.0, B) if scale else np.ones(B)
    src = rng.normal(0, 0.1, (B, N, 3))
    if planar:
        src[..., 2] = 0.0
    dst = s[:, None, None] * np.einsum("bij,bnj->bni", R, src) + t[:, None]
    return Problems(src, dst, R, t, s)


def check_umeyama(rng) -> list[Row]:
    """The ``umeyama`` rows; every random choice from ``rng`` (a numpy Generator)."""
    from scipy.spatial.transform import Rotation

    rows = []
    # Exact recovery, batched, with scale and weights.
    B, N = 400, 30
    src, dst, R, t, s = random_problems(rng, B, N, scale=True)
    w = rng.uniform(0.1, 1.0, (B, N))
    res = umeyama(src, dst, with_scale=True, weights=w)

    def bound(b, k=1.0, sc=None, dt=None, ww=None):
        return Bound(k * kabsch_bound(src[b] if sc is None else sc, dst[b] if dt is None else dt, t[b],
                                      None if ww is None else ww), f"{k:g}× " + KABSCH_FORMULA if k != 1 else KABSCH_FORMULA)

    pairs = [(max(np.abs(res.R[b] - R[b]).max(), np.abs(res.t[b] - t[b]).max(), abs(res.scale[b] - s[b])),
              bound(b, ww=w[b])) for b in range(B)]
    rows.append(bounded_row("umeyama", "exact similarity recovered (batched, weighted): max |ΔR|,|Δt|,|Δs|", pairs, ""))
    # Coplanar points (rank-2 covariance) are still a unique, proper solution.
    src, dst, R, t, _ = random_problems(rng, 100, 12, planar=True)
    res = umeyama(src, dst)
    pairs = [(max(np.abs(res.R[b] - R[b]).max(), np.abs(res.t[b] - t[b]).max(), abs(np.linalg.det(res.R[b]) - 1)),
              bound(b)) for b in range(100)]
    rows.append(bounded_row("umeyama", "coplanar points: exact rotation, det +1", pairs, ""))
    # Noisy weighted problems vs scipy's Kabsch (align_vectors), one by one.
    B = 100
    src, dst, _, t, _ = random_problems(rng, B, 25)
    dst = dst + rng.normal(0, 0.02, dst.shape)
    w = rng.uniform(0.1, 1.0, (B, 25))
    res = umeyama(src, dst, weights=w)
    pairs = []
    for b in range(B):
        wn = w[b] / w[b].sum()
        sc = src[b] - wn @ src[b]
        dc = dst[b] - wn @ dst[b]
        Rs = Rotation.align_vectors(dc, sc, weights=w[b])[0].as_matrix()
        pairs.append((np.abs(res.R[b] - Rs).max(), bound(b, 2.0, ww=w[b])))  # two solvers' rounding
    rows.append(bounded_row("umeyama", "noisy weighted problems vs scipy Rotation.align_vectors: max |ΔR|", pairs, ""))
    # Reflected data: the best proper rotation, never a reflection.
    src, dst, _, t, _ = random_problems(rng, B, 20)
    dst = dst * np.array([1.0, 1.0, -1.0])
    res = umeyama(src, dst)
    pairs = []
    for b in range(B):
        Rs = Rotation.align_vectors(dst[b] - dst[b].mean(0), src[b] - src[b].mean(0))[0].as_matrix()
        pairs.append((max(np.abs(res.R[b] - Rs).max(), abs(np.linalg.det(res.R[b]) - 1)), bound(b, 2.0)))
    rows.append(bounded_row("umeyama", "mirrored data: det +1 and = align_vectors: max |ΔR|, |det−1|", pairs, ""))
    # Batch path = loop of single problems.
    src, dst, _, t, _ = random_problems(rng, 50, 10, scale=True)
    dst = dst + rng.normal(0, 0.01, dst.shape)
    bat = umeyama(src, dst, with_scale=True)
    pairs = []
    for b in range(50):
        one = umeyama(src[b], dst[b], with_scale=True)
        pairs.append((max(np.abs(one.R - bat.R[b]).max(), np.abs(one.t - bat.t[b]).max(), abs(one.scale - bat.scale[b])),
                      bound(b, 2.0)))  # the same formulas, summed in another order
    rows.append(bounded_row("umeyama", "batched = one-by-one: max difference", pairs, ""))
    # Degenerate inputs: a clear ValueError; with allow_degenerate, finite, det +1, flagged.
    p = rng.normal(size=(10, 3))
    line = np.outer(np.linspace(-1, 1, 10), [0.3, -0.2, 0.9]) + 0.1
    degenerate = {
        "2 points": (p[:2], p[:2] + 1),
        "collinear": (line, line @ np.diag([1, -1, -1]).T),
        "coincident src": (np.ones((10, 3)), p),
        "coincident dst": (p, np.ones((10, 3))),
        "1 positive weight": (p, p + 1),
    }
    bad = 0
    for name, (a, b) in degenerate.items():
        wts = np.eye(10)[0] if name == "1 positive weight" else None
        try:
            umeyama(a, b, weights=wts, with_scale=True)
            bad += 1
        except ValueError:
            pass
        r = umeyama(a, b, weights=wts, with_scale=True, allow_degenerate=True)
        if not (r.degenerate and np.all(np.isfinite(r.R)) and np.all(np.isfinite(r.t)) and math.isfinite(r.scale)
                and abs(np.linalg.det(r.R) - 1) < 1e-9):
            bad += 1
    rows.append(Row("umeyama", "degenerate (N<3, collinear, coincident): raise / flag, never NaN or reflection",
                    len(degenerate), bad, 0, "failures"))
    # Open3D's TransformationEstimationPointToPoint on the same correspondences.
    pairs = []
    src, dst, _, t, _ = random_problems(rng, 40, 50, scale=True)
    dst = dst + rng.normal(0, 0.01, dst.shape)
    for with_scale in (False, True):
        res = umeyama(src, dst, with_scale=with_scale)
        for b in range(len(src)):
            Ro, to, so = o3d_point_to_point(src[b], dst[b], with_scale=with_scale)
            pairs.append((max(np.abs(Ro - res.R[b]).max(), np.abs(to - res.t[b]).max(), abs(so - res.scale[b])),
                          bound(b, 2.0)))
    rows.append(bounded_row("umeyama", "= Open3D TransformationEstimationPointToPoint (±scale): max difference",
                            pairs, ""))
    return rows

