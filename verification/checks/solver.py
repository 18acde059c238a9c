"""Check group ``solver``: ``solve_pose`` knows what it cannot know.

A perfect network's ΔABC over the observed (noisy) depth, ``q_i = a_i/d_i − ā/d_0``, is fed to
``geo6d.solve_pose`` on crops it can and cannot answer:

* **planar**: planes, near-planes (paraboloid caps of sagitta 0.05-3 mm) -- R and t are
  confounded there (docs/design.md §5), so an answer must be withheld or within its bounds;
* **curved**: visible halves of bumpy spheres (radius 3-8 cm) -- these must be answered;

at tilts 2-60°, distances 0.4-1.5 m, depth noise σ ∈ {0, 0.5, 1, 2} mm (curved: ≤ 1 mm) and
both float dtypes.  A *confident wrong* answer is one with ``observable`` True whose rotation or
translation error exceeds the bound it states (``rotation_bound``, ``translation_bound``); there
must be none, from ``solve_pose`` and ``solve_pose_robust`` (``supported``, also with
``depth_sigma``) alike.  The torch twin (the plug-in layer, which verification does not import)
is held to the same crops per item of a batch in ``tests/test_nn_functional.py``.  The rendered crops of
the other groups enter the first row too.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..cases import Case
from ..formulas import dabc_from_object_points
from ..report import Row

__all__ = ["check_solver", "SolverCrop", "planar_crops", "curved_crops", "confident_and_wrong", "N_PLANAR", "N_CURVED"]

#: Crops per family and seed (each solve costs well under a millisecond).
N_PLANAR, N_CURVED = 60, 60
#: Points per crop.
N_POINTS = 400
#: The answered fraction the curved crops must reach (the issue's target).
MIN_ANSWERED = 0.9


class SolverCrop(NamedTuple):
    """Observed points, a perfect network's ΔABC over them, the reference point, the GT pose, σ (metres)."""

    points: np.ndarray
    dabc: np.ndarray
    t0: np.ndarray
    R: np.ndarray
    t: np.ndarray
    sigma: float
    kind: str


def _observe(a, R, t, sigma, rng, dtype, kind) -> SolverCrop:
    x = a @ R.T + t
    d = x[:, 2] + rng.normal(0.0, sigma, len(x))
    pts = (x / x[:, 2:3] * d[:, None]).astype(dtype)
    p64 = pts.astype(np.float64)
    t0 = p64.mean(axis=0)
    q = dabc_from_object_points(p64, a, t0)
    return SolverCrop(pts, q.astype(dtype), t0.astype(dtype), R, t, float(sigma), kind)


def _pose(rng, tilt_deg):
    from scipy.spatial.transform import Rotation

    ax = rng.normal(size=3)
    ax[2] = 0.0
    ax /= np.linalg.norm(ax)
    R = (Rotation.from_rotvec(math.radians(tilt_deg) * ax)
         * Rotation.from_euler("z", rng.uniform(0, 2 * math.pi))).as_matrix()
    t = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(0.4, 1.5)])
    return R, t


def planar_crops(rng, n: int = N_PLANAR) -> list[SolverCrop]:
    """Half planes, half near-planes (caps z = s·r²/h², s the sagitta), facing the camera at a tilt."""
    out = []
    for i in range(n):
        h = rng.uniform(0.03, 0.12)
        xy = rng.uniform(-h, h, (N_POINTS, 2))
        sag = 0.0 if i % 2 == 0 else rng.uniform(0.05e-3, 3e-3)
        a = np.c_[xy, sag * (xy**2).sum(1) / h**2]
        R, t = _pose(rng, rng.uniform(2, 60))
        sigma = float(rng.choice([0.0, 0.5e-3, 1e-3, 2e-3]))
        dtype = (np.float32, np.float64)[i % 4 // 2]
        out.append(_observe(a, R, t, sigma, rng, dtype, "plane" if sag == 0 else f"cap {sag * 1e3:.2f} mm"))
    return out


def curved_crops(rng, n: int = N_CURVED) -> list[SolverCrop]:
    """The camera-facing half of bumpy spheres at σ ≤ 1 mm."""
    from scipy.spatial.transform import Rotation

    out = []
    for i in range(n):
        rad = rng.uniform(0.03, 0.08)
        R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        t = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(0.4, 1.5)])
        v = rng.normal(size=(6 * N_POINTS, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        a = v * (rad * (1 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1])))[:, None]
        x = a @ R.T + t
        facing = np.einsum("ij,ij->i", v @ R.T, x) < 0
        a = a[facing][:N_POINTS]
        sigma = float(rng.choice([0.0, 0.5e-3, 1e-3]))
        out.append(_observe(a, R, t, sigma, rng, (np.float32, np.float64)[i % 2], "curved"))
    return out


def _errors(R, t, R_ref, t_ref) -> tuple[float, float]:
    from scipy.spatial.transform import Rotation

    ang = float(np.linalg.norm(Rotation.from_matrix(np.asarray(R, np.float64).T @ R_ref).as_rotvec()))
    return ang, float(np.linalg.norm(np.asarray(t, np.float64) - t_ref))


def confident_and_wrong(sol, R, t) -> bool:
    """``sol`` claims its pose (``observable``) and misses the GT by more than the bounds it states."""
    if not sol.observable:
        return False
    er, et = _errors(sol.R, sol.t, R, t)
    return bool(er > sol.rotation_bound or et > sol.translation_bound)


def _solve(c: SolverCrop):
    import geo6d

    try:
        return geo6d.solve_pose(c.points, c.t0, c.dabc)
    except geo6d.DegenerateConfiguration:
        return None


def _wrong_row(label: str, crops, sols) -> Row:
    answered = [(c, s) for c, s in zip(crops, sols) if s is not None and s.observable]
    wrong = [c.kind for c, s in answered if confident_and_wrong(s, c.R, c.t)]
    refused = sum(s is None for s in sols)
    detail = (f"answered {len(answered)} of {len(crops)}, withheld {len(crops) - len(answered) - refused}, "
              f"refused as degenerate {refused}" + (f"; wrong: {', '.join(wrong[:5])}" if wrong else ""))
    return Row("solver", f"{label}: confident and wrong (error beyond the stated bound)", len(crops), len(wrong), 0,
               "crops", detail=detail, formula="error ≤ Z_SE·SE + bias bound (geo6d.PoseSolution.*_bound)")


def _robust_rows(crops) -> list[Row]:
    from geo6d.robust import solve_pose_robust

    wrong, supported, n = [], 0, 0
    for c in crops:
        for sigma in (None, max(c.sigma, 1e-4)):
            try:
                rob = solve_pose_robust(c.points, c.t0, c.dabc, depth_sigma=sigma, n_starts=10)
            except ValueError:
                continue
            n += 1
            supported += rob.supported
            if rob.supported and confident_and_wrong(rob, c.R, c.t):
                wrong.append(c.kind)
    return [Row("solver", "solve_pose_robust (± depth_sigma): supported and wrong", n, len(wrong), 0, "solves",
                detail=f"supported {supported} of {n}" + (f"; wrong: {', '.join(wrong[:5])}" if wrong else ""))]


def check_solver(cases: list[Case], rng) -> list[Row]:
    """The ``solver`` rows: the rendered ``cases`` and this group's planar and curved crops (from ``rng``)."""
    import geo6d

    rendered = []
    for c in cases:
        t0 = geo6d.reference_point(c.points)
        rendered.append(SolverCrop(c.points, dabc_from_object_points(c.points, c.object_points, t0), t0, c.R, c.t,
                                   c.depth_noise, c.mesh.name))
    planar = planar_crops(rng)
    curved = curved_crops(rng)
    planes = [c for c in planar if c.kind == "plane"]
    caps = [c for c in planar if c.kind != "plane"]
    rows = [_wrong_row("rendered crops (clean, σ=1 mm)", rendered, [_solve(c) for c in rendered]),
            _wrong_row("planes (σ 0-2 mm)", planes, [_solve(c) for c in planes]),
            _wrong_row("near-planes: caps of sagitta 0.05-3 mm (σ 0-2 mm)", caps, [_solve(c) for c in caps])]
    sols = [_solve(c) for c in curved]
    rows.append(_wrong_row("curved crops (σ ≤ 1 mm)", curved, sols))
    answered = sum(s is not None and s.observable for s in sols) / len(curved)
    rows.append(Row("solver", "curved crops (σ ≤ 1 mm): answered fraction", len(curved), answered, MIN_ANSWERED,
                    comparison=">=", detail="a solver that withholds everything would be safe and useless"))
    rows += _robust_rows(planar[:8] + curved[:8])
    return rows
