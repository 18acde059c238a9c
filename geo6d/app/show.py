"""Pictures of poses: model outlines projected over the RGB image (``geo6d show``).

Each pose is drawn as the **contour of the model's projected silhouette**: the model points
``x = R a + t`` (metres) are projected with the pinhole ``K`` (``u = fx x/z + cx``,
``v = fy y/z + cy``, pixel centres at integers, docs/design.md §2), every projected point
fills a disc of the model's projected point spacing, the discs are closed morphologically
(dilation then erosion by the same disc, so the silhouette does not grow) and filled, and the
0.5 level line of that mask is drawn. Ground truth and estimates get one colour each
(:data:`GT_COLOR`, :data:`EST_COLOR`), a label with the object's name, and a legend.

matplotlib (Agg canvas, no pyplot state) and scipy.ndimage are imported when a picture is drawn.

Command line::

    geo6d show --bop-root lmo --scene 2 --image 3 --results est.csv --models-dir models_eval --out pose.png
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

__all__ = ["PoseDrawing", "draw_poses", "project_points", "silhouette", "frame_rgb",
           "draw_frame", "register", "run_show", "GT_COLOR", "EST_COLOR"]

#: LineMOD object names by id (LM and LM-O numbering; the shared data README).
GT_COLOR = "#00ff40"    # ground truth: green
EST_COLOR = "#ff30ff"   # estimates: magenta
_KINDS = ("gt", "est")


@dataclass(frozen=True)
class PoseDrawing:
    """One outline to draw.

    Attributes
    ----------
    kind : "gt" or "est"
        Ground truth or estimate (sets the colour and the legend entry).
    label : str
        Text written beside the outline (the object's name, a score, an error …).
    points : (M, 3) float, metres, object frame
    R : (3, 3) rotation object → camera; t : (3,) metres
    """

    kind: str
    label: str
    points: np.ndarray
    R: np.ndarray
    t: np.ndarray


# --------------------------------------------------------------------------- geometry


def project_points(points, R, t, K) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates of the model points under the pose.

    ``x = R a + t``, ``(u, v) = (fx x/z + cx, fy y/z + cy)``.

    Parameters
    ----------
    points : (M, 3) float, metres, object frame
    R : (3, 3); t : (3,) metres; K : (3, 3) pinhole intrinsics

    Returns
    -------
    uv : (M, 2) float64 pixels
    z : (M,) float64 depth of each point, metres (``z ≤ 0``: behind the camera, ``uv`` meaningless)
    """
    from geo6d import _validate as V

    a = V.points(points, "points", dtype=np.float64)
    R = V.float_array(R, "R", np.float64)
    t = V.float_array(t, "t", np.float64)
    K = V.float_array(K, "K", np.float64)
    for name, arr, shape in (("R", R, (3, 3)), ("t", t, (3,)), ("K", K, (3, 3))):
        if arr.shape != shape:
            raise ValueError(f"expected '{name}' of shape {shape}, got {arr.shape}")
        V.require_finite(arr, name)
    x = a @ R.T + t
    z = x[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * x[:, 0] / z + K[0, 1] * x[:, 1] / z + K[0, 2], K[1, 1] * x[:, 1] / z + K[1, 2]], 1)
    return uv, z


def _spacing(points: np.ndarray) -> float:
    """A typical gap between neighbouring model points (m): the 90th percentile of the
    nearest-neighbour distances of up to 2000 of them (sparse flat regions of a mesh count)."""
    from scipy.spatial import cKDTree

    if len(points) < 2:
        return 0.0
    rng = np.random.default_rng(0)
    sub = points if len(points) <= 2000 else points[rng.choice(len(points), 2000, replace=False)]
    d, _ = cKDTree(points).query(sub, k=2)
    return float(np.percentile(d[:, 1], 90))


def silhouette(points, R, t, K, shape) -> tuple[np.ndarray, tuple[int, int]]:
    """The projected silhouette of a point model as a filled boolean mask.

    Every projected point (in front of the camera) sets its nearest pixel; the mask is
    closed with a disc of radius ``r = ceil(fx · s / z_med)`` px (``s`` the model's point
    spacing, ``z_med`` the median depth), which joins the points without growing the
    outline, and its holes are filled. The mask covers the points' box plus a margin,
    clipped to the image and one image size around it (a wild estimate cannot make it huge).

    Parameters
    ----------
    points, R, t, K : as :func:`project_points`
    shape : (H, W) of the image

    Returns
    -------
    mask : (h, w) bool
    origin : (u0, v0) — pixel ``mask[j, i]`` is image pixel ``(u0 + i, v0 + j)``
    """
    from scipy import ndimage

    H, W = int(shape[0]), int(shape[1])
    a = np.asarray(points, dtype=np.float64)
    uv, z = project_points(a, R, t, K)
    front = z > 1e-6
    uv, zf = uv[front], z[front]
    lo_u, hi_u, lo_v, hi_v = -W, 2 * W, -H, 2 * H
    inside = (uv[:, 0] >= lo_u) & (uv[:, 0] < hi_u) & (uv[:, 1] >= lo_v) & (uv[:, 1] < hi_v)
    if not inside.any():
        return np.zeros((0, 0), bool), (0, 0)
    uv, zf = uv[inside], zf[inside]
    r = int(np.ceil(max(1.0, float(np.asarray(K)[0, 0]) * _spacing(a) / float(np.median(zf)))))
    r = min(r, 50)
    pix = np.rint(uv).astype(np.int64)
    u0, v0 = int(pix[:, 0].min()) - 2 * r - 2, int(pix[:, 1].min()) - 2 * r - 2
    w = int(pix[:, 0].max()) - u0 + 2 * r + 3
    h = int(pix[:, 1].max()) - v0 + 2 * r + 3
    mask = np.zeros((h, w), bool)
    mask[pix[:, 1] - v0, pix[:, 0] - u0] = True
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = xx * xx + yy * yy <= r * r
    # the margin of 2r + 2 keeps the erosion away from the border (no shrinking at the edges)
    mask = ndimage.binary_erosion(ndimage.binary_dilation(mask, disc), disc, border_value=0)
    mask = ndimage.binary_fill_holes(mask)
    return mask, (u0, v0)


# --------------------------------------------------------------------------- drawing


def _overlaps(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _place_label(u: float, top: float, width: float, height: float, direction: int, placed, W: int, H: int):
    """The box (u0, v0, u1, v1), pixels, nearest to (u, top) that lies in the W × H image and
    overlaps none of ``placed``: tried in steps of its height, first in ``direction`` (-1 up,
    +1 down), then the other way, then shifted sideways; the least-overlapping one if none is free."""
    u = float(np.clip(u, 2, max(2.0, W - 2 - width)))
    tops = [top + direction * k * height for k in range(0, 2 * int(H / max(height, 1)) + 2)]
    tops += [top - direction * k * height for k in range(1, 2 * int(H / max(height, 1)) + 2)]
    lefts = [u] + [float(np.clip(u + sgn * k * width / 2, 2, max(2.0, W - 2 - width)))
                   for k in range(1, 6) for sgn in (1, -1)]
    best, best_cost = None, np.inf
    for left in lefts:
        for v in tops:
            if v < 2 or v + height > H - 2:
                continue
            box = (left, v, left + width, v + height)
            cost = sum(max(0.0, min(box[2], b[2]) - max(box[0], b[0])) * max(0.0, min(box[3], b[3]) - max(box[1], b[1]))
                       for b in placed)
            if cost == 0:
                return box
            if cost < best_cost:
                best, best_cost = box, cost
    if best is None:  # taller than the image: top-left
        v = float(np.clip(top, 0, max(0.0, H - height)))
        best = (u, v, u + width, v + height)
    return best


def draw_poses(rgb, K, items: Sequence[PoseDrawing], path: str | os.PathLike, *, title: str | None = None,
               dpi: int = 100) -> Path:
    """Write a PNG of ``rgb`` with the outline of every pose in ``items``.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 image (or (H, W) grey)
    K : (3, 3) intrinsics of that image
    items : sequence of :class:`PoseDrawing`
        Ground truth in :data:`GT_COLOR`, estimates in :data:`EST_COLOR`; each labelled with its
        ``label`` (ground truth above its outline, estimates below).
    path : the PNG to write (atomically); the picture has the image's size, H × W pixels
    title : optional line of text at the top left
    dpi : resolution used to lay out the text (the pixel size is the image's)

    Returns
    -------
    Path of the PNG.
    """
    img = np.asarray(rgb)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"expected an (H, W, 3) image for 'rgb', got shape {img.shape}")
    items = list(items)
    for i, it in enumerate(items):
        if not isinstance(it, PoseDrawing):
            raise TypeError(f"expected 'items' of PoseDrawing, got {type(it).__name__} at index {i}")
        if it.kind not in _KINDS:
            raise ValueError(f"expected 'kind' one of {_KINDS} in items[{i}], got {it.kind!r}")
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
    except ImportError as exc:  # pragma: no cover - matplotlib is in the torch / all extras
        raise ImportError("expected matplotlib for pictures (pip install 'geo6d[torch]' or matplotlib)") from exc
    from .._io import save_figure

    H, W = img.shape[:2]
    fig = Figure(figsize=(W / dpi, H / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(img[:, :, :3], interpolation="nearest")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_axis_off()
    from matplotlib import patheffects

    fs = max(6.0, min(W, H) / 60)
    halo = [patheffects.withStroke(linewidth=3.2, foreground="black", alpha=0.6)]
    placed: list[tuple[float, float, float, float]] = []  # label boxes (u0, v0, u1, v1), px
    seen = set()
    for it in items:
        color = GT_COLOR if it.kind == "gt" else EST_COLOR
        mask, (u0, v0) = silhouette(it.points, it.R, it.t, K, (H, W))
        if mask.size == 0 or not mask.any():
            continue
        seen.add(it.kind)
        xs, ys = np.arange(mask.shape[1]) + u0, np.arange(mask.shape[0]) + v0
        cs = ax.contour(xs, ys, mask.astype(np.float32), levels=[0.5], colors=[color], linewidths=1.5,
                        linestyles="solid" if it.kind == "gt" else "dashed")
        cs.set_path_effects(halo)  # a dark rim keeps the line visible on bright pixels
        vs, us = np.nonzero(mask)
        # GT labels go above the outline, estimates below, each where it covers no earlier label
        # (its size measured from the rendered text, not guessed from its length)
        text = ax.text(0, 0, it.label, color="black", fontsize=fs, va="top", ha="left",
                       bbox=dict(boxstyle="round,pad=0.15", facecolor=color, edgecolor="none", alpha=0.8))
        ext = text.get_window_extent(renderer=fig.canvas.get_renderer())
        width, height = float(ext.width) + 2, float(ext.height) + 2
        want = vs.min() + v0 - 3 - height if it.kind == "gt" else vs.max() + v0 + 3
        box = _place_label(float(us.min() + u0), float(want), width, height, -1 if it.kind == "gt" else 1,
                           placed, W, H)
        placed.append(box)
        text.set_position((box[0], box[1]))
    handles = [Line2D([], [], color=GT_COLOR, lw=2, label="ground truth"),
               Line2D([], [], color=EST_COLOR, lw=2, ls="--", label="estimate")]
    ax.legend(handles=[h for h, k in zip(handles, _KINDS) if k in seen or not items] or handles,
              loc="lower right", fontsize=fs, framealpha=0.7)
    if title:
        ax.text(4, 4, title, color="white", fontsize=fs, va="top", ha="left",
                bbox=dict(boxstyle="round,pad=0.2", facecolor="black", edgecolor="none", alpha=0.6))
    return save_figure(fig, path, dpi=dpi)


# --------------------------------------------------------------------------- BOP frames


def frame_rgb(ds, scene_id: int, im_id: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb (H, W, 3) uint8, K (3, 3))`` of one BOP frame (depth is not needed).

    Raises :class:`geo6d.readers.DataFileError` naming the scene / image when it is not annotated
    or has no RGB file.
    """
    from ..readers.images import DataFileError, read_rgb

    if int(im_id) not in ds.image_ids(scene_id):
        raise DataFileError(os.path.join(ds.scene_dir(scene_id), "scene_gt.json"),
                            f"expected an annotated image id, got {im_id}")
    K, _ = ds.camera(scene_id, im_id)
    path = ds.image_path(scene_id, ds.rgb_dir, im_id)
    if path is None:
        raise DataFileError(os.path.join(ds.scene_dir(scene_id), ds.rgb_dir),
                            f"expected an RGB image {int(im_id):06d}.png/.jpg, got no such file")
    return read_rgb(path), K


def draw_frame(ds, scene_id: int, im_id: int, estimates: Iterable, path: str | os.PathLike, *,
               gt_indices: Iterable[int] | None = None, est_labels: Sequence[str] | None = None,
               title: str | None = None) -> Path:
    """Draw one BOP frame with its ground truth and ``estimates``.

    Parameters
    ----------
    ds : :class:`geo6d.readers.BopDataset`
    scene_id, im_id : the frame
    estimates : iterable of :class:`geo6d.readers.bop.Result` (or any object with ``obj_id``, ``R``,
        ``t`` in metres) for this frame
    path : the PNG
    gt_indices : which GT instances to draw (indices in ``scene_gt.json``); default all
    est_labels : a label per estimate (default: the object's name and the score)
    title : text at the top left (default: ``split/scene/image``)
    """
    rgb, K = frame_rgb(ds, scene_id, im_id)
    names = ds.display_names
    keep = None if gt_indices is None else {int(g) for g in gt_indices}
    items = [PoseDrawing("gt", names.get(g.obj_id, f"obj {g.obj_id}"), ds.model(g.obj_id).points, g.R, g.t)
             for g in ds.gt(scene_id, im_id) if keep is None or g.gt_index in keep]
    estimates = list(estimates)
    for k, e in enumerate(estimates):
        label = est_labels[k] if est_labels is not None else \
            f"{names.get(e.obj_id, f'obj {e.obj_id}')} ({getattr(e, 'score', float('nan')):.2g})"
        items.append(PoseDrawing("est", label, ds.model(e.obj_id).points, e.R, e.t))
    if title is None:
        title = f"{ds.split}/{int(scene_id):06d}/{int(im_id):06d}"
    return draw_poses(rgb, K, items, path, title=title)


def _best_estimates(rows, gts) -> list:
    """Per object, the highest-scored estimates, as many as the object has GT instances (≥ 1)."""
    n_gt: dict[int, int] = {}
    for g in gts:
        n_gt[g.obj_id] = n_gt.get(g.obj_id, 0) + 1
    by_obj: dict[int, list] = {}
    for r in rows:
        by_obj.setdefault(r.obj_id, []).append(r)
    out = []
    for oid in sorted(by_obj):
        out.extend(sorted(by_obj[oid], key=lambda r: -r.score)[:max(1, n_gt.get(oid, 0))])
    return out


# --------------------------------------------------------------------------- CLI


def register(subparsers) -> None:
    """Add the ``show`` sub-command to the ``geo6d`` CLI."""
    p = subparsers.add_parser(
        "show",
        description="A PNG of one BOP frame with the ground-truth (green) and estimated (magenta, dashed) "
                    "model outlines and the object names. Needs no depth.")
    p.add_argument("--bop-root", metavar="DIR", required=True, help="BOP dataset folder")
    p.add_argument("--bop-split", default="test", help="BOP split folder (default: test)")
    p.add_argument("--scene", type=int, required=True, help="scene id")
    p.add_argument("--image", type=int, required=True, help="image id")
    p.add_argument("--results", metavar="CSV", help="BOP19 results CSV; its estimates for this frame are drawn "
                   "(per object the best-scored ones, as many as the object has GT instances)")
    p.add_argument("--models-dir", default="models", help="models folder (default: models)")
    p.add_argument("--no-gt", action="store_true", help="draw the estimates only")
    p.add_argument("--out", metavar="PNG", help="picture to write (default: show_SSSSSS_IIIIII.png here)")
    p.set_defaults(func=run_show)


def run_show(args) -> int:
    """Entry point of ``geo6d show``; bad input raises (the main CLI prints one ``error:`` line, exit 2)."""
    from geo6d._io import check_output_file

    if args.out:
        check_output_file(args.out, "--out")
    from ..readers.bop import BopDataset
    from ..readers.bop_results import read_results

    ds = BopDataset(args.bop_root, args.bop_split, models_dir=args.models_dir, with_rgb=True)
    scene, image = int(args.scene), int(args.image)
    rgb, _ = frame_rgb(ds, scene, image)  # fails early, naming the scene or image
    gts = ds.gt(scene, image)
    est: list = []
    if args.results:
        rows = [r for r in read_results(args.results) if r.scene_id == scene and r.im_id == image]
        est = _best_estimates(rows, gts)
        print(f"[show] {args.results}: {len(rows)} estimate(s) for this frame, drawing {len(est)}")
        if not rows:
            print(f"[show] warning: no estimate for scene {scene} image {image} in {args.results}", file=sys.stderr)
    out = Path(args.out) if args.out else Path(f"show_{scene:06d}_{image:06d}.png")
    draw_frame(ds, scene, image, est, out, gt_indices=[] if args.no_gt else None)
    print(f"[show] {ds.split}/{scene:06d}/{image:06d}: {0 if args.no_gt else len(gts)} GT outline(s), "
          f"{len(est)} estimate(s); wrote {out} ({rgb.shape[1]}×{rgb.shape[0]})")
    return 0
