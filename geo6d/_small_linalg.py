"""Dense linear algebra of the solver's 3×3 and 6×6 matrices, compiled (issue 20: solve_pose's
uncertainty spent most of its time in numpy's per-call overhead on these tiny matrices, while
numba's own ``np.linalg`` binds LAPACK at a compile cost of many seconds).

* :func:`_sym_eigvals` — the eigenvalues of a symmetric matrix, ascending, by cyclic Jacobi
  rotations (Rutishauser's formulation) with Demmel and Veselić's stopping test: backward
  stable, as LAPACK's ``syevd`` (each eigenvalue within a few ``eps·‖A‖``).
* :func:`_inverse` — Gauss–Jordan elimination with partial pivoting (LAPACK's ``gesv`` pivots
  the same way).

Kernels, private; the tests hold them to numpy's ``eigvalsh`` and ``inv``.
"""
from __future__ import annotations

import numpy as np

from ._numba import jit

#: Sweeps of :func:`_sym_eigvals` before it stops (it converges quadratically: 6×6 takes 5–8).
MAX_SWEEPS = 60
#: The square of float64's unit roundoff, 2⁻¹⁰⁶: :func:`_sym_eigvals`'s stopping test.
EPS2 = 2.0 ** -106


@jit
def _sym_eigvals(A, out):
    """Write the eigenvalues of the symmetric (n, n) float64 ``A`` (read only: a copy is rotated)
    into ``out`` (n,), ascending."""
    n = A.shape[0]
    a = A.copy()
    for _ in range(MAX_SWEEPS):
        rotated = np.bool_(False)
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                # Demmel–Veselić's test: an entry below eps·√|a_pp a_qq| no longer moves the
                # eigenvalues by more than their own rounding (relative, for positive definite A)
                if apq * apq <= EPS2 * abs(a[p, p] * a[q, q]):
                    continue
                rotated = True
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))  # the smaller root: |angle| ≤ π/4
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                a[p, p] -= t * apq
                a[q, q] += t * apq
                a[p, q] = a[q, p] = 0.0
                for r in range(n):
                    if r != p and r != q:
                        arp, arq = a[r, p], a[r, q]
                        a[r, p] = a[p, r] = arp - s * (arq + tau * arp)
                        a[r, q] = a[q, r] = arq + s * (arp - tau * arq)
        if not rotated:
            break
    for i in range(n):  # insertion sort of the diagonal: n ≤ 6, and np.sort costs seconds to compile
        v = a[i, i]
        j = i
        while j > 0 and out[j - 1] > v:
            out[j] = out[j - 1]
            j -= 1
        out[j] = v


@jit(inline="always")
def _inverse(A, out):
    """Write the inverse of the (n, n) float64 ``A`` into ``out``; False (``out`` undefined) where a
    pivot is exactly 0."""
    n = A.shape[0]
    a = A.copy()
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(a[i, k]) > abs(a[piv, k]):
                piv = i
        if a[piv, k] == 0.0:
            return False
        if piv != k:
            for j in range(n):
                a[k, j], a[piv, j] = a[piv, j], a[k, j]
                out[k, j], out[piv, j] = out[piv, j], out[k, j]
        inv = 1.0 / a[k, k]
        for j in range(n):
            a[k, j] *= inv
            out[k, j] *= inv
        for i in range(n):
            if i != k and a[i, k] != 0.0:
                f = a[i, k]
                for j in range(n):
                    a[i, j] -= f * a[k, j]
                    out[i, j] -= f * out[k, j]
    return True
