"""The sympy proof of the corrected identity and of the erratum, cross-checked numerically."""
import numpy as np
import pytest

sp = pytest.importorskip("sympy")

import geo6d  # noqa: E402
from verification.identity import prove_identity  # noqa: E402


@pytest.fixture(scope="module")
def proof():
    return prove_identity()


def test_corrected_identity_holds_symbolically(proof):
    assert proof.corrected_holds
    assert all(e == 0 for e in proof.residuals["corrected"])


def test_printed_eq3_fails_with_the_named_term(proof):
    assert proof.printed_fails and proof.printed_equals_named_term
    assert all(e != 0 for e in proof.residuals["printed"][:2])
    # the named term is (Δd − 1)·t0/(d_i d_0)
    d, d0, t0 = sp.symbols("d_i d_0 t_0")
    assert sp.simplify(sp.sympify(proof.named_term) - (d - d0 - 1) * t0 / (d * d0)) == 0
    assert proof.witness_value == pytest.approx(1.59, abs=0.01)  # docs/design.md §3: "≈1.6 on a generic example"
    assert proof.ok


def test_symbolic_residuals_match_the_library_numerically(proof):
    """Evaluate the sympy expressions at random configurations and compare
    with geo6d.constraint_residual / paper_eq3_residual (independent code)."""
    from scipy.spatial.transform import Rotation

    syms = sorted(set().union(*(e.free_symbols for e in proof.residuals["printed"])), key=str)
    f_printed = sp.lambdify(syms, proof.residuals["printed"], "numpy")
    rng = np.random.default_rng(0)
    for seed in range(5):
        R = Rotation.random(random_state=seed).as_matrix()
        t = np.array([0.05, -0.02, 0.7]) + rng.normal(0, 0.02, 3)
        A = rng.normal(0, 0.05, (3, 3))  # three points (the library needs N >= 3)
        a0 = rng.normal(0, 0.02, 3)
        t0 = R @ a0 + t
        X = A @ R.T + t
        dabc = A / X[:, 2:3] - a0 / t0[2]
        lib_printed = geo6d.paper_eq3_residual(X, t0, dabc, R, t)  # lhs − printed rhs
        np.testing.assert_allclose(geo6d.constraint_residual(X, t0, dabc, R, t), 0, atol=1e-14)
        for a, lib in zip(A, lib_printed):
            vals = {f"r{k}": R.flat[k] for k in range(9)}
            vals.update({f"t_{c}": v for c, v in zip("xyz", t)})
            vals.update({f"a_{c}": v for c, v in zip("xyz", a)})
            vals.update({f"a0_{c}": v for c, v in zip("xyz", a0)})
            printed = np.array(f_printed(*[vals[str(s)] for s in syms]), dtype=float)
            np.testing.assert_allclose(printed, -lib, atol=1e-12)
            assert np.abs(printed).max() > 0.1
