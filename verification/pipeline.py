"""Every verification check, and :func:`run_all` which runs them into a :class:`Report`.

Groups (see ``python -m verification`` for the table):

* ``umeyama`` -- the closed form against exact answers, scipy's
  ``Rotation.align_vectors`` (an independent Kabsch), Open3D's
  ``TransformationEstimationPointToPoint``; reflections, coplanar and
  degenerate inputs; batch = loop.
* ``identity`` -- the sympy proof of docs/design.md §3 and the erratum, and the
  library's residuals on rendered crops.
* ``render`` -- the renderer against the mesh (depth points lie on it), the
  library's camera model (``geo6d.project`` of the hit points lands on the
  pixel) and a z-buffer of per-object renders (mutual occlusion).
* ``pipeline`` -- (a) ``object_targets`` from the GT pose = ΔABC from the
  renderer's hit points; (b) Umeyama on (object ↔ observed) points; (c)
  ``solve_pose`` on those ΔABC; clean and with 1 mm depth noise.
* ``icp`` -- Open3D ICP (point-to-point, point-to-plane) from the GT
  perturbed by 10° and 2 cm, and (d) ``solve_pose`` fed ΔABC built from the
  ICP's nearest-model-point correspondences (not the ground truth).
* ``real`` (with ``data_dir``) -- LM-O image 3 and the two YCB-Video frames
  of ``shared/data``.  ICP is not checked against the GT directly: on real
  frames the annotation and the depth disagree by a few mm / degrees (ICP
  started *at* the GT settles 3-5 mm and 0.6-9° away on LM-O image 3), so
  per method there are (a) convergence rows -- ICP from the 10°/2 cm
  perturbed GT against ICP from the GT itself, same points and settings,
  1° / 3 mm -- and (b) annotation-agreement rows -- ICP from the GT against
  the GT, 10° / 15 mm, a measure of the dataset, not of geo6d.  Then (e)
  ``geo6d.robust.solve_pose_robust`` (Tukey IRLS, LMedS start) on ΔABC from
  the nearest model points of every mask pixel (real depth, real background /
  occluder pixels, no ICP), (e') the same on ICP's own correspondences where
  ICP passed.  Translation is checked against 2× the solver's own
  a-posteriori scale ``rms·d0/depth_spread`` (= ‖r‖_w/√S: the residual it
  leaves, propagated into t as if fully correlated with κ; one-sigma-like,
  blind to the coupling through the rotation error), because the identity's
  t is conditioned by
  ``|t|/std(d)`` (14-130 on these crops): a 1.5 mm model/depth
  inconsistency is worth 20-200 mm of t, so "a few mm" is out of reach for
  it on real depth, whatever the estimator.  Instances with ``visib_fract <
  0.5`` are left out (named in the detail); shape-symmetric YCB-V objects
  (no symmetry transforms in the data) enter translation rows only.
  Open3D runs single-threaded in these checks (:func:`_open3d_serial`), so
  the rows are bit-for-bit repeatable for a given seed.

ΔABC is rebuilt here from object points, independently of the library:
``ΔABC_i = a_i/d_i − a_0/d_0`` with ``a_0 = mean_i a_i``, which is exactly
``Rᵀ(t0 − t)`` for the "mean" reference point ``t0 = mean_i x_i`` (because
``x_i = R a_i + t`` is affine) -- so no pose enters it.

Noise note: with noisy depth, ``solve_pose`` is biased (errors in the
regressor ``κ_i = Δd_i/(d_i d_0)`` attenuate ``t``, by about
``2 σ² |t| / var(d)``), unlike Umeyama; the noisy tolerances of (c) and (d)
include that predicted bias.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from geo6d._progress import progress_bar
from geo6d.metrics import YCBV_BOP_SYMMETRIC

from .icp import icp, nearest_model_points, o3d_point_to_point, pose_error
from .report import Report, Row
from .umeyama import umeyama

__all__ = ["run_all", "Case", "synthetic_cases", "FAULTS", "SYNTHETIC_NOISE", "CHECKS"]

#: Depth noise (metres, Gaussian std) of the noisy synthetic crops.
SYNTHETIC_NOISE = 0.001
#: Deliberate corruptions for the report's failure path (``run_all(fault=...)``):
#: "pose_offset" shifts the recorded GT translation of every synthetic crop by 1 cm
#: after rendering (a wrong annotation); "mirror_x" mirrors the observed
#: points in x (a wrong camera model).
FAULTS = ("pose_offset", "mirror_x")
_CROP = 160
_LM_K = (572.4114, 573.57043)
_PERTURB_DEG, _PERTURB_M = 10.0, 0.02
#: verification.icp.icp's last correspondence distance (metres): its correspondence set.
_ICP_FINAL_DISTANCE = 0.004
#: Rotation / translation tolerance (deg, mm) of the (e) rows against the GT,
#: also the gate of (e'): ICP-from-perturbed within it of the GT.
_ICP_TOL = (5.0, 15.0)
#: Real-frame ICP convergence (deg, mm): ICP from the perturbed GT against ICP
#: from the GT itself (same method, points, settings).  No annotation enters
#: it, so it can be tight: it checks that ICP's basin covers a 10°/2 cm start.
_ICP_CONVERGENCE_TOL = (1.0, 3.0)
#: Real-frame annotation agreement (deg, mm): ICP started at the GT against the
#: GT.  On real frames the annotation and the depth disagree (ICP from the GT
#: settles 3-5 mm and 0.6-9° away on LM-O image 3), so this measures the
#: dataset, not geo6d; the tolerance only catches a gross mismatch (wrong
#: units, frame or mask).
_ANNOTATION_TOL = (10.0, 15.0)
#: (e)/(e') translation acceptance, in units of the robust solve's own scale
#: rms·d0/depth_spread.  That scale is a one-sigma-like a-posteriori estimate
#: (the residual it leaves, propagated into t) that ignores the coupling
#: through the rotation: t = Σ wκ(Rq − u)/S moves with the rotation error,
#: which the scale does not count -- hence a two-scale acceptance.
_E_T_SCALES = 2.0
#: Assumed depth noise (metres) of the real frames, for the predicted solver bias.
_REAL_NOISE = 0.002


# --------------------------------------------------------------------------- synthetic crops
@dataclass
class Case:
    """One rendered crop of a target object (index 0 of the scene) with an occluder."""

    mesh: Any
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    result: Any
    points: np.ndarray  # (N, 3) observed, camera frame (back-projected depth of the visible mask)
    pixels: np.ndarray  # (N, 2) (u, v)
    object_points: np.ndarray  # (N, 3) renderer hit points, object frame
    depth_noise: float
    scene: tuple  # (meshes, poses)


def _crop_K() -> np.ndarray:
    fx, fy = _LM_K
    return np.array([[fx, 0.0, _CROP / 2], [0.0, fy, _CROP / 2], [0.0, 0.0, 1.0]])


def synthetic_cases(
    seed: int = 0,
    poses_per_object: int = 2,
    depth_noise: float = 0.0,
    missing_fraction: float = 0.0,
    objects: tuple[str, ...] | None = None,
    fault: str | None = None,
) -> list[Case]:
    """Rendered 160×160 crops (LineMOD focal length) of each procedural object, partly occluded.

    Poses: uniform random rotation, ``t = (N(0, 2 cm), N(0, 2 cm), U(0.55, 0.8) m)``;
    the occluder (the next procedural object) sits 15 cm nearer, 6 cm to a
    random side.  The same ``seed`` gives the same poses for any noise level.
    """
    from scipy.spatial.transform import Rotation

    import geo6d
    from geo6d.data.objects import PROCEDURAL_OBJECTS, procedural_object
    from geo6d.data.render import render

    if fault is not None and fault not in FAULTS:
        raise ValueError(f"expected 'fault' in {FAULTS} or None, got {fault!r}")
    names = PROCEDURAL_OBJECTS if objects is None else tuple(objects)
    meshes = {n: procedural_object(n) for n in PROCEDURAL_OBJECTS}
    K = _crop_K()
    rng = np.random.default_rng(seed)
    cases = []
    for i, name in enumerate(names):
        occ_name = PROCEDURAL_OBJECTS[(PROCEDURAL_OBJECTS.index(name) + 1) % len(PROCEDURAL_OBJECTS)]
        for _ in range(poses_per_object):
            for _attempt in range(20):
                R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
                t = np.array([rng.normal(0, 0.02), rng.normal(0, 0.02), rng.uniform(0.55, 0.8)])
                Ro = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
                ang = rng.uniform(0, 2 * math.pi)
                to = t + np.array([0.06 * math.cos(ang), 0.06 * math.sin(ang), -0.15])
                noise_seed = int(rng.integers(2**31))
                scene = ([meshes[name], meshes[occ_name]], [(R, t), (Ro, to)])
                res = render(*scene, K, _CROP, _CROP, depth_noise=depth_noise,
                             missing_fraction=missing_fraction, rng=noise_seed)
                mask = res.mask(0) & res.valid
                if mask.sum() >= 300:
                    break
            pts, pix = geo6d.backproject(res.depth, K, mask=mask)
            obj = res.object_points[pix[:, 1], pix[:, 0]]
            t_rec = t.copy()
            if fault == "pose_offset":
                t_rec = t + np.array([0.01, 0.0, 0.0])
            elif fault == "mirror_x":
                pts = pts * np.array([-1.0, 1.0, 1.0])
            cases.append(Case(meshes[name], R, t_rec, K, res, pts, pix, obj, depth_noise, scene))
    return cases


def _dabc_from_object_points(points: np.ndarray, obj: np.ndarray, t0: np.ndarray) -> np.ndarray:
    """ΔABC_i = a_i/d_i − a_0/d_0 with a_0 = mean a_i (valid for the "mean" t0)."""
    return obj / points[:, 2:3] - obj.mean(axis=0) / t0[2]


def _bias_allowance(case: Case) -> float:
    """Predicted attenuation bias of solve_pose's t under depth noise (metres): 2 σ² |t| / var(d)."""
    var = float(np.var(case.points[:, 2]))
    return 2.0 * case.depth_noise**2 * float(np.linalg.norm(case.t)) / max(var, 1e-12)


def _pose_rows(group: str, label: str, errs: list[tuple[float, float]], tol_deg: float, tol_mm: float,
               detail: str = "") -> list[Row]:
    rot = max(e[0] for e in errs) if errs else float("nan")
    tr = max(e[1] for e in errs) * 1e3 if errs else float("nan")
    return [
        Row(group, f"{label}: rotation", len(errs), rot, tol_deg, "deg", detail=detail),
        Row(group, f"{label}: translation", len(errs), tr, tol_mm, "mm", detail=detail),
    ]


# --------------------------------------------------------------------------- umeyama
def _random_problems(rng, B, N, scale=False, planar=False):
    from scipy.spatial.transform import Rotation

    R = Rotation.random(B, random_state=int(rng.integers(2**31))).as_matrix()
    t = rng.normal(0, 0.5, (B, 3))
    s = rng.uniform(0.5, 2.0, B) if scale else np.ones(B)
    src = rng.normal(0, 0.1, (B, N, 3))
    if planar:
        src[..., 2] = 0.0
    dst = s[:, None, None] * np.einsum("bij,bnj->bni", R, src) + t[:, None]
    return src, dst, R, t, s


def check_umeyama(rng) -> list[Row]:
    from scipy.spatial.transform import Rotation

    rows = []
    # Exact recovery, batched, with scale and weights.
    B, N = 400, 30
    src, dst, R, t, s = _random_problems(rng, B, N, scale=True)
    w = rng.uniform(0.1, 1.0, (B, N))
    res = umeyama(src, dst, with_scale=True, weights=w)
    err = max(np.abs(res.R - R).max(), np.abs(res.t - t).max(), np.abs(res.scale - s).max())
    rows.append(Row("umeyama", "exact similarity recovered (batched, weighted): max |ΔR|,|Δt|,|Δs|", B, err, 1e-9))
    # Coplanar points (rank-2 covariance) are still a unique, proper solution.
    src, dst, R, t, _ = _random_problems(rng, 100, 12, planar=True)
    res = umeyama(src, dst)
    err = max(np.abs(res.R - R).max(), np.abs(res.t - t).max(), np.abs(np.linalg.det(res.R) - 1).max())
    rows.append(Row("umeyama", "coplanar points: exact rotation, det +1", 100, err, 1e-9))
    # Noisy weighted problems vs scipy's Kabsch (align_vectors), one by one.
    B = 100
    src, dst, _, _, _ = _random_problems(rng, B, 25)
    dst = dst + rng.normal(0, 0.02, dst.shape)
    w = rng.uniform(0.1, 1.0, (B, 25))
    res = umeyama(src, dst, weights=w)
    worst = 0.0
    for b in range(B):
        wn = w[b] / w[b].sum()
        sc = src[b] - wn @ src[b]
        dc = dst[b] - wn @ dst[b]
        Rs = Rotation.align_vectors(dc, sc, weights=w[b])[0].as_matrix()
        worst = max(worst, np.abs(res.R[b] - Rs).max())
    rows.append(Row("umeyama", "noisy weighted problems vs scipy Rotation.align_vectors: max |ΔR|", B, worst, 1e-9))
    # Reflected data: the best proper rotation, never a reflection.
    src, dst, _, _, _ = _random_problems(rng, B, 20)
    dst = dst * np.array([1.0, 1.0, -1.0])
    res = umeyama(src, dst)
    worst = float(np.abs(np.linalg.det(res.R) - 1).max())
    for b in range(B):
        Rs = Rotation.align_vectors(dst[b] - dst[b].mean(0), src[b] - src[b].mean(0))[0].as_matrix()
        worst = max(worst, np.abs(res.R[b] - Rs).max())
    rows.append(Row("umeyama", "mirrored data: det +1 and = align_vectors: max |ΔR|, |det−1|", B, worst, 1e-9))
    # Batch path = loop of single problems.
    src, dst, _, _, _ = _random_problems(rng, 50, 10, scale=True)
    dst = dst + rng.normal(0, 0.01, dst.shape)
    bat = umeyama(src, dst, with_scale=True)
    worst = 0.0
    for b in range(50):
        one = umeyama(src[b], dst[b], with_scale=True)
        worst = max(worst, np.abs(one.R - bat.R[b]).max(), np.abs(one.t - bat.t[b]).max(), abs(one.scale - bat.scale[b]))
    rows.append(Row("umeyama", "batched = one-by-one: max difference", 50, worst, 1e-12))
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
    worst = 0.0
    src, dst, _, _, _ = _random_problems(rng, 40, 50, scale=True)
    dst = dst + rng.normal(0, 0.01, dst.shape)
    for with_scale in (False, True):
        res = umeyama(src, dst, with_scale=with_scale)
        for b in range(len(src)):
            Ro, to, so = o3d_point_to_point(src[b], dst[b], with_scale=with_scale)
            worst = max(worst, np.abs(Ro - res.R[b]).max(), np.abs(to - res.t[b]).max(), abs(so - res.scale[b]))
    rows.append(Row("umeyama", "= Open3D TransformationEstimationPointToPoint (±scale): max difference",
                    2 * len(src), worst, 1e-9))
    return rows


# --------------------------------------------------------------------------- identity
def check_identity(cases: list[Case]) -> list[Row]:
    import geo6d

    from .identity import prove_identity

    rows = []
    proof = prove_identity()
    n_bad = sum(e != 0 for e in proof.residuals["corrected"])
    rows.append(Row("identity", "sympy: corrected identity (docs/design.md §3) cancels to 0", 3, n_bad, 0, "components"))
    n_bad = sum(e != 0 for e in proof.residuals["printed_minus_named"])
    rows.append(Row("identity", f"sympy: printed Eq.3 − lhs = {proof.named_term}", 3, n_bad, 0, "components"))
    rows.append(Row("identity", "sympy: printed Eq.3 residual at a rational witness", 1, proof.witness_value, 1e-2,
                    comparison=">=", detail="must be non-zero: the printed Eq. 3 is wrong"))
    worst, smallest = 0.0, float("inf")
    for c in cases:
        t0 = geo6d.reference_point(c.points)
        dabc = _dabc_from_object_points(c.points, c.object_points, t0)
        worst = max(worst, float(np.abs(geo6d.constraint_residual(c.points, t0, dabc, c.R, c.t)).max()))
        pr = geo6d.paper_eq3_residual(c.points, t0, dabc, c.R, c.t)
        smallest = min(smallest, float(np.sqrt(np.mean(pr**2))))
    rows.append(Row("identity", "constraint_residual on rendered crops (renderer ΔABC, GT pose)", len(cases), worst, 1e-6))
    rows.append(Row("identity", "paper_eq3_residual on rendered crops: smallest RMS", len(cases), smallest, 1e-2,
                    comparison=">="))
    return rows


# --------------------------------------------------------------------------- renderer
def check_render(cases: list[Case]) -> list[Row]:
    import open3d as o3d

    import geo6d
    from geo6d.data.render import render

    dist, proj, mism, n_px = 0.0, 0.0, 0, 0
    for c in cases:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(c.mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(c.mesh.faces.astype(np.uint32)))
        a = (c.points - c.t) @ c.R  # Rᵀ(x − t) of the back-projected depth
        d = scene.compute_distance(o3d.core.Tensor(a.astype(np.float32))).numpy()
        dist = max(dist, float(d.max()))
        uv = geo6d.project(c.object_points @ c.R.T + c.t, c.K)
        proj = max(proj, float(np.abs(uv - c.pixels).max()))
        # Occlusion: labels must equal the arg-min of per-object depths (a z-buffer).
        meshes, poses = c.scene
        solo = np.stack([render([m], [p], c.K, _CROP, _CROP).depth_clean for m, p in zip(meshes, poses)])
        solo[solo == 0] = np.inf
        zbuf = np.where(np.isfinite(solo.min(axis=0)), np.argmin(solo, axis=0), -1)
        mism += int(np.count_nonzero(zbuf != c.result.labels))
        n_px += zbuf.size
    return [
        Row("render", "depth points (GT pose) to mesh surface (Open3D compute_distance)", len(cases), dist * 1e3, 1e-3, "mm"),
        Row("render", "geo6d.project(hit points) vs pixel (u, v)", len(cases), proj, 1e-3, "px"),
        Row("render", "mutual occlusion = z-buffer of per-object renders: mismatched pixels", len(cases), mism, 0,
            "px", detail=f"{n_px} pixels compared"),
    ]


# --------------------------------------------------------------------------- pipeline (a)-(c)
def check_pipeline(clean: list[Case], noisy: list[Case]) -> list[Row]:
    import geo6d

    rows = []
    worst = 0.0
    for c in clean:
        t0 = geo6d.reference_point(c.points)
        lib = geo6d.object_targets(c.points, c.R, c.t, t0)
        worst = max(worst, float(np.abs(lib - _dabc_from_object_points(c.points, c.object_points, t0)).max()))
    rows.append(Row("pipeline", "(a) object_targets(GT pose) = ΔABC from renderer hit points", len(clean), worst, 1e-6))
    for label, cases, tol in (("clean", clean, (1e-4, 1e-3)), (f"σ={SYNTHETIC_NOISE * 1e3:g} mm", noisy, (0.5, 1.0))):
        errs = []
        for c in cases:
            r = umeyama(c.object_points, c.points)
            errs.append(pose_error(r.R, r.t, c.R, c.t))
        rows += _pose_rows("pipeline", f"(b) Umeyama(object ↔ observed points), {label}", errs, *tol)
    errs = []
    for c in clean:
        t0 = geo6d.reference_point(c.points)
        sol = geo6d.solve_pose(c.points, t0, _dabc_from_object_points(c.points, c.object_points, t0))
        errs.append(pose_error(sol.R, sol.t, c.R, c.t))
    rows += _pose_rows("pipeline", "(c) solve_pose(features, renderer ΔABC), clean", errs, 1e-3, 1e-2,
                       detail="float32 ray casting: ~1e-7 relative depth, amplified by the conditioning of t")
    errs, biases = [], []
    for c in noisy:
        t0 = geo6d.reference_point(c.points)
        sol = geo6d.solve_pose(c.points, t0, _dabc_from_object_points(c.points, c.object_points, t0))
        errs.append(pose_error(sol.R, sol.t, c.R, c.t))
        biases.append(_bias_allowance(c))
    rows += _pose_rows("pipeline", f"(c) solve_pose(features, renderer ΔABC), σ={SYNTHETIC_NOISE * 1e3:g} mm", errs,
                       2.0, 20.0, detail=f"solve_pose is biased under depth noise (errors in κ attenuate t); "
                       f"predicted 2σ²|t|/var(d): max {max(biases) * 1e3:.2f} mm")
    return rows


# --------------------------------------------------------------------------- ICP and (d)
def _perturb(R, t, rng):
    from scipy.spatial.transform import Rotation

    ax = rng.normal(size=3)
    ax /= np.linalg.norm(ax)
    dt = rng.normal(size=3)
    dt *= _PERTURB_M / np.linalg.norm(dt)
    return Rotation.from_rotvec(math.radians(_PERTURB_DEG) * ax).as_matrix() @ R, t + dt


def _icp_and_d(items, rng, methods=("point_to_point", "point_to_plane"), n_model=6000):
    """items: (model (Mesh or points), symmetries, observed points, R_gt, t_gt, depth_noise).

    Runs ICP from the perturbed GT with each method, then (d) on the last
    method's result.  Returns errors, fitness / RMSE and the (d) errors."""
    import geo6d
    from geo6d.data.objects import Mesh

    from .icp import estimate_normals

    out = {m: [] for m in methods}
    out.update(d=[], fitness=[], rmse=[], bias=[])
    for model, sym, pts, R, t, noise in items:
        if isinstance(model, Mesh):
            mpts, mnrm = model.sample_points(n_model, rng=int(rng.integers(2**31)), return_normals=True)
        else:
            mpts, mnrm = model, estimate_normals(model)
        sub = pts if len(pts) <= 2000 else pts[rng.choice(len(pts), 2000, replace=False)]
        R0, t0_ = _perturb(R, t, rng)
        best = None
        for method in methods:
            best = icp(mpts, sub, R0, t0_, method=method, model_normals=mnrm)
            out[method].append(pose_error(best.R, best.t, R, t, sym))
            out["fitness"].append(best.fitness)
            out["rmse"].append(best.inlier_rmse)
        # (d): ΔABC from the nearest model points under the ICP pose, not from the GT.
        a = nearest_model_points(pts, best.R, best.t, model)
        t0 = geo6d.reference_point(pts)
        sol = geo6d.solve_pose(pts, t0, _dabc_from_object_points(pts, a, t0))
        out["d"].append(pose_error(sol.R, sol.t, R, t, sym))
        out["bias"].append(2.0 * noise**2 * float(np.linalg.norm(t)) / max(float(np.var(pts[:, 2])), 1e-12))
    return out


def _icp_rows(group, prefix, out, tol_p2p, tol_p2pl, tol_d, noise_mm, min_fitness=0.9):
    rows = []
    for m, tol in (("point_to_point", tol_p2p), ("point_to_plane", tol_p2pl)):
        if m in out:
            rows += _pose_rows(group, f"{prefix}ICP {m.replace('_', '-')} vs GT", out[m], *tol)
    if out["fitness"]:
        rows.append(Row(group, f"{prefix}ICP fitness (fraction of observed points matched), min", len(out["fitness"]),
                        min(out["fitness"]), min_fitness, comparison=">="))
        rows.append(Row(group, f"{prefix}ICP inlier RMSE, max", len(out["rmse"]), max(out["rmse"]) * 1e3,
                        2.0 + 2.0 * noise_mm, "mm", detail="model sampling (~1.5 mm spacing) + depth noise"))
    rows += _pose_rows(group, f"{prefix}(d) solve_pose(ΔABC from ICP correspondences) vs GT", out["d"], *tol_d,
                       detail=f"predicted solver bias 2σ²|t|/var(d): max {max(out['bias']) * 1e3:.2f} mm"
                       if out["bias"] and max(out["bias"]) > 0 else "")
    return rows


def check_icp(clean: list[Case], noisy: list[Case], rng) -> list[Row]:
    # The 32-gon cylinder's turn about its axis is (nearly) unobservable from
    # geometry alone, so ICP is checked on the other objects.
    def items(cases):
        return [(c.mesh, c.mesh.symmetries, c.points, c.R, c.t, c.depth_noise) for c in cases
                if c.mesh.name != "cylinder"]

    rows = []
    # Point-to-point with a sampled model slides along the planar faces of the
    # prisms (translation along a visible edge is weakly constrained).
    out = _icp_and_d(items(clean), rng)
    rows += _icp_rows("icp", "clean, start 10°/2 cm: ", out, (10.0, 15.0), (1.5, 3.0), (1.5, 3.0), 0.0)
    out = _icp_and_d(items(noisy), rng)
    rows += _icp_rows("icp", f"σ={SYNTHETIC_NOISE * 1e3:g} mm, start 10°/2 cm: ", out, (10.0, 15.0), (1.5, 3.0),
                      (2.0, 20.0), SYNTHETIC_NOISE * 1e3)
    return rows


# --------------------------------------------------------------------------- real data (e)
def _read_png(path):
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im)


#: Instances less visible than this (BOP ``visib_fract``) are left out of the
#: ICP / (e) rows: LM-O's ape in image 3 is 20 % visible (213 points), too few
#: for ICP from a 10° start (fitness 0.64, 27-108° off).  Stated, not tuned:
#: "at least half of the object visible"; the half-occluded eggbox (0.507) stays in.
_MIN_VISIB = 0.5
#: YCB-V classes (1-based, ``classes.txt``) whose *shape* is symmetric: BOP's
#: ``symmetric_obj_ids`` for ycbv [1, 13, 14, 16, 18, 19, 20, 21] plus the cans 4
#: and 6, symmetric in shape (BOP lists only what texture leaves symmetric; ICP
#: and the identity see shape only).  No symmetry transforms are in the data,
#: so their rotation error is not defined: they enter the translation rows only.
_YCB_SHAPE_SYMMETRIC = frozenset(YCBV_BOP_SYMMETRIC) | {4, 6}
#: (e) uses the points ICP matched within its final correspondence distance,
#: at most this many (random subset, for time).
_E_MAX_POINTS = 4000


@dataclass
class RealItem:
    """One annotated instance of a real frame."""

    name: str
    model: Any  # Mesh (LM-O) or (M, 3) points (YCB-V)
    symmetries: Any  # (S, 4, 4) or None
    rotation_defined: bool
    points: np.ndarray
    R: np.ndarray
    t: np.ndarray


def _lmo_items(root):
    import geo6d
    from geo6d.data.objects import load_mesh

    lmo = os.path.join(root, "lmo")
    scene = os.path.join(lmo, "test", "000002")
    with open(os.path.join(scene, "scene_gt.json")) as fh:
        gt = json.load(fh)["3"]
    with open(os.path.join(scene, "scene_gt_info.json")) as fh:
        gt_info = json.load(fh)["3"]
    with open(os.path.join(scene, "scene_camera.json")) as fh:
        cam = json.load(fh)["3"]
    with open(os.path.join(lmo, "models_eval", "models_info.json")) as fh:
        info = json.load(fh)
    K = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)
    depth = _read_png(os.path.join(scene, "depth", "000003.png"))
    scale = float(cam.get("depth_scale", 1.0)) * 1e-3  # BOP depth × depth_scale = mm
    items, left_out = [], []
    for k, inst in enumerate(gt):
        oid = int(inst["obj_id"])
        sym = info[str(oid)].get("symmetries_discrete")
        mesh = load_mesh(os.path.join(lmo, "models_eval", f"obj_{oid:06d}.ply"), "mm", symmetries=sym)
        R = geo6d.orthonormalize(np.asarray(inst["cam_R_m2c"], dtype=np.float64).reshape(3, 3))
        t = np.asarray(inst["cam_t_m2c"], dtype=np.float64) * 1e-3
        mask = _read_png(os.path.join(scene, "mask_visib_derived", f"000003_{k:06d}.png")) > 0
        pts, _ = geo6d.backproject(depth, K, mask=mask, depth_scale=scale)
        visib = float(gt_info[k]["visib_fract"])
        if visib < _MIN_VISIB or len(pts) < 100:
            left_out.append(f"obj {oid} (visib_fract {visib:.2f}, {len(pts)} points)")
            continue
        items.append(RealItem(f"obj {oid}", mesh, mesh.symmetries, True, pts, R, t))
    return items, left_out


def _ycb_items(root, frame):
    import scipy.io

    import geo6d

    base = os.path.join(root, "ycbv_original")
    with open(os.path.join(base, "image_sets", "classes.txt")) as fh:
        classes = [ln.strip() for ln in fh if ln.strip()]
    meta = scipy.io.loadmat(os.path.join(base, frame + "-meta.mat"))
    K = np.asarray(meta["intrinsic_matrix"], dtype=np.float64)
    depth = _read_png(os.path.join(base, frame + "-depth.png"))
    label = _read_png(os.path.join(base, frame + "-label.png"))
    factor = float(np.asarray(meta["factor_depth"]).reshape(-1)[0])
    items, left_out = [], []
    for k, cls in enumerate(np.asarray(meta["cls_indexes"]).reshape(-1).astype(int)):
        pose = np.asarray(meta["poses"], dtype=np.float64)[:, :, k]
        R = geo6d.orthonormalize(pose[:, :3])
        pts, _ = geo6d.backproject(depth, K, mask=label == cls, depth_scale=1.0 / factor)
        model = np.loadtxt(os.path.join(base, "models", classes[cls - 1], "points.xyz"))
        if len(pts) < 100:
            left_out.append(f"{classes[cls - 1]} ({len(pts)} points)")
            continue
        items.append(RealItem(classes[cls - 1], model, None, cls not in _YCB_SHAPE_SYMMETRIC, pts, R, pose[:, 3]))
    return items, left_out


@contextlib.contextmanager
def _open3d_serial():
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


def _real_icp_and_e(items: list[RealItem], rng) -> dict:
    """ICP (both methods) from the perturbed GT and from the GT, then (e), (e').

    ICP, per method, on the same model sample, observed subset and settings:
    ``pert`` from the GT perturbed by 10°/2 cm, ``gt`` started at the GT.
    Convergence = pose_error(pert, gt) (ICP's basin covers the start; no
    annotation in it); annotation agreement = pose_error(gt, GT) (where the
    depth puts the object against where the dataset says it is).  A real
    frame's GT is not the pose that minimises ICP's cost on its depth (ICP
    from the GT moves 3-5 mm / 0.6-9° on LM-O), so "pert vs GT" would mix
    the two.  Fitness / inlier RMSE are those of ``pert``.

    (e): ΔABC_i = a_i/d_i − a_0/d_0 from the nearest model points of every mask
    pixel under the GT pose, (e'): from ICP's own correspondences (``pert``,
    point-to-plane) -- the observed points within ICP's final correspondence
    distance and their nearest model points (a_0 = mean a_i, t0 = mean of the
    same points, so the reference is consistent) -- where that ICP converged
    (convergence tolerance) and lies within ``_ICP_TOL`` of the GT (the (e')
    rows compare with the GT at that tolerance).  Each is solved by plain
    ``geo6d.solve_pose`` and by ``geo6d.robust.solve_pose_robust`` (Tukey,
    LMedS start).  Per instance it records the errors and the robust solve's
    translation scale ``rms·d0/depth_spread`` (= ‖r‖_w/√S, Cauchy–Schwarz on
    t = Σwκ(Rq − u)/S: how far residuals of the size the solver leaves can
    move t; the conditioning |t|/std(d) makes it 10-100× the per-point
    residual).
    """
    import geo6d
    from geo6d.data.objects import Mesh
    from geo6d.robust import solve_pose_robust

    from .icp import estimate_normals

    methods = ("point_to_point", "point_to_plane")
    out = {f"{k}_{m}": [] for m in methods for k in ("conv", "annot")}
    out.update(fitness=[], rmse=[], inst_names=[], rot_defined=[])
    for it in items:
        sym = it.symmetries
        if isinstance(it.model, Mesh):
            mpts, mnrm = it.model.sample_points(6000, rng=int(rng.integers(2**31)), return_normals=True)
        else:
            mpts, mnrm = it.model, estimate_normals(it.model)
        pts = it.points
        sub = pts if len(pts) <= 2000 else pts[rng.choice(len(pts), 2000, replace=False)]
        R0, t0_ = _perturb(it.R, it.t, rng)
        out["inst_names"].append(it.name)
        out["rot_defined"].append(it.rotation_defined)
        best = conv = None
        for method in methods:
            best = icp(mpts, sub, R0, t0_, method=method, model_normals=mnrm)
            at_gt = icp(mpts, sub, it.R, it.t, method=method, model_normals=mnrm)
            conv = pose_error(best.R, best.t, at_gt.R, at_gt.t, sym)
            annot = pose_error(at_gt.R, at_gt.t, it.R, it.t, sym)
            for key, err in (("conv", conv), ("annot", annot)):
                out[f"{key}_{method}"].append((err[0] if it.rotation_defined else float("nan"), err[1]))
            out["fitness"].append(best.fitness)
            out["rmse"].append(best.inlier_rmse)
        # (e') gate on the point-to-plane run (``best``): converged, and near enough the GT to be compared with it.
        err = pose_error(best.R, best.t, it.R, it.t, sym)
        converged = (not it.rotation_defined or conv[0] <= _ICP_CONVERGENCE_TOL[0]) \
            and conv[1] * 1e3 <= _ICP_CONVERGENCE_TOL[1]
        icp_ok = converged and (not it.rotation_defined or err[0] <= _ICP_TOL[0]) and err[1] * 1e3 <= _ICP_TOL[1]
        if not icp_ok:
            out.setdefault("icp_skipped", []).append(
                f"{it.name} ({'not converged' if not converged else f'{err[0]:.1f}°/{err[1] * 1e3:.1f} mm from GT'})")
        sel = np.arange(len(pts)) if len(pts) <= _E_MAX_POINTS else rng.choice(len(pts), _E_MAX_POINTS, replace=False)
        p = pts[sel]
        t0 = geo6d.reference_point(p)
        # (e) the whole mask, nearest model points under the GT pose: real depth, real mask outliers, no ICP.
        a = nearest_model_points(p, it.R, it.t, it.model)
        dabc = a / p[:, 2:3] - ((t0 - it.t) @ it.R) / t0[2]
        plain = geo6d.solve_pose(p, t0, dabc)
        rob = solve_pose_robust(p, t0, dabc, loss="tukey")
        _record(out, "", it, sym, rob, plain, t0)
        if icp_ok:
            # (e') ICP's own correspondences: points within its last distance, a_0 = mean a_i (consistent t0).
            a = nearest_model_points(pts, best.R, best.t, it.model)
            keep = np.flatnonzero(np.linalg.norm((pts - best.t) @ best.R - a, axis=1) <= _ICP_FINAL_DISTANCE)
            if len(keep) > _E_MAX_POINTS:
                keep = rng.choice(keep, _E_MAX_POINTS, replace=False)
            p, a = pts[keep], a[keep]
            t0 = geo6d.reference_point(p)
            dabc = _dabc_from_object_points(p, a, t0)
            _record(out, "icp_", it, sym, solve_pose_robust(p, t0, dabc, loss="tukey"), geo6d.solve_pose(p, t0, dabc), t0)
    return out


def _record(out, prefix, it, sym, rob, plain, t0):
    for key, sol in (("e", rob), ("e_plain", plain)):
        err = pose_error(sol.R, sol.t, it.R, it.t, sym)
        out.setdefault(prefix + key, []).append((err[0] if it.rotation_defined else float("nan"), err[1]))
    out.setdefault(prefix + "bound", []).append(rob.rms * float(t0[2]) / rob.depth_spread)
    out.setdefault(prefix + "inliers", []).append(rob.inlier_fraction)
    out.setdefault(prefix + "names", []).append(it.name)


def _max_finite(values) -> tuple[float, int]:
    v = [x for x in values if math.isfinite(x)]
    return (max(v) if v else float("nan")), len(v)


def _worst_named(errs, names, idx) -> tuple[float, int, str]:
    """(max finite errs[i][idx], count, name of the worst instance)."""
    v = [(e[idx], n) for e, n in zip(errs, names) if math.isfinite(e[idx])]
    if not v:
        return float("nan"), 0, ""
    worst = max(v, key=lambda x: x[0])
    return worst[0], len(v), worst[1]


def _real_rows(name: str, out: dict, left_out: list[str]) -> list[Row]:
    rows = []
    excl = f"left out: {', '.join(left_out)}" if left_out else ""
    sym_note = "shape-symmetric objects (no symmetry transforms in the data) in the translation rows only"
    names = out["inst_names"]

    def per_instance(errs, idx, scale, unit, tol):
        # Every instance's value, and which exceed the tolerance (named, never tuned away).
        vals = [(n, e[idx] * scale) for n, e in zip(names, errs) if math.isfinite(e[idx])]
        bad = [f"{n} {v:.2f}" for n, v in vals if not v <= tol]
        txt = ", ".join(f"{n} {v:.2f}" for n, v in vals) + f" {unit}"
        return txt + (f"; over tolerance: {', '.join(bad)}" if bad else "")

    for m in ("point_to_point", "point_to_plane"):
        meth = m.replace("_", "-")
        for key, label, tol, what in (
                ("conv", f"ICP {meth}: start 10°/2 cm vs start at GT (convergence)", _ICP_CONVERGENCE_TOL,
                 "same method, points and settings; no annotation in it"),
                ("annot", f"ICP {meth} started at GT vs GT (annotation agreement)", _ANNOTATION_TOL,
                 "measures the dataset's GT-depth disagreement, not geo6d")):
            errs = out[f"{key}_{m}"]
            rot, n_rot, _ = _worst_named(errs, names, 0)
            # Informational: these rows measure Open3D ICP's basin and the dataset's GT,
            # not geo6d; they are reported, and (e') below only uses converged instances.
            rows.append(Row("real", f"{name}: {label}: rotation", n_rot, rot, tol[0], "deg",
                            detail="; ".join(x for x in (what, per_instance(errs, 0, 1.0, "deg", tol[0]), excl,
                                                         sym_note if n_rot < len(errs) else "") if x),
                            informational=True))
            tr, n_tr, _ = _worst_named(errs, names, 1)
            rows.append(Row("real", f"{name}: {label}: translation", n_tr, tr * 1e3, tol[1], "mm",
                            detail="; ".join(x for x in (what, per_instance(errs, 1, 1e3, "mm", tol[1]), excl) if x),
                            informational=True))
    rows.append(Row("real", f"{name}: ICP fitness (fraction of observed points matched), min", len(out["fitness"]),
                    min(out["fitness"]), 0.6, comparison=">=", detail="real masks hold background / occluder pixels"))
    rows.append(Row("real", f"{name}: ICP inlier RMSE, max", len(out["rmse"]), max(out["rmse"]) * 1e3,
                    2.0 + 2.0 * _REAL_NOISE * 1e3, "mm", detail="model sampling (~1.5 mm spacing) + depth noise"))
    # (e): rotation against the ICP tolerance; translation against _E_T_SCALES times the robust
    # solve's own a-posteriori scale ‖r‖_w/√S = rms·d0/depth_spread (no GT in it).
    for prefix, label in (("", "(e) solve_pose_robust(ΔABC: nearest model points, whole mask)"),
                          ("icp_", "(e') solve_pose_robust(ΔABC from ICP correspondences, where ICP passed)")):
        if not out.get(prefix + "e"):
            rows.append(Row("real", f"{name}: {label}", 0, float("nan"), 0, skipped=True, detail="no instance"))
            continue
        rot, n_rot = _max_finite(e[0] for e in out[prefix + "e"])
        e_t = np.array([e[1] for e in out[prefix + "e"]])
        bound = np.array(out[prefix + "bound"])
        per = ", ".join(f"{n} {et * 1e3:.1f}/{b * 1e3:.0f}" for n, et, b in zip(out[prefix + "names"], e_t, bound))
        detail = (f"|Δt| / scale (mm): {per}; max |Δt|: robust {e_t.max() * 1e3:.1f} mm, plain solve_pose "
                  f"{max(e[1] for e in out[prefix + 'e_plain']) * 1e3:.1f} mm; "
                  f"min inlier fraction {min(out[prefix + 'inliers']):.2f}")
        if prefix == "icp_":
            detail = ("ICP passed = point-to-plane from 10°/2 cm converged (convergence tolerance) and lies within "
                      f"{_ICP_TOL[0]:g}°/{_ICP_TOL[1]:g} mm of the GT"
                      + (f"; not passed: {', '.join(out['icp_skipped'])}" if out.get("icp_skipped") else "")
                      + "; " + detail)
        rows.append(Row("real", f"{name}: {label} vs GT: rotation", n_rot, rot, _ICP_TOL[0], "deg", detail=detail))
        rows.append(Row("real", f"{name}: {label}: |Δt| / (rms·d0/depth_spread), max", len(e_t),
                        float((e_t / bound).max()), _E_T_SCALES,
                        detail=f"{_E_T_SCALES:g} scales: rms·d0/depth_spread is a one-sigma-like a-posteriori "
                               f"estimate that ignores the coupling of t with the rotation error; {detail}"))
    return rows


def check_real(data_dir: str, rng) -> list[Row]:
    import geo6d

    rows = []
    sets = [
        ("LM-O im 3", os.path.join(data_dir, "lmo", "test", "000002", "depth", "000003.png"), lambda: _lmo_items(data_dir)),
        ("YCB-V real 0000/000001", os.path.join(data_dir, "ycbv_original", "data", "0000", "000001-meta.mat"),
         lambda: _ycb_items(data_dir, os.path.join("data", "0000", "000001"))),
        ("YCB-V syn 000000", os.path.join(data_dir, "ycbv_original", "data_syn", "000000-meta.mat"),
         lambda: _ycb_items(data_dir, os.path.join("data_syn", "000000"))),
    ]
    for name, probe, load in sets:
        if not os.path.exists(probe):
            rows.append(Row("real", f"{name}: data", 0, float("nan"), 0, skipped=True, detail=f"{probe} not found"))
            continue
        items, left_out = load()
        # Exactness on real points: ΔABC of the (re-orthonormalised) GT gives back the GT.
        errs = []
        for it in items:
            t0 = geo6d.reference_point(it.points)
            sol = geo6d.solve_pose(it.points, t0, geo6d.object_targets(it.points, it.R, it.t, t0))
            errs.append(pose_error(sol.R, sol.t, it.R, it.t))
        rows += _pose_rows("real", f"{name}: solve_pose(object_targets(GT)) = GT", errs, 1e-6, 1e-6)
        with _open3d_serial():
            out = _real_icp_and_e(items, rng)
        rows += _real_rows(name, out, left_out)
    return rows


# --------------------------------------------------------------------------- run_all
CHECKS: tuple[str, ...] = ("umeyama", "identity", "render", "pipeline", "icp", "real")


def _guard(group: str, fn: Callable[[], list[Row]]) -> list[Row]:
    try:
        return fn()
    except Exception as exc:  # a crashing check is a failed row, not a crashed report
        return [Row(group, f"{group} checks raised", 0, float("nan"), 0, detail=f"{type(exc).__name__}: {exc}")]


def run_all(data_dir: str | os.PathLike | None = None, *, seed: int = 0, fault: str | None = None,
            checks: tuple[str, ...] | None = None, progress: bool | str = False) -> Report:
    """Run every check (``data_dir``: add the real-data checks) and return the :class:`Report`.

    Parameters
    ----------
    data_dir : the ``shared/data`` folder (LM-O + YCB-Video), optional
    seed : seed of every random choice (poses, noise, perturbations)
    fault : one of :data:`FAULTS` to corrupt the synthetic crops on purpose
        (the report must then fail); None for a real run
    checks : subset of :data:`CHECKS` (default: all; "real" needs ``data_dir``)
    progress : a bar over the check groups (:func:`geo6d._progress.progress_bar`)
    """
    t_start = time.perf_counter()
    selected = CHECKS if checks is None else tuple(checks)
    unknown = [c for c in selected if c not in CHECKS]
    if unknown:
        raise ValueError(f"expected 'checks' from {CHECKS}, got {unknown}")
    if fault is not None and fault not in FAULTS:
        raise ValueError(f"expected 'fault' in {FAULTS} or None, got {fault!r}")
    rng = np.random.default_rng(seed)
    rows: list[Row] = []
    need_cases = any(c in selected for c in ("identity", "render", "pipeline", "icp"))
    clean = noisy = []
    if need_cases:
        clean = synthetic_cases(seed, fault=fault)
        noisy = synthetic_cases(seed, depth_noise=SYNTHETIC_NOISE, missing_fraction=0.05, fault=fault)
    groups = {
        "umeyama": lambda: check_umeyama(rng),
        "identity": lambda: check_identity(clean),
        "render": lambda: check_render(clean),
        "pipeline": lambda: check_pipeline(clean, noisy),
        "icp": lambda: check_icp(clean, noisy, rng),
    }
    if data_dir is not None:
        data_dir = os.fspath(data_dir)
        groups["real"] = ((lambda: check_real(data_dir, rng)) if os.path.isdir(data_dir) else
                          (lambda: [Row("real", "real data", 0, float("nan"), 0,
                                        detail=f"--data {data_dir!r} is not a folder")]))
    todo = [g for g in groups if g in selected]  # the order of `groups`: the rng draws stay in the same order
    for g in progress_bar(todo, total=len(todo), desc="verify", unit="group", progress=progress):
        rows += _guard(g, groups[g])
    meta = {"seed": seed, "data_dir": None if data_dir is None else str(data_dir), "fault": fault,
            "synthetic_crops": len(clean), "synthetic_noise_m": SYNTHETIC_NOISE}
    return Report(rows, time.perf_counter() - t_start, meta)
