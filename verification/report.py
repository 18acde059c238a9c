"""The verification report: one row per check, a table, a JSON document.

A :class:`Row` passes when its worst error is finite and within tolerance
(``worst <= tolerance``; for the few "must differ" checks, such as the
paper's printed Eq. 3, ``worst >= tolerance``).  A check that raised is a
failed row carrying the exception text.  :class:`Report` collects rows,
``ok`` is True only when every row passed (skipped rows do not count).
"""
from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["Row", "Report"]

_RED, _GREEN, _YELLOW, _RESET = "\033[31m", "\033[32m", "\033[33m", "\033[0m"


@dataclass
class Row:
    """One verified claim.

    Attributes
    ----------
    group : section of the report ("umeyama", "identity", "render", "pipeline", "icp", "real").
    check : what is compared with what.
    cases : number of independent problems / crops / points behind ``worst``.
    worst : the largest error over the cases (``nan`` when the check crashed).
    tolerance : the bound it must satisfy.
    unit : unit of ``worst`` and ``tolerance`` ("deg", "mm", "px", "" ...).
    comparison : "<=" (an error bound) or ">=" (a quantity that must be large).
    detail : free text (fitness, RMSE, medians, the error message).
    skipped : the check could not run (e.g. its data are absent); neither pass nor fail.
    informational : the row measures a third-party method or the dataset itself (e.g.
        Open3D ICP's convergence basin on real crops, GT-depth disagreement), not geo6d;
        it is shown against its tolerance ("info" / "info: over") but does not decide the
        report's outcome.
    formula : the error model the tolerance came from (docs/design.md §10); the table prints
        each distinct formula once, numbered, under it.
    """

    group: str
    check: str
    cases: int
    worst: float
    tolerance: float
    unit: str = ""
    comparison: str = "<="
    detail: str = ""
    skipped: bool = False
    informational: bool = False
    formula: str = ""

    @property
    def within(self) -> bool:
        """The measurement meets its tolerance (whatever the row's role)."""
        w = float(self.worst)
        if not math.isfinite(w):
            return False
        return w <= self.tolerance if self.comparison == "<=" else w >= self.tolerance

    @property
    def passed(self) -> bool:
        return self.skipped or self.informational or self.within

    @property
    def status(self) -> str:
        if self.skipped:
            return "skip"
        if self.informational:
            return "info" if self.within else "info: over"
        return "PASS" if self.passed else "FAIL"


@dataclass
class Report:
    """All rows of a verification run; see :func:`verification.run_all`."""

    rows: list[Row] = field(default_factory=list)
    seconds: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(r.passed for r in self.rows)

    @property
    def failures(self) -> list[Row]:
        return [r for r in self.rows if not r.passed]

    def to_dict(self) -> dict[str, Any]:
        rows = []
        for r in self.rows:
            d = asdict(r)
            d["worst"] = None if not math.isfinite(float(r.worst)) else float(r.worst)
            d["status"] = r.status
            d["passed"] = r.passed
            rows.append(d)
        return {
            "ok": self.ok,
            "n_rows": len(self.rows),
            "n_failed": len(self.failures),
            "seconds": round(self.seconds, 3),
            "meta": self.meta,
            "rows": rows,
        }

    def to_json(self, indent: int = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False)

    def write_json(self, path: str | os.PathLike) -> None:
        """Write :meth:`to_json` atomically (:func:`geo6d._io.atomic_write_text`)."""
        from geo6d._io import atomic_write_text

        atomic_write_text(path, self.to_json() + "\n")

    def format(self, color: bool | None = None) -> str:
        """The table: group, check, cases, worst error, tolerance, status (failures in red)."""
        if color is None:
            color = hasattr(sys.stdout, "isatty") and sys.stdout.isatty() and not os.environ.get("NO_COLOR")

        def num(x: float) -> str:
            x = float(x)
            if not math.isfinite(x):
                return "error"
            if x == 0:
                return "0"
            return f"{x:.3g}" if 1e-3 <= abs(x) < 1e4 else f"{x:.2e}"

        header = ("group", "check", "cases", "worst", "tolerance", "unit", "status")
        formulas: list[str] = []
        body = []
        for r in self.rows:
            tol = ("≥ " if r.comparison == ">=" else "≤ ") + num(r.tolerance)
            if r.formula:
                if r.formula not in formulas:
                    formulas.append(r.formula)
                tol += f" [{formulas.index(r.formula) + 1}]"
            body.append((r.group, r.check, str(r.cases), "-" if r.skipped else num(r.worst), tol, r.unit, r.status))
        widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(header)]

        def line(cells):
            return "  ".join(c.ljust(w) if i in (0, 1, 5, 6) else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

        out = [line(header), "  ".join("-" * w for w in widths)]
        for r, b in zip(self.rows, body):
            text = line(b)
            if color:
                paint = _YELLOW if r.skipped else (_GREEN if r.passed else _RED)
                text = paint + text + _RESET if not r.passed or r.skipped else text[: -len(b[6])] + paint + b[6] + _RESET
            out.append(text)
            if r.detail and (not r.passed or r.skipped or (r.informational and not r.within)):
                out.append("      " + r.detail)
        if formulas:
            out.append("tolerances from (docs/design.md §10):")
            out += [f"  [{i + 1}] {f}" for i, f in enumerate(formulas)]
        n_fail = len(self.failures)
        verdict = "all checks passed" if n_fail == 0 else f"{n_fail} check(s) FAILED"
        n_info = sum(r.informational and not r.skipped and not r.within for r in self.rows)
        if n_info:
            verdict += f"; {n_info} informational row(s) over tolerance (third-party / dataset, not geo6d)"
        out.append(f"{len(self.rows)} rows, {verdict} ({self.seconds:.1f} s)")
        return "\n".join(out)

    def details(self) -> str:
        """Every row's detail text (fitness, RMSE, medians ...)."""
        return "\n".join(f"[{r.group}] {r.check}: {r.detail}" for r in self.rows if r.detail)
