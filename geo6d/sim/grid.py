"""S × S image-grid crops: the container of a split (:class:`GridData`) and the one crop rule
(:func:`crop_to_grid`) that cuts rendered and real frames alike (the dense host's input).

Used by :mod:`geo6d.sim.lmo_like` for the benchmark it renders and by
:class:`geo6d.nn.data.PoseDataset` for real frames, so that both see the same crops.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GridData", "FIELDS", "TABLE", "empty_grids", "crop_window", "crop_to_grid"]

#: Per-sample arrays of a :class:`GridData`, and its per-object table.
FIELDS = ("points", "mask", "rgb", "R", "t", "obj", "roi", "K", "crop", "visib_fract")
TABLE = ("model_points", "diameter", "symmetric", "names", "obj_ids")


@dataclass
class GridData:
    """One split of grid crops plus the object table (numpy; arrays may be read-only memmaps).

    Per sample (n samples, S = grid side): ``points`` (n,S,S,3) float32 camera-frame points (m),
    0 where there is no depth or outside the image; ``mask`` (n,S,S) bool visible silhouette
    of the target; ``rgb`` (n,S,S,3) uint8 full crop colour; ``R`` (n,3,3), ``t`` (n,3) float64
    ground truth (``x_cam = R a + t``); ``obj`` (n,) int64 index into the table; ``roi`` (n,4)
    end-inclusive visible box ``(u_min, v_min, u_max, v_max)`` in full-image pixels; ``K``
    (n,3,3) full-image intrinsics; ``crop`` (n,4) ``(x0, y0, side, scale)``: grid pixel
    ``(i, j)`` samples full-image pixel ``(x0 + ⌊(j+½)·side/S⌋, y0 + ⌊(i+½)·side/S⌋)``,
    ``scale = S/side``; ``visib_fract`` (n,).  Table (O objects): ``model_points`` (O,M,3) m,
    ``diameter`` (O,) m, ``symmetric`` (O,) bool, ``names`` (O,) str, ``obj_ids`` (O,) int
    (BOP id, −1 for procedural objects).
    """

    points: np.ndarray
    mask: np.ndarray
    rgb: np.ndarray
    R: np.ndarray
    t: np.ndarray
    obj: np.ndarray
    roi: np.ndarray
    K: np.ndarray
    crop: np.ndarray
    visib_fract: np.ndarray
    model_points: np.ndarray
    diameter: np.ndarray
    symmetric: np.ndarray
    names: np.ndarray
    obj_ids: np.ndarray

    def __post_init__(self):
        n = len(self.points)
        bad = [k for k in FIELDS if len(getattr(self, k)) != n]
        if bad:
            raise ValueError(f"expected {n} samples in every per-sample array, got other lengths for {bad}")

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """(n,S,S) bool: target pixels with a depth measurement (``mask & (z > 0)``)."""
        return np.asarray(self.mask) & (np.asarray(self.points[..., 2]) > 0)

    def subset(self, index) -> "GridData":
        """An in-memory copy of the samples ``index`` (any numpy index), same object table."""
        index = np.asarray(index)
        per = {k: np.array(getattr(self, k)[index]) for k in FIELDS}
        return GridData(**per, **{k: getattr(self, k) for k in TABLE})


def empty_grids(n: int, S: int) -> dict[str, np.ndarray]:
    """Zeroed per-sample arrays of ``n`` grid crops of side ``S`` (the :data:`FIELDS` of :class:`GridData`)."""
    return {
        "points": np.zeros((n, S, S, 3), np.float32), "mask": np.zeros((n, S, S), bool),
        "rgb": np.zeros((n, S, S, 3), np.uint8), "R": np.zeros((n, 3, 3)), "t": np.zeros((n, 3)),
        "obj": np.zeros(n, np.int64), "roi": np.zeros((n, 4)), "K": np.zeros((n, 3, 3)),
        "crop": np.zeros((n, 4)), "visib_fract": np.zeros(n),
    }


def crop_window(roi, margin: float) -> tuple[int, int, int]:
    """``(x0, y0, side)`` of the square crop window of an end-inclusive box."""
    u0, v0, u1, v1 = roi
    side = max(1, math.ceil(margin * max(u1 - u0 + 1, v1 - v0 + 1) - 1e-9))  # 1e-9: 1.1·10 is not 11
    # the integer window whose centre is nearest the box centre (ties to the top-left)
    x0 = math.floor((u0 + u1 + 1 - side) / 2)
    y0 = math.floor((v0 + v1 + 1 - side) / 2)
    return x0, y0, side


def _grid_index(x0: int, side: int, grid_side: int) -> np.ndarray:
    # exact integer form of x0 + floor((j + 0.5) * side / S)
    return x0 + ((2 * np.arange(grid_side) + 1) * side) // (2 * grid_side)


def crop_to_grid(depth_m, rgb, mask, K, roi, grid_side: int, margin: float = 1.25) -> dict:
    """Cut the square crop around ``roi`` and resample it (nearest neighbour) to ``grid_side × grid_side``.

    The one crop rule of the benchmark, for rendered and real frames alike: a square window
    of side ``ceil(margin · max(w, h))`` (``w = u_max − u_min + 1``) centred on the roi centre
    (top-left ``x0 = ⌊(u_min + u_max + 1 − side)/2⌋``, same for ``y0``); grid pixel
    ``(i, j)`` (row, column) takes image pixel ``(x0 + ⌊(j+½)·side/S⌋, y0 + ⌊(i+½)·side/S⌋)``.

    Parameters
    ----------
    depth_m : (H, W) depth in metres, 0 / non-finite = no measurement
    rgb : (H, W, 3) uint8 colour image, or None (grid colour 0)
    mask : (H, W) bool visible mask of the target
    K : (3, 3) intrinsics of this image (pixel centres at integer coordinates)
    roi : (u_min, v_min, u_max, v_max) end-inclusive box, pixels of this image
    grid_side : S, the grid side; margin : float ≥ 1

    Returns
    -------
    dict with ``points`` (S,S,3) float32 back-projected points ``((u−cx)d/fx, (v−cy)d/fy, d)``
    (0 where the depth is missing or the pixel is outside the image), ``mask`` (S,S) bool,
    ``rgb`` (S,S,3) uint8 (0 outside the image) and ``crop`` (4,) float64
    ``(x0, y0, side, S/side)`` in this image's pixels.
    """
    from geo6d.camera import as_intrinsics

    depth = np.asarray(depth_m)
    if depth.ndim != 2 or depth.dtype.kind not in "fiu" or depth.size == 0:
        raise ValueError(f"expected 'depth_m' as a non-empty (H, W) numeric image, got shape {depth.shape} "
                         f"dtype {depth.dtype}")
    H, W = depth.shape
    m = np.asarray(mask)
    if m.shape != (H, W) or m.dtype.kind not in "biu":
        raise ValueError(f"expected a boolean 'mask' of shape {(H, W)}, got shape {m.shape} dtype {m.dtype}")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != (H, W, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"expected 'rgb' as uint8 of shape {(H, W, 3)}, got shape {rgb.shape} dtype {rgb.dtype}")
    if isinstance(grid_side, bool) or not isinstance(grid_side, (int, np.integer)) or grid_side < 1:
        raise ValueError(f"expected a positive integer 'grid_side', got {grid_side!r}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(margin) and margin >= 1.0):
        raise ValueError(f"expected a finite 'margin' >= 1, got {margin!r}")
    r = np.asarray(roi, dtype=np.float64).reshape(-1)
    if r.shape != (4,) or not np.all(np.isfinite(r)) or r[2] < r[0] or r[3] < r[1]:
        raise ValueError(f"expected 'roi' as finite (u_min, v_min, u_max, v_max) with max >= min, got {roi!r}")
    cam = as_intrinsics(K)
    S = int(grid_side)
    x0, y0, side = crop_window(r.tolist(), float(margin))
    cols, rows = _grid_index(x0, side, S), _grid_index(y0, side, S)
    inside = ((rows >= 0) & (rows < H))[:, None] & ((cols >= 0) & (cols < W))[None, :]
    rr, cc = np.clip(rows, 0, H - 1)[:, None], np.clip(cols, 0, W - 1)[None, :]
    d = depth[rr, cc].astype(np.float64)
    ok = inside & np.isfinite(d) & (d > 0)
    d = np.where(ok, d, 0.0)
    pts = np.stack([(cc - cam.cx) * d / cam.fx, (rr - cam.cy) * d / cam.fy, d], axis=-1)
    pts[~ok] = 0.0
    out_rgb = np.zeros((S, S, 3), np.uint8)
    if rgb is not None:
        out_rgb = np.where(inside[..., None], rgb[rr, cc], 0).astype(np.uint8)
    return {
        "points": pts.astype(np.float32),
        "mask": (m[rr, cc] != 0) & inside,
        "rgb": out_rgb,
        "crop": np.array([x0, y0, side, S / side], dtype=np.float64),
    }
