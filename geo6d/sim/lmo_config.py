"""The configuration of the LM-O-like benchmark (:mod:`geo6d.sim.lmo_like`): what to render.

:class:`LmoLikeConfig` validates every field on construction and names the benchmark's cache by
:meth:`LmoLikeConfig.key`, a hash of every field and of :data:`FORMAT`.  The pose model the
ranges refer to is described in :mod:`geo6d.sim.lmo_like` and sampled by
:func:`geo6d.sim.poses.sample_pose`.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .._config import DictConfig

__all__ = ["SPLITS", "POSE_SPLITS", "FORMAT", "LmoLikeConfig"]

#: The benchmark's splits: five drawn from the pose model, two from LM-O (``lmo_root`` only).
SPLITS = ("train", "val", "test", "gap_lateral", "gap_depth", "lmo_poses", "real")
#: The splits whose poses :func:`geo6d.sim.poses.sample_pose` draws.
POSE_SPLITS = SPLITS[:5]
#: Bumped whenever the rendering changes, so that old caches are not reused.
FORMAT = 2  # 2: GridData.points (was xyz) and the renamed fields of issue 21


def _pair(cfg, name: str) -> tuple[float, float]:
    v = getattr(cfg, name)
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"expected '{name}' as a pair of numbers (lo, hi), got {v!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"expected '{name}' as finite (lo, hi) with lo <= hi, got {v!r}")
    setattr(cfg, name, (lo, hi))
    return lo, hi


def _int(cfg, name: str, least: int) -> int:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
        raise ValueError(f"expected an integer '{name}' >= {least}, got {v!r}")
    setattr(cfg, name, int(v))
    return int(v)


def _float(cfg, name: str, lo: float, hi: float, hi_open: bool = False) -> float:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"expected a number '{name}', got {v!r}")
    f = float(v)
    if not (math.isfinite(f) and lo <= f and (f < hi if hi_open else f <= hi)):
        raise ValueError(f"expected '{name}' in [{lo}, {hi}{')' if hi_open else ']'}, got {v!r}")
    setattr(cfg, name, f)  # floats, so that the key does not depend on 1 vs 1.0
    return f


@dataclass
class LmoLikeConfig(DictConfig):
    """What to render (see the module docstring for the pose model).

    Attributes
    ----------
    lmo_root : BOP LM-O folder (``models/``, ``camera.json``, ``test/000002``); None → the
        procedural ``objects`` and no ``lmo_poses`` / ``real`` splits
    obj_ids : BOP ids of the object table (default all 8 LM-O objects)
    objects : procedural object names (used without ``lmo_root``)
    n_train, n_val, n_test, n_gap : samples per split (``n_gap`` for each gap split)
    grid_side : S, the grid side; margin : crop side = ``ceil(margin · max(w, h))`` of the visible box
    n_model_points : surface points per object in the table
    train_z : depth range (m) of train/val/test and gap_lateral
    train_offaxis_deg : largest off-axis angle of train/val/test and gap_depth
    gap_lateral_deg : off-axis range of gap_lateral; gap_z : depth range of gap_depth
    elevation_deg, inplane_deg : ranges of the allocentric viewpoint (degrees)
    occluder_prob : probability of an occluder in front of the target
    depth_noise : Gaussian depth std (m); missing_fraction : random missing depth;
        min_incidence : drop depth where ``|n·ω|`` is below it
    min_visib_fract : fewest visible / full-silhouette pixels a sample keeps
    min_points : fewest valid (mask and depth) grid pixels a sample keeps
    seed : the one seed everything is drawn from
    """

    lmo_root: str | None = None
    obj_ids: tuple | None = None
    objects: tuple = ("lblock", "wedge", "rock", "box", "cylinder")
    n_train: int = 4000
    n_val: int = 400
    n_test: int = 400
    n_gap: int = 400
    grid_side: int = 32
    margin: float = 1.25
    n_model_points: int = 512
    train_z: tuple = (0.65, 1.15)
    train_offaxis_deg: float = 5.0
    gap_lateral_deg: tuple = (12.0, 30.0)
    gap_z: tuple = (1.3, 1.6)
    elevation_deg: tuple = (10.0, 88.0)
    inplane_deg: tuple = (-60.0, 60.0)
    occluder_prob: float = 0.5
    depth_noise: float = 0.002
    missing_fraction: float = 0.05
    min_incidence: float = 0.1
    min_visib_fract: float = 0.1
    min_points: int = 24
    seed: int = 0

    #: issue 21's renames, for configs saved before them
    RENAMED_KEYS: ClassVar[dict[str, str]] = {"object_ids": "obj_ids", "size": "grid_side", "min_pixels": "min_points"}

    def __post_init__(self):
        if self.lmo_root is not None:
            if not isinstance(self.lmo_root, (str, os.PathLike)):
                raise ValueError(f"expected 'lmo_root' as a folder path or None, got {self.lmo_root!r}")
            self.lmo_root = os.fspath(self.lmo_root)
        if self.obj_ids is not None:
            ids = self.obj_ids if isinstance(self.obj_ids, (tuple, list)) else (self.obj_ids,)
            if (not ids or any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 1 for i in ids)
                    or len(set(int(i) for i in ids)) != len(ids)):
                raise ValueError(f"expected 'obj_ids' as distinct positive BOP ids or None, got {self.obj_ids!r}")
            self.obj_ids = tuple(int(i) for i in ids)
        from .objects import PROCEDURAL_OBJECTS

        objs = (self.objects,) if isinstance(self.objects, str) else tuple(self.objects)
        if not objs or any(o not in PROCEDURAL_OBJECTS for o in objs) or len(set(objs)) != len(objs):
            raise ValueError(f"expected 'objects' as distinct names from {PROCEDURAL_OBJECTS}, got {self.objects!r}")
        self.objects = objs
        for name in ("n_train", "n_val", "n_test", "n_gap", "seed"):
            _int(self, name, 0)
        _int(self, "grid_side", 4)
        _int(self, "n_model_points", 1)
        _int(self, "min_points", 1)
        if self.min_points > self.grid_side**2:
            raise ValueError(f"expected 'min_points' <= grid_side² = {self.grid_side**2}, got {self.min_points}")
        _float(self, "margin", 1.0, 10.0)
        z0, z1 = _pair(self, "train_z")
        g0, g1 = _pair(self, "gap_z")
        if not (0 < z0 < z1 and 0 < g0 < g1):
            raise ValueError(f"expected positive, non-empty depth ranges, got train_z {self.train_z}, "
                             f"gap_z {self.gap_z}")
        if not (g0 > z1 or g1 < z0):
            raise ValueError(f"expected 'gap_z' disjoint from 'train_z' {self.train_z}, got {self.gap_z}")
        off = _float(self, "train_offaxis_deg", 0.0, 90.0, hi_open=True)
        a0, a1 = _pair(self, "gap_lateral_deg")
        if not (off < a0 < a1 < 90.0):
            raise ValueError(f"expected 'gap_lateral_deg' within ({off}, 90) (beyond train_offaxis_deg), "
                             f"got {self.gap_lateral_deg}")
        e0, e1 = _pair(self, "elevation_deg")
        if not (-90.0 < e0 and e1 < 90.0):
            raise ValueError(f"expected 'elevation_deg' within (-90, 90), got {self.elevation_deg}")
        i0, i1 = _pair(self, "inplane_deg")
        if not (-180.0 <= i0 and i1 <= 180.0):
            raise ValueError(f"expected 'inplane_deg' within [-180, 180], got {self.inplane_deg}")
        _float(self, "occluder_prob", 0.0, 1.0)
        _float(self, "depth_noise", 0.0, 1.0)
        _float(self, "missing_fraction", 0.0, 1.0, hi_open=True)
        _float(self, "min_incidence", 0.0, 1.0, hi_open=True)
        _float(self, "min_visib_fract", 0.0, 1.0)

    def key(self) -> str:
        """A short hash of every field (and of the data format version)."""
        blob = json.dumps({"format": FORMAT, **self.to_dict()}, sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
