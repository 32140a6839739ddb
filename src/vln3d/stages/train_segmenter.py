"""train_segmenter: a SegFormer learned from the scans' own renders and mesh labels (per="all").

Issue 31, item 1: what the paper took from an ADE20K-pretrained segmenter, learned here. Inputs:
every viewpoint's ``seg_images.rgb`` and ``segment.labels`` (run with ``segmenter: mesh``, the
ground truth). Training views are those of the scans not in ``val_scans`` (or, when it is empty,
of the viewpoints not held out by a hash of their id, ``val_fraction``); the held-out views are
scored. Outputs: ``weights`` (safetensors), ``config`` (the transformers config and the image
size) and ``metrics`` (per-class IoU, mIoU and pixel accuracy on the held-out views and on up to
``eval_views`` training views, and the loss curve). ``pipeline export segmenter --out DIR``
writes the ``save_pretrained`` folder that ``segment.segmenter: hf`` loads unchanged
(``segment.model_dir: DIR``). Resumable: checkpoints go to the unit's work folder.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from vln3d.models.seg_training import SegformerSize
from vln3d.models.view_training import split_units
from vln3d.pipeline import Blob, Group, Json, Stage


@dataclass(frozen=True)
class Params:
    seed: int = 0
    steps: int = 2000
    batch_size: int = 8  # views per step
    lr: float = 6e-4  # SegFormer's AdamW rate (6e-5) is for a pretrained encoder; from scratch, higher
    weight_decay: float = 0.01
    val_scans: tuple[str, ...] = ()
    val_fraction: float = 0.2  # when val_scans is empty: held-out viewpoints by a hash of their id
    eval_every: int = 500
    eval_views: int = 360  # training views scored at each evaluation (the first, by unit id)
    checkpoint_every: int = 100
    model: SegformerSize = field(default_factory=SegformerSize)
    # as pretrain's: 1 thread keeps the weights bit-reproducible; auto: CUDA when available
    threads: int = field(default=1, metadata={"key": False})
    device: str = field(default="auto", metadata={"key": False})


def train_segmenter(images: Mapping, maps: Mapping, p: Params, workdir: Path) -> dict[str, object]:
    """Train the SegFormer on the training views; score it on the held-out ones."""
    import torch
    from safetensors.torch import save

    from vln3d.devices import resolve_device, torch_threads
    from vln3d.models.seg_training import ade_names, build_model, evaluate, gather, train
    from vln3d.progress import Progress
    from vln3d.runtime import compute_note

    train_ids, val_ids = split_units(sorted(maps), p.val_scans, p.val_fraction, "seg", "train_segmenter")
    with torch_threads(p.threads):
        torch.manual_seed(p.seed)
        names = ade_names()
        device = resolve_device(p.device, "train_segmenter.device")
        compute_note(device, "fp32", False)
        views, held = gather(images, maps, train_ids), gather(images, maps, val_ids)
        seen = dataclasses.replace(views, images=views.images[:p.eval_views], labels=views.labels[:p.eval_views])
        model = build_model(p.model, names).to(device)

        scored: dict[int, dict] = {}  # step -> the full scores of that evaluation

        def on_eval(step: int) -> dict[str, object]:
            scored[step] = {"val": evaluate(model, held, p.batch_size, names),
                            "train": evaluate(model, seen, p.batch_size, names)}
            return {f"{name}_{k}": v for name, split in scored[step].items() for k, v in split.items()
                    if k in ("miou", "pixel_acc")}

        progress = Progress("segmenter", p.steps, unit="step")
        curve = train(model, views, p.steps, p.batch_size, p.lr, p.weight_decay, p.seed, workdir,
                      p.checkpoint_every, on_eval, p.eval_every, progress)
        progress.close()
        if p.steps not in scored:  # resumed past the last step (or eval_every 0): not evaluated here yet
            model.eval()
            on_eval(p.steps)
        final = scored[p.steps]
    h, w = views.images.shape[1:3]
    config = {"model": json.loads(model.config.to_json_string(use_diff=False)), "image_size": [int(h), int(w)]}
    metrics = {"final": final, "curve": curve, "train_views": len(views.images), "val_views": len(held.images),
               "train_viewpoints": len(train_ids), "val_viewpoints": len(val_ids),
               "val_scans": sorted({i.split("/", 1)[0] for i in val_ids}), "runtime": {"device": device.type}}
    return {"weights": save({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}),
            "config": config, "metrics": metrics}


STAGE = Stage(
    "train_segmenter", train_segmenter, version="1", per="all", params=Params,
    inputs={"images": Group("seg_images", ("rgb",)), "maps": Group("segment", ("labels",))},
    outputs={"weights": Blob("safetensors"), "config": Json(), "metrics": Json()},
    resumable=True,
    code=("vln3d.models.seg_training",),
    portable=False,  # float training in torch: same-machine deterministic
)
