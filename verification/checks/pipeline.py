"""Check group ``pipeline``: the library's chain on rendered crops, clean and with 1 mm depth noise.

(a) ``object_targets`` from the GT pose = ΔABC from the renderer's hit points;
(b) Umeyama on (object ↔ observed) points; (c) ``solve_pose`` on the
renderer's ΔABC.  With noisy depth ``solve_pose`` is biased (errors in κ
attenuate t, :func:`verification.formulas.solver_bias`), unlike Umeyama; the
noisy (c) detail states that predicted bias.
"""
from __future__ import annotations

import numpy as np

from ..cases import SYNTHETIC_NOISE, Case
from ..formulas import dabc_from_object_points, solver_bias
from ..report import Row
from ..umeyama import umeyama
from .rows import PoseError, measure, pose_rows, solve_or_refused

__all__ = ["check_pipeline", "solve_renderer_targets"]


def solve_renderer_targets(c: Case) -> PoseError | None:
    """(c): ``geo6d.solve_pose`` on the ΔABC of the renderer's hit points ("mean" t0) against the GT
    (None when the solver refuses the crop as degenerate)."""
    import geo6d

    t0 = geo6d.reference_point(c.points)
    sol = solve_or_refused(c.points, t0, dabc_from_object_points(c.points, c.object_points, t0))
    return None if sol is None else measure(sol.R, sol.t, c.R, c.t)


def check_pipeline(clean: list[Case], noisy: list[Case]) -> list[Row]:
    """The ``pipeline`` rows: (a) on ``clean``, (b) and (c) on ``clean`` and ``noisy``."""
    import geo6d

    rows = []
    worst = 0.0
    for c in clean:
        t0 = geo6d.reference_point(c.points)
        lib = geo6d.object_targets(c.points, c.R, c.t, t0)
        worst = max(worst, float(np.abs(lib - dabc_from_object_points(c.points, c.object_points, t0)).max()))
    rows.append(Row("pipeline", "(a) object_targets(GT pose) = ΔABC from renderer hit points", len(clean), worst, 1e-6))
    noisy_label = f"σ={SYNTHETIC_NOISE * 1e3:g} mm"
    for label, cases, tol in (("clean", clean, (1e-4, 1e-3)), (noisy_label, noisy, (0.5, 1.0))):
        errs = []
        for c in cases:
            r = umeyama(c.object_points, c.points)
            errs.append(measure(r.R, r.t, c.R, c.t))
        rows += pose_rows("pipeline", f"(b) Umeyama(object ↔ observed points), {label}", errs, *tol)
    rows += pose_rows("pipeline", "(c) solve_pose(features, renderer ΔABC), clean",
                      [solve_renderer_targets(c) for c in clean], 1e-3, 1e-2,
                      detail="float32 ray casting: ~1e-7 relative depth, amplified by the conditioning of t")
    biases = [solver_bias(c.points, c.t, c.depth_noise) for c in noisy]
    rows += pose_rows("pipeline", f"(c) solve_pose(features, renderer ΔABC), {noisy_label}",
                      [solve_renderer_targets(c) for c in noisy], 2.0, 20.0,
                      detail=f"solve_pose is biased under depth noise (errors in κ attenuate t); "
                      f"predicted 2σ²|t|/var(d): max {max(biases) * 1e3:.2f} mm")
    return rows
