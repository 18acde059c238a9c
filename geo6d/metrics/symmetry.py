"""Which objects each benchmark scores with ADD-S: :class:`SymmetryTable` and the tables.

The one owner of these id lists: ``geo6d.readers`` and ``verification`` import them.
"""
from __future__ import annotations

from typing import Mapping

__all__ = ["SymmetryTable", "LINEMOD_SYMMETRIC", "LM_BOP_SYMMETRIC", "LMO_BOP_SYMMETRIC",
           "YCBV_POSECNN_SYMMETRIC", "YCBV_BOP_SYMMETRIC", "SYMMETRY_TABLES"]


class SymmetryTable(dict):
    """Read-only ``{object id: name}`` of the objects a benchmark scores with ADD-S.

    Attributes ``name``, ``source`` (where the list comes from) and
    ``numbering`` (what the ids mean); ``obj_id in table`` tests symmetry.
    """

    def __init__(self, name: str, entries: Mapping[int, str], source: str, numbering: str):
        super().__init__(entries)
        self.name = name
        self.source = source
        self.numbering = numbering
        self.__doc__ = f"{name}: {source} Ids: {numbering}"

    def _readonly(self, *args, **kwargs):
        raise TypeError(f"symmetry table {self.name!r} is read-only; copy it with dict(table)")

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = _readonly
    __ior__ = _readonly

    def __repr__(self) -> str:
        return f"SymmetryTable({self.name!r}, {dict(self)!r})"


LINEMOD_SYMMETRIC = SymmetryTable(
    "linemod",
    {10: "eggbox", 11: "glue"},
    "Classic LineMOD protocol (Hinterstoisser et al., ACCV 2012), as evaluated by "
    "DenseFusion, PVNet, PVN3D, FFB6D and Geo6D: eggbox and glue use ADD-S.",
    "LineMOD object ids 1-15 (eggbox = 10, glue = 11).",
)
LM_BOP_SYMMETRIC = SymmetryTable(
    "lm_bop",
    {3: "bowl", 7: "cup", 10: "eggbox", 11: "glue"},
    "bop_toolkit dataset_params symmetric_obj_ids['lm'] (Hodan et al., ECCVW 2016).",
    "BOP lm object ids = LineMOD ids 1-15.",
)
LMO_BOP_SYMMETRIC = SymmetryTable(
    "lmo_bop",
    {10: "eggbox", 11: "glue"},
    "bop_toolkit dataset_params symmetric_obj_ids['lmo']; also the classic LM-O protocol.",
    "BOP lmo object ids = LineMOD ids (1, 5, 6, 8, 9, 10, 11, 12).",
)
YCBV_POSECNN_SYMMETRIC = SymmetryTable(
    "ycbv_posecnn",
    {13: "024_bowl", 16: "036_wood_block", 19: "051_large_clamp",
     20: "052_extra_large_clamp", 21: "061_foam_brick"},
    "PoseCNN (Xiang et al., RSS 2018) / YCB-Video toolbox; the same five objects as "
    "DenseFusion's 0-based symmetry_obj_idx [12, 15, 18, 19, 20] and PVN3D/FFB6D.",
    "1-based YCB-Video class index (line of image_sets/classes.txt).",
)
YCBV_BOP_SYMMETRIC = SymmetryTable(
    "ycbv_bop",
    {1: "002_master_chef_can", 13: "024_bowl", 14: "025_mug", 16: "036_wood_block",
     18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp",
     21: "061_foam_brick"},
    "bop_toolkit dataset_params symmetric_obj_ids['ycbv'].",
    "BOP ycbv object ids = 1-based YCB-Video class index.",
)

#: The tables by name.
SYMMETRY_TABLES: dict[str, SymmetryTable] = {
    t.name: t for t in (LINEMOD_SYMMETRIC, LM_BOP_SYMMETRIC, LMO_BOP_SYMMETRIC,
                        YCBV_POSECNN_SYMMETRIC, YCBV_BOP_SYMMETRIC)
}
