"""BOP19 results files: one pose estimate per line of a CSV, as the BOP challenge's evaluator reads them.

The format (``bop_toolkit/docs/bop_challenge_2019.md`` in the BOP toolkit)::

    scene_id,im_id,obj_id,score,R,t,time
    2,3,1,0.93,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.12

* ``R`` — the 9 entries of the object → camera rotation, row-major, space-separated;
* ``t`` — the 3 entries of the translation **in millimetres**, space-separated;
* ``time`` — seconds spent on the image (the same for all its estimates), ``-1`` when unknown.

In memory (:class:`Result`) the translation is in **metres**, like everywhere in geo6d.

Round trip: :func:`write_results` prints every float with the shortest decimal that reads
back to the same float64 (``repr``); the mm of ``t`` are the decimal of its metres with the
point moved three places (exact decimal arithmetic, no ``× 1000`` in binary), and
:func:`read_results` moves it back before rounding to float64 once. So
``read_results(write_results(p, rows))`` returns the rows bit for bit.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from typing import Iterable

import numpy as np

from .images import DataFileError

__all__ = ["Result", "write_results", "read_results", "RESULTS_HEADER"]

#: The header line of a BOP19 results CSV.
RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_FIELDS = RESULTS_HEADER.split(",")


def _int_id(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"expected an integer '{name}', got {type(value).__name__} {value!r}")
    if value < 0:
        raise ValueError(f"expected a non-negative '{name}', got {value}")
    return int(value)


def _finite_float(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"expected a real number for '{name}', got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"expected a finite '{name}', got {value}")
    return value


def _frozen_array(value, shape: tuple, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)  # a copy: the caller's array may change later
    except (TypeError, ValueError) as exc:
        raise TypeError(f"expected a numeric array of shape {shape} for '{name}', got {type(value).__name__}") \
            from exc
    if arr.shape != shape:
        raise ValueError(f"expected '{name}' of shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"expected finite values in '{name}', got {int(np.sum(~np.isfinite(arr)))} non-finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Result:
    """One pose estimate of a BOP19 results file.

    Attributes
    ----------
    scene_id, im_id, obj_id : int
        Non-negative ids of the scene, the image and the object.
    score : float
        Confidence of the estimate (finite; higher is better).
    R : (3, 3) float64, read-only
        Rotation object → camera (``x = R a + t``). Not checked to be orthonormal: other
        methods' files print it to a few digits.
    t : (3,) float64, read-only
        Translation, **metres** (the file holds millimetres).
    time : float
        Seconds spent on the image, ``-1.0`` when unknown; otherwise ≥ 0.

    Two results are equal when all fields are equal (arrays element-wise, bit for bit up to
    ``-0.0 == 0.0``).
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0

    def __post_init__(self):
        for name in ("scene_id", "im_id", "obj_id"):
            object.__setattr__(self, name, _int_id(getattr(self, name), name))
        object.__setattr__(self, "score", _finite_float(self.score, "score"))
        object.__setattr__(self, "R", _frozen_array(self.R, (3, 3), "R"))
        object.__setattr__(self, "t", _frozen_array(self.t, (3,), "t"))
        time = _finite_float(self.time, "time")
        if time < 0 and time != -1.0:
            raise ValueError(f"expected 'time' ≥ 0 s or -1 (unknown), got {time}")
        object.__setattr__(self, "time", time)

    def __eq__(self, other):
        if not isinstance(other, Result):
            return NotImplemented
        return (self.scene_id, self.im_id, self.obj_id, self.score, self.time) == \
            (other.scene_id, other.im_id, other.obj_id, other.score, other.time) and \
            np.array_equal(self.R, other.R) and np.array_equal(self.t, other.t)

    __hash__ = None  # mutable-looking arrays inside: not hashable, like numpy arrays


# --------------------------------------------------------------------------- writing


def _fmt(x: float) -> str:
    # repr is the shortest decimal that reads back to the same float64 (Python ≥ 3.1)
    return repr(float(x))


def _m_to_mm(x: float) -> str:
    d = Decimal(repr(float(x))).scaleb(3)  # exact: moves the decimal point, no binary rounding
    if d == 0:
        return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"
    if -12 <= d.adjusted() <= 20:
        s = format(d, "f")
        return s if "." in s else s + ".0"
    return format(d, "e").replace("E", "e")


def _mm_to_m(s: str) -> float:
    return float(Decimal(s).scaleb(-3))  # float(Decimal) rounds the exact value once


def write_results(path: str | os.PathLike, rows: Iterable[Result]) -> str:
    """Write pose estimates as a BOP19 results CSV, atomically.

    Parameters
    ----------
    path : path-like
        The CSV to write (its folder is created; an existing file is replaced whole).
    rows : iterable of Result
        The estimates, written in order; ``t`` in metres is written in millimetres.

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    TypeError
        When a row is not a :class:`Result`.
    """
    from .._io import atomic_write_text

    lines = [RESULTS_HEADER]
    for i, r in enumerate(rows):
        if not isinstance(r, Result):
            raise TypeError(f"expected 'rows' of geo6d.readers.bop.Result, got {type(r).__name__} at index {i}")
        lines.append(",".join((
            str(r.scene_id), str(r.im_id), str(r.obj_id), _fmt(r.score),
            " ".join(_fmt(v) for v in r.R.reshape(-1)),
            " ".join(_m_to_mm(v) for v in r.t),
            _fmt(r.time))))
    atomic_write_text(path, "\n".join(lines) + "\n")
    return os.fspath(path)


# --------------------------------------------------------------------------- reading


def _parse_int(text: str, name: str, where) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise where(f"expected an integer {name}, got {text.strip()!r}") from None
    if value < 0:
        raise where(f"expected a non-negative {name}, got {value}")
    return value


def _parse_floats(text: str, n: int, name: str, where, mm: bool = False) -> list[float]:
    tokens = text.split()
    if len(tokens) != n:
        raise where(f"expected {n} space-separated numbers for {name}, got {len(tokens)} ({text.strip()!r})")
    out = []
    for tok in tokens:
        try:
            value = _mm_to_m(tok) if mm else float(tok)
        except (ValueError, InvalidOperation):
            raise where(f"expected a number in {name}, got {tok!r}") from None
        if not math.isfinite(value):
            raise where(f"expected finite numbers in {name}, got {tok!r}")
        out.append(value)
    return out


def read_results(path: str | os.PathLike) -> list[Result]:
    """Read a BOP19 results CSV (``scene_id,im_id,obj_id,score,R,t,time``).

    The header line is optional (the BOP toolkit skips it when present); blank lines are
    ignored. ``t`` is converted from millimetres to metres.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    list of Result
        In file order.

    Raises
    ------
    DataFileError
        (a ``ValueError``) naming the file — when it is missing — and the line number when a
        line has not 7 comma-separated fields, a non-integer or negative id, a non-numeric or
        non-finite value, ``R`` not 9 or ``t`` not 3 numbers, or a negative ``time`` other
        than -1.
    """
    from .._io import input_file_problem

    path = os.fspath(path)
    problem = input_file_problem(path)
    if problem is not None:
        raise DataFileError(path, f"expected a BOP19 results CSV, got {problem}")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError as exc:
        raise DataFileError(path, f"expected a UTF-8 text file, got undecodable bytes ({exc})") from exc
    out: list[Result] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if lineno == 1 and [c.strip() for c in line.split(",")] == _FIELDS:
            continue

        def where(msg, _n=lineno):
            return DataFileError(path, f"line {_n}: {msg}")

        fields = line.split(",")
        if len(fields) != len(_FIELDS):
            raise where(f"expected {len(_FIELDS)} comma-separated fields ({RESULTS_HEADER}), got {len(fields)}")
        scene_id, im_id, obj_id = (_parse_int(fields[k], _FIELDS[k], where) for k in range(3))
        (score,) = _parse_floats(fields[3], 1, "score", where)
        R = _parse_floats(fields[4], 9, "R", where)
        t = _parse_floats(fields[5], 3, "t (mm)", where, mm=True)
        (time,) = _parse_floats(fields[6], 1, "time", where)
        if time < 0 and time != -1.0:
            raise where(f"expected a time ≥ 0 s or -1 (unknown), got {time}")
        out.append(Result(scene_id, im_id, obj_id, score, np.reshape(R, (3, 3)), np.asarray(t), time))
    return out
