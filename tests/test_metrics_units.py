"""Unit slips in the metrics: mm diameters with m errors (accuracy), mm errors (auc_vocap)."""
import warnings

import numpy as np
import pytest

from geo6d.metrics import accuracy, auc_vocap


def test_accuracy_warns_on_millimetre_diameters():
    err_m = np.array([0.004, 0.012, 0.03, 0.2])  # metres
    # hand count: 0.1 · 0.1 m = 1 cm → one of four below
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert accuracy(err_m, 0.1) == 0.25
    with pytest.warns(UserWarning, match=r"'diameters' have a median of 100, above any benchmark object's 2 m: "
                                         r"millimetres\?"):
        assert accuracy(err_m, 100.0) == 1.0  # the slip: every pose passes
    # both in millimetres is legal and scores right (a warning, not an error)
    with pytest.warns(UserWarning, match="millimetres"):
        assert accuracy(err_m * 1e3, 100.0) == 0.25


def test_auc_vocap_warns_on_millimetre_errors():
    err_m = np.array([0.004, 0.012, 0.03, 0.08, np.inf])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = auc_vocap(err_m)
    assert good > 0
    with pytest.warns(UserWarning, match=r"'errors' have a median of 21 m, 10 × max_threshold=0\.1 m or more: "
                                         r"millimetres\?"):
        assert auc_vocap(err_m * 1e3) == 0.0
    with warnings.catch_warnings():  # errors just within 10 × the threshold: no warning
        warnings.simplefilter("error")
        auc_vocap(np.array([0.5, 0.9, 0.05]))


def test_check_units_false_is_silent_where_the_units_are_known():
    from geo6d.metrics import report

    err_m = np.array([1.5, 2.0, 3.0])  # a method failing everywhere, in metres: legal
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert auc_vocap(err_m, check_units=False) == 0.0
        assert accuracy(err_m * 1e3, 100.0, check_units=False) == 0.0
        report({1: err_m}, style="linemod", diameters={1: 0.1}, check_units=False)
        report({1: err_m}, style="ycbv", adds_errors={1: err_m}, check_units=False)
    with pytest.warns(UserWarning, match="millimetres"):
        report({1: err_m}, style="ycbv", adds_errors={1: err_m})
