"""Typed per-instance errors and the report rows they become.

Every check group measures pose errors per crop / instance as
:class:`PoseError` and turns a list of them into ``rotation`` and
``translation`` :class:`~verification.report.Row` s with :func:`pose_rows`;
the ICP groups (synthetic and real) add their fitness / inlier-RMSE rows with
:func:`icp_fit_rows`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable, NamedTuple, Sequence

import numpy as np

from ..icp import pose_error
from ..report import Row

if TYPE_CHECKING:
    from ..bounds import Bound

__all__ = ["PoseError", "measure", "pose_rows", "icp_fit_rows", "max_finite", "bounded_row", "solve_or_refused"]


class PoseError(NamedTuple):
    """A pose against a reference: rotation angle (degrees; NaN where not defined), translation distance (metres)."""

    rotation: float
    translation: float


def measure(R, t, R_ref, t_ref, symmetries=None, *, rotation_defined: bool = True) -> PoseError:
    """:func:`verification.icp.pose_error` as a :class:`PoseError`; rotation NaN when ``rotation_defined`` is False
    (a shape-symmetric object without symmetry transforms); translation NaN when ``t`` is None (withheld)."""
    if t is None:
        rot, _ = pose_error(R, t_ref, R_ref, t_ref, symmetries)
        return PoseError(rot if rotation_defined else float("nan"), float("nan"))
    rot, tr = pose_error(R, t, R_ref, t_ref, symmetries)
    return PoseError(rot if rotation_defined else float("nan"), tr)


def max_finite(values: Iterable[float]) -> tuple[float, int]:
    """(largest finite value, how many are finite); NaN and 0 when none is."""
    v = [x for x in values if math.isfinite(x)]
    return (max(v) if v else float("nan")), len(v)


def solve_or_refused(points, t0, dabc):
    """``geo6d.solve_pose(points, t0, dabc)``, or None when it refuses the crop (rank(M) < 2 numerically) or
    withholds ``t`` (its stated error bounds too large: a plane, a near-plane, a single face): declining is
    its correct answer there, not a failure."""
    import geo6d

    try:
        sol = geo6d.solve_pose(points, t0, dabc)
    except geo6d.DegenerateConfiguration:
        return None
    return sol if sol.observable else None


def refused_detail(n: int) -> str:
    """The detail text counting the crops ``solve_pose`` declined (empty when none)."""
    return (f"{n} crop(s) declined by solve_pose (degenerate, or t withheld: its stated bounds too large), "
            "not scored" if n else "")


def bounded_row(group: str, check: str, pairs: Sequence[tuple[float, "Bound"]], unit: str, detail: str = "",
                informational: bool = False) -> Row:
    """A row of per-case errors against per-case derived bounds: ``worst = max error/bound ≤ 1``, the
    formula of the bound and, in the detail, the worst case's error and bound in ``unit``."""
    pairs = [(float(e), b) for e, b in pairs if e is not None and math.isfinite(float(e))]
    if not pairs:
        return Row(group, check, 0, float("nan"), 1.0, "× bound", detail=detail or "no case", skipped=True)
    ratios = [e / b.value if b.value > 0 else (0.0 if e == 0 else float("inf")) for e, b in pairs]
    k = int(np.argmax(ratios))
    e, b = pairs[k]
    text = f"worst case: {e:.3g} {unit} against its bound {b.value:.3g} {unit}".strip()
    return Row(group, check, len(pairs), float(ratios[k]), 1.0, "× bound",
               detail="; ".join(x for x in (text, detail) if x), formula=pairs[0][1].formula,
               informational=informational)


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
