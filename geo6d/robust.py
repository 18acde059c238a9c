"""Robust and noise-aware pose from the Geo6D identity (beyond the paper).

:func:`geo6d.solve_pose` is the exact least-squares solution of
``Σ w_i ‖R q_i − κ_i t − u_i‖²`` (docs/design.md §5).  On real crops two things
break least squares:

1. **Gross outliers.**  Background or occluder pixels inside a mask carry
   ``κ_i = Δd_i/(d_i d0)`` (and ``q_i``) unrelated to the object; with the
   quadratic loss a few of them dominate ``S = Σ w κ²`` and drag ``t`` by
   centimetres to metres.  :func:`solve_pose_robust` runs iteratively
   reweighted least squares (IRLS) around :func:`geo6d.solve_pose`:

       r_i = ‖[Δx_i, Δy_i, 0] − (R q_i − κ_i t)‖      (geo6d.constraint_residual)
       s   = 1.4826 · median_i r_i                      (MAD about 0; or a fixed ``scale``)
       w_i ← w⁰_i · ψ(r_i/s) / (r_i/s)                  (:func:`loss_weights`)

   until the pose stops moving, from a high-breakdown start (least median
   of ``r_i/‖t‖`` over random subsets, refined by concentration steps).
   Tukey (the default) gives gross outliers weight 0; Huber and Cauchy keep
   a small weight, which the leverage of a wrong κ turns into a large pull.

2. **Errors in variables.**  ``κ_i = 1/d0 − 1/d_i`` is the regressor of
   ``t``.  When it is built from noisy depth ``d_i = d̄_i + ε_i``,
   ``ε_i ~ (0, σ_i²)``, while ``q_i`` is (close to) noise-free, the
   noise enters the objective as ``e_i·t`` with ``e_i = 1/d_i − 1/d̄_i``::

       E[Σ w ‖R q − κ t − u‖²] = Σ w ‖R q − κ̄ t − u‖² + ‖t‖² Σ w var κ_i
       var κ_i ≈ σ_i² / d_i⁴        (delta method: dκ/dd = 1/d²; d0's own
                                      noise, σ²/N for the mean, is neglected)

   so least squares also minimises ``‖t‖²`` and shrinks ``t`` towards 0 by
   about ``Σ w var κ / S`` (for a crop at depth ``d`` with depth spread
   ``std(d)``: ``≈ σ²|t| / var(d)``, 1–50 mm at σ = 1–2 mm).  The classical
   corrected score subtracts the noise term, ``J' = J − ‖t‖² Σ w var κ_i``;
   eliminating ``t`` exactly as in docs/design.md §5 gives the same closed form with
   ``S`` replaced by

       S' = S − Σ w_i var κ_i                          (must stay > 0)
       M' = Σ w q uᵀ − q̄ ūᵀ / S' = U Σ Vᵀ,   R = V diag(1, 1, det(V Uᵀ)) Uᵀ
       t  = (R q̄ − ū) / S'

   (:func:`solve_pose_debiased`; :func:`solve_pose_robust` with
   ``depth_sigma``).  The correction must enter ``M`` too: correcting only
   ``t`` with the least-squares rotation removes a fraction of the bias on
   anisotropic crops (rendered L-block, σ = 1 mm: 5.4 → 4.6 mm, with ``M'``
   0.2 mm; tests/test_robust.py reports both on a bumpy sphere).  When ``ΔABC`` is itself divided by
   the noisy ``d_i`` (as :func:`geo6d.object_targets` does) the noise term is
   ``e_i (R a_i + t)`` instead of ``e_i t``; the correction above then
   leaves a bias of relative order ``‖x̄_i − t‖/‖t‖`` (a few per cent) of the
   uncorrected one.  ``S' ≤ MIN_RELIABILITY · S`` (depth noise explains
   almost all of the depth variation) makes ``t`` unobservable: it is
   reported as ``None``, never made up.

3. **The breakdown point, and what the diagnostics say past it.**  The
   LMedS start and the MAD scale both rest on the median residual, so the
   estimator breaks down at 50 % outliers: with more, the median residual is an
   outlier's, the scale grows to cover the outliers, and IRLS drifts to the
   compromise that explains every point equally badly: on the bumpy-sphere
   crops of tests/test_robust.py (outliers moved along their ray by ×0.7-1.3),
   ``t`` collapses towards 0 (0.6 m off, 1-9° in R) at 55-80 % outliers, and
   already at 40-50 % when depth noise σ = 3-6 mm blurs the inliers.  The
   inlier fraction measured against that scale says nothing then (the MAD
   makes at least half of the points "inliers" by construction: it read 1.000
   at 60 % and 80 %).  What does tell: a pose a majority of points supports
   explains their depth variation through ``κ_i t``, so its median residual is
   well below the median residual of the same rotation with ``t = 0``;
   the collapsed compromise does not (measured: ratio ≤ 0.49 for every
   accurate fit, σ ≤ 6 mm, ≤ 50 % outliers, against ≥ 0.91 for every
   collapsed one).  ``supported`` is that test with :data:`SUPPORT_RATIO`
   (together with a majority of inliers); ``converged`` only says that the
   iteration stopped moving.

The corrected closed form itself is :func:`geo6d.solve_pose` with
``kappa_variance`` (one definition of the solver); the residual comes from
:func:`geo6d.constraint_residual`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _validate as V
from .constraints import MIN_RELIABILITY, PoseSolution, constraint_residual, gate_pose, solve_pose
from .reference import MIN_POINTS

__all__ = [
    "LOSSES",
    "TUNING",
    "INLIER_THRESHOLD",
    "SUPPORT_RATIO",
    "MIN_RELIABILITY",
    "loss_weights",
    "kappa_variance",
    "solve_pose_debiased",
    "RobustPoseSolution",
    "solve_pose_robust",
]

LOSSES = ("huber", "cauchy", "tukey")
#: Tuning constants ``c`` (in units of the residual scale) giving 95 % asymptotic
#: efficiency under Gaussian noise (Holland & Welsch 1977).
TUNING = {"huber": 1.345, "cauchy": 2.385, "tukey": 4.685}
#: A point is an inlier when its residual is at most this many scales (3σ rule,
#: the same for every loss).
INLIER_THRESHOLD = 3.0
#: ``supported`` needs ``median_i r_i(R, t) ≤ SUPPORT_RATIO · median_i r_i(R, 0)``: the
#: translation must explain the depth variation of a majority of the points (module
#: docstring, item 3; measured ≤ 0.49 for accurate fits and ≥ 0.91 for collapsed ones).
SUPPORT_RATIO = 0.75
# MAD → σ for a Gaussian: 1 / Φ⁻¹(3/4).
_MAD_TO_SIGMA = 1.4826
# LMedS start: refine the best _N_REFINE subset fits by up to _C_STEPS concentration steps.
_N_REFINE, _C_STEPS = 10, 10


# --------------------------------------------------------------------------- losses
def loss_weights(z: Any, loss: str = "huber", c: float | None = None) -> np.ndarray:
    """IRLS weights ``ψ(z)/z`` of a standardised residual ``z = r/s``.

    ========  ===========================================  ==================================
    loss      ρ(z)                                         weight ψ(z)/z
    ========  ===========================================  ==================================
    huber     z²/2 if |z| ≤ c else c|z| − c²/2             min(1, c/|z|)
    cauchy    (c²/2) log(1 + (z/c)²)                       1 / (1 + (z/c)²)
    tukey     (c²/6)(1 − (1 − (z/c)²)³) if |z| ≤ c else    (1 − (z/c)²)² if |z| < c else 0
              c²/6
    ========  ===========================================  ==================================

    Parameters
    ----------
    z : array of standardised residuals (any shape, any sign)
    loss : one of :data:`LOSSES`
    c : tuning constant (default :data:`TUNING` ``[loss]``)

    Returns
    -------
    float64 array of the shape of ``z``, in ``[0, 1]``; 1 at ``z = 0``.
    """
    if loss not in LOSSES:
        raise ValueError(f"expected 'loss' in {LOSSES}, got {loss!r}")
    c = TUNING[loss] if c is None else V.positive_scalar(c, "c")
    a = np.abs(V.float_array(z, "z", np.float64))
    if np.any(np.isnan(a)):
        raise ValueError("expected non-NaN standardised residuals in 'z'")
    if loss == "huber":
        return np.minimum(1.0, c / np.maximum(a, np.finfo(np.float64).tiny))
    if loss == "cauchy":
        return 1.0 / (1.0 + (a / c) ** 2)
    return np.where(a < c, (1.0 - (a / c) ** 2) ** 2, 0.0)


# --------------------------------------------------------------------------- noise model
def kappa_variance(points: Any, depth_sigma: Any) -> np.ndarray:
    """First-order variance of ``κ_i = 1/d0 − 1/d_i`` from depth noise: ``σ_i² / d_i⁴``.

    Parameters
    ----------
    points : (N, 3) camera-frame points, metres, positive depth
    depth_sigma : scalar or (N,) standard deviation of the depth noise, metres, ≥ 0

    Returns
    -------
    (N,) float64, units 1/m² (those of ``κ²``).
    """
    pts = V.points(points, "points", min_points=1)
    d = pts[:, 2].astype(np.float64)
    if np.any(d <= 0):
        raise ValueError(f"expected positive depth d in 'points', got {int(np.sum(d <= 0))} points with d <= 0")
    scalar = np.ndim(depth_sigma) == 0
    sig = V.float_array(depth_sigma, "depth_sigma", np.float64)
    if scalar:
        sig = np.full(d.shape, float(sig.reshape(-1)[0]))
    elif sig.shape != d.shape:
        raise ValueError(f"expected 'depth_sigma' as a scalar or of shape {d.shape} to match 'points', "
                         f"got shape {sig.shape}")
    V.require_finite(sig, "depth_sigma")
    if np.any(sig < 0):
        raise ValueError(f"expected non-negative 'depth_sigma' (metres), got minimum {sig.min()}")
    return sig**2 / d**4


def _debiased(pts, ref, q, w, var_kappa, plain: PoseSolution) -> PoseSolution:
    """The corrected closed form (module docstring) for validated float64 inputs."""
    if not plain.observable:
        return plain
    return solve_pose(pts, ref, q, w, kappa_variance=var_kappa, gate=False)


def _inputs(points, t0, dabc, weights):
    """Validate through solve_pose (its messages), then float64 copies."""
    plain = solve_pose(points, t0, dabc, weights, gate=False)
    dtype = V.infer_dtype(points)
    pts = np.asarray(points, dtype=np.float64)
    ref = np.asarray(t0, dtype=np.float64).reshape(3)
    q = np.asarray(dabc, dtype=np.float64)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64).copy()
    return plain, dtype, pts, ref, q, w


def _cast(sol: PoseSolution, dtype) -> dict:
    return dict(R=sol.R.astype(dtype), t=None if sol.t is None else np.asarray(sol.t).astype(dtype),
                rms=float(sol.rms), observable=bool(sol.observable), depth_spread=float(sol.depth_spread),
                singular_values=np.asarray(sol.singular_values, dtype=np.float64),
                covariance=sol.covariance, rotation_se=sol.rotation_se, rotation_bias=sol.rotation_bias, translation_se=sol.translation_se,
                translation_bias=sol.translation_bias, sigma=sol.sigma)


def solve_pose_debiased(points: Any, t0: Any, dabc: Any, weights: Any = None, *, depth_sigma: Any,
                        gate: bool = True) -> PoseSolution:
    """:func:`geo6d.solve_pose` with the errors-in-variables correction for depth noise.

    Same closed form with ``S' = S − Σ w_i σ_i²/d_i⁴`` in place of
    ``S = Σ w κ²`` (module docstring: the derivation, and what it assumes:
    ``q = ΔABC`` noise-free, depth noise independent across pixels).
    ``depth_sigma = 0`` gives :func:`geo6d.solve_pose`'s answer.

    Parameters
    ----------
    points, t0, dabc, weights : as :func:`geo6d.solve_pose`
    depth_sigma : scalar or (N,) depth-noise std, metres
    gate : as :func:`geo6d.solve_pose`

    Returns
    -------
    PoseSolution
        ``depth_spread`` is the corrected ``sqrt(S'/Σw)·d0``; ``t`` is ``None``
        when the plain problem is unobservable or ``S' ≤`` :data:`MIN_RELIABILITY` ``· S``.
    """
    plain, dtype, pts, ref, q, w = _inputs(points, t0, dabc, weights)
    var_kappa = kappa_variance(pts, depth_sigma)
    sol = _debiased(pts, ref, q, w, var_kappa, plain)
    return PoseSolution(**_cast(gate_pose(sol) if gate else sol, dtype))


# --------------------------------------------------------------------------- IRLS
@dataclass(frozen=True)
class RobustPoseSolution(PoseSolution):
    """Result of :func:`solve_pose_robust`: a :class:`geo6d.PoseSolution` plus the IRLS state.

    Attributes
    ----------
    R, t, rms, observable, depth_spread, singular_values : as :class:`geo6d.PoseSolution`,
        for the final weighted (and, with ``depth_sigma``, noise-corrected) solve;
        ``rms`` is weighted by :attr:`weights`.
    weights : (N,) float64, the final weights ``w⁰_i · ψ(z_i)/z_i`` of that solve.
    inliers : (N,) bool, residual at the final pose ``≤`` :data:`INLIER_THRESHOLD` ``· scale``
        (and ``w⁰_i > 0``).
    inlier_fraction : inliers / points with ``w⁰_i > 0``, at the final pose and scale.  With the
        default MAD scale it is at least about 1/2 whatever the pose (the scale is the median
        residual's): read it together with :attr:`supported`.
    scale : the residual scale ``s`` at the final pose (dimensionless, as the residual): the
        fixed ``scale``, or ``1.4826 · median r_i`` of the final residuals.
    iterations : number of reweighted solves (0: the least-squares start was already exact).
    converged : the pose change fell below ``tol`` within ``max_iter`` (the iteration stopped
        moving; it does not say the pose is right).
    supported : a majority of the points supports the pose: ``t`` is observable, more than
        half of the points are inliers, and ``median r(R, t) ≤`` :data:`SUPPORT_RATIO`
        ``· median r(R, 0)`` (the translation explains the depth variation; module
        docstring, item 3).  False past the breakdown point (50 % outliers), where the pose
        is a compromise of inliers and outliers.
    loss : the loss used.
    noise_corrected : whether the errors-in-variables correction was applied.
    """

    weights: np.ndarray
    inliers: np.ndarray
    inlier_fraction: float
    scale: float
    iterations: int
    converged: bool
    loss: str
    noise_corrected: bool
    supported: bool


def _pose_change(a: PoseSolution, b: PoseSolution) -> float:
    dR = float(np.linalg.norm(np.asarray(a.R, np.float64) - np.asarray(b.R, np.float64)))
    if a.t is None or b.t is None:
        return dR if (a.t is None) == (b.t is None) else np.inf
    tb = np.asarray(b.t, np.float64)
    dt = float(np.linalg.norm(np.asarray(a.t, np.float64) - tb)) / max(float(np.linalg.norm(tb)), 1e-300)
    return max(dR, dt)


def _lmeds_start(solve, residuals, sol, r, w0, idx, n_starts, subset_size, rng):
    """Least-median start: random subsets, then concentration steps (FAST-LTS).

    Each subset's fit is scored by the median residual over the active points;
    the best few are refined by C-steps (refit on the half of the points with
    the smallest residuals: the median never increases) before the best is kept.
    """
    gen = np.random.default_rng(rng)
    h = len(idx) // 2 + 1

    def score(rc, cand):
        # Depth noise enters the residual as e_i (R a_i + t), of size ∝ ‖t‖: the
        # plain median would prefer poses with a shrunken t (t → 0 even fits a
        # planar face exactly); the median relative to ‖t‖ compares candidates
        # at the same noise level.
        return float(np.median(rc[idx])) / max(float(np.linalg.norm(cand.t)), 1e-300)

    cands = [(score(r, sol), sol, r)] if sol.t is not None else []
    for _ in range(n_starts):
        sub = np.zeros_like(w0)
        pick = gen.choice(idx, subset_size, replace=False)
        sub[pick] = w0[pick]
        try:
            cand = solve(sub)
        except ValueError:  # a degenerate subset (collinear ΔABC or offsets)
            continue
        if cand.t is not None:
            rc = residuals(cand)
            cands.append((score(rc, cand), cand, rc))
    if not cands:
        return sol, r
    cands.sort(key=lambda c: c[0])
    best = cands[0]
    for med, cand, rc in cands[:_N_REFINE]:
        for _ in range(_C_STEPS):
            sub = np.zeros_like(w0)
            keep = idx[np.argsort(rc[idx])[:h]]
            sub[keep] = w0[keep]
            try:
                new = solve(sub)
            except ValueError:
                break
            if new.t is None:
                break
            rn = residuals(new)
            mn = score(rn, new)
            if not mn < med:
                break
            med, cand, rc = mn, new, rn
        if med < best[0]:
            best = (med, cand, rc)
    return best[1], best[2]


def solve_pose_robust(
    points: Any,
    t0: Any,
    dabc: Any,
    weights: Any = None,
    *,
    loss: str = "tukey",
    scale: float | None = None,
    max_iter: int = 100,
    tol: float = 1e-8,
    depth_sigma: Any = None,
    n_starts: int = 100,
    subset_size: int = 6,
    rng: Any = 0,
    gate: bool = True,
) -> RobustPoseSolution:
    """Robust (IRLS) pose from the identity, optionally corrected for depth noise.

    Minimises ``Σ w⁰_i ρ(r_i / s)`` with ``r_i = ‖R q_i − κ_i t − u_i‖`` (the norm
    of :func:`geo6d.constraint_residual`) by iteratively reweighted calls of
    :func:`geo6d.solve_pose` (or of the corrected closed form of
    :func:`solve_pose_debiased` when ``depth_sigma`` is given), weights
    ``w⁰_i · ψ(z_i)/z_i`` from :func:`loss_weights`.  See the module docstring
    for the formulas.

    Parameters
    ----------
    points : (N, 3) camera-frame points, metres (N ≥ 3)
    t0 : (3,) reference point the features were built with
    dabc : (N, 3) ΔABC (a Geo head's prediction, or from correspondences)
    weights : (N,) non-negative prior weights ``w⁰`` (default 1)
    loss : "tukey" (default), "cauchy" or "huber".  Outliers of a crop are *leverage*
        points (a background pixel's κ is far off), whose influence a bounded ψ does
        not bound: measured on rendered crops with 25 % such pixels, Huber ends
        0.5-0.7 m off from any start and Cauchy (at σ = 1 mm) up to 0.7 m, Tukey,
        which gives them weight 0, within 3 mm (tests/test_robust.py)
    scale : fixed residual scale ``s`` (> 0, units of the residual: normalised image
        coordinates); default: re-estimated every iteration as ``1.4826 · median r_i``
        over the points with ``w⁰ > 0`` (the MAD about zero)
    max_iter : maximal number of reweighted solves (≥ 1)
    tol : stop when ``max(‖ΔR‖_F, ‖Δt‖/‖t‖)`` between solves is below it (> 0)
    depth_sigma : optional scalar or (N,) depth-noise std (metres): apply the
        errors-in-variables correction ``S' = S − Σ w σ²/d⁴`` in every solve
    n_starts : random subsets of the LMedS start (0: start from least squares)
    subset_size : points per subset (≥ 3)
    rng : seed or ``numpy.random.Generator`` of the subsets (default 0: reproducible)
    gate : as :func:`geo6d.solve_pose`: the final pose's own uncertainty decides ``observable``
        (``t`` withheld, ``supported`` False, diagnostics at the pose reported); False keeps the
        fitted ``t`` (IRLS's closed form as it is) and decides ``supported`` without it

    Returns
    -------
    RobustPoseSolution (a :class:`geo6d.PoseSolution`); R and t in the points' dtype.
    Check ``supported`` before trusting the pose: the breakdown point is 50 % outliers
    (fewer when depth noise blurs the inliers; module docstring, item 3), and past it
    the pose is a wrong compromise that ``converged`` and ``inlier_fraction`` do not reveal.

    Raises
    ------
    ValueError / TypeError
        For the inputs :func:`geo6d.solve_pose` rejects, an unknown ``loss``,
        non-positive ``scale``, ``max_iter`` or ``tol``, bad ``depth_sigma``,
        or when the reweighting leaves fewer than 3 points with positive weight.
    """
    if loss not in LOSSES:
        raise ValueError(f"expected 'loss' in {LOSSES}, got {loss!r}")
    fixed_scale = None if scale is None else V.positive_scalar(scale, "scale")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"expected an integer 'max_iter' >= 1, got {max_iter!r}")
    tol = V.positive_scalar(tol, "tol")
    for name, val, lo in (("n_starts", n_starts, 0), ("subset_size", subset_size, MIN_POINTS)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < lo:
            raise ValueError(f"expected an integer '{name}' >= {lo}, got {val!r}")
    plain, dtype, pts, ref, q, w0 = _inputs(points, t0, dabc, weights)
    var_kappa = None if depth_sigma is None else kappa_variance(pts, depth_sigma)
    active = w0 > 0

    def solve(w: np.ndarray) -> PoseSolution:
        n_pos = int(np.count_nonzero(w > 0))
        if n_pos < MIN_POINTS:
            raise ValueError(
                f"expected at least {MIN_POINTS} points with positive weight after {loss} reweighting, "
                f"got {n_pos}: the crop is dominated by outliers or 'scale' is too small")
        sol = solve_pose(pts, ref, q, w, gate=False)
        return sol if var_kappa is None else _debiased(pts, ref, q, w, var_kappa, sol)

    def residuals(sol: PoseSolution) -> np.ndarray:
        t = np.zeros(3) if sol.t is None else np.asarray(sol.t, np.float64)  # κ terms dropped, as solve_pose's rms
        return np.linalg.norm(constraint_residual(pts, ref, q, np.asarray(sol.R, np.float64), t), axis=1)

    def scale_of(r: np.ndarray) -> float:
        if fixed_scale is not None:
            return fixed_scale
        return max(_MAD_TO_SIGMA * float(np.median(r[active])), np.finfo(np.float64).tiny)

    w = w0.copy()
    sol = plain if var_kappa is None else _debiased(pts, ref, q, w, var_kappa, plain)
    r = residuals(sol)
    # High-breakdown start (LMedS): M-estimators bound the influence of large
    # residuals but not of leverage points (a background pixel's κ is far off),
    # so least squares can start them in the wrong basin.  Keep whichever of
    # the least-squares fit and the random-subset fits has the smallest median
    # residual over the points with w⁰ > 0.
    idx = np.flatnonzero(active)
    if n_starts > 0 and len(idx) > subset_size:
        sol, r = _lmeds_start(solve, residuals, sol, r, w0, idx, n_starts, subset_size, rng)
    s = scale_of(r)
    iterations, converged = 0, False
    while iterations < max_iter:
        w = w0 * loss_weights(r / s, loss)
        new = solve(w)
        iterations += 1
        change = _pose_change(new, sol)
        sol = new
        r = residuals(sol)
        s = scale_of(r)
        if change < tol:
            converged = True
            break
    # r and s are those of the final pose (recomputed after the last solve)
    inliers = active & (r <= INLIER_THRESHOLD * s)
    inlier_fraction = float(np.count_nonzero(inliers) / max(np.count_nonzero(active), 1))
    gated = gate_pose(sol) if gate else sol  # the final pose's own uncertainty decides `observable`
    if gated is not sol:  # diagnostics describe the pose reported: t withheld, κ terms dropped
        sol = gated
        r = residuals(sol)
        s = scale_of(r)
        inliers = active & (r <= INLIER_THRESHOLD * s)
        inlier_fraction = float(np.count_nonzero(inliers) / max(np.count_nonzero(active), 1))
    supported = False
    if sol.t is not None and inlier_fraction > 0.5:
        r_no_t = residuals(dataclasses.replace(sol, t=None))  # same R, t = 0
        supported = bool(np.median(r[active]) <= SUPPORT_RATIO * np.median(r_no_t[active]))
    return RobustPoseSolution(
        **_cast(sol, dtype),
        weights=w,
        inliers=inliers,
        inlier_fraction=inlier_fraction,
        scale=float(s),
        iterations=iterations,
        converged=converged,
        loss=loss,
        noise_corrected=var_kappa is not None,
        supported=supported,
    )
