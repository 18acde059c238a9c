"""Closed-form least-squares similarity / rigid transform (Umeyama 1991, Kabsch).

Given corresponding points ``src_i`` and ``dst_i`` (and optional weights
``w_i ≥ 0``), find the rotation ``R`` in SO(3), translation ``t`` and (with
``with_scale=True``) scale ``c > 0`` minimising

    E(R, t, c) = Σ w_i ‖dst_i − (c R src_i + t)‖²  /  Σ w_i .

Closed form (Umeyama 1991, Eqs. 34–42), with ``W = Σ w_i``:

    μ_s = Σ w_i src_i / W          μ_d = Σ w_i dst_i / W
    σ_s² = Σ w_i ‖src_i − μ_s‖² / W
    Σ_ds = Σ w_i (dst_i − μ_d)(src_i − μ_s)ᵀ / W  =  U D Vᵀ   (SVD)
    S = diag(1, 1, sign(det U · det V))
    R = U S Vᵀ        c = tr(D S) / σ_s²   (c = 1 without scale)
    t = μ_d − c R μ_s

``S`` is what keeps ``R`` a proper rotation (det +1) even when the best
orthogonal matrix would be a reflection (mirrored data, planar point sets).

Degenerate problems
-------------------
The rotation is unique only if ``rank Σ_ds ≥ 2``.  It is not for fewer than
three (positively weighted) points, collinear points, or coincident points
(all ``src`` or all ``dst`` equal).  Such a problem is detected by the
singular values ``D₁ ≥ D₂ ≥ D₃`` of ``Σ_ds``: degenerate when
``D₂ ≤ rank_tol · D₁`` (or ``D₁ = 0``).  By default it raises ``ValueError``;
with ``allow_degenerate=True`` it returns the finite proper rotation the SVD
picks (one of the minimisers), ``scale = 1`` where ``σ_s² = 0`` (and
``scale = 0``, the exact optimum, when all ``dst`` coincide), and marks the
problem in ``UmeyamaResult.degenerate``.  Neither path ever returns a
reflection or NaN.

The batch path ((B, N, 3) inputs) is one compiled call: each problem's
moments, 3×3 SVD (LAPACK ``gesdd``, as ``np.linalg.svd``), rotation, scale,
translation and residual, with no Python loop and no (B, 3, 3) temporaries;
large batches run over numba's threads.  Arithmetic is float64 internally;
outputs keep the input float dtype.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from geo6d import _validate
from geo6d._numba import jit, jit_parallel, prange

__all__ = ["umeyama", "UmeyamaResult", "DEFAULT_RANK_TOL"]

#: Relative threshold on D₂/D₁ below which the cross-covariance counts as
#: rank ≤ 1.  Exactly collinear float64 data give ~1e-16, float32-rounded
#: collinear data ~1e-14; a genuine 3-D spread of 1e-5 relative gives 1e-10.
DEFAULT_RANK_TOL = 1e-12


@dataclass(frozen=True)
class UmeyamaResult:
    """Result of :func:`umeyama`; unpacks as ``R, t, scale = umeyama(...)``.

    Attributes
    ----------
    R : (3, 3) or (B, 3, 3) proper rotations (det +1).
    t : (3,) or (B, 3) translations (units of ``dst``).
    scale : float or (B,) scales (1.0 when ``with_scale=False``).
    rms : float or (B,) weighted RMS residual ``sqrt(E)`` at the optimum.
    degenerate : bool or (B,) whether the rotation was not unique (only
        ever True with ``allow_degenerate=True``).
    """

    R: np.ndarray
    t: np.ndarray
    scale: Any
    rms: Any
    degenerate: Any

    def __iter__(self) -> Iterator[Any]:
        return iter((self.R, self.t, self.scale))

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) or (B, 4, 4) homogeneous transforms ``[[cR, t], [0, 1]]``."""
        R = np.asarray(self.R)
        c = np.asarray(self.scale, dtype=R.dtype)
        T = np.zeros(R.shape[:-2] + (4, 4), dtype=R.dtype)
        T[..., :3, :3] = c[..., None, None] * R
        T[..., :3, 3] = self.t
        T[..., 3, 3] = 1.0
        return T


@jit(inline="always")
def _det3(A):
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


@jit
def _umeyama_problem(S, D, wn, b, with_scale, R, t, scale, rms, sv, finite):
    # Problem b, whole: moments, SVD, R, c, t and the residual, so that a batch is one
    # compiled call with no (B, 3, 3) temporaries.  Two passes over the points (means,
    # then centred sums) for precision; each sum runs in point order, and the six means
    # share one pass so that their chains overlap.  The input's finiteness is checked
    # on the way; a non-finite problem (input, or moments that overflow) is left for
    # the caller to report.
    N = S.shape[1]
    m0 = m1 = m2 = 0.0
    e0 = e1 = e2 = 0.0
    ok = True
    for n in range(N):
        w = wn[b, n]
        s0, s1, s2 = S[b, n, 0], S[b, n, 1], S[b, n, 2]
        d0, d1, d2 = D[b, n, 0], D[b, n, 1], D[b, n, 2]
        ok &= np.isfinite(s0 + s1 + s2 + d0 + d1 + d2)  # inf − inf and NaN both give NaN
        m0 += w * s0
        m1 += w * s1
        m2 += w * s2
        e0 += w * d0
        e1 += w * d1
        e2 += w * d2
    finite[b] = ok
    if not ok:
        return
    mu_d = np.array([e0, e1, e2])
    v = 0.0
    c = np.zeros((3, 3))
    for n in range(N):
        s0 = S[b, n, 0] - m0
        s1 = S[b, n, 1] - m1
        s2 = S[b, n, 2] - m2
        w = wn[b, n]
        v += w * (s0 * s0 + s1 * s1 + s2 * s2)
        for i in range(3):
            di = w * (D[b, n, i] - mu_d[i])
            c[i, 0] += di * s0
            c[i, 1] += di * s1
            c[i, 2] += di * s2
    if not (np.isfinite(v) and np.all(np.isfinite(c))):
        finite[b] = False  # finite input whose moments overflow: the caller reports it
        return
    # Σ_ds = U diag(σ) Vᵀ (LAPACK gesdd, as numpy's); R = U diag(1, 1, s) Vᵀ, s = sign det(U Vᵀ)
    U, sig, Vt = np.linalg.svd(c)
    sign = 1.0 if _det3(U) * _det3(Vt) >= 0 else -1.0
    for i in range(3):
        for j in range(3):
            R[b, i, j] = U[i, 0] * Vt[0, j] + U[i, 1] * Vt[1, j] + sign * U[i, 2] * Vt[2, j]
    sv[b, 0], sv[b, 1], sv[b, 2] = sig[0], sig[1], sig[2]
    k = 1.0
    if with_scale and v > 0:
        # tr(DS) = σ1 + σ2 ± σ3 ≥ 0, so c ≥ 0; c = 0 only when dst is coincident.
        k = (sig[0] + sig[1] + sign * sig[2]) / v
    scale[b] = k
    for i in range(3):
        t[b, i] = mu_d[i] - k * (R[b, i, 0] * m0 + R[b, i, 1] * m1 + R[b, i, 2] * m2)
    # One sum per coordinate: three independent chains instead of one.
    r0s = r1s = r2s = 0.0
    for n in range(N):
        w = wn[b, n]
        s0, s1, s2 = S[b, n, 0], S[b, n, 1], S[b, n, 2]
        r0 = D[b, n, 0] - t[b, 0] - k * (R[b, 0, 0] * s0 + R[b, 0, 1] * s1 + R[b, 0, 2] * s2)
        r1 = D[b, n, 1] - t[b, 1] - k * (R[b, 1, 0] * s0 + R[b, 1, 1] * s1 + R[b, 1, 2] * s2)
        r2 = D[b, n, 2] - t[b, 2] - k * (R[b, 2, 0] * s0 + R[b, 2, 1] * s1 + R[b, 2, 2] * s2)
        r0s += w * r0 * r0
        r1s += w * r1 * r1
        r2s += w * r2 * r2
    rms[b] = np.sqrt(r0s + r1s + r2s)


# One loop over the per-problem work, compiled parallel and serial (``_umeyama_batch.serial``,
# see geo6d._numba.ParallelKernel; the serial twin also serves forked children).  A parallel
# region costs a thread wake-up, up to a time slice on a busy machine, so only batches of
# ~0.5 ms of serial work or more take it: on 2 idle cores, B·N = 5k took 101 µs serial /
# 68 µs parallel, 50k 829 / 476.
_PARALLEL_MIN = 25_000  # B·N


@jit_parallel
def _umeyama_batch(S, D, wn, with_scale, R, t, scale, rms, sv, finite):
    for b in prange(S.shape[0]):
        _umeyama_problem(S, D, wn, b, with_scale, R, t, scale, rms, sv, finite)


def _as_points(x: Any, name: str) -> np.ndarray:
    # Finiteness is checked by the moments kernel, in the same pass over the points.
    arr = _validate.float_array(x, name)
    if arr.ndim not in (2, 3) or arr.shape[-1] != 3:
        raise ValueError(f"expected '{name}' of shape (N, 3) or (B, N, 3), got shape {arr.shape}")
    return arr


def umeyama(
    src: Any,
    dst: Any,
    *,
    with_scale: bool = False,
    weights: Any = None,
    allow_degenerate: bool = False,
    rank_tol: float = DEFAULT_RANK_TOL,
) -> UmeyamaResult:
    """Least-squares ``dst ≈ c R src + t`` with ``R`` in SO(3) (closed form).

    Parameters
    ----------
    src, dst : (N, 3) or (B, N, 3) float32/float64
        Corresponding points; same shape.  Any consistent length unit.
    with_scale : bool
        Also estimate the scale ``c`` (Umeyama); otherwise ``c = 1`` (Kabsch).
    weights : (N,) or (B, N), optional
        Non-negative finite weights, at least one positive per problem.
    allow_degenerate : bool
        Return (and flag) a valid rotation for degenerate problems instead
        of raising (see the module docstring).
    rank_tol : float
        Relative singular-value threshold of the rank test.

    Returns
    -------
    UmeyamaResult
        ``R`` (…, 3, 3), ``t`` (…, 3), ``scale``, ``rms``, ``degenerate``;
        floats keep the dtype of ``src``/``dst``.

    Raises
    ------
    ValueError
        Shape mismatch, non-finite input, bad weights, or (unless
        ``allow_degenerate``) fewer than 3 points / collinear / coincident.
    """
    s = _as_points(src, "src")
    d = _as_points(dst, "dst")
    if s.shape != d.shape:
        raise ValueError(f"expected 'src' and 'dst' of the same shape, got {s.shape} and {d.shape}")
    if s.dtype != d.dtype:
        raise TypeError(f"expected 'src' and 'dst' of the same dtype, got {s.dtype} and {d.dtype}")
    rank_tol = float(rank_tol)
    if not (0.0 <= rank_tol < 1.0):
        raise ValueError(f"expected 'rank_tol' in [0, 1), got {rank_tol}")
    dtype = s.dtype
    batched = s.ndim == 3
    # float64 arithmetic; asarray copies only float32 input
    S = np.asarray(s, dtype=np.float64) if batched else np.asarray(s, dtype=np.float64)[None]
    D = np.asarray(d, dtype=np.float64) if batched else np.asarray(d, dtype=np.float64)[None]
    B, N = S.shape[0], S.shape[1]
    if N == 0:
        raise ValueError("expected at least 3 points in 'src', got 0")

    if weights is None:
        w = None
    else:
        w = _validate.float_array(weights, "weights", np.float64)
        expected = (B, N) if batched else (N,)
        if w.shape != expected:
            raise ValueError(f"expected 'weights' of shape {expected}, got shape {w.shape}")
        _validate.require_finite(w, "weights")
        if np.any(w < 0):
            raise ValueError(f"expected non-negative 'weights', got minimum {w.min():.3g}")
        w = np.broadcast_to(w, (B, N)).astype(np.float64)
    if w is None:
        # uniform weights as a stride-0 view: no (B, N) array is allocated
        wn = np.broadcast_to(np.float64(1.0 / N), (B, N))
        n_pos = np.full(B, N)
    else:
        W = w.sum(axis=1)
        if np.any(W <= 0):
            raise ValueError("expected at least one positive weight per problem, got all zero")
        wn = w / W[:, None]
        n_pos = np.count_nonzero(w > 0, axis=1)

    R, t = np.empty((B, 3, 3)), np.empty((B, 3))
    scale, rms, sv = np.empty(B), np.empty(B), np.empty((B, 3))
    finite = np.empty(B, dtype=np.bool_)
    solve = _umeyama_batch if B * N >= _PARALLEL_MIN else _umeyama_batch.serial
    solve(S, D, wn, bool(with_scale), R, t, scale, rms, sv, finite)
    if not finite.all():
        _validate.require_finite(s, "src")  # raises, counting the bad entries
        _validate.require_finite(d, "dst")
        b = int(np.argmin(finite))
        raise ValueError(
            f"expected coordinates whose squares fit in float64, got |src| up to {np.abs(S[b]).max():.3g} "
            f"and |dst| up to {np.abs(D[b]).max():.3g}{f' in problem {b}' if batched else ''}: the moments overflow")

    degenerate = (n_pos < 3) | (sv[:, 0] <= 0) | (sv[:, 1] <= rank_tol * sv[:, 0])
    if not allow_degenerate and degenerate.any():
        b = int(np.argmax(degenerate))
        where = f" (problem {b})" if batched else ""
        if n_pos[b] < 3:
            why = f"fewer than 3 points with positive weight ({n_pos[b]})"
        elif sv[b, 0] <= 0:
            why = "coincident points (zero cross-covariance)"
        else:
            why = f"collinear or coincident points (singular values {sv[b, 0]:.3g}, {sv[b, 1]:.3g})"
        raise ValueError(
            f"expected at least 3 non-collinear corresponding points{where}, got {why}; "
            f"the rotation is not unique (pass allow_degenerate=True to get one of the minimisers)"
        )

    R = R.astype(dtype)
    t = t.astype(dtype)
    if batched:
        return UmeyamaResult(R, t, scale.astype(dtype), rms.astype(dtype), degenerate)
    return UmeyamaResult(R[0], t[0], float(scale[0]), float(rms[0]), bool(degenerate[0]))
