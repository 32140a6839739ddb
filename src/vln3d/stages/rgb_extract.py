"""``rgb_extract`` (per viewpoint): the RGB branch's view features (the paper's section 3.4): the
36 discretised views resampled from the viewpoint's 18 undistorted colour images
(:func:`vln3d.models.views.render_views`), through a ResNet from a local checkpoint ->
``features`` (36, D) float32; ``rgb_features`` (:mod:`vln3d.stages.rgb_gather`) gathers them per
scan. The other way in is an R2R feature TSV (:mod:`vln3d.stages.rgb_tsv`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vln3d.data.layout import CAMERAS, YAWS, color_name, view_index
from vln3d.errors import DataError, SourceError
from vln3d.pipeline import Array, Json, Partition, Source, SourceContext, Stage
from vln3d.stages.sources import colour_images


@dataclass(frozen=True)
class ExtractParams:
    backbone: str = "resnet152"  # resnet18 / 34 / 50 / 101 / 152 (torchvision parameter names)
    # a local checkpoint (torchvision's resnet152-*.pth, or .safetensors): its content is keyed
    # as the source "weights", its path is not
    weights: str = field(default="", metadata={"key": False})
    view_width: int = 640  # the rendered views (the simulator's 640 x 480, VFOV 60)
    view_height: int = 480
    vfov: int = 60
    input_size: int = 224  # each view resized to this square for the backbone (0 = as rendered)
    threads: int = field(default=1, metadata={"key": False})
    # where the backbone runs (vln3d.devices): not keyed; bf16 / tf32 change features: keyed when set
    device: str = field(default="auto", metadata={"key": False})
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})


def _weights(part: Partition, p: ExtractParams, ctx: SourceContext) -> dict[str, Path]:
    path = Path(p.weights)
    if not p.weights or not path.is_file():
        raise SourceError(f"rgb_extract.weights {p.weights!r} is not a file: give a local {p.backbone} checkpoint "
                          "(torchvision .pth or .safetensors); nothing is downloaded")
    return {"backbone" + path.suffix: path}


def rgb_extract(intrinsics: np.ndarray, cam_to_vp: np.ndarray, images: Mapping[str, Path], weights: Mapping[str, Path],
                p: ExtractParams, partition: Partition) -> dict[str, object]:
    """The 36 views' pooled backbone features (36, D) float32 for one viewpoint, and the views'
    size and field of view (``view``)."""
    from vln3d.data.images import read_color
    from vln3d.devices import matmul_precision, resolve_device, torch_threads
    from vln3d.models.resnet import load_backbone, view_features
    from vln3d.models.views import render_views
    from vln3d.runtime import compute_note

    vp = partition.viewpoint
    imgs = [None] * (CAMERAS * YAWS)
    for c in range(CAMERAS):
        for y in range(YAWS):
            imgs[view_index(c, y)] = read_color(images[color_name(vp, c, y)])
    shapes = {im.shape for im in imgs}
    if len(shapes) != 1:
        raise DataError(f"{partition.id}: the 18 colour images differ in size {sorted(shapes)}")
    views = render_views(np.stack(imgs), intrinsics, cam_to_vp, p.view_width, p.view_height, p.vfov)
    (path,) = weights.values()
    device = resolve_device(p.device, "rgb_extract.device")
    compute_note(device, p.precision, p.tf32)
    with torch_threads(p.threads), matmul_precision(p.tf32):
        model = load_backbone(p.backbone, path)
        feats = view_features(model, views, p.input_size, device=device, precision=p.precision)
    return {"features": feats, "view": {"image_w": p.view_width, "image_h": p.view_height, "vfov": p.vfov}}


STAGE = Stage(
    "rgb_extract", rgb_extract, version="1", per="viewpoint", params=ExtractParams,
    inputs={"intrinsics": "cameras.intrinsics", "cam_to_vp": "cameras.cam_to_vp"},
    sources={"images": Source(colour_images, "18 colour images"),
             "weights": Source(_weights, "backbone checkpoint", shared=True)},
    outputs={"features": Array(np.float32, ndim=2), "view": Json()},
    code=("vln3d.models.views", "vln3d.models.resnet", "vln3d.data.images"),
    portable=False,  # a ResNet in torch float32: same-machine deterministic
)
