"""Reading image and text files of RGB-D datasets with errors that name the file.

Every reader here turns a missing, truncated or malformed file into a
:class:`DataFileError` (a ``ValueError``) whose message names the file, and,
where it applies, the key or the property that is wrong. Units are converted
by the caller that knows them (BOP: mm, YCB-Video: 1/``factor_depth`` m);
:func:`read_depth` only applies the scale it is given and checks the result
against a plausible range, so that a unit slip is caught early instead of
producing silently wrong poses.

Pillow is imported lazily (it is the ``data`` extra of the package).
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

__all__ = [
    "DataFileError",
    "UnitSlipError",
    "require_key",
    "numeric",
    "read_png",
    "read_rgb",
    "read_mask",
    "read_depth",
    "check_depth_range",
    "DEPTH_RANGE_M",
]

#: Plausible range of the median valid depth of an RGB-D frame, in metres.
#: Outside it a depth unit slip (e.g. a missing mm → m factor) is the likely cause.
DEPTH_RANGE_M = (0.05, 20.0)


class DataFileError(ValueError):
    """A dataset file is missing, unreadable or malformed.

    Attributes
    ----------
    path : str
        The offending file (or folder).
    key : str or None
        The key / field inside the file, when one is to blame.
    """

    def __init__(self, path: str | os.PathLike, message: str, key: str | None = None):
        self.path = os.fspath(path)
        self.key = key
        where = f"{self.path}" + (f" (key '{key}')" if key is not None else "")
        super().__init__(f"{where}: {message}")


class UnitSlipError(DataFileError):
    """A value is implausible in the expected unit (e.g. metres where mm are expected)."""


def _open_image(path: str | os.PathLike, what: str):
    try:
        from PIL import Image, UnidentifiedImageError
    except ModuleNotFoundError as exc:  # a core install: name the extra (geo6d.cli says it in one line too)
        raise ModuleNotFoundError("reading dataset images (BopDataset, YcbvDataset) needs Pillow: "
                                  "pip install 'geo6d[data]'", name="PIL") from exc

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFileError(path, f"expected a {what} image file, got no such file")
    try:
        img = Image.open(path)
        img.load()  # decode now: a truncated file fails here, not later
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as exc:
        raise DataFileError(path, f"expected a readable {what} image, got a broken file ({exc})") from exc
    return img


def read_png(path: str | os.PathLike, what: str = "image") -> np.ndarray:
    """Decode an image file (PNG, JPEG, …) into a numpy array, keeping its dtype.

    Parameters
    ----------
    path : path-like
    what : str
        Word used in error messages ("depth", "mask", …).

    Returns
    -------
    ndarray
        (H, W) or (H, W, C); uint8 for 8-bit images, uint16 (or int32 for
        Pillow's ``I`` mode) for 16-bit ones.
    """
    img = _open_image(path, what)
    arr = np.asarray(img)
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise DataFileError(path, f"expected a 2-D {what} image, got an array of shape {arr.shape}")
    return arr


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 colour image; grey is replicated, an alpha channel is dropped."""
    img = _open_image(path, "colour")
    if img.mode not in ("RGB", "RGBA", "L", "P"):
        raise DataFileError(path, f"expected an 8-bit colour image, got PIL mode {img.mode!r}")
    return np.asarray(img.convert("RGB"))


def read_mask(path: str | os.PathLike, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) boolean mask: every non-zero pixel of a single-channel image is ``True``.

    Parameters
    ----------
    path : path-like
    shape : (H, W), optional
        Expected size (that of the depth image); a mismatch is an error.
    """
    arr = read_png(path, "mask")
    if arr.ndim == 3:  # some tools save masks as RGB; any channel set counts
        arr = arr.max(axis=2)
    if shape is not None and arr.shape != tuple(shape):
        raise DataFileError(path, f"expected a mask of size {tuple(shape)}, got {arr.shape}")
    return arr != 0


def check_depth_range(depth_m: np.ndarray, path: str | os.PathLike, scale_name: str = "depth scale") -> float:
    """Median of the valid (finite, > 0) depth in metres, after a plausibility check.

    Raises
    ------
    UnitSlipError
        If the median lies outside :data:`DEPTH_RANGE_M` — almost always a unit
        slip in the depth scale (mm read as m or the reverse).
    """
    valid = depth_m[np.isfinite(depth_m) & (depth_m > 0)]
    if valid.size == 0:
        return float("nan")  # an empty depth map is not a unit slip; callers skip it
    med = float(np.median(valid))
    lo, hi = DEPTH_RANGE_M
    if not lo <= med <= hi:
        raise UnitSlipError(
            path,
            f"expected a median depth in [{lo}, {hi}] m, got {med:.4g} m; "
            f"check the {scale_name} (a mm/m unit slip?)",
        )
    return med


def read_depth(path: str | os.PathLike, scale_m: float, scale_name: str = "depth scale") -> np.ndarray:
    """Depth image in metres: ``raw value × scale_m``, 0 meaning "no measurement".

    Parameters
    ----------
    path : path-like
        Single-channel 16-bit (or 32-bit integer) PNG; an 8-bit one raises
        :class:`UnitSlipError` (8 bits cannot hold a depth map).
    scale_m : float
        Metres per raw unit, e.g. ``depth_scale × 1e-3`` for BOP (mm) or
        ``1 / factor_depth`` for YCB-Video.
    scale_name : str
        Name of the scale in the error message of the range check.

    Returns
    -------
    (H, W) float64 ndarray, metres; zeros kept as 0.
    """
    arr = read_png(path, "depth")
    if arr.ndim != 2:
        raise DataFileError(path, f"expected a single-channel depth image, got shape {arr.shape}")
    if arr.dtype.kind not in "ui":
        raise DataFileError(path, f"expected an integer depth image, got dtype {arr.dtype}")
    if arr.dtype.itemsize == 1:
        # 8 bits hold 0..255 raw units (a quarter metre in mm): depth saved through an
        # 8-bit export is truncated or rescaled, never a usable depth map
        raise UnitSlipError(path, f"expected a 16-bit depth PNG, got an 8-bit one (values {int(arr.min())}.."
                            f"{int(arr.max())}); was the depth saved as 8-bit? (a unit slip)")
    if not (np.isfinite(scale_m) and scale_m > 0):
        raise DataFileError(path, f"expected a finite positive {scale_name}, got {scale_m}")
    depth = arr.astype(np.float64) * float(scale_m)
    depth[arr <= 0] = 0.0
    check_depth_range(depth, path, scale_name)
    return depth


def require_key(mapping: Any, key: str, path: str | os.PathLike, context: str = "") -> Any:
    """``mapping[key]`` or a :class:`DataFileError` naming the file and the key."""
    if not isinstance(mapping, dict):
        raise DataFileError(path, f"expected a mapping{context}, got {type(mapping).__name__}", key=key)
    if key not in mapping:
        raise DataFileError(path, f"expected the key{context}, got none (keys: {sorted(mapping)[:8]})", key=key)
    return mapping[key]


def numeric(value: Any, shape: tuple[int, ...], path: str | os.PathLike, key: str) -> np.ndarray:
    """A finite float64 array of ``shape`` from a JSON / MAT value, or a :class:`DataFileError`."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataFileError(path, f"expected numbers of shape {shape}, got {value!r:.60}", key=key) from exc
    if arr.size != int(np.prod(shape)):
        raise DataFileError(path, f"expected {int(np.prod(shape))} numbers (shape {shape}), got {arr.size}", key=key)
    arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise DataFileError(path, "expected finite numbers, got NaN/inf", key=key)
    return arr
