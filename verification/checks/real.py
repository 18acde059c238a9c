"""Check group ``real`` (with ``data_dir``): the library on the real frames of LM-O and YCB-Video.

The frames are those the readers find (:func:`verification.real_frames.real_frames`:
LM-O images with a depth file, YCB-V frames present), at most
:data:`MAX_FRAMES` per part.  Per frame: exactness on real points
(``solve_pose(object_targets(GT)) = GT``), then ICP and (e), (e').

ICP is not checked against the GT directly: on real frames the annotation and
the depth disagree by a few mm / degrees (ICP started *at* the GT settles
3-5 mm and 0.6-9° away on LM-O image 3), so per method there are (a)
convergence rows -- ICP from the 10°/2 cm perturbed GT against ICP from the GT
itself, same points and settings, 1° / 3 mm -- and (b) annotation-agreement
rows -- ICP from the GT against the GT, 10° / 15 mm, a measure of the dataset,
not of geo6d (both informational).  Then (e) ``geo6d.robust.solve_pose_robust``
(Tukey IRLS, LMedS start) on ΔABC from the nearest model points of every mask
pixel (real depth, real background / occluder pixels, no ICP), (e') the same
on ICP's own correspondences where ICP passed.  Translation is checked against
2× the solver's own a-posteriori scale ``rms·d0/depth_spread`` (= ‖r‖_w/√S:
the residual it leaves, propagated into t as if fully correlated with κ;
one-sigma-like, blind to the coupling through the rotation error), because
the identity's t is conditioned by ``|t|/std(d)`` (14-130 on these crops): a
1.5 mm model/depth inconsistency is worth 20-200 mm of t, so "a few mm" is
out of reach for it on real depth, whatever the estimator.  Instances with
``visib_fract < 0.5`` are left out (named in the detail); shape-symmetric
YCB-V objects (no symmetry transforms in the data) enter translation rows
only.  Open3D runs single-threaded in these checks (:func:`open3d_serial`),
so the rows are bit-for-bit repeatable for a given seed.
"""
from __future__ import annotations

import contextlib
from typing import NamedTuple, Sequence

import numpy as np

from ..formulas import dabc_from_object_points
from ..icp import nearest_model_points
from ..real_frames import RealItem, real_frames
from ..report import Row
from .icp import ICP_METHODS, PERTURBATION, icp_start
from ..bounds import first_order, identity_jacobian
from .pipeline import first_order_rows
from .rows import PoseError, icp_fit_rows, max_finite, measure, solve_or_refused

__all__ = ["check_real", "open3d_serial", "RealIcpRun", "RobustSolve", "RealInstance", "real_icp_and_e",
           "MAX_FRAMES"]

#: verification.icp.icp's last correspondence distance (metres): its correspondence set.
ICP_FINAL_DISTANCE = 0.004
#: Rotation / translation tolerance (deg, mm) of the (e) rows against the GT,
#: also the gate of (e'): ICP-from-perturbed within it of the GT.
ICP_TOL = (5.0, 15.0)
#: Real-frame ICP convergence (deg, mm): ICP from the perturbed GT against ICP
#: from the GT itself (same method, points, settings).  No annotation enters
#: it, so it can be tight: it checks that ICP's basin covers a 10°/2 cm start.
ICP_CONVERGENCE_TOL = (1.0, 3.0)
#: Real-frame annotation agreement (deg, mm): ICP started at the GT against the
#: GT.  On real frames the annotation and the depth disagree (ICP from the GT
#: settles 3-5 mm and 0.6-9° away on LM-O image 3), so this measures the
#: dataset, not geo6d; the tolerance only catches a gross mismatch (wrong
#: units, frame or mask).
ANNOTATION_TOL = (10.0, 15.0)
#: (e)/(e') translation acceptance, in units of the robust solve's own scale
#: rms·d0/depth_spread.  That scale is a one-sigma-like a-posteriori estimate
#: (the residual it leaves, propagated into t) that ignores the coupling
#: through the rotation: t = Σ wκ(Rq − u)/S moves with the rotation error,
#: which the scale does not count -- hence a two-scale acceptance.
E_T_SCALES = 2.0
#: Assumed depth noise (metres) of the real frames, for ICP's inlier-RMSE tolerance.
REAL_NOISE = 0.002
#: (e) uses at most this many points of the mask / of ICP's matches (random subset, for time).
E_MAX_POINTS = 4000
#: At most this many frames per part (LM-O, YCB-V real, YCB-V syn), the first in id order: every
#: frame costs seconds of ICP (``shared/data`` holds one per part; a full dataset holds thousands).
MAX_FRAMES = 3


@contextlib.contextmanager
def open3d_serial():
    """Run Open3D single-threaded inside the block (restored after).

    Open3D's point-to-plane step sums JᵀJ / Jᵀr with an OpenMP reduction
    whose order depends on the thread schedule, so the same ICP differs run to
    run by ~1e-14 (relative) with several threads; with one it is
    bit-for-bit repeatable, which makes the report's worst values identical
    across runs with the same seed (every random choice already comes from
    run_all's seed).  Point-to-point (closed form on the correspondences) is
    deterministic either way.
    """
    import open3d as o3d

    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


class RealIcpRun(NamedTuple):
    """One ICP method on one instance: convergence (from the perturbed GT vs from the GT), annotation
    agreement (from the GT vs the GT), and fitness / inlier RMSE (metres) of the perturbed start's run."""

    method: str
    convergence: PoseError
    annotation: PoseError
    fitness: float
    inlier_rmse: float


class RobustSolve(NamedTuple):
    """(e) or (e') on one instance: robust and plain solve against the GT, the robust solve's translation
    scale rms·d0/depth_spread (metres), its inlier fraction and whether it says the pose is supported."""

    name: str
    robust: PoseError
    plain: PoseError
    scale: float
    inlier_fraction: float
    supported: bool  # IRLS's own diagnostics (gate=False)
    vouched: bool  # supported with the default gate: the pose's stated bounds are small


class RealInstance(NamedTuple):
    """Everything measured on one real instance; ``e_icp`` is None (and ``icp_failed`` says why) where ICP
    did not pass the (e') gate."""

    name: str
    runs: tuple[RealIcpRun, ...]
    e: RobustSolve
    e_icp: RobustSolve | None
    icp_failed: str


def _solve(it: RealItem, p: np.ndarray, t0: np.ndarray, dabc: np.ndarray) -> RobustSolve:
    import geo6d
    from geo6d.robust import solve_pose_robust

    # the accuracy rows take the fitted pose as it is (gate=False); the gated solve is the one users get
    rob = solve_pose_robust(p, t0, dabc, loss="tukey", gate=False)
    gated = solve_pose_robust(p, t0, dabc, loss="tukey")
    plain = geo6d.solve_pose(p, t0, dabc, gate=False)
    errs = [measure(s.R, s.t, it.R, it.t, it.symmetries, rotation_defined=it.rotation_defined) for s in (rob, plain)]
    return RobustSolve(it.name, errs[0], errs[1], rob.rms * float(t0[2]) / rob.depth_spread, rob.inlier_fraction,
                       bool(rob.supported), bool(gated.supported))


def real_icp_and_e(it: RealItem, rng) -> RealInstance:
    """ICP (both methods) from the perturbed GT and from the GT, then (e), (e') on one instance.

    ICP, per method, on the same model sample, observed subset and settings
    (:func:`verification.checks.icp.icp_start`): ``pert`` from the GT perturbed
    by 10°/2 cm, ``gt`` started at the GT.  Convergence = pose_error(pert, gt)
    (ICP's basin covers the start; no annotation in it); annotation agreement =
    pose_error(gt, GT) (where the depth puts the object against where the
    dataset says it is).  A real frame's GT is not the pose that minimises
    ICP's cost on its depth (ICP from the GT moves 3-5 mm / 0.6-9° on LM-O),
    so "pert vs GT" would mix the two.  Fitness / inlier RMSE are those of ``pert``.

    (e): ΔABC_i = a_i/d_i − a_0/d_0 from the nearest model points of every mask
    pixel under the GT pose, (e'): from ICP's own correspondences (``pert``,
    point-to-plane) -- the observed points within ICP's final correspondence
    distance and their nearest model points (a_0 = mean a_i, t0 = mean of the
    same points, so the reference is consistent) -- where that ICP converged
    (convergence tolerance) and lies within ``ICP_TOL`` of the GT (the (e')
    rows compare with the GT at that tolerance).  Each is solved by plain
    ``geo6d.solve_pose`` and by ``geo6d.robust.solve_pose_robust`` (Tukey,
    LMedS start).  Per instance it records the errors and the robust solve's
    translation scale ``rms·d0/depth_spread`` (= ‖r‖_w/√S, Cauchy–Schwarz on
    t = Σwκ(Rq − u)/S: how far residuals of the size the solver leaves can
    move t; the conditioning |t|/std(d) makes it 10-100× the per-point
    residual).
    """
    import geo6d

    sym, defined = it.symmetries, it.rotation_defined
    pts = it.points
    start = icp_start(it.model, pts, it.R, it.t, rng)
    runs, best, conv = [], None, None
    for method in ICP_METHODS:
        best = start.run(method)
        at_gt = start.run(method, it.R, it.t)
        conv = measure(best.R, best.t, at_gt.R, at_gt.t, sym, rotation_defined=defined)
        annot = measure(at_gt.R, at_gt.t, it.R, it.t, sym, rotation_defined=defined)
        runs.append(RealIcpRun(method, conv, annot, best.fitness, best.inlier_rmse))
    # (e') gate on the point-to-plane run (``best``): converged, and near enough the GT to be compared with it.
    err = measure(best.R, best.t, it.R, it.t, sym)
    converged = (not defined or conv.rotation <= ICP_CONVERGENCE_TOL[0]) \
        and conv.translation * 1e3 <= ICP_CONVERGENCE_TOL[1]
    icp_ok = converged and (not defined or err.rotation <= ICP_TOL[0]) and err.translation * 1e3 <= ICP_TOL[1]
    failed = "" if icp_ok else \
        f"{it.name} ({'not converged' if not converged else f'{err[0]:.1f}°/{err[1] * 1e3:.1f} mm from GT'})"
    sel = np.arange(len(pts)) if len(pts) <= E_MAX_POINTS else rng.choice(len(pts), E_MAX_POINTS, replace=False)
    p = pts[sel]
    t0 = geo6d.reference_point(p)
    # (e) the whole mask, nearest model points under the GT pose: real depth, real mask outliers, no ICP.
    # a_0 = Rᵀ(t0 − t), the object coordinates of t0 under the GT.
    a = nearest_model_points(p, it.R, it.t, it.model)
    e = _solve(it, p, t0, a / p[:, 2:3] - ((t0 - it.t) @ it.R) / t0[2])
    e_icp = None
    if icp_ok:
        # (e') ICP's own correspondences: points within its last distance, a_0 = mean a_i (consistent t0).
        a = nearest_model_points(pts, best.R, best.t, it.model)
        keep = np.flatnonzero(np.linalg.norm((pts - best.t) @ best.R - a, axis=1) <= ICP_FINAL_DISTANCE)
        if len(keep) > E_MAX_POINTS:
            keep = rng.choice(keep, E_MAX_POINTS, replace=False)
        p, a = pts[keep], a[keep]
        t0 = geo6d.reference_point(p)
        e_icp = _solve(it, p, t0, dabc_from_object_points(p, a, t0))
    return RealInstance(it.name, tuple(runs), e, e_icp, failed)


def _per_instance(names: Sequence[str], values: Sequence[float], scale: float, unit: str, tol: float) -> str:
    # Every instance's value, and which exceed the tolerance (named, never tuned away).
    vals = [(n, v * scale) for n, v in zip(names, values) if np.isfinite(v)]
    bad = [f"{n} {v:.2f}" for n, v in vals if not v <= tol]
    txt = ", ".join(f"{n} {v:.2f}" for n, v in vals) + f" {unit}"
    return txt + (f"; over tolerance: {', '.join(bad)}" if bad else "")


def _icp_rows(name: str, results: Sequence[RealInstance], excl: str) -> list[Row]:
    rows = []
    sym_note = "shape-symmetric objects (no symmetry transforms in the data) in the translation rows only"
    names = [r.name for r in results]
    for m in ICP_METHODS:
        meth = m.replace("_", "-")
        for pick, label, tol, what in (
                (lambda run: run.convergence, f"ICP {meth}: start {PERTURBATION} vs start at GT (convergence)",
                 ICP_CONVERGENCE_TOL, "same method, points and settings; no annotation in it"),
                (lambda run: run.annotation, f"ICP {meth} started at GT vs GT (annotation agreement)",
                 ANNOTATION_TOL, "measures the dataset's GT-depth disagreement, not geo6d")):
            errs = [pick(run) for r in results for run in r.runs if run.method == m]
            # Informational: these rows measure Open3D ICP's basin and the dataset's GT,
            # not geo6d; they are reported, and (e') below only uses converged instances.
            rot, n_rot = max_finite(e.rotation for e in errs)
            rows.append(Row("real", f"{name}: {label}: rotation", n_rot, rot, tol[0], "deg",
                            detail="; ".join(x for x in (what, _per_instance(names, [e.rotation for e in errs], 1.0,
                                                                             "deg", tol[0]),
                                                         excl, sym_note if n_rot < len(errs) else "") if x),
                            informational=True))
            tr, n_tr = max_finite(e.translation for e in errs)
            rows.append(Row("real", f"{name}: {label}: translation", n_tr, tr * 1e3, tol[1], "mm",
                            detail="; ".join(x for x in (what, _per_instance(names, [e.translation for e in errs],
                                                                             1e3, "mm", tol[1]), excl) if x),
                            informational=True))
    runs = [run for r in results for run in r.runs]
    rows += icp_fit_rows("real", f"{name}: ", [r.fitness for r in runs], [r.inlier_rmse for r in runs], 0.6,
                         REAL_NOISE * 1e3, fitness_detail="real masks hold background / occluder pixels")
    return rows


def _e_rows(name: str, label: str, solves: Sequence[RobustSolve], gate: str = "") -> list[Row]:
    # rotation against the ICP tolerance; translation against E_T_SCALES times the robust
    # solve's own a-posteriori scale ‖r‖_w/√S = rms·d0/depth_spread (no GT in it).
    if not solves:
        return [Row("real", f"{name}: {label}", 0, float("nan"), 0, skipped=True, detail="no instance")]
    rot, n_rot = max_finite(s.robust.rotation for s in solves)
    e_t = np.array([s.robust.translation for s in solves])
    bound = np.array([s.scale for s in solves])
    per = ", ".join(f"{s.name} {et * 1e3:.1f}/{b * 1e3:.0f}" for s, et, b in zip(solves, e_t, bound))
    detail = (f"|Δt| / scale (mm): {per}; max |Δt|: robust {e_t.max() * 1e3:.1f} mm, plain solve_pose "
              f"{max(s.plain.translation for s in solves) * 1e3:.1f} mm; "
              f"min inlier fraction {min(s.inlier_fraction for s in solves):.2f}")
    if gate:
        detail = gate + "; " + detail
    unsupported = [s.name for s in solves if not s.supported]
    vouched = [s for s in solves if s.vouched]
    bad = [s.name for s in vouched if not (s.robust.translation <= E_T_SCALES * s.scale
                                          and not s.robust.rotation > ICP_TOL[0])]
    return [
        Row("real", f"{name}: {label}: vouched for (default gate) and inaccurate", len(solves), len(bad), 0,
            "instances", detail=f"vouched for {len(vouched)} of {len(solves)} (the others: t withheld, stated "
                                f"bounds over 10 % of ‖t‖ or 5°)" + (f"; inaccurate: {', '.join(bad)}" if bad else "")),
        # the diagnostics must be true: these fits are accurate (the rows below), so each must say so
        Row("real", f"{name}: {label}: reports supported (inlier majority, t explains the depth)", len(solves),
            1.0 - len(unsupported) / len(solves), 1.0, "", ">=",
            detail="fraction of instances with supported=True" + (f"; not: {', '.join(unsupported)}"
                                                                  if unsupported else "")),
        Row("real", f"{name}: {label} vs GT: rotation", n_rot, rot, ICP_TOL[0], "deg", skipped=n_rot == 0,
            detail=("no instance with a defined rotation (shape-symmetric objects only); " if n_rot == 0 else "")
            + detail),
        Row("real", f"{name}: {label}: |Δt| / (rms·d0/depth_spread), max", len(e_t), float((e_t / bound).max()),
            E_T_SCALES, detail=f"{E_T_SCALES:g} scales: rms·d0/depth_spread is a one-sigma-like a-posteriori "
                               f"estimate that ignores the coupling of t with the rotation error; {detail}"),
    ]


def _frame_rows(name: str, results: Sequence[RealInstance], left_out: Sequence[str]) -> list[Row]:
    excl = f"left out: {', '.join(left_out)}" if left_out else ""
    rows = _icp_rows(name, results, excl)
    rows += _e_rows(name, "(e) solve_pose_robust(ΔABC: nearest model points, whole mask)", [r.e for r in results])
    failed = [r.icp_failed for r in results if r.icp_failed]
    gate = (f"ICP passed = point-to-plane from {PERTURBATION} converged (convergence tolerance) and lies within "
            f"{ICP_TOL[0]:g}°/{ICP_TOL[1]:g} mm of the GT" + (f"; not passed: {', '.join(failed)}" if failed else ""))
    rows += _e_rows(name, "(e') solve_pose_robust(ΔABC from ICP correspondences, where ICP passed)",
                    [r.e_icp for r in results if r.e_icp is not None], gate)
    return rows


def check_real(data_dir: str, rng, *, max_frames: int = MAX_FRAMES) -> list[Row]:
    """The ``real`` rows of the frames under ``data_dir`` (every random choice from ``rng``)."""
    import geo6d

    rows = []
    for part in real_frames(data_dir):
        if not part.frames:
            rows.append(Row("real", f"{part.part}: data", 0, float("nan"), 0, skipped=True, detail=part.missing))
            continue
        for frame in part.frames[:max_frames]:
            items, left_out = frame.read()
            if not items:  # e.g. every instance under MIN_VISIB: nothing to measure, said so
                rows.append(Row("real", f"{frame.name}: instances", 0, float("nan"), 0, skipped=True,
                                detail="no instance kept" + (f"; left out: {', '.join(left_out)}" if left_out else "")))
                continue
            # Exactness on real points: ΔABC of the (re-orthonormalised) GT gives back the GT.
            res = []
            for it in items:
                t0 = geo6d.reference_point(it.points)
                dabc = geo6d.object_targets(it.points, it.R, it.t, t0)
                sol = solve_or_refused(it.points, t0, dabc)
                res.append((None if sol is None else measure(sol.R, sol.t, it.R, it.t),
                            first_order(*identity_jacobian(it.points, t0, dabc, it.R, it.t), it.t)))
            rows += first_order_rows("real", f"{frame.name}: solve_pose(object_targets(GT)) = GT", res)
            with open3d_serial():
                results = [real_icp_and_e(it, rng) for it in items]
            rows += _frame_rows(frame.name, results, left_out)
        if len(part.frames) > max_frames:
            rest = part.frames[max_frames:]
            rows.append(Row("real", f"{part.part}: frames not checked", len(rest), float("nan"), 0, skipped=True,
                            detail=f"the first {max_frames} of {len(part.frames)} frames checked (MAX_FRAMES); "
                                   f"not checked: {', '.join(f.name for f in rest[:5])}"
                                   + (" …" if len(rest) > 5 else "")))
    return rows
