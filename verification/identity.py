"""Symbolic proof (sympy) of the corrected identity of docs/design.md §3, and of the paper's erratum.

Setting: ``R`` is a *generic* 3×3 matrix (nine free symbols; the identity
needs no orthogonality), ``t``, ``a_i``, ``a_0`` are free 3-vectors, and the
camera points are *defined* from them, ``x_i = R a_i + t``, ``t0 = R a_0 + t``,
so every admissible configuration is covered (``a = R⁻¹(x − t)`` whenever R
is invertible).  With ``d_i = (x_i)_z``, ``d_0 = (t0)_z``:

    lhs   = [x_i/d_i − x_0/d_0,  y_i/d_i − y_0/d_0,  0]
    ΔABC  = a_i/d_i − a_0/d_0,   κ = (d_i − d_0)/(d_i d_0),   Δt = t − t0

    corrected:  rhs = R ΔABC − κ Δt − κ t0        (lhs − rhs ≡ 0)
    printed:    rhs = R ΔABC − κ Δt − t0/(d_i d_0)   (the paper's Eq. 3)

and the printed form's error is the named non-zero term

    printed rhs − lhs = (Δd_i − 1)·t0/(d_i d_0),   Δd_i = d_i − d_0,

which vanishes only when ``Δd_i = 1`` (one metre of depth difference!) or
``t0 = 0``.  Each claim is checked by rational-function cancellation
(``sympy.cancel``), exact, no floating point; a rational witness shows the
named term is non-zero.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

__all__ = ["IdentityProof", "prove_identity"]


@dataclass(frozen=True)
class IdentityProof:
    """Outcome of :func:`prove_identity` (all booleans should be True).

    Attributes
    ----------
    corrected_holds : the corrected identity's residual cancels to 0 in all 3 components.
    printed_fails : the printed Eq. 3 residual is not identically 0.
    printed_equals_named_term : printed rhs − lhs − (Δd−1)·t0/(d_i d_0) cancels to 0.
    witness_value : float, max |component| of the printed residual at the
        rational witness point (non-zero).
    named_term : str, the term as sympy prints it.
    residuals : dict of str → sympy expressions (for inspection).
    """

    corrected_holds: bool
    printed_fails: bool
    printed_equals_named_term: bool
    witness_value: float
    named_term: str
    residuals: dict = field(repr=False, default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.corrected_holds and self.printed_fails and self.printed_equals_named_term
                     and self.witness_value != 0.0)


@functools.lru_cache(maxsize=1)
def prove_identity() -> IdentityProof:
    """Run the symbolic proof (about a second; once per process: it depends on nothing)."""
    import sympy as sp

    R = sp.Matrix(3, 3, sp.symbols("r0:9"))
    t = sp.Matrix(sp.symbols("t_x t_y t_z"))
    a = sp.Matrix(sp.symbols("a_x a_y a_z"))
    a0 = sp.Matrix(sp.symbols("a0_x a0_y a0_z"))
    x = R * a + t
    t0 = R * a0 + t
    d, d0 = x[2], t0[2]
    lhs = sp.Matrix([x[0] / d - t0[0] / d0, x[1] / d - t0[1] / d0, 0])
    dabc = a / d - a0 / d0
    kappa = (d - d0) / (d * d0)
    dt = t - t0
    corrected = R * dabc - kappa * dt - kappa * t0
    printed = R * dabc - kappa * dt - t0 / (d * d0)
    named = ((d - d0) - 1) * t0 / (d * d0)

    res_corr = [sp.cancel(lhs[k] - corrected[k]) for k in range(3)]
    res_print = [sp.cancel(printed[k] - lhs[k]) for k in range(3)]
    res_named = [sp.cancel(printed[k] - lhs[k] - named[k]) for k in range(3)]

    # Rational witness: a rotation-free generic configuration (exact arithmetic).
    values = dict(zip(R, [1, 0, 0, 0, 1, 0, 0, 0, 1]))
    values.update(dict(zip(t, [sp.Rational(1, 10), sp.Rational(-1, 20), sp.Rational(7, 10)])))
    values.update(dict(zip(a, [sp.Rational(3, 100), sp.Rational(1, 50), sp.Rational(-1, 25)])))
    values.update(dict(zip(a0, [sp.Rational(-1, 100), sp.Rational(1, 100), sp.Rational(1, 100)])))
    witness = max(abs(float(e.subs(values))) for e in res_print)

    d_sym, d0_sym, t0_sym = sp.symbols("d_i d_0 t_0")
    named_str = str(((d_sym - d0_sym) - 1) * t0_sym / (d_sym * d0_sym))
    return IdentityProof(
        corrected_holds=all(e == 0 for e in res_corr),
        printed_fails=any(e != 0 for e in res_print),
        printed_equals_named_term=all(e == 0 for e in res_named),
        witness_value=witness,
        named_term=named_str,
        residuals={"corrected": res_corr, "printed": res_print, "printed_minus_named": res_named},
    )
