"""Decoding Matterport images with errors that name the file.

Colour: 8-bit RGB JPEG -> uint8 (H, W, 3). Depth: 16-bit greyscale PNG -> uint16 (H, W),
0.25 mm units, 0 = no reading. Rows run top to bottom as stored (numpy order).

Decoding is OpenCV's (``cv2.imdecode``: 1.26x Pillow's speed on 1280 x 1024 JPEGs, see
docs/benchmarks.md); it gives the same pixels as Pillow (both are libjpeg-turbo's accurate integer
IDCT and libpng; tested on the real Matterport sample and every synthetic image). Writing stays
with Pillow, whose JPEG bytes are the same with or without SIMD. A truncated or corrupt file is
refused, never half-decoded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from vln3d.data.png import encode_png
from vln3d.errors import DataError


def _decode(path: Path) -> np.ndarray:
    """The file's pixels as stored (BGR for colour), or a DataError naming the file."""
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise DataError(f"missing image {path}") from None
    except OSError as e:
        raise DataError(f"unreadable image {path}: {e.strerror or e}") from None
    arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if arr is None:
        raise DataError(f"unreadable image {path}: not a complete JPEG or PNG ({data.size} bytes)")
    return arr


def _check_size(path: Path, arr: np.ndarray, size: tuple[int, int] | None) -> None:
    if size is not None and (arr.shape[1], arr.shape[0]) != tuple(size):
        raise DataError(f"{path}: image is {arr.shape[1]}x{arr.shape[0]}, expected {size[0]}x{size[1]}")


def _layout(arr: np.ndarray) -> str:
    channels = 1 if arr.ndim == 2 else arr.shape[2]
    return f"{channels}-channel {arr.dtype.itemsize * 8}-bit"


def read_color(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """An RGB image as uint8 (H, W, 3); ``size`` = (width, height) to enforce."""
    import cv2

    arr = _decode(Path(path))
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise DataError(f"{path}: colour image is {_layout(arr)}, expected 8-bit RGB")
    _check_size(Path(path), arr, size)
    return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """A depth image as uint16 (H, W) in 0.25 mm units."""
    arr = _decode(Path(path))
    if arr.ndim != 2 or arr.dtype != np.uint16:
        raise DataError(f"{path}: depth image is {_layout(arr)}, expected 16-bit greyscale")
    _check_size(Path(path), arr, size)
    return arr


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the header only."""
    try:
        with Image.open(path) as im:
            return im.size
    except FileNotFoundError:
        raise DataError(f"missing image {path}") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise DataError(f"unreadable image {path}: {e}") from None


def write_color(path: Path, rgb: np.ndarray, quality: int = 95) -> None:
    """A JPEG by libjpeg-turbo's integer DCT: the same bytes with or without its SIMD paths."""
    Image.fromarray(np.asarray(rgb, dtype=np.uint8), "RGB").save(path, quality=quality)


def write_depth(path: Path, depth: np.ndarray) -> None:
    """A 16-bit greyscale PNG, bytes independent of the CPU (:mod:`vln3d.data.png`)."""
    Path(path).write_bytes(encode_png(np.asarray(depth, dtype=np.uint16)))
