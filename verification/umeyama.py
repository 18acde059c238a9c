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
moments, 3×3 SVD (one-sided Jacobi, backward stable like LAPACK's ``gesdd``), rotation, scale,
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

    @classmethod
    def _of(cls, R, t, scale, rms, degenerate) -> "UmeyamaResult":
        # The frozen dataclass's __init__ sets each field through object.__setattr__, a visible share
        # of a small solve's call; filling __dict__ makes the same, equally frozen object.
        obj = object.__new__(cls)
        fields = obj.__dict__
        fields["R"], fields["t"], fields["scale"], fields["rms"], fields["degenerate"] = R, t, scale, rms, degenerate
        return obj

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


#: Most sweeps of the 3×3 Jacobi SVD (it converges quadratically: 4–6 sweeps to rounding).
_JACOBI_SWEEPS = 30


@jit(inline="always")
def _dot_col(A, i, B, j):
    return A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@jit
def _svd3(A):
    # One-sided (Hestenes) Jacobi SVD of a 3×3 float64 matrix: plane rotations V make the
    # columns of W = A V orthogonal; σ_j = ‖w_j‖ and U_j = w_j / σ_j.  Returns (U, σ, V),
    # A = U diag(σ) Vᵀ, σ0 ≥ σ1 ≥ σ2 ≥ 0, U and V orthogonal to rounding.  Jacobi is backward
    # stable like LAPACK's gesdd, and saves its call, copies and workspace, most of a 3×3's cost.
    # U1 is Gram–Schmidt-ed against U0 (twice) and U2 = ±U0 × U1, signed by w2: U stays
    # orthogonal where σ1 or σ2 is noise or zero, and rank ≤ 1 gets a completing basis.
    W = A.copy()
    V = np.eye(3)
    eps = 2.220446049250313e-16
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for p, q in ((0, 1), (0, 2), (1, 2)):
            alpha, beta, gamma = _dot_col(W, p, W, p), _dot_col(W, q, W, q), _dot_col(W, p, W, q)
            if abs(gamma) <= eps * np.sqrt(alpha) * np.sqrt(beta):  # orthogonal to rounding, or a zero column
                continue
            rotated = True
            zeta = (beta - alpha) / (2.0 * gamma)
            tn = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
            c = 1.0 / np.sqrt(1.0 + tn * tn)
            sn = c * tn
            for k in range(3):
                wp, wq = W[k, p], W[k, q]
                W[k, p], W[k, q] = c * wp - sn * wq, sn * wp + c * wq
                vp, vq = V[k, p], V[k, q]
                V[k, p], V[k, q] = c * vp - sn * vq, sn * vp + c * vq
        if not rotated:
            break
    n0, n1, n2 = np.sqrt(_dot_col(W, 0, W, 0)), np.sqrt(_dot_col(W, 1, W, 1)), np.sqrt(_dot_col(W, 2, W, 2))
    # descending order, ties kept in column order
    i0 = 0 if n0 >= n1 and n0 >= n2 else (1 if n1 >= n2 else 2)
    i1, i2 = (1, 2) if i0 == 0 else ((0, 2) if i0 == 1 else (0, 1))
    nn = (n0, n1, n2)
    if nn[i2] > nn[i1]:
        i1, i2 = i2, i1
    order = (i0, i1, i2)
    sig = np.empty(3)
    Ws, Vs, U = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for j in range(3):
        sig[j] = nn[order[j]]
        for k in range(3):
            Ws[k, j] = W[k, order[j]]
            Vs[k, j] = V[k, order[j]]
    if sig[0] > 0:
        for k in range(3):
            U[k, 0] = Ws[k, 0] / sig[0]
    else:
        U[0, 0], U[1, 0], U[2, 0] = 1.0, 0.0, 0.0
    for k in range(3):
        U[k, 1] = Ws[k, 1]
    for _ in range(2):  # Gram–Schmidt, twice ("twice is enough")
        d = _dot_col(U, 0, U, 1)
        for k in range(3):
            U[k, 1] -= d * U[k, 0]
    m = np.sqrt(_dot_col(U, 1, U, 1))
    if not m > 0:  # rank ≤ 1: the axis least aligned with U0, made orthogonal to it
        a0, a1, a2 = abs(U[0, 0]), abs(U[1, 0]), abs(U[2, 0])
        ax = 0 if a0 <= a1 and a0 <= a2 else (1 if a1 <= a2 else 2)
        for k in range(3):
            U[k, 1] = (1.0 if k == ax else 0.0) - U[ax, 0] * U[k, 0]
        m = np.sqrt(_dot_col(U, 1, U, 1))
    for k in range(3):
        U[k, 1] /= m
    U[0, 2] = U[1, 0] * U[2, 1] - U[2, 0] * U[1, 1]
    U[1, 2] = U[2, 0] * U[0, 1] - U[0, 0] * U[2, 1]
    U[2, 2] = U[0, 0] * U[1, 1] - U[1, 0] * U[0, 1]
    if _dot_col(U, 2, Ws, 2) < 0:
        for k in range(3):
            U[k, 2] = -U[k, 2]
    return U, sig, Vs


@jit(inline="always")
def _det3(A):
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


@jit
def _umeyama_problem(S, D, wn, uniform, b, with_scale, R, t, scale, rms, sv, finite):
    # Problem b, whole: moments, SVD, R, c, t and the residual, so that a batch is one
    # compiled call with no (B, 3, 3) temporaries.  Two passes over the points (means,
    # then centred sums) for precision; each sum runs in point order, and the six means
    # share one pass so that their chains overlap.  Non-finite input needs no check of its own:
    # it makes a mean non-finite (an inf sums to ±inf, or to NaN with a zero weight), hence every
    # centred term and so the moments, which are checked; such a problem (input, or moments that
    # overflow) is left for the caller to report.
    N = S.shape[1]
    # Uniform weights (no (B, N) array exists): plain sums scaled once by 1/N at the end, so the
    # point loops drop a multiply per term (they are flop-bound: no fastmath, by policy).
    scl = 1.0 / N if uniform else 1.0
    m0 = m1 = m2 = 0.0
    e0 = e1 = e2 = 0.0
    for n in range(N):
        w = 1.0 if uniform else wn[b, n]
        s0, s1, s2 = S[b, n, 0], S[b, n, 1], S[b, n, 2]
        d0, d1, d2 = D[b, n, 0], D[b, n, 1], D[b, n, 2]
        m0 += w * s0
        m1 += w * s1
        m2 += w * s2
        e0 += w * d0
        e1 += w * d1
        e2 += w * d2
    finite[b] = True
    m0, m1, m2, e0, e1, e2 = m0 * scl, m1 * scl, m2 * scl, e0 * scl, e1 * scl, e2 * scl
    # centred sums in scalars (registers: ten independent chains per point)
    v = 0.0
    c00 = c01 = c02 = c10 = c11 = c12 = c20 = c21 = c22 = 0.0
    for n in range(N):
        s0 = S[b, n, 0] - m0
        s1 = S[b, n, 1] - m1
        s2 = S[b, n, 2] - m2
        w = 1.0 if uniform else wn[b, n]
        v += w * (s0 * s0 + s1 * s1 + s2 * s2)
        d0 = w * (D[b, n, 0] - e0)
        d1 = w * (D[b, n, 1] - e1)
        d2 = w * (D[b, n, 2] - e2)
        c00 += d0 * s0
        c01 += d0 * s1
        c02 += d0 * s2
        c10 += d1 * s0
        c11 += d1 * s1
        c12 += d1 * s2
        c20 += d2 * s0
        c21 += d2 * s1
        c22 += d2 * s2
    v *= scl
    c = np.empty((3, 3))
    c[0, 0], c[0, 1], c[0, 2] = c00 * scl, c01 * scl, c02 * scl
    c[1, 0], c[1, 1], c[1, 2] = c10 * scl, c11 * scl, c12 * scl
    c[2, 0], c[2, 1], c[2, 2] = c20 * scl, c21 * scl, c22 * scl
    if not (np.isfinite(v) and np.all(np.isfinite(c))):
        finite[b] = False  # finite input whose moments overflow: the caller reports it
        return
    # Σ_ds = U diag(σ) Vᵀ (3×3 Jacobi, _svd3); R = U diag(1, 1, s) Vᵀ, s = sign det(U Vᵀ)
    U, sig, V = _svd3(c)
    sign = 1.0 if _det3(U) * _det3(V) >= 0 else -1.0
    for i in range(3):
        for j in range(3):
            R[b, i, j] = U[i, 0] * V[j, 0] + U[i, 1] * V[j, 1] + sign * U[i, 2] * V[j, 2]
    sv[b, 0], sv[b, 1], sv[b, 2] = sig[0], sig[1], sig[2]
    k = 1.0
    if with_scale and v > 0:
        # tr(DS) = σ1 + σ2 ± σ3 ≥ 0, so c ≥ 0; c = 0 only when dst is coincident.
        k = (sig[0] + sig[1] + sign * sig[2]) / v
    scale[b] = k
    t[b, 0] = e0 - k * (R[b, 0, 0] * m0 + R[b, 0, 1] * m1 + R[b, 0, 2] * m2)
    t[b, 1] = e1 - k * (R[b, 1, 0] * m0 + R[b, 1, 1] * m1 + R[b, 1, 2] * m2)
    t[b, 2] = e2 - k * (R[b, 2, 0] * m0 + R[b, 2, 1] * m1 + R[b, 2, 2] * m2)
    # One sum per coordinate: three independent chains instead of one.  R and t are read once, into
    # scalars: indexing the output arrays at every point measured slower.
    r00, r01, r02 = R[b, 0, 0], R[b, 0, 1], R[b, 0, 2]
    r10, r11, r12 = R[b, 1, 0], R[b, 1, 1], R[b, 1, 2]
    r20, r21, r22 = R[b, 2, 0], R[b, 2, 1], R[b, 2, 2]
    t0, t1, t2 = t[b, 0], t[b, 1], t[b, 2]
    r0s = r1s = r2s = 0.0
    for n in range(N):
        w = 1.0 if uniform else wn[b, n]
        s0, s1, s2 = S[b, n, 0], S[b, n, 1], S[b, n, 2]
        r0 = D[b, n, 0] - t0 - k * (r00 * s0 + r01 * s1 + r02 * s2)
        r1 = D[b, n, 1] - t1 - k * (r10 * s0 + r11 * s1 + r12 * s2)
        r2 = D[b, n, 2] - t2 - k * (r20 * s0 + r21 * s1 + r22 * s2)
        r0s += w * r0 * r0
        r1s += w * r1 * r1
        r2s += w * r2 * r2
    rms[b] = np.sqrt((r0s + r1s + r2s) * scl)


# One loop over the per-problem work, compiled parallel and serial (``_umeyama_batch.serial``,
# see geo6d._numba.ParallelKernel; the serial twin also serves forked children).  A parallel
# region costs a thread wake-up, up to a time slice on a busy machine, so only batches with
# enough serial work to hide it take it (the Umeyama rows of ``python -m benchmarks``).
_PARALLEL_MIN = 25_000  # B·N


@jit_parallel
def _umeyama_batch(S, D, wn, uniform, with_scale, R, t, scale, rms, sv, finite):
    for b in prange(S.shape[0]):
        _umeyama_problem(S, D, wn, uniform, b, with_scale, R, t, scale, rms, sv, finite)


@jit
def _umeyama_single(S, D, wn, uniform, with_scale, R, t):
    # One problem ((1, N, 3) inputs): the same per-problem code, into the caller's (3, 3) R and (3,) t;
    # the scalar outputs allocated here and returned as scalars.  Cheaper than six arrays made and
    # unpacked in Python, or than two arrays made here and returned (boxing an array costs more).
    scale, rms, sv = np.empty(1), np.empty(1), np.empty((1, 3))
    finite = np.empty(1, dtype=np.bool_)
    _umeyama_problem(S, D, wn, uniform, 0, with_scale, R.reshape(1, 3, 3), t.reshape(1, 3), scale, rms, sv, finite)
    return scale[0], rms[0], sv[0, 0], sv[0, 1], finite[0]


#: The weights argument of the kernel when they are uniform (never read).
_UNIFORM = np.empty((0, 0))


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
    # float64 arithmetic: only float32 input is copied
    S = s if dtype == np.float64 else s.astype(np.float64)
    D = d if dtype == np.float64 else d.astype(np.float64)
    if not batched:
        S, D = S[None], D[None]
    B, N = S.shape[0], S.shape[1]
    if N == 0:
        raise ValueError("expected at least 3 points in 'src', got 0")

    uniform = weights is None
    if uniform:
        wn, n_pos = _UNIFORM, None
    else:
        w = _validate.float_array(weights, "weights", np.float64)
        expected = (B, N) if batched else (N,)
        if w.shape != expected:
            raise ValueError(f"expected 'weights' of shape {expected}, got shape {w.shape}")
        _validate.require_finite(w, "weights")
        if np.any(w < 0):
            raise ValueError(f"expected non-negative 'weights', got minimum {w.min():.3g}")
        w = np.broadcast_to(w, (B, N)).astype(np.float64)
        W = w.sum(axis=1)
        if np.any(W <= 0):
            raise ValueError("expected at least one positive weight per problem, got all zero")
        wn = w / W[:, None]
        n_pos = np.count_nonzero(w > 0, axis=1)

    if not batched:
        return _one(s, d, S, D, wn, uniform, n_pos, bool(with_scale), allow_degenerate, rank_tol, dtype)
    R, t = np.empty((B, 3, 3)), np.empty((B, 3))
    scale, rms, sv = np.empty(B), np.empty(B), np.empty((B, 3))
    finite = np.empty(B, dtype=np.bool_)
    solve = _umeyama_batch if B * N >= _PARALLEL_MIN else _umeyama_batch.serial
    solve(S, D, wn, uniform, bool(with_scale), R, t, scale, rms, sv, finite)
    if not finite.all():
        b = int(np.argmin(finite))
        _overflow(s, d, S[b], D[b], f" in problem {b}")
    npos = np.full(B, N) if uniform else n_pos
    degenerate = (npos < 3) | (sv[:, 0] <= 0) | (sv[:, 1] <= rank_tol * sv[:, 0])
    if not allow_degenerate and degenerate.any():
        b = int(np.argmax(degenerate))
        _degenerate(int(npos[b]), sv[b, 0], sv[b, 1], f" (problem {b})")
    if dtype != np.float64:  # float64 input: R, t are fresh and already right
        R, t = R.astype(dtype), t.astype(dtype)
    return UmeyamaResult(R, t, scale.astype(dtype), rms.astype(dtype), degenerate)


def _one(s, d, S, D, wn, uniform, n_pos, with_scale, allow_degenerate, rank_tol, dtype) -> UmeyamaResult:
    # umeyama() of one problem: Python floats where the batch path uses arrays (numpy's
    # element-wise calls on 1-element arrays cost more than the solve).
    R, t = np.empty((3, 3)), np.empty(3)
    scale, rms, s0, s1, finite = _umeyama_single(S, D, wn, uniform, with_scale, R, t)
    if not finite:
        _overflow(s, d, S[0], D[0], "")
    npos = S.shape[1] if uniform else int(n_pos[0])
    bad = npos < 3 or s0 <= 0 or s1 <= rank_tol * s0
    if bad and not allow_degenerate:
        _degenerate(npos, s0, s1, "")
    if dtype != np.float64:
        R, t = R.astype(dtype), t.astype(dtype)
    return UmeyamaResult._of(R, t, scale, rms, bad)


def _overflow(s, d, Sb, Db, where: str) -> None:
    _validate.require_finite(s, "src")  # raises, counting the bad entries
    _validate.require_finite(d, "dst")
    raise ValueError(
        f"expected coordinates whose squares fit in float64, got |src| up to {np.abs(Sb).max():.3g} "
        f"and |dst| up to {np.abs(Db).max():.3g}{where}: the moments overflow")


def _degenerate(npos: int, s0: float, s1: float, where: str) -> None:
    if npos < 3:
        why = f"fewer than 3 points with positive weight ({npos})"
    elif s0 <= 0:
        why = "coincident points (zero cross-covariance)"
    else:
        why = f"collinear or coincident points (singular values {s0:.3g}, {s1:.3g})"
    raise ValueError(
        f"expected at least 3 non-collinear corresponding points{where}, got {why}; "
        f"the rotation is not unique (pass allow_degenerate=True to get one of the minimisers)"
    )
