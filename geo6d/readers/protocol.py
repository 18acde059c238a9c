"""What every dataset reader provides: :class:`Reader`, the protocol ``geo6d eval``
(:mod:`geo6d.app.evaluate_real`), :class:`geo6d.nn.data.PoseDataset` and the command line use,
so that a new reader is one module of this package plus its tests (CONTRIBUTING).

Frames are named by strings, the reader's own (BOP: ``"split/scene/image"`` with six-digit
numbers, YCB-V: ``"0048/000001"``); instances are :class:`geo6d.readers.instances.Instance`
records, metres throughout, with the shared unit checks applied.
"""
from __future__ import annotations

from typing import Iterable, NamedTuple, Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["Reader", "IndexEntry"]


class IndexEntry(NamedTuple):
    """One annotated instance, found from the annotation files alone (no image decoded)."""

    scene_id: int | None
    im_id: int
    gt_index: int
    obj_id: int
    frame: str
    R: np.ndarray
    t: np.ndarray


@runtime_checkable
class Reader(Protocol):
    """A dataset reader.

    Attributes
    ----------
    name : the reader's word in reports and configs ("bop", "ycbv")
    report_style : how ``geo6d eval`` tabulates it: "linemod" (ADD(S)-0.1d per object) or "ycbv" (AUCs)
    symmetry_source : where :meth:`is_symmetric` gets its flags (said in the report)
    min_points : instances with fewer valid depth pixels are skipped
    skipped : the :class:`geo6d.readers.instances.Skip` records of the instances it skipped
    """

    name: str
    report_style: str
    symmetry_source: str
    min_points: int
    skipped: list

    def select_frames(self, *, scenes: Iterable[int] | None = None, images: Iterable[int] | None = None,
                      frames: Iterable[str] | None = None) -> list[str]:
        """The frame names of a selection (None: the reader's default set); a selection the reader
        cannot make (BOP scenes for YCB-V) raises ``ValueError`` naming it."""

    def index_instances(self, frames: Sequence[str], *, obj_ids: Iterable[int] | None = None, targets=None,
                        min_visib_fract: float = 0.0) -> tuple[list[IndexEntry], dict[str, int]]:
        """The annotated instances of ``frames`` that can be read (objects ``obj_ids``; ``targets`` the
        ``(scene_id, im_id, obj_id)`` to keep, e.g. of BOP's targets file; the visible fraction, where
        annotated), and why the others cannot (reason → count), from the annotation files alone."""

    def frame_ids(self, frame: str) -> tuple[int | None, int]:
        """``(scene_id, im_id)`` of a frame name (scene None where the dataset has none)."""

    def frame_annotations(self, frame: str) -> list[tuple[int, int]]:
        """``(gt_index, obj_id)`` of every annotated instance of ``frame`` (no image decoded)."""

    def frame_instances(self, frame: str, obj_ids: Iterable[int] | None = None) -> list:
        """The kept instances of ``frame`` (objects ``obj_ids``, None: all), decoded once; the skipped
        ones (of those objects only) are appended to :attr:`skipped`."""

    def model(self, obj_id: int):
        """The object's :class:`geo6d.readers.instances.ObjectModel` (points, diameter, symmetries), metres."""

    def diameter(self, obj_id: int) -> float:
        """The object's diameter in metres, from the annotations (without reading its model)."""

    def is_symmetric(self, obj_id: int) -> bool:
        """Whether the object is scored with ADD-S (the reader's symmetric flags)."""

    def display_name(self, obj_id: int) -> str:
        """``"id name"`` for tables and pictures."""
