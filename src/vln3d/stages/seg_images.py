"""seg_images: a viewpoint's 18 colour images decoded, in segment's view order (per viewpoint).

What ``train_segmenter`` learns from beside ``segment``'s label maps: (18, H, W, 3) uint8 RGB at
the cameras' image size, view k = ``view_index(camera, yaw)`` as in ``segment.labels``. Stored
zstd-compressed (lossless: the decoded pixels, so the JPEG decoder's output is the content).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.data.images import read_color
from vln3d.data.layout import CAMERAS, YAWS, color_name
from vln3d.pipeline import Compressed, Partition, Source, Stage
from vln3d.stages.sources import colour_images


@dataclass(frozen=True)
class Params:
    """No settings: the images as they are on disk, at the cameras' size."""


def seg_images(rgb: Mapping[str, Path], image_size: np.ndarray, p: Params, partition: Partition) -> dict[str, object]:
    """The 18 images (18, H, W, 3) uint8, in the order of ``segment.labels``."""
    w, h = (int(v) for v in image_size)
    vp = partition.viewpoint
    names = [color_name(vp, c, y) for c in range(CAMERAS) for y in range(YAWS)]
    return {"rgb": np.stack([read_color(rgb[n], (w, h)) for n in names])}


STAGE = Stage(
    "seg_images", seg_images, version="1", per="viewpoint", params=Params,
    inputs={"image_size": "cameras.image_size"},
    sources={"rgb": Source(colour_images, "18 colour images")},
    outputs={"rgb": Compressed(np.uint8, ndim=4)},
    code=("vln3d.data.images",),
    portable=True,  # libjpeg-turbo's accurate integer DCT: the same pixels with or without SIMD (vln3d.data.images)
)
