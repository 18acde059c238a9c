"""The paper's result tables as text: :func:`report`."""
from __future__ import annotations

import functools

import sys
from typing import Any, Hashable, Mapping, Sequence

import numpy as np

from geo6d.metrics._checks import error_array
from geo6d.metrics.scores import accuracy, auc_exact, auc_vocap, fraction_below

__all__ = ["report"]


def _fmt_rows(header: Sequence[str], rows: Sequence[Sequence[str]], aggregate: Sequence[str]) -> str:
    table = [list(header)] + [list(r) for r in rows] + [list(aggregate)]
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]

    def line(r):
        return "  ".join(cell.ljust(widths[c]) if c == 0 else cell.rjust(widths[c])
                         for c, cell in enumerate(r))

    rule = "-" * (sum(widths) + 2 * (len(widths) - 1))
    out = [line(table[0]), rule] + [line(r) for r in table[1:-1]] + [rule, line(table[-1])]
    return "\n".join(out)


def report(add_s_errors: Mapping[Hashable, Any], *, style: str = "linemod",
           diameters: Mapping[Hashable, float] | None = None,
           adds_errors: Mapping[Hashable, Any] | None = None,
           names: Mapping[Hashable, str] | None = None,
           symmetric: Mapping[Hashable, Any] | set | None = None,
           fraction: float = 0.1, max_threshold: float = 0.1, below: float | None = None,
           auc: str = "vocap", show: bool = False, file=None, check_units: bool = True) -> str:
    """Format the paper's result tables; return the text (and print it if ``show``).

    ``check_units`` is passed to :func:`accuracy` / :func:`auc_vocap` (their millimetre warnings).

    ``style="linemod"`` (LineMOD / LM-O): one row per object with its
    ADD(S)-0.1d accuracy (percent, :func:`accuracy`) and an "Average" row
    (mean over objects).  Needs ``diameters`` ({object: diameter}, metres).

    ``style="ycbv"`` (YCB-Video): one row per object with the AUC (percent) of
    ADD-S (``adds_errors``, required) and of ADD(S) (``add_s_errors``), and
    the pooled "ALL" row over every sample (what papers report).  ``auc``
    picks :func:`auc_vocap` (default, the toolbox's) or :func:`auc_exact`;
    ``below=0.02`` adds the ADD-S "< 2 cm" column.

    Parameters
    ----------
    add_s_errors : {object: (N_obj,) ADD(S) errors, metres}
    symmetric : objects to mark with "*" (e.g. a SymmetryTable), optional
    names : {object: display name}, optional
    """
    if style not in ("linemod", "ycbv"):
        raise ValueError(f"expected style 'linemod' or 'ycbv', got {style!r}")
    if auc not in ("vocap", "exact"):
        raise ValueError(f"expected auc 'vocap' or 'exact', got {auc!r}")
    if not isinstance(add_s_errors, Mapping) or not add_s_errors:
        raise ValueError("expected a non-empty {object: errors} mapping for 'add_s_errors'")
    objs = list(add_s_errors)
    errs = {o: error_array(add_s_errors[o], f"add_s_errors[{o!r}]") for o in objs}
    names = dict(names or {})
    sym = set(symmetric or ())

    def label(o):
        return f"{names.get(o, str(o))}{'*' if o in sym else ''}"

    rows = []
    if style == "linemod":
        if diameters is None or any(o not in diameters for o in objs):
            missing = [o for o in objs if diameters is None or o not in diameters]
            raise ValueError(f"expected 'diameters' for every object, got none for {missing}")
        accs = []
        for o in objs:
            a = accuracy(errs[o], float(diameters[o]), fraction, check_units=check_units) * 100.0
            accs.append(a)
            rows.append([label(o), str(errs[o].size), f"{a:.2f}"])
        mean = float(np.mean(accs))
        text = _fmt_rows(["Object", "N", f"ADD(S)-{fraction:g}d"], rows,
                         ["Average", str(sum(e.size for e in errs.values())), f"{mean:.2f}"])
    else:
        if adds_errors is None or any(o not in adds_errors for o in objs):
            raise ValueError("expected 'adds_errors' (ADD-S for every object) with style='ycbv'")
        s_errs = {o: error_array(adds_errors[o], f"adds_errors[{o!r}]") for o in objs}
        for o in objs:
            if s_errs[o].size != errs[o].size:
                raise ValueError(f"expected as many ADD-S as ADD(S) errors for {o!r}, "
                                 f"got {s_errs[o].size} and {errs[o].size}")
        area = functools.partial(auc_vocap, check_units=check_units) if auc == "vocap" else auc_exact
        head = ["Object", "N", "ADD-S AUC", "ADD(S) AUC"] + (
            [f"ADD-S<{below * 100:g}cm"] if below is not None else [])

        def cells(es, e):
            c = [f"{area(es, max_threshold):.2f}", f"{area(e, max_threshold):.2f}"]
            if below is not None:
                c.append(f"{fraction_below(es, below) * 100:.2f}")
            return c

        for o in objs:
            rows.append([label(o), str(errs[o].size)] + cells(s_errs[o], errs[o]))
        all_s = np.concatenate([s_errs[o] for o in objs])
        all_e = np.concatenate([errs[o] for o in objs])
        text = _fmt_rows(head, rows, ["ALL", str(all_e.size)] + cells(all_s, all_e))
    if sym:
        text += "\n* symmetric: scored with ADD-S in the ADD(S) column"
    if show:
        print(text, file=sys.stdout if file is None else file)
    return text
