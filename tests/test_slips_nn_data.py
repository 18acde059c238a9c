"""geo6d.nn.data (issue 23): the values :func:`collate` pads with (points 1.0, colour 0, mask False,
the identity symmetry), checked by value and item by item; and PoseDataset's documented draw —
"seeded by (seed, epoch, scene, image, gt_index), not by its position" — rebuilt as that function:
the same crop from datasets indexed in other orders, subsets and cache sizes, a new one per seed
and per epoch, every kept point (with its colour) one of the reader's, none twice."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from geo6d.metrics import bop19  # noqa: E402
from geo6d.nn.data import PoseDataset, collate  # noqa: E402

DATA = Path(os.environ.get("GEO6D_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
LMO = DATA / "lmo"
needs_lmo = pytest.mark.skipif(not (LMO / "test" / "000002" / "depth" / "000003.png").is_file(),
                               reason="real test data ../shared/data absent")


def _item(rng, n, n_sym, valid=True, obj=1, dtype=np.float32):
    syms = [np.eye(4)]
    for k in range(1, n_sym):  # rotations about z by k·2π/n_sym with an offset: not the identity
        c, s = np.cos(2 * np.pi * k / n_sym), np.sin(2 * np.pi * k / n_sym)
        S = np.eye(4)
        S[:2, :2] = [[c, -s], [s, c]]
        S[2, 3] = 0.001 * k
        syms.append(S)
    mask = rng.random(n) < 0.8
    mask[0] = True
    return {"points": rng.uniform(-0.1, 1.2, (n, 3)).astype(dtype), "mask": mask,
            "rgb": rng.uniform(0.0, 1.0, (n, 3)).astype(dtype), "roi": rng.uniform(0, 640, 4),
            "K": np.array([[500.0, 0.0, 320.0 + obj], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]]),
            "R": np.eye(3), "t": rng.uniform(0.1, 1.0, 3), "model_points": rng.normal(size=(7, 3)).astype(np.float32),
            "symmetric": n_sym > 1, "symmetries": np.stack(syms).astype(np.float32), "diameter": 0.05 + 0.01 * obj,
            "obj_id": obj, "scene_id": 2, "im_id": 3, "gt_index": 10 + obj, "index": 20 + obj, "valid": valid}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_collate_pads_by_value_and_keeps_every_item_in_place(seed):
    rng = np.random.default_rng(seed)
    items = [_item(rng, 5, 1, obj=1), _item(rng, 9, 3, valid=False, obj=2), _item(rng, 7, 4, obj=3),
             _item(rng, 9, 2, obj=4, dtype=np.float64)]
    b = collate(items)
    keep = [items[0], items[2], items[3]]
    assert b["dropped"] == 1 and b["points"].shape == (3, 9, 3) and b["symmetries"].shape == (3, 4, 4, 4)
    assert b["points"].dtype == b["rgb"].dtype == torch.float32 and b["mask"].dtype == torch.bool
    for i, it in enumerate(keep):
        n, s = len(it["points"]), len(it["symmetries"])
        # the item's own values, bit for bit (float64 input rounded once to float32)
        np.testing.assert_array_equal(b["points"][i, :n].numpy(), it["points"].astype(np.float32))
        np.testing.assert_array_equal(b["rgb"][i, :n].numpy(), it["rgb"].astype(np.float32))
        np.testing.assert_array_equal(b["mask"][i, :n].numpy(), it["mask"])
        # the padding, by value: a point at 1 m (finite, positive depth), black, masked out
        assert (b["points"][i, n:] == 1.0).all() and (b["rgb"][i, n:] == 0.0).all() and not b["mask"][i, n:].any()
        np.testing.assert_array_equal(b["symmetries"][i, :s].numpy(), it["symmetries"])
        np.testing.assert_array_equal(b["symmetries"][i, s:].numpy(), np.broadcast_to(np.eye(4), (4 - s, 4, 4)))
        assert b["n_symmetries"][i] == s
        for name in ("roi", "K", "t", "model_points"):
            np.testing.assert_array_equal(b[name][i].numpy(), np.asarray(it[name], np.float32))
        for name in ("obj_id", "gt_index", "index"):
            assert b[name][i] == it[name]
        assert b["diameter"][i].item() == it["diameter"] and bool(b["symmetric"][i]) == it["symmetric"]


def test_identity_padding_leaves_the_min_over_symmetries_unchanged():
    # why the symmetries are padded with the identity: the identity is already in every set, so a min
    # over the padded set (MSSD here) is the min over the item's own set
    rng = np.random.default_rng(3)
    items = [_item(rng, 4, 1, obj=1), _item(rng, 4, 4, obj=2)]
    b = collate(items)
    pts = rng.uniform(-0.03, 0.03, (50, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    for i, it in enumerate(items):
        padded = b["symmetries"][i].numpy().astype(np.float64)
        own = it["symmetries"].astype(np.float64)
        args = (R, [0.01, 0.0, 0.8], np.eye(3), [0.0, 0.0, 0.8], pts)
        assert bop19.mssd(*args, padded) == bop19.mssd(*args, own)


# ------------------------------------------------------------------ the documented draw


@pytest.fixture(scope="module")
def bop():
    from geo6d.readers import BopDataset

    return BopDataset(LMO, mask_dir="mask_visib_derived", models_dir="models_eval")


def _draws(ds, order=None):
    """{(seed, epoch, key): (points, mask, rgb)} of the dataset's items, read in ``order``."""
    out = {}
    for i in (range(len(ds)) if order is None else order):
        it = ds[i]
        k = ds.keys[i]
        out[(ds.seed, ds.epoch, (k.scene_id, k.im_id, k.gt_index))] = (it["points"], it["mask"], it["rgb"])
    return out


@needs_lmo
def test_the_draw_is_a_function_of_seed_epoch_and_instance(bop):
    full = PoseDataset(bop, n_points=64, seed=5)
    ref = _draws(full)
    objs = sorted({k.obj_id for k in full.keys})
    # other positions: a subset of the objects, read backwards, without a frame cache
    sub = PoseDataset(bop, n_points=64, seed=5, obj_ids=objs[::2], frame_cache=0)
    assert 0 < len(sub) < len(full)
    for key, (p, m, c) in _draws(sub, order=range(len(sub) - 1, -1, -1)).items():
        np.testing.assert_array_equal(p, ref[key][0])
        np.testing.assert_array_equal(m, ref[key][1])
        np.testing.assert_array_equal(c, ref[key][2])
    # an epoch is its number, not how many epochs ran before: epoch 2 of a fresh dataset is the same
    full.set_epoch(1)
    _draws(full)
    full.set_epoch(2)
    e2 = _draws(full)
    fresh = PoseDataset(bop, n_points=64, seed=5)
    fresh.set_epoch(2)
    for key, val in _draws(fresh).items():
        np.testing.assert_array_equal(val[0], e2[key][0])
    full.set_epoch(0)
    for key, val in _draws(full).items():  # back to epoch 0: the first draws again
        np.testing.assert_array_equal(val[0], ref[key][0])
    # every other seed or epoch draws another subset (64 of ≥ 300 points: equal draws have p < 1e-50)
    other = _draws(PoseDataset(bop, n_points=64, seed=6))
    for (s, e, k), val in ref.items():
        assert not np.array_equal(val[0], other[(6, 0, k)][0])
        assert not np.array_equal(val[0], e2[(5, 2, k)][0])


@needs_lmo
def test_a_draw_takes_distinct_reader_points_with_their_colours(bop):
    """min(n_points, N) of the reader's N points, each once, each with its own colour; with
    n_points ≥ N every point, the rest padding (mask False)."""
    insts = {i.gt_index: i for i in bop.iter_instances([2], [3])}
    sizes = sorted(len(i.sample.points) for i in insts.values())
    for n_points in (64, sizes[0] + 5):
        ds = PoseDataset(bop, n_points=n_points, seed=1)
        for i, k in enumerate(ds.keys):
            it, inst = ds[i], insts[k.gt_index]
            src = {tuple(p) + tuple(c) for p, c in zip(np.asarray(inst.sample.points, np.float32).tolist(),
                                                        np.asarray(inst.rgb, np.float32).tolist())}
            m = it["mask"]
            kept = [tuple(p) + tuple(c) for p, c in zip(it["points"][m].tolist(), it["rgb"][m].tolist())]
            n = min(n_points, len(inst.sample.points))
            assert len(kept) == n == len(set(kept)) and set(kept) <= src
            if n_points >= len(inst.sample.points):
                assert set(kept) == src
            assert (it["points"][~it["mask"]] == 1.0).all() and (it["rgb"][~it["mask"]] == 0.0).all()
