"""Image decoding goes through OpenCV and gives Pillow's pixels; broken files are refused, named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import SHARED_DATA, SKIP_NO_SHARED
from vln3d.data.images import read_color, read_depth, write_color, write_depth
from vln3d.errors import DataError

REAL_VIEWS = SHARED_DATA / "matterport" / "sample" / "envdrop_semantic_views" / "17DRP5sb8fy"


def _pillow(path: Path) -> np.ndarray:
    im = Image.open(path)
    return np.asarray(im.convert("RGB") if im.mode != "I;16" else im)


def test_synthetic_images_decode_to_pillows_pixels(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    depth = rng.integers(0, 65536, (64, 80), dtype=np.uint16)
    write_color(tmp_path / "c.jpg", rgb)
    write_depth(tmp_path / "d.png", depth)
    got = read_color(tmp_path / "c.jpg", (80, 64))
    assert got.dtype == np.uint8 and got.shape == (64, 80, 3)
    np.testing.assert_array_equal(got, _pillow(tmp_path / "c.jpg"))  # RGB order, the same IDCT
    np.testing.assert_array_equal(read_depth(tmp_path / "d.png"), depth)  # lossless


def test_real_matterport_views_decode_to_pillows_pixels() -> None:
    if not REAL_VIEWS.is_dir():
        pytest.skip(SKIP_NO_SHARED)
    files = sorted(REAL_VIEWS.glob("*_rgb/*.jpg"))
    assert len(files) == 36
    for f in files:
        np.testing.assert_array_equal(read_color(f), _pillow(f), err_msg=str(f))


def test_broken_images_are_refused_naming_the_file(tmp_path: Path) -> None:
    write_color(tmp_path / "c.jpg", np.zeros((32, 48, 3), np.uint8))
    write_depth(tmp_path / "d.png", np.zeros((32, 48), np.uint16))
    data = (tmp_path / "c.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[:-2])  # only the end-of-image marker missing
    with pytest.raises(DataError, match=r"unreadable image .*cut.jpg: not a complete JPEG or PNG"):
        read_color(tmp_path / "cut.jpg")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DataError, match=r"empty\.png"):
        read_depth(tmp_path / "empty.png")
    with pytest.raises(DataError, match=r"missing image .*nope\.jpg"):
        read_color(tmp_path / "nope.jpg")
    with pytest.raises(DataError, match=r"d.png: colour image is 1-channel 16-bit, expected 8-bit RGB"):
        read_color(tmp_path / "d.png")
    with pytest.raises(DataError, match=r"c.jpg: depth image is 3-channel 8-bit, expected 16-bit greyscale"):
        read_depth(tmp_path / "c.jpg")
    with pytest.raises(DataError, match=r"image is 48x32, expected 64x48"):
        read_color(tmp_path / "c.jpg", (64, 48))
