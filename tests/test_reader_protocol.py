"""Issue 21: a reader protocol.  Both readers satisfy geo6d.readers.protocol.Reader; PoseDataset,
geo6d eval and the command line use only the protocol, so a new reader is one module plus its
tests: here a reader that is neither a BopDataset nor a YcbvDataset feeds PoseDataset."""
from __future__ import annotations

import ast
import json
import os
from pathlib import Path

import numpy as np
import pytest

from geo6d.readers import BopDataset, YcbvDataset
from geo6d.readers.protocol import Reader, ReaderOption
from geo6d.readers.registry import READERS

torch = pytest.importorskip("torch")

from geo6d.cli import main as geo6d_main  # noqa: E402
from geo6d.nn.data import PoseDataset, RealDataConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("GEO6D_DATA", ROOT.parent / "shared" / "data"))
LMO, YCBV = DATA / "lmo", DATA / "ycbv_original"
need_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                              reason="LM-O data not found")


class OneFrameReader:
    """A third reader, in a few lines: one LM-O image of scene 2 (its option), delegating to the BOP
    reader (a real one would read its own files), every object renamed.  Registering it is one line of
    READERS (monkeypatched here); its config, flags and eval come from that."""

    name, report_style, symmetry_source = "one-frame", "linemod", "models_info"
    root_flag, root_help, bop_results = "--one-frame-root", "an LM-O folder (a test reader)", False
    OPTIONS = (ReaderOption("image", 3, "--one-frame-image", "the image of scene 2", int),)

    def __init__(self, root, image: int = 3, **common):
        self._bop = BopDataset(root, mask_dir="mask_visib_derived", models_dir="models_eval", **common)
        self.image, self.min_points, self.skipped = int(image), self._bop.min_points, self._bop.skipped

    @classmethod
    def from_options(cls, root, options, **common):
        return cls(root, options["image"], **common)

    @staticmethod
    def selection(options):
        return {"images": [options["image"]]}

    def select_frames(self, *, scenes=None, images=None, frames=None):
        return [self._bop.frame_name(2, i) for i in (images or [self.image])]

    def __getattr__(self, name):  # the rest of the protocol as the BOP reader has it
        if name in ("index_instances", "frame_ids", "frame_annotations", "frame_instances", "model", "diameter",
                    "is_symmetric", "obj_ids"):
            return getattr(self._bop, name)
        raise AttributeError(name)

    def display_name(self, obj_id):
        return f"object {obj_id}"


@pytest.fixture
def one_frame_registered(monkeypatch):
    monkeypatch.setitem(READERS, "one-frame", f"{__name__}:OneFrameReader")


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


@need_lmo
def test_a_registered_reader_trains_and_evaluates_from_the_command_line(tmp_path, capsys, one_frame_registered):
    """One line in READERS: the reader's root flag and options appear in train and eval, its options
    land in the saved config, and PoseDataset opens it from the config alone."""
    out = tmp_path / "run"
    assert geo6d_main(["train", "--one-frame-root", str(LMO), "--one-frame-image", "3", "--host", "dense",
                       "--grid-side", "16", "--epochs", "1", "--batch-size", "4", "--width", "8", "--threads", "1",
                       "--no-plots", "--no-progress", "--out", str(out)]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["benchmark"] == "one-frame" and cfg["data"]["options"] == {"image": 3}
    ds = PoseDataset(RealDataConfig.from_dict({**cfg["data"], "reader": "one-frame"}), "dense", with_rgb=False)
    assert len(ds) == 8 and {k.frame for k in ds.keys} == {"test/000002/000003"}
    rep = tmp_path / "eval.json"
    assert geo6d_main(["eval", str(out / "checkpoint.pt"), "--one-frame-root", str(LMO), "--out", str(rep),
                       "--no-progress"]) == 0
    summary = json.loads(rep.read_text())["summary"]
    assert summary["reader"] == "one-frame" and summary["evaluated"] == 8 and summary["root"] == str(LMO)
    capsys.readouterr()
    # BOP's CSV needs BOP's layout; another reader's option is refused naming both flags
    assert geo6d_main(["eval", str(out / "checkpoint.pt"), "--one-frame-root", str(LMO), "--bop-csv",
                       str(tmp_path / "e.csv")]) == 2
    assert "expected --bop-root with --bop-csv / --viz, got --one-frame-root" in capsys.readouterr().err
    assert geo6d_main(["eval", str(out / "checkpoint.pt"), "--one-frame-root", str(LMO), "--scene", "2"]) == 2
    assert "expected --bop-root with --scene, got --one-frame-root" in capsys.readouterr().err


def test_reader_options_are_checked_and_completed(tmp_path):
    from geo6d.readers.registry import check_options, reader_class

    assert check_options("bop", {"scenes": [2]}) == {"split": "test", "scenes": [2], "images": None,
                                                     "mask_dir": "mask_visib", "models_dir": "models"}
    with pytest.raises(ValueError, match=r"expected options of reader 'bop' from \['images', 'mask_dir', "
                                         r"'models_dir', 'scenes', 'split'\], got unknown \['frames'\]"):
        check_options("bop", {"frames": ["0048/000001"]})
    with pytest.raises(ValueError, match="expected reader 'bop' option 'scenes' a list, got 2"):
        check_options("bop", {"scenes": 2})
    with pytest.raises(ValueError, match="expected reader 'bop' option 'scenes' integers, got '2'"):
        check_options("bop", {"scenes": ["2"]})
    with pytest.raises(ValueError, match=r"expected reader 'ycbv' option 'symmetric' in \('classic', 'bop'\), "
                                         "got 'both'"):
        check_options("ycbv", {"symmetric": "both"})
    with pytest.raises(ValueError, match=r"expected a reader in \['bop', 'ycbv'\], got 'lm'"):
        reader_class("lm")
    # every option flag has one meaning: no two readers share one, none is a root flag
    flags = [o.flag for n in READERS for o in reader_class(n).OPTIONS]
    roots = [reader_class(n).root_flag for n in READERS]
    assert len(set(flags)) == len(flags) and not set(flags) & set(roots)


def test_configs_saved_before_the_registry_migrate_into_options():
    old_bop = {"reader": "bop", "root": "x", "split": "test", "scenes": [2], "images": None, "frames": None,
               "image_set": None, "models_dir": "models_eval", "mask_dir": "mask_visib_derived", "symmetric": "classic"}
    r = RealDataConfig.from_dict(old_bop)
    assert r.options == {"split": "test", "scenes": [2], "images": None, "mask_dir": "mask_visib_derived",
                         "models_dir": "models_eval"}
    old_ycbv = {"reader": "ycbv", "root": "y", "split": "test", "scenes": None, "images": None, "frames": ["0048/000001"],
                "image_set": None, "models_dir": "models", "mask_dir": "mask_visib", "symmetric": "bop"}
    assert RealDataConfig.from_dict(old_ycbv).options == {"frames": ["0048/000001"], "image_set": None,
                                                          "symmetric": "bop"}
    with pytest.raises(ValueError, match="expected no 'bop' option 'scenes' with reader 'ycbv', got \\[2\\]"):
        RealDataConfig.from_dict({**old_ycbv, "scenes": [2]})
    with pytest.raises(ValueError, match="expected the reader option 'split' once"):
        RealDataConfig.from_dict({**old_bop, "options": {"split": "train"}})


def test_the_users_of_readers_name_no_reader_class():
    # PoseDataset's index and decode, and geo6d eval's frames and tables, go through the protocol
    # (and the commands open readers by name through the registry)
    for rel in ("geo6d/nn/data.py", "geo6d/nn/train.py", "geo6d/app/evaluate_real.py", "geo6d/app/train_cli.py",
                "geo6d/app/data_cli.py", "geo6d/app/reader_flags.py"):
        names = {n.id for n in ast.walk(ast.parse((ROOT / rel).read_text())) if isinstance(n, ast.Name)}
        assert not names & {"BopDataset", "YcbvDataset"}, rel
