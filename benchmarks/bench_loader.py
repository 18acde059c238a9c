"""Loading real frames: ``PoseDataset`` items against a plain loader, with 0, 1 and 2 workers.

On the shared LM-O RGB-D frame (scene 2, image 3, 8 instances; ``../shared/data``, skipped when
absent).  Each epoch goes over the 8 items in a fresh order with fresh workers (their frame cache
empty: the frame is decoded once per worker and epoch).  The plain loader is what a user writes
without geo6d's reader: PIL reads the depth and the instance's mask, numpy crops the mask's box,
``geo6d.sample`` computes the Geo6D inputs on the crop (no unit checks, no RGB).  Items per
second, median over epochs; and one frame's decode (depth and RGB PNGs) for scale.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lmo"
FRAME = DATA / "test" / "000002"


def _plain_items(K, scale):
    from PIL import Image

    import geo6d

    def item(g):
        depth = np.asarray(Image.open(FRAME / "depth" / "000003.png"), np.float64) * scale
        mask = np.asarray(Image.open(FRAME / "mask_visib_derived" / f"000003_{g['i']:06d}.png")) > 0
        vs, us = np.nonzero(mask)
        y0, y1, x0, x1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
        Kc = K.copy()
        Kc[0, 2] -= x0
        Kc[1, 2] -= y0
        m = mask[y0:y1, x0:x1]
        d = depth[y0:y1, x0:x1]
        return geo6d.sample(d, Kc, m & (d > 0), g["R"], g["t"])
    return item


def run(quick: bool = False) -> dict:
    if not (FRAME / "depth" / "000003.png").is_file():
        return {"skipped": "shared LM-O data absent"}
    import torch

    from geo6d.readers import BopDataset
    from geo6d.readers.images import read_depth, read_rgb
    from geo6d.nn.data import PoseDataset

    epochs = 3 if quick else 7
    bop = BopDataset(DATA, mask_dir="mask_visib_derived", models_dir="models_eval")
    K, scale = bop.camera(2, 3)
    ds = PoseDataset(bop, "dense", images=[3], scenes=[2])
    n = len(ds)
    gts = [dict(i=k.gt_index, R=ds.R[j], t=ds.t[j]) for j, k in enumerate(ds.keys)]
    item = _plain_items(K, scale * 1e-3)
    for g in gts:  # warm: compile, models
        item(g)
    for i in range(n):
        ds[i]

    def rate(fn):
        out = []
        for e in range(epochs):
            t0 = time.perf_counter()
            fn(e)
            out.append(n / (time.perf_counter() - t0))
        return float(np.median(out)), float(min(out)), float(max(out))

    def serial(e):
        ds._frames.clear()  # every epoch decodes the frame again
        for i in np.random.default_rng(e).permutation(n):
            ds[int(i)]

    def workers(w):
        def f(e):
            dl = torch.utils.data.DataLoader(ds, batch_size=None, shuffle=True, num_workers=w,
                                             generator=torch.Generator().manual_seed(e))
            for _ in dl:
                pass
        return f

    res = {"items": n, "epochs": epochs, "items_per_s": {}}
    res["items_per_s"]["plain loader (PIL + numpy crop + geo6d.sample)"] = rate(lambda e: [item(g) for g in gts])
    res["items_per_s"]["PoseDataset, 0 workers"] = rate(serial)
    plain_ds = ds
    ds = PoseDataset(bop, "dense", images=[3], scenes=[2], with_rgb=False)
    res["items_per_s"]["PoseDataset without RGB, 0 workers"] = rate(serial)
    ds = plain_ds
    for w in (1, 2):
        res["items_per_s"][f"PoseDataset, {w} worker{'s' if w > 1 else ''} (incl. start-up)"] = rate(workers(w))
    ts = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        read_depth(FRAME / "depth" / "000003.png", scale * 1e-3, "depth_scale")
        read_rgb(FRAME / "rgb" / "000003.png")
        ts.append(time.perf_counter() - t0)
    res["frame_decode_s"] = float(np.median(ts))
    res["full_frame_vs_crop"] = _full_frame_vs_crop(bop, K, scale * 1e-3, epochs)
    return res


def _full_frame_vs_crop(bop, K, scale, repeat) -> dict:
    """``geo6d.sample`` of each instance on its 640×480 mask against the same call on the mask's
    bounding-box crop (principal point moved), interleaved; the median per instance and their sum.
    Also the full-frame call on the sensor's own uint16 depth with ``depth_scale`` (``full_uint16_s``),
    and the search for the mask's box alone (``box_s``: the word scan of the whole frame's mask)."""
    from geo6d.sample import _mask_box_count
    from PIL import Image

    from geo6d.readers.images import read_depth, read_mask

    import geo6d

    from .harness import timeit_many

    depth = read_depth(FRAME / "depth" / "000003.png", scale, "depth_scale")
    with Image.open(FRAME / "depth" / "000003.png") as im:
        raw = np.asarray(im, dtype=np.uint16)
    full_s = crop_s = u16_s = box_s = 0.0
    n = 0
    for g in bop.gt(2, 3):
        path = FRAME / "mask_visib_derived" / f"000003_{g.gt_index:06d}.png"
        if not path.is_file():
            continue
        m = read_mask(path, depth.shape) & (depth > 0)
        if m.sum() < 50:
            continue
        vs, us = np.nonzero(m)
        y0, y1, x0, x1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
        Kc = K.copy()
        Kc[0, 2] -= x0
        Kc[1, 2] -= y0
        dc, mc = np.ascontiguousarray(depth[y0:y1, x0:x1]), np.ascontiguousarray(m[y0:y1, x0:x1])
        np.testing.assert_array_equal(geo6d.sample(raw, K, m, g.R, g.t, depth_scale=scale).points,
                                      geo6d.sample(depth, K, m, g.R, g.t).points)
        t = timeit_many({"full": lambda: geo6d.sample(depth, K, m, g.R, g.t),
                         "crop": lambda: geo6d.sample(dc, Kc, mc, g.R, g.t),
                         "full, uint16": lambda: geo6d.sample(raw, K, m, g.R, g.t, depth_scale=scale),
                         "box": lambda: _mask_box_count(m)},
                        repeat=max(repeat, 9))
        full_s += t["full"]
        crop_s += t["crop"]
        u16_s += t["full, uint16"]
        box_s += t["box"]
        n += 1
    return {"instances": n, "full_s": full_s, "crop_s": crop_s, "full_uint16_s": u16_s, "box_s": box_s}
