"""The portable PNG encoder and sin/cos: correct, and computed by fixed arithmetic."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from vln3d.data.png import encode_png
from vln3d.data.synthetic import trig


@pytest.mark.parametrize("image", [
    np.random.default_rng(0).integers(0, 65536, (37, 53)).astype(np.uint16),
    np.random.default_rng(1).integers(0, 256, (20, 11, 3)).astype(np.uint8),
    np.random.default_rng(2).integers(0, 256, (5, 9)).astype(np.uint8),
    np.zeros((1, 1), np.uint16),
])
def test_png_round_trips_through_pillow(image: np.ndarray) -> None:
    back = np.asarray(Image.open(io.BytesIO(encode_png(image))))
    assert back.shape == image.shape and np.array_equal(back.astype(image.dtype), image)


def test_png_bytes_are_a_function_of_the_pixels_only() -> None:
    a = np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)
    assert encode_png(a) == encode_png(a.copy(order="F"))
    smooth = (np.add.outer(np.arange(48), np.arange(64)) * 40).astype(np.uint16)
    assert len(encode_png(smooth)) < smooth.nbytes / 4  # the Sub filter + deflate do compress


def test_png_refuses_other_arrays() -> None:
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="empty"):
        encode_png(np.zeros((0, 4), np.uint8))


def test_sincos_matches_libm_to_an_ulp_or_two() -> None:
    xs = np.random.default_rng(0).uniform(-30, 30, 20000)
    for x in xs:
        s, c = trig.sincos(float(x))
        assert abs(s - math.sin(x)) <= 2.3e-16 and abs(c - math.cos(x)) <= 2.3e-16
    assert trig.sincos(0.0) == (0.0, 1.0) and trig.sin(math.pi / 2) == 1.0
    assert math.pi / 180 == trig.DEG
    with pytest.raises(ValueError):
        trig.sincos(float("nan"))
