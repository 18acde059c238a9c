"""Check group ``icp``, and the ICP start that the real checks share (:func:`icp_start`).

Open3D ICP (point-to-point, point-to-plane) from the GT perturbed by 10° and
2 cm (:func:`perturb`), on a 6000-point surface sample of the model and at
most 2000 observed points, then (d) ``solve_pose`` fed ΔABC built from the
nearest model points under ICP's pose (not the ground truth).  Clean and
with 1 mm depth noise.

The ICP rows are informational: where ICP lands from a 10°/2 cm start is Open3D's
convergence basin (point-to-point slides along the prisms' faces; seed 9 of the 100-seed
sweep lands 16° off), not geo6d.  (d) is scored on the crops whose point-to-plane run
reached the GT's basin (:data:`BASIN`: within 3° and 1 cm), against the first-order bound
of its own least-squares problem (:mod:`verification.bounds`), which then holds whatever
the correspondences' errors are; the others are counted in the detail.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np

from ..bounds import FirstOrder, first_order, identity_jacobian
from ..cases import SYNTHETIC_NOISE, Case
from ..formulas import dabc_from_object_points
from ..icp import IcpResult, estimate_normals, icp, nearest_model_points
from ..report import Row
from .rows import PoseError, icp_fit_rows, measure, pose_rows, solve_or_refused

__all__ = ["check_icp", "IcpStart", "icp_start", "perturb", "IcpRun", "IcpCase", "icp_and_d", "ICP_METHODS",
           "PERTURB_DEG", "PERTURB_M", "PERTURBATION", "BASIN"]

#: The start of every ICP check: the GT rotated by this angle (degrees) about a random axis and
#: shifted by this distance (metres) in a random direction.
PERTURB_DEG, PERTURB_M = 10.0, 0.02
#: How the perturbation is named in the row labels and details ("10°/2 cm").
PERTURBATION = f"{PERTURB_DEG:g}°/{PERTURB_M * 100:g} cm"
#: (d) is scored where point-to-plane ICP ended within this of the GT (degrees, metres): the GT's basin.
BASIN = (3.0, 0.01)
#: Both Open3D ICP variants, in the order they run (the last one feeds (d) / (e')).
ICP_METHODS = ("point_to_point", "point_to_plane")
#: Surface points sampled from a mesh model for ICP.
MODEL_SAMPLES = 6000
#: At most this many observed points (random subset) enter ICP, for time.
MAX_ICP_POINTS = 2000


def perturb(R: np.ndarray, t: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """The pose (R, t) turned by PERTURB_DEG about a random axis (left-multiplied) and moved by PERTURB_M."""
    from scipy.spatial.transform import Rotation

    ax = rng.normal(size=3)
    ax /= np.linalg.norm(ax)
    dt = rng.normal(size=3)
    dt *= PERTURB_M / np.linalg.norm(dt)
    return Rotation.from_rotvec(math.radians(PERTURB_DEG) * ax).as_matrix() @ R, t + dt


@dataclass(frozen=True)
class IcpStart:
    """One ICP problem: the model sample (object frame), the observed subset (camera frame), the perturbed start."""

    model_points: np.ndarray  # (M, 3)
    model_normals: np.ndarray  # (M, 3)
    observed: np.ndarray  # (N, 3), N <= MAX_ICP_POINTS
    R: np.ndarray  # (3, 3) the perturbed GT rotation
    t: np.ndarray  # (3,)  the perturbed GT translation

    def run(self, method: str, R: np.ndarray | None = None, t: np.ndarray | None = None) -> IcpResult:
        """:func:`verification.icp.icp` from the perturbed start (or from ``R``, ``t`` when given)."""
        R0, t0 = (self.R, self.t) if R is None else (R, t)
        return icp(self.model_points, self.observed, R0, t0, method=method, model_normals=self.model_normals)


def icp_start(model: Any, points: np.ndarray, R: np.ndarray, t: np.ndarray, rng) -> IcpStart:
    """The model sample (a Mesh: MODEL_SAMPLES surface points with normals; points: themselves with
    estimated normals), at most MAX_ICP_POINTS observed points and the perturbed GT, drawn from ``rng``
    in that order."""
    from geo6d.sim.objects import Mesh

    if isinstance(model, Mesh):
        mpts, mnrm = model.sample_points(MODEL_SAMPLES, rng=int(rng.integers(2**31)), return_normals=True)
    else:
        mpts, mnrm = model, estimate_normals(model)
    sub = points if len(points) <= MAX_ICP_POINTS else points[rng.choice(len(points), MAX_ICP_POINTS, replace=False)]
    R0, t0 = perturb(R, t, rng)
    return IcpStart(mpts, mnrm, sub, R0, t0)


class IcpRun(NamedTuple):
    """One ICP method on one crop: its pose against the GT, fitness and inlier RMSE (metres)."""

    method: str
    error: PoseError
    fitness: float
    inlier_rmse: float


class IcpCase(NamedTuple):
    """ICP (every method) and (d) on one crop: (d)'s error, its first-order bound, whether ICP reached the basin."""

    runs: tuple[IcpRun, ...]
    d: PoseError | None  # None: solve_pose declined the crop
    bound: FirstOrder
    in_basin: bool


def icp_and_d(c: Case, rng) -> IcpCase:
    """ICP from the perturbed GT with each method, then (d) on the last method's pose."""
    import geo6d

    start = icp_start(c.mesh, c.points, c.R, c.t, rng)
    sym = c.mesh.symmetries
    runs, best = [], None
    for method in ICP_METHODS:
        best = start.run(method)
        runs.append(IcpRun(method, measure(best.R, best.t, c.R, c.t, sym), best.fitness, best.inlier_rmse))
    # (d): ΔABC from the nearest model points under the ICP pose, not from the GT.
    a = nearest_model_points(c.points, best.R, best.t, c.mesh)
    t0 = geo6d.reference_point(c.points)
    dabc = dabc_from_object_points(c.points, a, t0)
    sol = solve_or_refused(c.points, t0, dabc)
    d = None if sol is None else measure(sol.R, sol.t, c.R, c.t)
    icp_err = measure(best.R, best.t, c.R, c.t)  # no symmetry: (d)'s bound is taken at this GT
    in_basin = icp_err.rotation <= BASIN[0] and icp_err.translation <= BASIN[1]
    return IcpCase(tuple(runs), d, first_order(*identity_jacobian(c.points, t0, dabc, c.R, c.t), c.t), in_basin)


def _icp_rows(prefix: str, results: Sequence[IcpCase], tol_p2p, tol_p2pl, noise_mm: float) -> list[Row]:
    from .pipeline import first_order_rows

    why = f"Open3D's convergence basin from a {PERTURBATION} start, not geo6d"
    rows = []
    for m, tol in zip(ICP_METHODS, (tol_p2p, tol_p2pl)):
        errs = [r.error for res in results for r in res.runs if r.method == m]
        rows += [dataclasses.replace(r, informational=True)
                 for r in pose_rows("icp", f"{prefix}ICP {m.replace('_', '-')} vs GT", errs, *tol, detail=why)]
    runs = [r for res in results for r in res.runs]
    if runs:
        rows += [dataclasses.replace(r, informational=True, detail="; ".join(x for x in (r.detail, why) if x))
                 for r in icp_fit_rows("icp", prefix, [r.fitness for r in runs], [r.inlier_rmse for r in runs],
                                       0.9, noise_mm)]
    outside = sum(not res.in_basin for res in results)
    basin = (f"scored where point-to-plane ICP reached the GT's basin ({BASIN[0]:g}°, {BASIN[1] * 1e3:g} mm)"
             + (f"; {outside} crop(s) outside it, not scored" if outside else ""))
    rows += first_order_rows("icp", f"{prefix}(d) solve_pose(ΔABC from ICP correspondences) vs GT",
                             [(res.d, res.bound) for res in results if res.in_basin], detail=basin)
    return rows


def check_icp(clean: list[Case], noisy: list[Case], rng) -> list[Row]:
    """The ``icp`` rows on ``clean`` then ``noisy`` (every random choice from ``rng``)."""
    # The 32-gon cylinder's turn about its axis is (nearly) unobservable from
    # geometry alone, so ICP is checked on the other objects.
    def run(cases):
        return [icp_and_d(c, rng) for c in cases if c.mesh.name != "cylinder"]

    rows = []
    # Point-to-point with a sampled model slides along the planar faces of the
    # prisms (translation along a visible edge is weakly constrained).
    rows += _icp_rows(f"clean, start {PERTURBATION}: ", run(clean), (10.0, 15.0), (1.5, 3.0), 0.0)
    rows += _icp_rows(f"σ={SYNTHETIC_NOISE * 1e3:g} mm, start {PERTURBATION}: ", run(noisy),
                      (10.0, 15.0), (1.5, 3.0), SYNTHETIC_NOISE * 1e3)
    return rows
