"""Data for geo6d: readers of real datasets and synthetic scenes.

Submodules (imported on demand so that ``import geo6d.data`` stays light):

* :mod:`geo6d.data.bop` — BOP-format datasets (LineMOD, LM-O, YCB-V)
* :mod:`geo6d.data.bop_results` — BOP19 results CSV (:func:`write_results` / :func:`read_results`)
* :mod:`geo6d.data.ycbv` — YCB-Video in its native (PoseCNN) format
* :mod:`geo6d.data.symmetry` — symmetry transforms from ``models_info``
* :mod:`geo6d.data.objects` — procedural test objects, mesh loading
* :mod:`geo6d.data.render` — CPU RGB-D renderer (Open3D ``RaycastingScene``)
* :mod:`geo6d.data.synthetic` — the synthetic training/evaluation benchmark
"""
from .bop import (SKIP_REASONS, BopDataset, GroundTruth, Instance, ObjectModel, Skip, read_json,
                  read_ply_vertices)
from .bop_results import Result, read_results, write_results
from .images import DataFileError, UnitSlipError, read_depth, read_mask, read_rgb
from .symmetry import continuous_steps, is_symmetric, symmetric_poses, symmetry_transforms
from .ycbv import YCBV_CLASSES, YCBV_SYMMETRIC_BOP, YCBV_SYMMETRIC_CLASSIC, YcbvDataset, read_xyz

__all__ = [
    "BopDataset", "Instance", "Skip", "GroundTruth", "ObjectModel", "read_json", "read_ply_vertices",
    "SKIP_REASONS", "YcbvDataset", "YCBV_CLASSES", "YCBV_SYMMETRIC_CLASSIC", "YCBV_SYMMETRIC_BOP",
    "read_xyz", "symmetry_transforms", "symmetric_poses", "is_symmetric", "continuous_steps",
    "DataFileError", "UnitSlipError", "read_depth", "read_mask", "read_rgb",
    "Result", "write_results", "read_results",
]
