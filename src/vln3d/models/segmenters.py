"""Segmenters: RGB views -> ADE20K train ids (0..149; 255 = void), behind one call shape.

- :class:`MeshLabeler` — ground truth by ray casting the scan's house_segmentations mesh at
  each camera pose, categories mapped to ADE20K through the mapping table.
- :class:`HfSegmenter` — a ``transformers`` semantic-segmentation model from a local folder
  (UperNet/Swin as in the paper, SegFormer, Mask2Former...), batched, on the GPU when present.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from vln3d.data.geometry import pixel_rays_cam, rotate
from vln3d.data.mapping import VOID, category_lookup, map_categories, read_table
from vln3d.data.ply import read_ply
from vln3d.data.raycast import TriangleCaster
from vln3d.errors import DataError


class MeshLabeler:
    """Labels every pixel with the ADE20K class of the mesh face its ray hits first.

    Rays are cast by :class:`vln3d.data.raycast.TriangleCaster` (float64, no FMA or SIMD
    approximations; ties to the lowest face index), so the labels are the same bytes on every
    CPU — which Embree's hit order at coincident faces and edges was not."""

    def __init__(self, mesh_path: Path, table_path: Path) -> None:
        mesh = read_ply(mesh_path)
        if "category_id" not in mesh.face_data:
            raise DataError(f"{mesh_path}: the mesh has no per-face 'category_id'")
        self.face_labels = map_categories(mesh.face_data["category_id"], category_lookup(read_table(table_path)))
        try:
            self.caster = TriangleCaster(mesh.xyz, mesh.faces)
        except ValueError as e:
            raise DataError(f"{mesh_path}: {e}") from None

    def label(self, intrinsics: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> np.ndarray:
        """uint8 (H, W) labels for one camera (OpenGL camera-to-world, bottom-left origin)."""
        d = rotate(pixel_rays_cam(intrinsics, width, height).reshape(-1, 3), cam_to_world[:3, :3])
        _, prim = self.caster.cast(np.asarray(cam_to_world[:3, 3], dtype=np.float64), d)
        hit = prim >= 0
        out = np.full(len(prim), VOID, dtype=np.uint8)
        out[hit] = self.face_labels[prim[hit]]
        return out.reshape(height, width)


@functools.lru_cache(maxsize=2)
def mesh_labeler(mesh_path: Path, table_path: Path, stamp: tuple) -> MeshLabeler:
    """One labeler per mesh per process (a real house mesh takes seconds to load)."""
    return MeshLabeler(mesh_path, table_path)


class HfSegmenter:
    """A local transformers segmentation model whose 150 outputs are the ADE20K train ids."""

    def __init__(self, model_dir: Path, device: str = "auto", batch_size: int = 6) -> None:
        import torch
        import transformers as tf

        model_dir = Path(model_dir)
        if not (model_dir / "config.json").is_file():
            raise DataError(f"segment.model_dir: no transformers model at {model_dir} (config.json missing); "
                            "save one with save_pretrained() and give its folder")
        config = tf.AutoConfig.from_pretrained(model_dir, local_files_only=True)
        universal = config.model_type in ("mask2former", "maskformer", "oneformer")
        cls = tf.AutoModelForUniversalSegmentation if universal else tf.AutoModelForSemanticSegmentation
        self.model = cls.from_pretrained(model_dir, local_files_only=True).eval()
        self.processor = tf.AutoImageProcessor.from_pretrained(model_dir, local_files_only=True)
        labels = getattr(self.model.config, "num_labels", None)
        if labels != 150:
            raise DataError(f"{model_dir}: the model predicts {labels} classes; the ADE20K train-id "
                            "convention needs 150")
        from vln3d.devices import resolve_device

        self.device = resolve_device(device, "segment.device")
        self.model.to(self.device)
        self.batch_size = batch_size
        self._torch = torch

    def __call__(self, images: list[np.ndarray], precision: str = "fp32") -> np.ndarray:
        """uint8 (n, H, W) labels for RGB uint8 (H, W, 3) images (``precision`` bf16: the forward
        pass under autocast, vln3d.devices)."""
        from vln3d.devices import autocast

        out = []
        with self._torch.inference_mode(), autocast(self.device, precision):
            for i in range(0, len(images), self.batch_size):
                batch = images[i:i + self.batch_size]
                inputs = self.processor(images=batch, return_tensors="pt").to(self.device)
                outputs = self.model(**inputs)
                logits = getattr(outputs, "logits", None)
                if logits is not None and logits.ndim == 4:
                    # per-pixel classifiers (UperNet, SegFormer...): upsample logits, then argmax
                    # (what post_process_semantic_segmentation does, minus its slow PIL path)
                    maps = [self._torch.nn.functional.interpolate(
                        logits[j:j + 1], size=im.shape[:2], mode="bilinear", align_corners=False).argmax(1)[0]
                        for j, im in enumerate(batch)]
                else:  # mask classifiers (Mask2Former...): the processor knows how to combine them
                    maps = self.processor.post_process_semantic_segmentation(
                        outputs, target_sizes=[im.shape[:2] for im in batch])
                out += [m.to("cpu").numpy().astype(np.uint8) for m in maps]
        return np.stack(out)


@functools.lru_cache(maxsize=1)
def hf_segmenter(model_dir: Path, device: str, batch_size: int, stamp: tuple) -> HfSegmenter:
    return HfSegmenter(model_dir, device, batch_size)
