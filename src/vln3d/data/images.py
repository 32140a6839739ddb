"""Decoding Matterport images with errors that name the file.

Colour: 8-bit RGB JPEG -> uint8 (H, W, 3). Depth: 16-bit greyscale PNG -> uint16 (H, W),
0.25 mm units, 0 = no reading. Rows run top to bottom as stored (numpy order).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from vln3d.data.png import encode_png
from vln3d.errors import DataError


def _open(path: Path) -> Image.Image:
    try:
        im = Image.open(path)
        im.load()  # decode fully: a truncated file fails here, not later
        return im
    except FileNotFoundError:
        raise DataError(f"missing image {path}") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise DataError(f"unreadable image {path}: {e}") from None


def _check_size(path: Path, arr: np.ndarray, size: tuple[int, int] | None) -> None:
    if size is not None and (arr.shape[1], arr.shape[0]) != tuple(size):
        raise DataError(f"{path}: image is {arr.shape[1]}x{arr.shape[0]}, expected {size[0]}x{size[1]}")


def read_color(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """An RGB image as uint8 (H, W, 3); ``size`` = (width, height) to enforce."""
    im = _open(Path(path))
    if im.mode != "RGB":
        raise DataError(f"{path}: colour image mode is {im.mode}, expected RGB")
    arr = np.asarray(im, dtype=np.uint8)
    _check_size(Path(path), arr, size)
    return arr


def read_depth(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """A depth image as uint16 (H, W) in 0.25 mm units."""
    im = _open(Path(path))
    if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise DataError(f"{path}: depth image mode is {im.mode}, expected 16-bit greyscale")
    arr = np.asarray(im)
    if arr.dtype != np.uint16:
        if arr.min() < 0 or arr.max() > 65535:
            raise DataError(f"{path}: depth values out of the uint16 range")
        arr = arr.astype(np.uint16)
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
