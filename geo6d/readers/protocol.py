"""What every dataset reader provides: :class:`Reader`, the protocol ``geo6d eval``
(:mod:`geo6d.app.evaluate_real`), :class:`geo6d.nn.data.PoseDataset` and the command line use,
so that a new reader is one module of this package, one line of
:data:`geo6d.readers.registry.READERS` and its tests (CONTRIBUTING).  A reader names its own
options (:class:`ReaderOption`: the config key, its default, its command-line flag), how to open
it from them (``from_options``) and which frames they select (``selection``); configs
(:class:`geo6d.nn.data.RealDataConfig`) and the flags of ``geo6d train / eval / features`` are
made from those.

Frames are named by strings, the reader's own (BOP: ``"split/scene/image"`` with six-digit
numbers, YCB-V: ``"0048/000001"``); instances are :class:`geo6d.readers.instances.Instance`
records, metres throughout, with the shared unit checks applied.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterable, NamedTuple, Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["Reader", "IndexEntry", "ReaderOption"]


@dataclass(frozen=True)
class ReaderOption:
    """One option of a reader: ``name`` its key in a config's ``options``, ``default``, ``flag``
    its command-line flag (one meaning across every command), ``help``; values are ``type``
    (a list of them when ``many``), among ``choices`` when given; ``path`` a file or folder outside
    the root (compared resolved when a run resumes)."""

    name: str
    default: Any
    flag: str
    help: str
    type: Callable = str
    many: bool = False
    choices: tuple | None = None
    path: bool = False

    def parse(self, value, reader: str):
        """``value`` checked and converted (None: the default)."""
        if value is None:
            return self.default
        where = f"reader {reader!r} option {self.name!r}"
        if self.many:
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
                raise ValueError(f"expected {where} a list, got {value!r}")
            return [self._one(v, where) for v in value]
        return self._one(value, where)

    def _one(self, v, where: str):
        if self.type is int and (isinstance(v, bool) or not isinstance(v, (int, np.integer))):
            raise ValueError(f"expected {where} integers, got {v!r}")
        if self.type is str and not isinstance(v, str):
            raise ValueError(f"expected {where} a string, got {v!r}")
        v = self.type(v)
        if self.choices is not None and v not in self.choices:
            raise ValueError(f"expected {where} in {self.choices}, got {v!r}")
        return v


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
    name : the reader's word in reports, configs and :data:`~geo6d.readers.registry.READERS` ("bop", "ycbv")
    root_flag, root_help : its dataset folder's command-line flag ("--bop-root") and what that folder is
    OPTIONS : its :class:`ReaderOption` s (the frame selection and the folder layout)
    bop_results : whether its frames have BOP's scene / image layout (``geo6d eval --bop-csv / --viz``)
    report_style : how ``geo6d eval`` tabulates it: "linemod" (ADD(S)-0.1d per object) or "ycbv" (AUCs)
    symmetry_source : where :meth:`is_symmetric` gets its flags (said in the report)
    min_points : instances with fewer valid depth pixels are skipped
    skipped : the :class:`geo6d.readers.instances.Skip` records of the instances it skipped
    """

    name: str
    root_flag: ClassVar[str]
    root_help: ClassVar[str]
    OPTIONS: ClassVar[tuple[ReaderOption, ...]]
    bop_results: ClassVar[bool]
    report_style: str
    symmetry_source: str
    min_points: int
    skipped: list

    @classmethod
    def from_options(cls, root, options: dict, **common) -> "Reader":
        """The reader of folder ``root`` with the (checked, complete) ``options``; ``common`` are the
        keyword arguments every reader takes (``min_points``, ``strategy``, ``kind``, ``with_rgb`` …)."""

    @staticmethod
    def selection(options: dict) -> dict:
        """The :meth:`select_frames` keyword arguments that ``options`` make."""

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

    def obj_ids(self) -> list[int]:
        """Every object id of the dataset (from its annotations or class list)."""

    def model(self, obj_id: int):
        """The object's :class:`geo6d.readers.instances.ObjectModel` (points, diameter, symmetries), metres."""

    def diameter(self, obj_id: int) -> float:
        """The object's diameter in metres, from the annotations (without reading its model)."""

    def is_symmetric(self, obj_id: int) -> bool:
        """Whether the object is scored with ADD-S (the reader's symmetric flags)."""

    def display_name(self, obj_id: int) -> str:
        """``"id name"`` for tables and pictures."""
