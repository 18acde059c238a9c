"""Issue 21: a reader protocol.  Both readers satisfy geo6d.readers.protocol.Reader; PoseDataset,
geo6d eval and the command line use only the protocol, so a new reader is one module plus its
tests: here a reader that is neither a BopDataset nor a YcbvDataset feeds PoseDataset."""
from __future__ import annotations

import ast
import os
from pathlib import Path

import numpy as np
import pytest

from geo6d.readers import BopDataset, YcbvDataset
from geo6d.readers.protocol import Reader

torch = pytest.importorskip("torch")

from geo6d.nn.data import PoseDataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("GEO6D_DATA", ROOT.parent / "shared" / "data"))
LMO, YCBV = DATA / "lmo", DATA / "ycbv_original"
need_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                              reason="LM-O data not found")


class OneFrameReader:
    """A third reader, in a few lines: the LM-O frame with depth, delegating to the BOP reader
    (a real one would read its own files), every object renamed."""

    name, report_style, symmetry_source = "one-frame", "linemod", "models_info"

    def __init__(self, root):
        self._bop = BopDataset(root, mask_dir="mask_visib_derived", models_dir="models_eval")
        self.min_points, self.skipped = self._bop.min_points, self._bop.skipped

    def select_frames(self, *, scenes=None, images=None, frames=None):
        return [self._bop.frame_name(2, 3)]

    def __getattr__(self, name):  # the rest of the protocol as the BOP reader has it
        if name in ("index_instances", "frame_ids", "frame_annotations", "frame_instances", "model", "diameter",
                    "is_symmetric"):
            return getattr(self._bop, name)
        raise AttributeError(name)

    def display_name(self, obj_id):
        return f"object {obj_id}"


def test_both_readers_satisfy_the_protocol(tmp_path):
    assert isinstance(BopDataset(tmp_path), Reader)
    (tmp_path / "image_sets").mkdir()
    (tmp_path / "image_sets" / "classes.txt").write_text("002_master_chef_can\n")
    assert isinstance(YcbvDataset(tmp_path), Reader)
    assert not isinstance(object(), Reader)


def test_bop_frame_names_round_trip(tmp_path):
    ds = BopDataset(tmp_path)
    assert ds.frame_name(2, 3) == "test/000002/000003" and ds.frame_ids("test/000002/000003") == (2, 3)
    with pytest.raises(ValueError, match=r"expected a frame name 'test/SCENE/IMAGE' of this dataset's split, got 'x'"):
        ds.frame_ids("x")
    with pytest.raises(ValueError, match="expected frame names or scenes / images, got both"):
        ds.select_frames(scenes=[2], frames=["test/000002/000003"])


def test_ycbv_refuses_bop_selections(tmp_path):
    (tmp_path / "image_sets").mkdir()
    (tmp_path / "image_sets" / "classes.txt").write_text("002_master_chef_can\n")
    ds = YcbvDataset(tmp_path)
    with pytest.raises(ValueError, match="expected 'frames' \\(names\\) for a YCB-V reader, got BOP scenes / images"):
        ds.select_frames(scenes=[48])
    with pytest.raises(ValueError, match="got BOP targets"):
        ds.index_instances([], targets={(48, 1, 1)})


@need_lmo
def test_a_new_reader_feeds_pose_dataset():
    one = OneFrameReader(LMO)
    assert isinstance(one, Reader)
    ours = PoseDataset(one, "dense", grid_side=16)
    bop = PoseDataset(BopDataset(LMO, mask_dir="mask_visib_derived", models_dir="models_eval"), "dense",
                      scenes=[2], images=[3], grid_side=16)
    assert len(ours) == len(bop) > 0 and ours.keys == bop.keys
    for i in range(len(ours)):
        a, b = ours[i], bop[i]
        for k in ("points", "mask", "R", "t", "model_points"):
            np.testing.assert_array_equal(a[k], b[k])


def test_the_users_of_readers_name_no_reader_class():
    # PoseDataset's index and decode, and geo6d eval's frames and tables, go through the protocol
    for rel, allowed in (("geo6d/nn/data.py", {"open_reader"}), ("geo6d/app/evaluate_real.py", {"main_from_args",
                                                                                                  "checkpoint_objects"})):
        tree = ast.parse((ROOT / rel).read_text())
        for fn in ast.walk(tree):
            if isinstance(fn, ast.FunctionDef) and fn.name not in allowed:
                names = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)}
                assert not names & {"BopDataset", "YcbvDataset"}, (rel, fn.name)
