"""An RGB backbone learned from the pipeline's own views: which ADE20K classes does a view show?

Issue 31, item 2. The paper's RGB branch reads ResNet-152 features pretrained on ImageNet, where
the network learned what things look like from image labels. None can be fetched here, so a
ResNet of :mod:`vln3d.models.resnet` (random initialisation, torchvision's parameter names) is
taught the same kind of semantics from the scans' own colour images: multi-label prediction of
the classes a view shows (a class counts when it covers at least ``min_fraction`` of the view's
labelled pixels), binary cross-entropy over the 150 ADE20K classes, a linear head on the pooled
feature. The head is thrown away; the backbone is saved as a checkpoint that
``rgb_extract.weights`` loads unchanged, and the pixels go in as
:func:`vln3d.models.resnet.view_features` gives them (scaled to [0, 1], resized to ``size`` x
``size`` with antialiasing, ImageNet mean and std: train at ``rgb_extract.input_size``).

Scored on held-out views: mean average precision over the classes that occur there (and do not
fill every view), and micro-averaged F1 at probability 0.5.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vln3d.models.resnet import MEAN, STD, ResNet
from vln3d.models.seg_training import NUM_CLASSES, VOID, Views
from vln3d.models.view_training import train_loop
from vln3d.progress import Progress


class Tagger(nn.Module):
    """A ResNet backbone and a linear multi-label head on its pooled feature."""

    def __init__(self, backbone: str) -> None:
        super().__init__()
        self.backbone = ResNet(backbone)
        self.head = nn.Linear(self.backbone.dim, NUM_CLASSES)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised images (n, 3, H, W) -> class logits (n, 150)."""
        return self.head(self.backbone(x))


def presence(labels: np.ndarray, min_fraction: float) -> np.ndarray:
    """(n, H, W) label maps -> (n, 150) float32: 1 where a class covers at least ``min_fraction``
    of the view's non-void pixels (and at least one pixel)."""
    out = np.zeros((len(labels), NUM_CLASSES), np.float32)
    for i, lab in enumerate(labels):
        counts = np.bincount(lab[lab != VOID].ravel().astype(np.int64), minlength=NUM_CLASSES)[:NUM_CLASSES]
        total = counts.sum()
        if total:
            out[i] = (counts >= max(1.0, min_fraction * total)).astype(np.float32)
    return out


def normalised(images: np.ndarray, device: torch.device, size: int = 0) -> torch.Tensor:
    """(n, H, W, 3) uint8 -> (n, 3, size, size) float32 on ``device`` (0: the images' own size), as
    ``view_features`` feeds the backbone (the uint8 pixels are moved, then scaled there)."""
    x = torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float() / 255.0
    if size:
        x = nn.functional.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    mean = torch.tensor(MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def train(model: Tagger, views: Views, targets: np.ndarray, steps: int, batch_size: int, lr: float,
          weight_decay: float, seed: int, workdir: Path, checkpoint_every: int,
          on_eval: Callable[[int], dict[str, Any]] | None = None, eval_every: int = 0,
          progress: Progress | None = None, size: int = 0) -> list[dict[str, Any]]:
    """Train for ``steps`` on random batches of ``views`` (each flipped left-right with
    probability 1/2, resized to ``size``) against ``targets`` (n, 150), resuming from
    ``workdir``'s checkpoint; returns the curve (:func:`vln3d.models.view_training.train_loop`)."""
    device = next(model.parameters()).device

    def step_loss(pick: np.ndarray, flip: np.ndarray) -> torch.Tensor:
        images = np.where(flip[:, None, None, None], views.images[pick][:, :, ::-1], views.images[pick])
        target = torch.from_numpy(targets[pick]).to(device)
        return nn.functional.binary_cross_entropy_with_logits(model(normalised(images, device, size)), target)

    return train_loop(model, len(views.images), step_loss, steps, batch_size, lr, weight_decay, seed, workdir,
                      checkpoint_every, "tagger.safetensors", on_eval, eval_every, progress)


def predict(model: Tagger, images: np.ndarray, batch_size: int, size: int = 0) -> np.ndarray:
    """(n, 150) float32 class probabilities (images resized to ``size``)."""
    device = next(model.parameters()).device
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch_size):
            out.append(torch.sigmoid(model(normalised(images[i:i + batch_size], device, size))).cpu().numpy())
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, NUM_CLASSES), np.float32)


def average_precision(scores: np.ndarray, truth: np.ndarray) -> float:
    """Average precision of one class: the mean, over its positives, of the precision at their
    rank (scores sorted high to low; ties kept in input order)."""
    order = np.argsort(-scores, kind="stable")
    hits = truth[order] > 0.5
    if not hits.any():
        raise ValueError("average precision needs at least one positive")
    precision = np.cumsum(hits) / np.arange(1, len(hits) + 1)
    return float(precision[hits].mean())


def scores(probs: np.ndarray, truth: np.ndarray, class_names: tuple[str, ...]) -> dict[str, Any]:
    """mAP over the classes with positives and negatives in ``truth``, per-class AP, and micro F1
    at probability 0.5."""
    pos = truth.sum(0)
    scored = np.flatnonzero((pos > 0) & (pos < len(truth)))
    per_class = {class_names[c]: round(average_precision(probs[:, c], truth[:, c]), 4) for c in scored}
    pred = probs >= 0.5
    tp = float((pred & (truth > 0.5)).sum())
    denom = float(pred.sum() + (truth > 0.5).sum())
    return {"map": round(float(np.mean(list(per_class.values()))), 4) if per_class else None,
            "f1": round(2 * tp / denom, 4) if denom else None, "classes": len(per_class), "views": len(truth),
            "per_class_ap": per_class}


def evaluate(model: Tagger, views: Views, targets: np.ndarray, batch_size: int, class_names: tuple[str, ...],
             size: int = 0) -> dict[str, Any]:
    """:func:`scores` of ``model`` on ``views`` (resized to ``size``)."""
    return scores(predict(model, views.images, batch_size, size), targets, class_names)
