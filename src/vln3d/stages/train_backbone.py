"""train_backbone: an RGB backbone learned from the scans' own views (per="all").

Issue 31, item 2: what the paper's RGB branch took from ImageNet, learned here
(:mod:`vln3d.models.tagger`): a ResNet (random initialisation) and a linear head trained to say
which ADE20K classes each training view shows, from ``seg_images.rgb`` and the mesh oracle's
``segment.labels``. Training views are those of the scans not in ``val_scans`` (or, when it is
empty, of the viewpoints not held out by a hash of their id, ``val_fraction``); held-out views
are scored (mAP, micro F1). Outputs: ``weights`` (the backbone alone, torchvision's parameter
names: what ``rgb_extract.weights`` loads), ``head`` (the classifier, for scoring) and
``metrics``. ``pipeline export backbone --out FILE.safetensors`` writes the backbone file.
Resumable: checkpoints go to the unit's work folder.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from vln3d.models.view_training import split_units
from vln3d.pipeline import Blob, Group, Json, Stage


@dataclass(frozen=True)
class Params:
    seed: int = 0
    backbone: str = "resnet18"  # resnet18 / 34 / 50 / 101 / 152 (vln3d.models.resnet)
    steps: int = 1000
    batch_size: int = 32  # views per step
    input_size: int = 112  # views resized to this square, as rgb_extract.input_size (0: their own size)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    min_fraction: float = 0.01  # a class is "in" a view when it covers this much of its labelled pixels
    val_scans: tuple[str, ...] = ()
    val_fraction: float = 0.2  # when val_scans is empty: held-out viewpoints by a hash of their id
    eval_every: int = 250
    eval_views: int = 360  # training views scored at each evaluation (the first, by unit id)
    checkpoint_every: int = 50
    threads: int = field(default=1, metadata={"key": False})
    device: str = field(default="auto", metadata={"key": False})


def train_backbone(images: Mapping, maps: Mapping, p: Params, workdir: Path) -> dict[str, object]:
    """Train the backbone and its multi-label head on the training views; score the held-out ones."""
    import dataclasses

    import torch
    from safetensors.torch import save

    from vln3d.devices import resolve_device, torch_threads
    from vln3d.models.seg_training import ade_names, gather
    from vln3d.models.tagger import Tagger, evaluate, presence, scores, train
    from vln3d.progress import Progress
    from vln3d.runtime import compute_note

    train_ids, val_ids = split_units(sorted(maps), p.val_scans, p.val_fraction, "rgb", "train_backbone")
    with torch_threads(p.threads):
        torch.manual_seed(p.seed)
        names = ade_names()
        device = resolve_device(p.device, "train_backbone.device")
        compute_note(device, "fp32", False)
        views, held = gather(images, maps, train_ids), gather(images, maps, val_ids)
        y_train, y_held = presence(views.labels, p.min_fraction), presence(held.labels, p.min_fraction)
        seen = dataclasses.replace(views, images=views.images[:p.eval_views], labels=views.labels[:p.eval_views])
        model = Tagger(p.backbone).to(device)
        scored: dict[int, dict] = {}

        def on_eval(step: int) -> dict[str, object]:
            scored[step] = {"val": evaluate(model, held, y_held, p.batch_size, names, p.input_size),
                            "train": evaluate(model, seen, y_train[:p.eval_views], p.batch_size, names,
                                              p.input_size)}
            return {f"{name}_{k}": v for name, split in scored[step].items() for k, v in split.items()
                    if k in ("map", "f1")}

        progress = Progress("backbone", p.steps, unit="step")
        curve = train(model, views, y_train, p.steps, p.batch_size, p.lr, p.weight_decay, p.seed, workdir,
                      p.checkpoint_every, on_eval, p.eval_every, progress, p.input_size)
        progress.close()
        if p.steps not in scored:  # resumed past the last step (or eval_every 0)
            model.eval()
            on_eval(p.steps)
    # the reference a ranking must beat: every held-out view given the training frequency of each class
    prior = scores(y_train.mean(0, keepdims=True).repeat(len(y_held), 0), y_held, names)
    metrics = {"final": scored[p.steps], "curve": curve, "train_views": len(views.images),
               "val_views": len(held.images), "train_viewpoints": len(train_ids), "val_viewpoints": len(val_ids),
               "val_scans": sorted({i.split("/", 1)[0] for i in val_ids}), "feature_dim": model.backbone.dim,
               "input_size": p.input_size,
               "class_prior": {k: prior[k] for k in ("map", "classes")},
               "positives_per_view": round(float(y_train.sum(1).mean()), 3), "runtime": {"device": device.type}}

    def blob(module: torch.nn.Module) -> bytes:
        return save({k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()})

    return {"weights": blob(model.backbone), "head": blob(model.head), "metrics": metrics}


STAGE = Stage(
    "train_backbone", train_backbone, version="1", per="all", params=Params,
    inputs={"images": Group("seg_images", ("rgb",)), "maps": Group("segment", ("labels",))},
    outputs={"weights": Blob("safetensors"), "head": Blob("safetensors"), "metrics": Json()},
    resumable=True,
    code=("vln3d.models.tagger", "vln3d.models.resnet", "vln3d.models.seg_training"),
    portable=False,  # float training in torch: same-machine deterministic
)
