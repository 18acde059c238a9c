"""``geo6d features``: argument handling, the atomic .npz, and its contents on the real frames."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pytest

import geo6d
from geo6d.app.data_cli import register, write_npz_atomic

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LMO, YCB = DATA / "lmo", DATA / "ycbv_original"
needs_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                               reason="real LM-O data not present")
needs_ycb = pytest.mark.skipif(not (YCB / "data" / "0000" / "000001-meta.mat").is_file(),
                               reason="real YCB-Video data not present")


def run(argv):
    parser = argparse.ArgumentParser(prog="geo6d")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_register_adds_features_parser():
    parser = argparse.ArgumentParser(prog="geo6d")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["features", "--bop-root", "x", "--scene", "2", "--image", "3"])
    assert args.command == "features" and callable(args.func) and args.mask_dir is None  # the reader's default
    with pytest.raises(SystemExit):  # a source is required, and only one
        parser.parse_args(["features", "--bop-root", "x", "--ycbv-root", "y"])


def test_bad_root_and_missing_args_exit_2(tmp_path, capsys):
    assert run(["features", "--bop-root", str(tmp_path / "nope"), "--scene", "1", "--image", "0"]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert run(["features", "--bop-root", str(tmp_path), "--scene", "1"]) == 2
    assert "--image" in capsys.readouterr().err
    assert run(["features", "--ycbv-root", str(tmp_path)]) == 2
    assert "expected one frame, chosen by --ycbv-frames" in capsys.readouterr().err


def test_write_npz_atomic_replaces_and_leaves_no_tmp(tmp_path):
    out = tmp_path / "sub" / "f.npz"
    write_npz_atomic(str(out), {"a": np.arange(3)})
    write_npz_atomic(str(out), {"a": np.arange(5)})
    assert np.load(out)["a"].tolist() == [0, 1, 2, 3, 4]
    assert sorted(os.listdir(out.parent)) == ["f.npz"]

    class Boom:  # a value np.savez cannot store makes the write fail: the old file stays, no tmp left
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(Exception):
        write_npz_atomic(str(out), {"a": np.array([Boom()], dtype=object)})
    assert np.load(out)["a"].tolist() == [0, 1, 2, 3, 4]
    assert sorted(os.listdir(out.parent)) == ["f.npz"]


def run_lmo_image(image: int, out) -> int:
    return run(["features", "--bop-root", str(LMO), "--scene", "2", "--image", str(image),
                "--mask-dir", "mask_visib_derived", "--out", str(out)])


@needs_lmo
def test_features_lmo_image_3(tmp_path, capsys):
    out = tmp_path / "f.npz"
    assert run_lmo_image(3, out) == 0
    text = capsys.readouterr().out
    assert "8 instance(s) kept, 0 skipped" in text and f"wrote {out}" in text
    z = np.load(out)
    assert z["obj_id"].tolist() == [1, 5, 6, 8, 9, 10, 11, 12]
    assert z["symmetric"].tolist() == [False] * 5 + [True, True, False]
    assert tuple(z["feature_names"]) == geo6d.feature_names("geo6d")
    for k in range(8):
        pts, inp, tgt = z[f"points_{k}"], z[f"inputs_{k}"], z[f"targets_{k}"]
        assert pts.shape[0] == z["n_points"][k] == inp.shape[0] == tgt.shape[0] == z[f"rgb_{k}"].shape[0]
        # the saved arrays are consistent with the library on the saved points
        np.testing.assert_allclose(inp, geo6d.camera_features(pts, z[f"t0_{k}"]), atol=1e-15)
        res = geo6d.constraint_residual(pts, z[f"t0_{k}"], tgt, z[f"R_{k}"], z[f"t_{k}"])
        assert np.max(np.abs(res)) < 1e-12
    assert 0.08 < z["diameter"].min() and z["diameter"].max() < 0.3  # metres


@needs_lmo
def test_features_lmo_rgb_only_image_reports_skips(tmp_path, capsys):
    out = tmp_path / "g.npz"
    assert run_lmo_image(8, out) == 0
    assert "no depth" in capsys.readouterr().out
    z = np.load(out)
    assert z["obj_id"].size == 0 and len(z["skipped"]) > 0 and all("no depth" in s for s in z["skipped"])


@needs_ycb
def test_features_ycbv_float32_exact(tmp_path):
    out = tmp_path / "y.npz"
    assert run(["features", "--ycbv-root", str(YCB), "--ycbv-frames", "0000/000001", "--float32", "--exact",
                "--out", str(out)]) == 0
    z = np.load(out)
    assert z["obj_id"].tolist() == [8, 14, 21]
    assert z["inputs_0"].dtype == np.float32 and z["inputs_0"].shape[1] == 8


@needs_lmo
def test_features_through_the_geo6d_entry_point(tmp_path):
    from geo6d.cli import main

    out = tmp_path / "e.npz"
    assert main(["features", "--bop-root", str(LMO), "--scene", "2", "--image", "3",
                 "--mask-dir", "mask_visib_derived", "--out", str(out)]) == 0
    assert np.load(out)["obj_id"].size == 8
