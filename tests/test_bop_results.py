"""BOP19 results CSV: round trip, the exact text format, malformed lines."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import random_rotation
from geo6d.readers import DataFileError
from geo6d.readers.bop import Result, read_results, write_results


def _row(seed=0, **kw):
    args = dict(scene_id=2, im_id=3, obj_id=1, score=0.75, R=random_rotation(seed),
                t=np.array([0.0123, -0.0456, 0.789]), time=0.25)
    args.update(kw)
    return Result(**args)


def test_text_format_is_bop19(tmp_path):
    # Hand-written expectation: header, R row-major, t in mm, time in s.
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p = write_results(tmp_path / "r.csv", [Result(2, 3, 5, 0.5, R, [0.1, -0.02, 0.8], -1)])
    lines = open(p).read().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    assert lines[1] == "2,3,5,0.5,0.0 -1.0 0.0 1.0 0.0 0.0 0.0 0.0 1.0,100.0 -20.0 800.0,-1.0"
    (r,) = read_results(p)
    np.testing.assert_array_equal(r.t, [0.1, -0.02, 0.8])  # metres again
    assert r.R.dtype == np.float64 and r.R.shape == (3, 3) and r.t.shape == (3,)


def test_round_trip_exact(tmp_path):
    rows = [_row(s, scene_id=s, im_id=10 * s, obj_id=s + 1, score=1 / (s + 3), time=-1.0 if s % 2 else 0.1)
            for s in range(20)]
    rows.append(_row(99, t=np.array([-0.0, 1e-9, 123.456789012345])))
    back = read_results(write_results(tmp_path / "sub" / "r.csv", rows))
    assert back == rows
    assert [r.R.tobytes() for r in back] == [r.R.tobytes() for r in rows]  # bit for bit
    assert [r.t.tobytes() for r in back] == [r.t.tobytes() for r in rows]


@given(seed=st.integers(0, 2**32 - 1),
       t=st.lists(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
                  | st.floats(-1e-6, 1e-6, allow_nan=False), min_size=3, max_size=3),
       score=st.floats(-1e9, 1e9, allow_nan=False), time=st.sampled_from([-1.0, 0.0, 0.0123, 1e3]))
def test_round_trip_hypothesis(tmp_path_factory, seed, t, score, time):
    row = Result(7, seed % 1000, 3, score, random_rotation(seed), np.array(t), time)
    p = tmp_path_factory.mktemp("rt") / "r.csv"
    (back,) = read_results(write_results(p, [row]))
    assert back == row
    # the printed mm are the metres × 1000 (to float rounding; subnormal metres lose digits in binary)
    mm = np.array(open(p).read().splitlines()[1].split(",")[5].split(), dtype=float)
    np.testing.assert_allclose(mm, np.array(t) * 1000, rtol=1e-15, atol=1e-300)


def test_reads_bop_toolkit_style_file(tmp_path):
    # no header, ints for floats, spaces around fields, a blank last line, exponent notation
    p = tmp_path / "other.csv"
    p.write_text("1, 2, 3, 1, 1 0 0 0 1 0 0 0 1, 10 20 3e2, 5\n\n")
    (r,) = read_results(p)
    assert (r.scene_id, r.im_id, r.obj_id, r.score, r.time) == (1, 2, 3, 1.0, 5.0)
    np.testing.assert_array_equal(r.R, np.eye(3))
    np.testing.assert_allclose(r.t, [0.01, 0.02, 0.3], rtol=0, atol=1e-17)


def test_empty_file_and_header_only(tmp_path):
    assert read_results(write_results(tmp_path / "e.csv", [])) == []
    (tmp_path / "z.csv").write_text("")
    assert read_results(tmp_path / "z.csv") == []


GOOD = "2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 800,0.1"


@pytest.mark.parametrize("line, match", [
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 800", r"line 3: expected 7 comma-separated fields .*got 6"),
    (GOOD + ",9", r"line 3: expected 7 comma-separated fields .*got 8"),
    ("x,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 800,0.1", r"line 3: expected an integer scene_id, got 'x'"),
    ("2,3.5,1,0.5,1 0 0 0 1 0 0 0 1,1 2 800,0.1", r"line 3: expected an integer im_id, got '3.5'"),
    ("2,3,-1,0.5,1 0 0 0 1 0 0 0 1,1 2 800,0.1", r"line 3: expected a non-negative obj_id, got -1"),
    ("2,3,1,high,1 0 0 0 1 0 0 0 1,1 2 800,0.1", r"line 3: expected a number in score, got 'high'"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0,1 2 800,0.1", r"line 3: expected 9 space-separated numbers for R, got 8"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1 0,1 2 800,0.1", r"line 3: expected 9 space-separated numbers for R, got 10"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 a,1 2 800,0.1", r"line 3: expected a number in R, got 'a'"),
    ("2,3,1,0.5,1 0 0 0 nan 0 0 0 1,1 2 800,0.1", r"line 3: expected finite numbers in R, got 'nan'"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2,0.1", r"line 3: expected 3 space-separated numbers for t \(mm\), got 2"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 inf,0.1", r"line 3: expected finite numbers in t \(mm\), got 'inf'"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 1e999,0.1", r"line 3: expected finite numbers in t \(mm\)"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 x,0.1", r"line 3: expected a number in t \(mm\), got 'x'"),
    ("2,3,1,inf,1 0 0 0 1 0 0 0 1,1 2 800,0.1", r"line 3: expected finite numbers in score"),
    ("2,3,1,0.5,1 0 0 0 1 0 0 0 1,1 2 800,-2", r"line 3: expected a time ≥ 0 s or -1 \(unknown\), got -2"),
])
def test_malformed_line_names_file_and_line(tmp_path, line, match):
    p = tmp_path / "bad.csv"
    p.write_text(f"scene_id,im_id,obj_id,score,R,t,time\n{GOOD}\n{line}\n{GOOD}\n")
    with pytest.raises(ValueError, match=match) as info:
        read_results(p)
    assert str(p) in str(info.value) and isinstance(info.value, DataFileError)


def test_missing_and_undecodable_file(tmp_path):
    with pytest.raises(DataFileError, match=r"nope\.csv: expected a BOP19 results CSV, got no such file"):
        read_results(tmp_path / "nope.csv")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataFileError, match=r"bin\.csv: expected a UTF-8 text file"):
        read_results(tmp_path / "bin.csv")


def test_result_validation():
    R = np.eye(3)
    with pytest.raises(ValueError, match=r"expected 'R' of shape \(3, 3\), got \(9,\)"):
        Result(1, 2, 3, 0.5, np.eye(3).ravel(), [0, 0, 1])
    with pytest.raises(ValueError, match=r"expected 't' of shape \(3,\), got \(4,\)"):
        Result(1, 2, 3, 0.5, R, [0, 0, 1, 1])
    with pytest.raises(ValueError, match=r"expected finite values in 't', got 1 non-finite"):
        Result(1, 2, 3, 0.5, R, [0, np.nan, 1])
    with pytest.raises(ValueError, match=r"expected a finite 'score', got inf"):
        Result(1, 2, 3, np.inf, R, [0, 0, 1])
    with pytest.raises(TypeError, match=r"expected an integer 'obj_id', got float 3.0"):
        Result(1, 2, 3.0, 0.5, R, [0, 0, 1])
    with pytest.raises(ValueError, match=r"expected a non-negative 'scene_id', got -1"):
        Result(-1, 2, 3, 0.5, R, [0, 0, 1])
    with pytest.raises(ValueError, match=r"expected 'time' ≥ 0 s or -1 \(unknown\), got -0.5"):
        Result(1, 2, 3, 0.5, R, [0, 0, 1], -0.5)
    with pytest.raises(TypeError, match=r"expected a numeric array of shape \(3, 3\) for 'R'"):
        Result(1, 2, 3, 0.5, "abc", [0, 0, 1])
    r = Result(np.int64(1), 2, 3, 1, R.astype(np.float32), np.array([0, 0, 1], np.float32))
    assert r.R.dtype == np.float64 and r.t.dtype == np.float64 and r.time == -1.0
    with pytest.raises(ValueError, match="read-only"):
        r.t[0] = 5.0
    with pytest.raises(AttributeError):
        r.score = 2.0


def test_write_rejects_non_results(tmp_path):
    with pytest.raises(TypeError, match=r"expected 'rows' of geo6d.readers.bop.Result, got dict at index 1"):
        write_results(tmp_path / "r.csv", [_row(), {"scene_id": 1}])
    assert not (tmp_path / "r.csv").exists()  # nothing half-written


def test_reexports():
    import geo6d.readers
    import geo6d.readers.bop as bop
    import geo6d.readers.bop_results as br

    for name in ("Result", "write_results", "read_results"):
        assert getattr(geo6d.readers, name) is getattr(br, name) is getattr(bop, name)
        assert name in bop.__all__ and name in geo6d.readers.__all__
