"""Check group ``identity``: the sympy proof of docs/design.md §3 and the erratum, and the
library's residuals on rendered crops (the corrected identity holds, the printed Eq. 3 does not)."""
from __future__ import annotations

import numpy as np

from ..bounds import identity_residual_bound, position_error
from ..cases import Case
from ..formulas import dabc_from_object_points
from ..report import Row
from .rows import bounded_row

__all__ = ["check_identity"]


def check_identity(cases: list[Case]) -> list[Row]:
    """The ``identity`` rows: the sympy proof, then the residuals on ``cases`` (renderer ΔABC, GT pose)."""
    import geo6d

    from ..identity import prove_identity

    rows = []
    proof = prove_identity()
    n_bad = sum(e != 0 for e in proof.residuals["corrected"])
    rows.append(Row("identity", "sympy: corrected identity (docs/design.md §3) cancels to 0", 3, n_bad, 0, "components"))
    n_bad = sum(e != 0 for e in proof.residuals["printed_minus_named"])
    rows.append(Row("identity", f"sympy: printed Eq.3 − lhs = {proof.named_term}", 3, n_bad, 0, "components"))
    rows.append(Row("identity", "sympy: printed Eq.3 residual at a rational witness", 1, proof.witness_value, 1e-2,
                    comparison=">=", detail="must be non-zero: the printed Eq. 3 is wrong"))
    pairs, smallest = [], float("inf")
    for c in cases:
        t0 = geo6d.reference_point(c.points)
        dabc = dabc_from_object_points(c.points, c.object_points, t0)
        err = float(np.abs(geo6d.constraint_residual(c.points, t0, dabc, c.R, c.t)).max())
        pairs.append((err, identity_residual_bound(c.points, c.t, position_error(c.points, c.cos))))
        pr = geo6d.paper_eq3_residual(c.points, t0, dabc, c.R, c.t)
        smallest = min(smallest, float(np.sqrt(np.mean(pr**2))))
    rows.append(bounded_row("identity", "constraint_residual on rendered crops (renderer ΔABC, GT pose)", pairs, ""))
    rows.append(Row("identity", "paper_eq3_residual on rendered crops: smallest RMS", len(cases), smallest, 1e-2,
                    comparison=">=", detail="must be non-zero: the printed Eq. 3 is wrong"))
    return rows
