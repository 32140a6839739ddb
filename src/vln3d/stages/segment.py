"""segment: each of a viewpoint's 18 RGB views -> ADE20K train ids (uint8; 255 = void).

``segmenter: mesh`` is the ground-truth oracle (ray casting the scan's house_segmentations
mesh; categories mapped to ADE20K by ``mapping_table``); ``segmenter: hf`` runs a local
transformers model (the paper: Swin/UperNet trained on ADE20K). Label maps are stored losslessly
(zstd-compressed .npy, view index k = cam * 6 + yaw); an MCAP log holds per view the image,
the label map in the ADE20K palette and the camera pose, for Foxglove.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image

from vln3d.data.categories import ade20k_palette
from vln3d.data.conf import OPENGL_TO_OPENCV
from vln3d.data.images import read_color
from vln3d.data.layout import CAMERAS, VIEWS, YAWS, ScanLayout, color_name, view_index
from vln3d.data.mapping import default_table
from vln3d.data.png import encode_png
from vln3d.errors import SourceError
from vln3d.formats import foxglove
from vln3d.pipeline import Compressed, Mcap, McapLog, Partition, Source, SourceContext, Stage
from vln3d.stages.sources import colour_images


@dataclass(frozen=True)
class Params:
    segmenter: Literal["mesh", "hf"] = "mesh"
    # Paths are not keyed: the files they name are sources, keyed by content.
    # "" = the table shipped in vln3d/resources (also at configs/mappings/); or your own file
    mapping_table: str = field(default="", metadata={"key": False})
    model_dir: str = field(default="", metadata={"key": False})
    batch_size: int = field(default=6, metadata={"key": False})
    device: str = field(default="auto", metadata={"key": False})
    # the learned model's forward in bf16 (autocast) or with TF32 matmuls (vln3d.devices): they
    # can change labels, keyed when set; the mesh oracle runs no torch
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})
    mcap: bool = True
    mcap_max_width: int = 640


def _mesh(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    if p.segmenter != "mesh":
        return {}
    path = ScanLayout(ctx.data_root, part.scan).mesh_path
    table = Path(p.mapping_table) if p.mapping_table else default_table()
    if not table.is_file():
        raise SourceError(f"segment.mapping_table {str(table)!r} does not exist")
    return {f"house_segmentations/{path.name}": path, "mapping_table.tsv": table}


def _model(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    if p.segmenter != "hf":
        return {}
    root = Path(p.model_dir)
    want = ("segment.segmenter: hf needs segment.model_dir, the local folder of a transformers semantic-"
            "segmentation checkpoint with 150 ADE20K classes (config.json + weights; the paper: Swin/UperNet); "
            "nothing is downloaded")
    if not p.model_dir or not (root / "config.json").is_file():
        raise SourceError(f"segment.model_dir {p.model_dir!r} is not a folder with a config.json: {want}")
    try:
        labels = _num_labels(json.loads((root / "config.json").read_text()))
    except (OSError, ValueError) as e:
        raise SourceError(f"{root / 'config.json'}: not a readable model config ({e})") from None
    if labels != 150:
        raise SourceError(f"{root / 'config.json'}: the model has {labels} classes, not ADE20K's 150: {want}")
    return {str(f.relative_to(root)): f for f in sorted(root.rglob("*")) if f.is_file()}


def _num_labels(cfg: dict) -> int | None:
    if "id2label" in cfg:
        return len(cfg["id2label"])
    return cfg.get("num_labels")


def _stamp(paths: list[Path]) -> tuple:
    return tuple((str(q), q.stat().st_mtime_ns, q.stat().st_size) for q in paths)


def segment(mesh: Mapping[str, Path], model: Mapping[str, Path], rgb: Mapping[str, Path], intrinsics: np.ndarray,
            cam_to_vp: np.ndarray, origin: np.ndarray, image_size: np.ndarray, p: Params,
            partition: Partition) -> dict[str, object]:
    """Label maps (18, H, W) uint8 in ADE20K train ids (255 void) and a per-view MCAP log."""
    from vln3d.models.segmenters import mesh_labeler  # the caster: to compute only

    w, h = (int(v) for v in image_size)
    vp = partition.viewpoint
    names = [color_name(vp, c, y) for c in range(CAMERAS) for y in range(YAWS)]
    poses = np.array(cam_to_vp, dtype=np.float64)
    poses[:, :3, 3] += origin
    if p.segmenter != "mesh":
        return segment_batch([{"model": model, "rgb": rgb, "intrinsics": intrinsics, "cam_to_vp": cam_to_vp,
                               "image_size": image_size, "p": p, "partition": partition}])[0]
    mesh_path, table = mesh[next(k for k in mesh if k.startswith("house"))], mesh["mapping_table.tsv"]
    lab = mesh_labeler(mesh_path, table, _stamp([mesh_path, table]))
    labels = np.stack([lab.label(intrinsics[k], poses[k], w, h) for k in range(VIEWS)])
    return {"labels": labels, "log": _log(labels, rgb, names, intrinsics, cam_to_vp, p) if p.mcap else McapLog()}


def segment_batch(calls: list[dict]) -> list[dict[str, object]]:
    """Several viewpoints at once: their views through the learned model in shared forward passes
    (``batch_size`` images each, across viewpoints); the mesh oracle one viewpoint at a time."""
    from vln3d.devices import matmul_precision
    from vln3d.models.segmenters import hf_segmenter
    from vln3d.runtime import compute_note

    p = calls[0]["p"]
    sizes = {tuple(int(v) for v in kw["image_size"]) for kw in calls}
    if p.segmenter == "mesh":
        return [segment(**kw) for kw in calls]
    if len(sizes) > 1:  # one image size per forward pass
        return [segment_batch([kw])[0] for kw in calls]
    (w, h), = sizes
    seg = hf_segmenter(Path(p.model_dir), p.device, p.batch_size, _stamp(list(calls[0]["model"].values())))
    compute_note(seg.device, p.precision, p.tf32)
    names = [[color_name(kw["partition"].viewpoint, c, y) for c in range(CAMERAS) for y in range(YAWS)]
             for kw in calls]
    with matmul_precision(p.tf32):
        labels = seg([read_color(kw["rgb"][n], (w, h)) for kw, ns in zip(calls, names, strict=True) for n in ns],
                     p.precision)
    return [{"labels": labels[i * VIEWS:(i + 1) * VIEWS],
             "log": _log(labels[i * VIEWS:(i + 1) * VIEWS], kw["rgb"], names[i], kw["intrinsics"], kw["cam_to_vp"], p)
             if p.mcap else McapLog()}
            for i, kw in enumerate(calls)]


def _units_per_call(p: Params) -> int:
    """Viewpoints per call of the learned model: ``batch_size`` images, 18 a viewpoint (the oracle: 1)."""
    return -(-p.batch_size // VIEWS) if p.segmenter == "hf" else 1


def _png(img: np.ndarray) -> bytes:
    return encode_png(img)  # not Pillow's: its zlib-ng output may differ between CPUs


def _log(labels: np.ndarray, rgb: Mapping[str, Path], names: list[str], intrinsics: np.ndarray,
         cam_to_vp: np.ndarray, p: Params) -> McapLog:
    palette = np.vstack([ade20k_palette(), np.zeros((256 - 150, 3), np.uint8)])
    log = McapLog()
    for cam in range(CAMERAS):
        for yaw in range(YAWS):
            k = view_index(cam, yaw)
            t = k * 1_000_000_000
            frame = f"camera_{k:02d}"
            data = rgb[names[k]].read_bytes()
            img = Image.open(io.BytesIO(data))
            lab_img = palette[labels[k]]
            if img.width > p.mcap_max_width:
                size = (p.mcap_max_width, round(img.height * p.mcap_max_width / img.width))
                buf = io.BytesIO()
                img.convert("RGB").resize(size).save(buf, format="JPEG", quality=85)
                data = buf.getvalue()
                lab_img = np.asarray(Image.fromarray(lab_img).resize(size, Image.NEAREST))
            log.add(f"/{frame}/image", foxglove.COMPRESSED_IMAGE, foxglove.compressed_image(t, frame, data, "jpeg"), t)
            log.add(f"/{frame}/labels", foxglove.COMPRESSED_IMAGE,
                    foxglove.compressed_image(t, frame, _png(lab_img), "png"), t)
            log.add("/tf", foxglove.FRAME_TRANSFORM,
                    foxglove.frame_transform(t, "viewpoint", frame, cam_to_vp[k] @ OPENGL_TO_OPENCV), t)
    return log


def _portable(p: Params) -> bool:
    """The exact mesh oracle is bit-portable across CPUs; a learned segmenter (torch) is not."""
    return p.segmenter == "mesh"


STAGE = Stage(
    "segment", segment, version="2", per="viewpoint", params=Params,
    inputs={"intrinsics": "cameras.intrinsics", "cam_to_vp": "cameras.cam_to_vp", "origin": "cameras.origin",
            "image_size": "cameras.image_size"},
    sources={"mesh": Source(_mesh, "house_segmentations mesh + mapping table (mesh)"),
             "model": Source(_model, "model files (hf)", shared=True),
             "rgb": Source(colour_images, "18 colour images")},
    outputs={"labels": Compressed(np.uint8, ndim=3), "log": Mcap()},
    code=("vln3d.models.segmenters", "vln3d.data.mapping", "vln3d.data.ply", "vln3d.data.raycast", "vln3d.data.png",
          "vln3d.formats.foxglove"),
    portable=_portable,
    batch=segment_batch, batch_units=_units_per_call,
    # the Foxglove log (JPEG views and palette labels: ~1.5 MB a viewpoint at 1280 x 1024) is
    # recorded, not stored: `pipeline inspect segment@...` recomputes it; `--keep segment` stores it
    transient=("log",),
)
