"""geo6d.nn.data: the torch Dataset over the real readers, its collate, DataLoader workers under
fork and spawn, and ``geo6d train --bop-root / --ycbv-root``.

Checked independently of the module: the index against the annotation JSON read here, the
global crop's points against the reader's sample, the dense crop against
:func:`geo6d.sim.grid.crop_to_grid` run on the full frame images decoded here."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d.cli import main as geo6d_main  # noqa: E402
from geo6d.readers import BopDataset, YcbvDataset  # noqa: E402
from geo6d.nn.data import PoseDataset, RealDataConfig, collate  # noqa: E402

torch.set_num_threads(1)
DATA = Path(os.environ.get("GEO6D_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
LMO, YCBV = DATA / "lmo", DATA / "ycbv_original"
SCENE = LMO / "test" / "000002"
pytestmark = pytest.mark.skipif(not (SCENE / "depth" / "000003.png").is_file(),
                                reason="real test data ../shared/data absent")


@pytest.fixture(scope="module")
def bop():
    return BopDataset(LMO, mask_dir="mask_visib_derived", models_dir="models_eval")


def _gt_info():
    return json.loads((SCENE / "scene_gt_info.json").read_text())


def test_index_from_the_annotations(bop):
    ds = PoseDataset(bop)
    info = _gt_info()
    # only image 3 has depth; of it, every instance with visib_fract >= 0.1 and a mask
    want = [(3, g) for g, r in enumerate(info["3"]) if r["visib_fract"] >= 0.1]
    assert [(k.im_id, k.gt_index) for k in ds.keys] == want and len(ds) == len(want) == 8
    n_other = sum(len(v) for k, v in info.items() if k != "3")
    assert ds.not_indexed == {"no depth": n_other}
    strict = PoseDataset(bop, min_visib_fract=0.6)
    assert [k.gt_index for k in strict.keys] == [g for g, r in enumerate(info["3"]) if r["visib_fract"] >= 0.6]
    assert strict.not_indexed["visib_fract"] == 8 - len(strict)
    gt = json.loads((SCENE / "scene_gt.json").read_text())["3"]
    for k, R, t in zip(ds.keys, ds.R, ds.t):
        assert k.obj_id == gt[k.gt_index]["obj_id"]
        np.testing.assert_allclose(t, np.array(gt[k.gt_index]["cam_t_m2c"]) / 1000.0)
        np.testing.assert_allclose(R, np.array(gt[k.gt_index]["cam_R_m2c"]).reshape(3, 3), atol=1e-2)


def test_targets_and_objects_filter(bop, tmp_path):
    p = tmp_path / "test_targets_bop19.json"
    p.write_text(json.dumps([{"scene_id": 2, "im_id": 3, "obj_id": 5, "inst_count": 1},
                             {"scene_id": 2, "im_id": 3, "obj_id": 9, "inst_count": 1},
                             {"scene_id": 2, "im_id": 8, "obj_id": 9, "inst_count": 1}]))
    ds = PoseDataset(bop, targets=p)
    assert sorted(k.obj_id for k in ds.keys) == [5, 9]
    assert sorted(k.obj_id for k in PoseDataset(bop, obj_ids=[1, 12]).keys) == [1, 12]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"scene_id": 2, "im_id": 3}]))
    with pytest.raises(ValueError, match=r"bad\.json.*\[0\].*expected a key 'obj_id'"):
        PoseDataset(bop, targets=bad)
    with pytest.raises(ValueError, match="missing.json: expected a JSON file, got no such file"):
        PoseDataset(bop, targets=tmp_path / "missing.json")


def test_bad_arguments(bop):
    with pytest.raises(ValueError, match="expected 'host' in"):
        PoseDataset(bop, "sparse")
    with pytest.raises(ValueError, match="expected 'min_visib_fract' in \\[0, 1\\]"):
        PoseDataset(bop, min_visib_fract=1.5)
    with pytest.raises(ValueError, match="expected a finite 'margin' ≥ 1"):
        PoseDataset(bop, margin=0.5)  # validated for the dataset as for the config
    with pytest.raises(ValueError, match="expected 'n_points' >= 1, got 0"):
        PoseDataset(bop, n_points=0)
    with pytest.raises(TypeError, match="expected an integer for 'grid_side'"):
        PoseDataset(bop, grid_side=8.5)
    # the boundaries themselves: a 4×4 grid and a margin of exactly 1 are the smallest allowed
    with pytest.raises(ValueError, match="expected 'grid_side' ≥ 4, got 3"):
        PoseDataset(bop, "dense", grid_side=3)
    assert len(PoseDataset(bop, min_visib_fract=1)) == 0 and len(PoseDataset(bop, min_visib_fract=0)) == len(
        PoseDataset(bop, min_visib_fract=0.0))  # both ends of [0, 1] are allowed
    small = PoseDataset(bop, "dense", grid_side=4, margin=1)
    assert small[0]["points"].shape == (16, 3)
    with pytest.raises(TypeError, match="expected 'reader' as a geo6d.readers.protocol.Reader"):
        PoseDataset("lmo")
    ds = PoseDataset(bop)
    with pytest.raises(IndexError, match="expected an index in"):
        ds[len(ds)]
    with pytest.raises(TypeError, match="expected an integer index"):
        ds[1.0]
    with pytest.raises(ValueError, match="expected 'reader' in"):
        RealDataConfig(reader="lm", root="x")
    with pytest.raises(ValueError, match="expected 'root'"):
        RealDataConfig(reader="bop")


def test_global_item_is_a_seeded_subset_of_the_reader_sample(bop):
    ds = PoseDataset(bop, n_points=128, seed=3)
    insts = {i.gt_index: i for i in bop.iter_instances([2], [3])}
    for i, k in enumerate(ds.keys):
        it = ds[i]
        inst = insts[k.gt_index]
        pts = it["points"][it["mask"]]
        assert it["valid"] and pts.shape[0] == min(128, inst.sample.points.shape[0])
        # every kept point is one of the reader's back-projected points, none twice
        src = {tuple(p) for p in np.asarray(inst.sample.points, np.float32).tolist()}
        assert all(tuple(p) in src for p in pts.tolist()) and len({tuple(p) for p in pts.tolist()}) == len(pts)
        x, y, w, h = inst.roi
        np.testing.assert_array_equal(it["roi"], [x, y, x + w - 1, y + h - 1])
        np.testing.assert_allclose(it["t"], inst.t)
        assert it["diameter"] == pytest.approx(inst.diameter) and it["model_points"].shape == (512, 3)
        np.testing.assert_allclose(it["symmetries"], inst.symmetries, atol=1e-6)
        # eggbox (10) and glue (11) carry models_info symmetries: more than the identity
        assert (it["symmetries"].shape[0] > 1) == (k.obj_id in (10, 11)) == it["symmetric"]
    a, b = ds[0], ds[0]
    np.testing.assert_array_equal(a["points"], b["points"])  # deterministic
    ds.set_epoch(1)
    assert not np.array_equal(ds[0]["points"], a["points"])  # new draws per epoch


def test_dense_item_equals_the_crop_of_the_full_frame(bop):
    from geo6d.readers.images import read_depth, read_mask, read_rgb
    from geo6d.sim.grid import crop_to_grid

    ds = PoseDataset(bop, "dense", grid_side=24)
    depth = read_depth(SCENE / "depth" / "000003.png", 1e-3, "depth_scale")
    rgb = read_rgb(SCENE / "rgb" / "000003.png")
    K = np.array(json.loads((SCENE / "scene_camera.json").read_text())["3"]["cam_K"]).reshape(3, 3)
    for i in (0, 3, 7):
        k = ds.keys[i]
        mask = read_mask(SCENE / "mask_visib_derived" / f"000003_{k.gt_index:06d}.png", depth.shape)
        rr, cc = np.nonzero(mask)
        roi = np.array([cc.min(), rr.min(), cc.max(), rr.max()], float)
        ref = crop_to_grid(depth, rgb, mask, K, roi, 24)
        it = ds[i]
        valid = (ref["mask"] & (ref["points"][..., 2] > 0)).reshape(-1)
        np.testing.assert_array_equal(it["mask"], valid)
        np.testing.assert_allclose(it["points"][valid], ref["points"].reshape(-1, 3)[valid], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(it["rgb"][valid], ref["rgb"].reshape(-1, 3)[valid] / 255.0, atol=1e-6)
        np.testing.assert_array_equal(it["roi"], roi)


def test_collate_pads_and_drops_invalid_items():
    def item(n, valid=True, obj=1):
        return {"points": np.full((n, 3), 0.5, np.float32), "mask": np.ones(n, bool),
                "rgb": np.full((n, 3), 0.25, np.float32), "roi": np.arange(4.0), "K": np.eye(3), "R": np.eye(3),
                "t": np.array([0, 0, 1.0]), "model_points": np.zeros((5, 3), np.float32), "symmetric": obj == 2,
                "symmetries": np.stack([np.eye(4, dtype=np.float32)] * obj),
                "diameter": 0.1, "obj_id": obj, "scene_id": 2, "im_id": 3, "gt_index": obj, "index": obj,
                "valid": valid}

    b = collate([item(3), item(5, obj=2), item(4, valid=False, obj=3)])
    assert b["points"].shape == (2, 5, 3) and b["dropped"] == 1
    assert b["mask"].tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert b["points"][0, 3:].eq(1.0).all() and b["rgb"][0, 3:].eq(0.0).all()
    assert b["obj_id"].tolist() == [1, 2] and b["diameter"].dtype == torch.float64
    assert b["symmetries"].shape == (2, 2, 4, 4) and b["n_symmetries"].tolist() == [1, 2]
    assert collate([item(3, valid=False)]) is None


def _batches(ds, workers, context=None):
    dl = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=workers, collate_fn=collate,
                                     multiprocessing_context=context)
    return list(dl)


@pytest.mark.parametrize("context", ["fork", "spawn"])
def test_dataloader_workers_give_the_serial_batches(bop, context):
    from geo6d import metrics

    ds = PoseDataset(bop, n_points=64)
    # the parent has used the parallel kernels (sample, metrics) before the workers start
    metrics.adds(np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), ds.model_points(ds.keys[0].obj_id))
    ds[0]
    serial = _batches(ds, 0)
    par = _batches(ds, 2, context)
    assert len(par) == len(serial) == 3
    for a, b in zip(serial, par):
        for k in ("points", "mask", "rgb", "R", "t", "roi", "K", "model_points", "index"):
            assert torch.equal(a[k], b[k]), k


def test_ycbv_frames():
    if not (YCBV / "data" / "0000" / "000001-depth.png").is_file():
        pytest.skip("YCB-Video frames absent")
    ds = PoseDataset(YcbvDataset(YCBV), frames=["data/0000/000001", "data_syn/000000"], n_points=32)
    assert len(ds) == 9 and all(ds[i]["valid"] for i in range(len(ds)))
    b = collate([ds[i] for i in range(len(ds))])
    assert b["points"].shape == (9, 32, 3) and b["scene_id"].tolist()[:3] == [0, 0, 0]
    with pytest.raises(ValueError, match="expected 'frames'"):
        PoseDataset(YcbvDataset(YCBV), scenes=[2])


def _train_args(out, *extra):
    return ["train", "--bop-root", str(LMO), "--mask-dir", "mask_visib_derived", "--models-dir", "models_eval",
            "--epochs", "2", "--batch-size", "4", "--width", "8", "--hidden", "16", "--n-points", "64",
            "--threads", "1", "--no-plots", "--no-progress", "--out", str(out), *extra]


def test_train_cli_on_bop_frames_with_workers_and_resume(tmp_path):
    out = tmp_path / "run"
    assert geo6d_main(_train_args(out, "--workers", "2", "--stop-after", "1")) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["benchmark"] == "bop" and cfg["workers"] == 2
    assert cfg["data"]["root"] == str(LMO) and cfg["data"]["options"]["mask_dir"] == "mask_visib_derived"
    assert len(json.loads((out / "metrics.json").read_text())) == 1
    assert geo6d_main(_train_args(out, "--workers", "2", "--resume")) == 0
    resumed = torch.load(out / "checkpoint.pt", weights_only=True)
    # the same run without the interruption (and without workers) ends with the same weights
    out2 = tmp_path / "run2"
    assert geo6d_main(_train_args(out2, "--workers", "0")) == 0
    whole = torch.load(out2 / "checkpoint.pt", weights_only=True)
    assert resumed["epoch"] == whole["epoch"] == 2
    for k in whole["model"]:
        assert torch.equal(resumed["model"][k], whole["model"][k]), k


def test_train_cli_dense_host_on_ycbv(tmp_path):
    if not (YCBV / "data" / "0000" / "000001-depth.png").is_file():
        pytest.skip("YCB-Video frames absent")
    out = tmp_path / "ycbv"
    args = ["train", "--ycbv-root", str(YCBV), "--ycbv-frames", "data/0000/000001", "data_syn/000000",
            "--host", "dense", "--grid-side", "16", "--epochs", "1", "--batch-size", "3", "--width", "8",
            "--threads", "1", "--no-plots", "--no-progress", "--out", str(out)]
    assert geo6d_main(args) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["benchmark"] == "ycbv" and cfg["data"]["options"]["frames"] == ["data/0000/000001", "data_syn/000000"]


@pytest.mark.parametrize("args, message", [
    (["--n-train", "10"], "expected no synthetic-data flag with --bop-root, got --n-train"),
    (["--workers", "-1"], "expected 'workers' as an integer ≥ 0"),
    (["--min-visib-fract", "2"], "expected 'min_visib_fract' in \\[0, 1\\]"),
])
def test_train_cli_bad_real_flags(tmp_path, capsys, args, message):
    import re

    assert geo6d_main(_train_args(tmp_path / "r", *args)) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and re.search(message, err), err


def test_train_cli_real_flag_without_root(tmp_path, capsys):
    assert geo6d_main(["train", "--scene", "2", "--out", str(tmp_path / "r")]) == 2
    assert "expected --bop-root with --scene, got no reader folder" in capsys.readouterr().err


def test_eval_of_a_dense_checkpoint_trained_on_bop_frames(tmp_path, bop):
    """geo6d eval cuts the frames by the training crop rule (score and show of its CSV: the README's
    worked example, tests/test_readme_example.py)."""
    from geo6d.readers.bop import read_results
    from geo6d.app.evaluate_real import crop_rule
    from geo6d.nn.train import TrainConfig

    out = tmp_path / "dense"
    assert geo6d_main(_train_args(out, "--host", "dense", "--grid-side", "16", "--epochs", "1")) == 0
    cfg = TrainConfig.from_json(out / "config.json")
    rule = crop_rule(cfg)
    assert (rule.host, rule.grid_side, rule.reader, rule.root) == ("dense", 16, "bop", str(LMO))
    assert (rule.options["models_dir"], rule.options["mask_dir"], rule.models_dir) == ("models_eval",
                                                                                      "mask_visib_derived", None)
    csv = tmp_path / "est.csv"
    rep = tmp_path / "eval.json"
    assert geo6d_main(["eval", str(out / "checkpoint.pt"), "--bop-root", str(LMO), "--mask-dir", "mask_visib_derived",
                       "--models-dir", "models_eval", "--scene", "2", "--image", "3", "--bop-csv", str(csv),
                       "--out", str(rep)]) == 0
    records = json.loads(rep.read_text())["instances"]
    ds = PoseDataset(bop, "dense", grid_side=16)
    used = {(k.gt_index): int(ds[i]["mask"].sum()) for i, k in enumerate(ds.keys)}
    # the evaluated crops are the training rule's crops (the dense grid of the same instance)
    assert {r["gt_index"]: r["n_used"] for r in records} == used
    rows = read_results(csv)
    assert len(rows) == 8 and {r.obj_id for r in rows} == {1, 5, 6, 8, 9, 10, 11, 12}
    # the dense host's confidence: the best valid pixel's score, in (0, 1), as in the report
    by_obj = {r["obj_id"]: r for r in records}
    assert all(0 < row.score < 1 and row.score == by_obj[row.obj_id]["score"] for row in rows)
    assert len({row.time for row in rows}) == 1 and rows[0].time > 0  # one image: one time


def test_crop_rule_of_every_benchmark():
    from geo6d.sim.lmo_like import LmoLikeConfig
    from geo6d.sim.synthetic import SyntheticConfig
    from geo6d.app.evaluate_real import crop_rule
    from geo6d.nn.train import TrainConfig

    s, g = SyntheticConfig(), LmoLikeConfig()
    r = crop_rule(TrainConfig())
    assert (r.host, r.n_points, r.min_points, r.models_dir) == ("global", s.n_points, s.min_points, None)
    r = crop_rule(TrainConfig(benchmark="lmo_like", model={"host": "dense"}))
    assert (r.host, r.grid_side, r.n_points, r.margin, r.min_points) == ("dense", g.grid_side, g.grid_side ** 2, g.margin,
                                                                        g.min_points)
    r = crop_rule(TrainConfig(benchmark="ycbv", data={"root": "/nowhere", "n_points": 99, "obj_ids": [2]}))
    assert (r.host, r.n_points, r.reader, r.root, r.models_dir, r.obj_ids) == ("global", 99, "ycbv", "/nowhere", None,
                                                                               (2,))
    assert r.options == {"frames": None, "image_set": None, "symmetric": "classic"}


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed unavailable")
def test_ddp_two_ranks_stream_the_frames(tmp_path):
    import subprocess
    import sys

    from geo6d.nn.train import load_checkpoint

    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m",
           "geo6d.app.train_cli", *_train_args(out, "--workers", "1", "--save-rank-weights")]
    res = subprocess.run(cmd, cwd=Path(__file__).resolve().parents[1], env={**os.environ, "OMP_NUM_THREADS": "1"},
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    w0, w1 = load_checkpoint(out / "weights_rank0.pt"), load_checkpoint(out / "weights_rank1.pt")
    assert all(torch.equal(w0[k], w1[k]) for k in w0), "DDP ranks diverged"
    assert load_checkpoint(out / "checkpoint.pt")["epoch"] == 2


def test_train_cli_ycbv_image_set(tmp_path):
    if not (YCBV / "data" / "0000" / "000001-depth.png").is_file():
        pytest.skip("YCB-Video frames absent")
    image_set = tmp_path / "frames.txt"
    image_set.write_text("data/0000/000001\n\ndata_syn/000000\n")
    out = tmp_path / "ycbv"
    assert geo6d_main(["train", "--ycbv-root", str(YCBV), "--image-set", str(image_set), "--epochs", "1",
                       "--batch-size", "3", "--width", "8", "--hidden", "16", "--n-points", "32", "--threads", "1",
                       "--no-plots", "--no-progress", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["data"]["options"]["image_set"] == str(image_set)
    empty = tmp_path / "empty.txt"
    empty.write_text("\n")
    assert geo6d_main(["train", "--ycbv-root", str(YCBV), "--image-set", str(empty), "--out", str(out / "e")]) == 2


def test_reader_paths(bop):
    assert bop.image_path(2, "depth", 3) == str(SCENE / "depth" / "000003.png")
    assert bop.image_path(2, "depth", 8) is None and bop.image_path(2, "rgb", 8) == str(SCENE / "rgb" / "000008.png")
    assert bop.mask_path(2, 3, 4) == str(SCENE / "mask_visib_derived" / "000003_000004.png")


def test_a_config_carries_the_selection():
    cfg = RealDataConfig(reader="bop", root=str(LMO), options={"mask_dir": "mask_visib_derived",
                                                               "models_dir": "models_eval"}, obj_ids=[5, 9], n_points=16)
    ds = PoseDataset(cfg)
    assert sorted(k.obj_id for k in ds.keys) == [5, 9] and ds[0]["points"].shape == (16, 3)
    with pytest.raises(ValueError, match=r"expected the selection in the RealDataConfig, got \['obj_ids'\]"):
        PoseDataset(cfg, obj_ids=[1])


def _count_depth_reads(monkeypatch, module) -> dict:
    """Count the calls of ``module.read_depth`` (a frame's decode) from now on: ``{"n": count}``."""
    calls = {"n": 0}
    read_depth = module.read_depth

    def counting(*args, **kwargs):
        calls["n"] += 1
        return read_depth(*args, **kwargs)

    monkeypatch.setattr(module, "read_depth", counting)
    return calls


@pytest.mark.parametrize("host", ["global", "dense"])
def test_a_frame_is_decoded_once_for_its_instances(bop, host, monkeypatch):
    """The items of one frame cost one decode of its depth (and one build of each instance) while
    the frame stays in the LRU; the items are the same bits as without the cache, in any order."""
    import geo6d.readers.bop as bop_mod

    calls = _count_depth_reads(monkeypatch, bop_mod)
    plain = PoseDataset(bop, host, frame_cache=0)
    cached = PoseDataset(bop, host)
    n = len(cached)
    assert n >= 7 and len({k.frame for k in cached.keys}) == 1
    order = list(np.random.default_rng(0).permutation(n)) + [0, n - 1]
    calls["n"] = 0
    got = [cached[int(i)] for i in order]
    assert calls["n"] == 1  # one frame: one decode for every item, in a shuffled order
    calls["n"] = 0
    want = [plain[int(i)] for i in order]
    assert calls["n"] == len(order)  # without the cache every item decodes its frame
    for a, b in zip(got, want):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], np.ndarray):
                np.testing.assert_array_equal(a[k], b[k])
            else:
                assert a[k] == b[k], k
    with pytest.raises(ValueError, match="expected 'frame_cache' an integer ≥ 0"):
        PoseDataset(bop, host, frame_cache=-1)


@pytest.mark.parametrize("size, decodes", [(1, 6), (2, 2), (0, 6)])
def test_frame_cache_holds_at_most_its_size(monkeypatch, size, decodes):
    """Two YCB-V frames, items alternating between them: an LRU of one frame decodes every item's
    frame, one of two frames decodes each frame once."""
    if not (YCBV / "data" / "0000" / "000001-depth.png").is_file():
        pytest.skip("YCB-Video frames absent")
    import geo6d.readers.ycbv as ycbv_mod

    calls = _count_depth_reads(monkeypatch, ycbv_mod)
    ds = PoseDataset(YcbvDataset(YCBV), frames=["data/0000/000001", "data_syn/000000"], n_points=32,
                     frame_cache=size)
    first = [i for i, k in enumerate(ds.keys) if k.frame == "data/0000/000001"]
    second = [i for i, k in enumerate(ds.keys) if k.frame != "data/0000/000001"]
    for a, b in zip(first[:3], second[:3]):
        ds[a], ds[b]
    assert calls["n"] == decodes and len(ds._frames) == size
