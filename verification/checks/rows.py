"""Typed per-instance errors and the report rows they become.

Every check group measures pose errors per crop / instance as
:class:`PoseError` and turns a list of them into ``rotation`` and
``translation`` :class:`~verification.report.Row` s with :func:`pose_rows`;
the ICP groups (synthetic and real) add their fitness / inlier-RMSE rows with
:func:`icp_fit_rows`.
"""
from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Sequence

from ..icp import pose_error
from ..report import Row

__all__ = ["PoseError", "measure", "pose_rows", "icp_fit_rows", "max_finite"]


class PoseError(NamedTuple):
    """A pose against a reference: rotation angle (degrees; NaN where not defined), translation distance (metres)."""

    rotation: float
    translation: float


def measure(R, t, R_ref, t_ref, symmetries=None, *, rotation_defined: bool = True) -> PoseError:
    """:func:`verification.icp.pose_error` as a :class:`PoseError`; rotation NaN when ``rotation_defined`` is False
    (a shape-symmetric object without symmetry transforms)."""
    rot, tr = pose_error(R, t, R_ref, t_ref, symmetries)
    return PoseError(rot if rotation_defined else float("nan"), tr)


def max_finite(values: Iterable[float]) -> tuple[float, int]:
    """(largest finite value, how many are finite); NaN and 0 when none is."""
    v = [x for x in values if math.isfinite(x)]
    return (max(v) if v else float("nan")), len(v)


def solve_or_refused(points, t0, dabc):
    """``geo6d.solve_pose(points, t0, dabc)``, or None when it refuses the crop as degenerate (rank(M) < 2
    numerically, e.g. a planar face seen head-on): refusing is its correct answer there, not a failure."""
    import geo6d

    try:
        return geo6d.solve_pose(points, t0, dabc)
    except geo6d.DegenerateConfiguration:
        return None


def refused_detail(n: int) -> str:
    """The detail text naming the crops ``solve_pose`` refused (empty when none)."""
    return f"{n} crop(s) refused by solve_pose as degenerate (rank(M) < 2 numerically), not scored" if n else ""


def pose_rows(group: str, label: str, errs: Sequence[PoseError | None], tol_deg: float, tol_mm: float,
              detail: str = "") -> list[Row]:
    """The two rows ``{label}: rotation`` (deg) and ``{label}: translation`` (mm) of the worst errors
    (``None`` entries, crops the solver refused as degenerate, are left out and counted in the detail)."""
    refused = sum(e is None for e in errs)
    errs = [e for e in errs if e is not None]
    detail = "; ".join(x for x in (detail, refused_detail(refused)) if x)
    rot = max(e.rotation for e in errs) if errs else float("nan")
    tr = max(e.translation for e in errs) * 1e3 if errs else float("nan")
    return [
        Row(group, f"{label}: rotation", len(errs), rot, tol_deg, "deg", detail=detail),
        Row(group, f"{label}: translation", len(errs), tr, tol_mm, "mm", detail=detail),
    ]


def icp_fit_rows(group: str, prefix: str, fitness: Sequence[float], rmse: Sequence[float], min_fitness: float,
                 noise_mm: float, fitness_detail: str = "") -> list[Row]:
    """ICP's worst fitness (``>= min_fitness``) and inlier RMSE (``<= 2 mm + 2σ``: model sampling + depth noise)."""
    return [
        Row(group, f"{prefix}ICP fitness (fraction of observed points matched), min", len(fitness), min(fitness),
            min_fitness, comparison=">=", detail=fitness_detail),
        Row(group, f"{prefix}ICP inlier RMSE, max", len(rmse), max(rmse) * 1e3, 2.0 + 2.0 * noise_mm, "mm",
            detail="model sampling (~1.5 mm spacing) + depth noise"),
    ]
