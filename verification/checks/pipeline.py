"""Check group ``pipeline``: the library's chain on rendered crops, clean and with 1 mm depth noise.

(a) ``object_targets`` from the GT pose = ΔABC from the renderer's hit points;
(b) Umeyama on (object ↔ observed) points; (c) ``solve_pose`` on the renderer's ΔABC.
Every tolerance is derived (:mod:`verification.bounds`): (a) from float64 rounding of the
hits, (b) and (c) from the first-order error of their least-squares problems at the GT pose,
which holds for clean data (rounding) and noisy data (the realised noise) alike -- so with
depth noise the bound also carries the solver's errors-in-variables bias, with no margin
fitted to a run.  (c) scores the crops ``solve_pose`` answers; the ones it declines are counted.
"""
from __future__ import annotations

import numpy as np

from ..bounds import (FIRST_ORDER_FORMULA, Bound, first_order, identity_jacobian, identity_residual_bounds,
                      position_error, registration_jacobian, targets_bound)
from ..cases import SYNTHETIC_NOISE, Case
from ..formulas import dabc_from_object_points
from ..report import Row
from ..umeyama import umeyama
from .rows import PoseError, bounded_row, measure, refused_detail, solve_or_refused

__all__ = ["check_pipeline", "solve_renderer_targets", "first_order_rows"]


def solve_renderer_targets(c: Case) -> tuple[PoseError | None, object]:
    """(c): ``geo6d.solve_pose`` on the ΔABC of the renderer's hit points ("mean" t0) against the GT
    (None when the solver declines the crop), and the first-order bound of that problem for the
    residual the depth noise makes (data minus the same pixels' noise-free depth)."""
    import geo6d

    t0 = geo6d.reference_point(c.points)
    dabc = dabc_from_object_points(c.points, c.object_points, t0)
    sol = solve_or_refused(c.points, t0, dabc)
    J, r = identity_jacobian(c.points, t0, dabc, c.R, c.t)
    t0c = c.clean_points.mean(axis=0)
    _, r_clean = identity_jacobian(c.clean_points, t0c, dabc_from_object_points(c.clean_points, c.object_points, t0c),
                                   c.R, c.t)
    b = identity_residual_bounds(c.clean_points, c.t, position_error(c.clean_points, c.cos))
    bound = first_order(J, r - r_clean, c.t, float(np.sqrt(3.0 * np.sum(b * b))))
    return (None if sol is None else measure(sol.R, sol.t, c.R, c.t)), bound


def first_order_rows(group: str, label: str, results, detail: str = "") -> list[Row]:
    """``{label}: rotation`` and ``: translation`` rows of (PoseError | None, FirstOrder) pairs: each error
    against its own first-order bound (:func:`verification.bounds.first_order`)."""
    declined = sum(e is None for e, _ in results)
    kept = [(e, b) for e, b in results if e is not None]
    detail = "; ".join(x for x in (detail, refused_detail(declined)) if x)
    rot = [(e.rotation, Bound(np.degrees(b.rotation), FIRST_ORDER_FORMULA)) for e, b in kept]
    tr = [(e.translation * 1e3, Bound(b.translation * 1e3, FIRST_ORDER_FORMULA)) for e, b in kept]
    return [bounded_row(group, f"{label}: rotation", rot, "deg", detail),
            bounded_row(group, f"{label}: translation", tr, "mm", detail)]


def check_pipeline(clean: list[Case], noisy: list[Case]) -> list[Row]:
    """The ``pipeline`` rows: (a) on ``clean``, (b) and (c) on ``clean`` and ``noisy``."""
    import geo6d

    rows = []
    pairs = []
    for c in clean:
        t0 = geo6d.reference_point(c.points)
        lib = geo6d.object_targets(c.points, c.R, c.t, t0)
        err = float(np.abs(lib - dabc_from_object_points(c.points, c.object_points, t0)).max())
        pairs.append((err, targets_bound(c.points, c.t, position_error(c.points, c.cos))))
    rows.append(bounded_row("pipeline", "(a) object_targets(GT pose) = ΔABC from renderer hit points", pairs, ""))
    noisy_label = f"σ={SYNTHETIC_NOISE * 1e3:g} mm"
    for label, cases in (("clean", clean), (noisy_label, noisy)):
        res = []
        for c in cases:
            r = umeyama(c.object_points, c.points)
            J, r0 = registration_jacobian(c.object_points, c.points, c.R, c.t)
            _, r_clean = registration_jacobian(c.object_points, c.clean_points, c.R, c.t)
            delta = position_error(c.clean_points, c.cos)
            res.append((measure(r.R, r.t, c.R, c.t),
                        first_order(J, r0 - r_clean, c.t, float(np.sqrt(np.sum(delta * delta))))))
        rows += first_order_rows("pipeline", f"(b) Umeyama(object ↔ observed points), {label}", res)
    rows += first_order_rows("pipeline", "(c) solve_pose(features, renderer ΔABC), clean",
                             [solve_renderer_targets(c) for c in clean])
    rows += first_order_rows("pipeline", f"(c) solve_pose(features, renderer ΔABC), {noisy_label}",
                             [solve_renderer_targets(c) for c in noisy],
                             detail="the first-order error of the realised noise, errors-in-variables bias included")
    return rows
