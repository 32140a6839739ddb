"""A semantic-segmentation model learned from the pipeline's own renders and labels.

A transformers SegFormer (random initialisation, no download) trained with per-pixel cross
entropy on the training viewpoints' colour images against their label maps (ADE20K train ids,
255 void, as ``segment`` writes them), then scored on held-out views: per-class IoU and mIoU as
mmsegmentation counts them (one confusion matrix over all the held-out pixels; a class's IoU
is TP / (TP + FP + FN), mIoU the mean over the classes with a non-empty union).

The pixels go in as ``SegformerImageProcessor`` gives them at inference (rescaled to [0, 1],
normalised with ImageNet's mean and std, at the images' own size), so the checkpoint that
``export_pretrained`` writes is what ``segment.segmenter: hf`` loads and runs unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.models.view_training import train_loop
from vln3d.progress import Progress

NUM_CLASSES = 150
VOID = 255
# what SegformerImageProcessor does by default (do_rescale, do_normalize): ImageNet statistics
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class SegformerSize:
    """The network's size; the defaults are SegFormer-B0's (3.7 M parameters)."""

    hidden_sizes: tuple[int, ...] = (32, 64, 160, 256)
    depths: tuple[int, ...] = (2, 2, 2, 2)
    num_attention_heads: tuple[int, ...] = (1, 2, 5, 8)
    decoder_hidden_size: int = 256


@dataclass
class Views:
    """Images (n, H, W, 3) uint8 and their label maps (n, H, W) uint8, one row per camera view."""

    images: np.ndarray
    labels: np.ndarray


def build_model(size: SegformerSize, class_names: Sequence[str]) -> Any:
    """A randomly initialised 150-class SegFormer (``class_names``: the ADE20K names, in id2label)."""
    import transformers as tf

    id2label = {i: name for i, name in enumerate(class_names)}
    cfg = tf.SegformerConfig(num_labels=NUM_CLASSES, id2label=id2label, label2id={v: k for k, v in id2label.items()},
                             hidden_sizes=list(size.hidden_sizes), depths=list(size.depths),
                             num_attention_heads=list(size.num_attention_heads),
                             decoder_hidden_size=size.decoder_hidden_size, semantic_loss_ignore_index=VOID)
    return tf.SegformerForSemanticSegmentation(cfg)


def pixel_values(images: np.ndarray, device: Any) -> Any:
    """(n, H, W, 3) uint8 -> (n, 3, H, W) float32 on ``device``, normalised as
    SegformerImageProcessor does (the uint8 pixels are moved, then scaled there)."""
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def train(model: Any, views: Views, steps: int, batch_size: int, lr: float, weight_decay: float, seed: int,
          workdir: Path, checkpoint_every: int, on_eval: Callable[[int], dict[str, Any]] | None = None,
          eval_every: int = 0, progress: Progress | None = None) -> list[dict[str, Any]]:
    """Train for ``steps`` on random batches of ``views`` (each flipped left-right with
    probability 1/2), resuming from ``workdir``'s checkpoint; returns the curve
    (:func:`vln3d.models.view_training.train_loop`)."""
    import torch

    device = next(model.parameters()).device

    def step_loss(pick: np.ndarray, flip: np.ndarray) -> Any:
        images, labels = views.images[pick], views.labels[pick]
        images = np.where(flip[:, None, None, None], images[:, :, ::-1], images)
        labels = np.where(flip[:, None, None], labels[:, :, ::-1], labels)
        return model(pixel_values=pixel_values(images, device),
                     labels=torch.from_numpy(np.ascontiguousarray(labels)).long().to(device)).loss

    return train_loop(model, len(views.images), step_loss, steps, batch_size, lr, weight_decay, seed, workdir,
                      checkpoint_every, "segmenter.safetensors", on_eval, eval_every, progress)


def predict(model: Any, images: np.ndarray, batch_size: int) -> np.ndarray:
    """uint8 (n, H, W) labels: logits upsampled bilinearly to the image size, then argmax (what
    :class:`vln3d.models.segmenters.HfSegmenter` does)."""
    import torch

    device = next(model.parameters()).device
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch_size):
            logits = model(pixel_values=pixel_values(images[i:i + batch_size], device)).logits
            up = torch.nn.functional.interpolate(logits, size=images.shape[1:3], mode="bilinear", align_corners=False)
            out.append(up.argmax(1).to("cpu").numpy().astype(np.uint8))
    return np.concatenate(out) if out else np.zeros((0, *images.shape[1:3]), np.uint8)


def confusion(truth: np.ndarray, pred: np.ndarray, num_classes: int = NUM_CLASSES) -> np.ndarray:
    """(C, C) int64 counts, rows the true class, columns the predicted one; void pixels left out."""
    t, p = np.asarray(truth).ravel().astype(np.int64), np.asarray(pred).ravel().astype(np.int64)
    keep = t != VOID
    p = np.where(p < num_classes, p, num_classes - 1)  # never out of range (a model predicts 0..149)
    return np.bincount(t[keep] * num_classes + p[keep], minlength=num_classes * num_classes).reshape(
        num_classes, num_classes)


def iou_scores(conf: np.ndarray, class_names: Sequence[str]) -> dict[str, Any]:
    """Per-class IoU (classes whose union is not empty), their mean (mIoU), and pixel accuracy
    (None where there is nothing to count: JSON has no NaN)."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - tp
    present = np.flatnonzero(union > 0)
    per_class = {class_names[c]: round(float(tp[c] / union[c]), 4) for c in present}
    total = conf.sum()
    return {"miou": round(float(np.mean([tp[c] / union[c] for c in present])), 4) if len(present) else None,
            "pixel_acc": round(float(tp.sum() / total), 4) if total else None,
            "pixels": int(total), "classes": len(present), "per_class_iou": per_class}


def evaluate(model: Any, views: Views, batch_size: int, class_names: Sequence[str]) -> dict[str, Any]:
    """IoU scores of ``model`` on ``views`` (one confusion matrix over all their pixels)."""
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for i in range(0, len(views.images), 64):  # bounded memory: predictions of 64 views at a time
        conf += confusion(views.labels[i:i + 64], predict(model, views.images[i:i + 64], batch_size))
    return iou_scores(conf, class_names)


def gather(rgb: Mapping[str, Mapping[str, Any]], labels: Mapping[str, Mapping[str, Any]], ids: Sequence[str]) -> Views:
    """The views of viewpoints ``ids`` (unit ids ``scan/viewpoint``) from the stage's grouped
    inputs (``{unit: {"rgb": ...}}``, ``{unit: {"labels": ...}}``): images and label maps."""
    if not ids:
        return Views(np.zeros((0, 1, 1, 3), np.uint8), np.zeros((0, 1, 1), np.uint8))
    images = np.concatenate([np.asarray(rgb[i]["rgb"]) for i in ids])
    maps = np.concatenate([np.asarray(labels[i]["labels"]) for i in ids])
    if images.shape[:3] != maps.shape:
        raise ValueError(f"images {images.shape[:3]} and label maps {maps.shape} differ: the same cameras.image_size "
                         "for segment and seg_images")
    return Views(images, maps)


def ade_names() -> tuple[str, ...]:
    """The 150 ADE20K class names, by train id."""
    from vln3d.data.categories import ade20k_classes

    return tuple(c.name for c in ade20k_classes())


def export_pretrained(config: Mapping[str, Any], weights: Path, out: Path) -> None:
    """A ``save_pretrained`` folder at ``out`` (config.json, model.safetensors and the image
    processor's preprocessor_config.json) from a ``train_segmenter`` unit's outputs."""
    import transformers as tf
    from safetensors.torch import load_file

    cfg = tf.SegformerConfig.from_dict(dict(config["model"]))
    model = tf.SegformerForSemanticSegmentation(cfg)
    model.load_state_dict(load_file(str(weights)))
    model.save_pretrained(out)
    h, w = config["image_size"]
    tf.SegformerImageProcessor(size={"height": int(h), "width": int(w)}, image_mean=list(MEAN),
                               image_std=list(STD)).save_pretrained(out)
