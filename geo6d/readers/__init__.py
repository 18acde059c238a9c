"""geo6d.readers — the file readers: real datasets, the results CSV, targets, images, symmetries.

Nothing here simulates, trains or draws (those are :mod:`geo6d.sim`, :mod:`geo6d.nn`, :mod:`geo6d.app`).

* :mod:`geo6d.readers.bop` — BOP-format datasets (LineMOD, LM-O, YCB-V)
* :mod:`geo6d.readers.ycbv` — YCB-Video in its native (PoseCNN) format
* :mod:`geo6d.readers.instances` — one object instance of a frame (crop, mask, unit checks)
* :mod:`geo6d.readers.bop_results` — BOP19 results CSV (:func:`write_results` / :func:`read_results`)
* :mod:`geo6d.readers.targets` — BOP's ``test_targets_bop19.json`` (:func:`read_targets`)
* :mod:`geo6d.readers.images` — depth, RGB and mask files, the unit-slip checks
* :mod:`geo6d.readers.symmetry` — symmetry transforms from ``models_info``
"""
from .bop import (SKIP_REASONS, BopDataset, GroundTruth, Instance, ObjectModel, Skip, read_json,
                  read_ply_vertices)
from .bop_results import Result, read_results, write_results
from .images import DataFileError, UnitSlipError, read_depth, read_mask, read_rgb
from .targets import Target, read_targets
from .symmetry import continuous_steps, is_symmetric, symmetric_poses, symmetry_transforms
from .ycbv import YCBV_CLASSES, YCBV_SYMMETRIC_BOP, YCBV_SYMMETRIC_CLASSIC, YcbvDataset, read_xyz

__all__ = [
    "BopDataset", "Instance", "Skip", "GroundTruth", "ObjectModel", "read_json", "read_ply_vertices",
    "SKIP_REASONS", "YcbvDataset", "YCBV_CLASSES", "YCBV_SYMMETRIC_CLASSIC", "YCBV_SYMMETRIC_BOP",
    "read_xyz", "symmetry_transforms", "symmetric_poses", "is_symmetric", "continuous_steps",
    "DataFileError", "UnitSlipError", "read_depth", "read_mask", "read_rgb",
    "Result", "write_results", "read_results", "Target", "read_targets",
]
