"""The learned RGB backbone of docs/results.md §5 (issue 31, item 2).

    python studies/backbone.py

configs/segmenter.yaml's ``train_backbone`` through the pipeline (cached; manifests/segmenter):
a ResNet-18 (random initialisation) taught which ADE20K classes each view of the study's 8
training scans shows, scored on its 2 held-out scans (mAP against the class prior). The file
``pipeline export backbone`` writes (here through the same command, into
``<store>/models/backbone-<key12>.safetensors``) is what ``rgb_extract.weights`` takes. Then the
control the issue keeps: the same linear probe (a logistic regression per class on the frozen
pooled features of the training views, scored on the held-out views) on this backbone's features
and on a randomly initialised ResNet-18's (``pipeline init-backbone --seed 0``, the ablation's
control). Writes docs/results/backbone.json and backbone.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from common import ROOT, engine, metrics, parser, print_kernel_note, run_stage, unit_seconds
from segmenter import labels_of

from vln3d.cli import main as cli
from vln3d.models.seg_training import ade_names, gather
from vln3d.pipeline.read import outputs, unit_record
from vln3d.viz.stage_views import backbone_png


def learned_backbone(store: Path) -> tuple[Path, dict]:
    """configs/segmenter.yaml's train_backbone (trained if not cached: about half an hour here),
    exported once per unit key: (the safetensors file, the unit's params)."""
    eng = engine("segmenter.yaml", [], store, ROOT / "manifests" / "segmenter")
    run_stage("backbone", eng, "train_backbone")
    _, rec = unit_record(eng, "train_backbone@*")
    path = store / "models" / f"backbone-{rec['key'].split(':')[1][:12]}.safetensors"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        if cli(["export", "backbone", "--config", str(ROOT / "configs" / "segmenter.yaml"), "--store", str(store),
                "--manifests", str(ROOT / "manifests" / "segmenter"), "--out", str(path)]) != 0:
            raise SystemExit("export backbone failed")
    return path, rec["params"]


def probe(train_x: np.ndarray, train_y: np.ndarray, val_x: np.ndarray, steps: int = 500) -> np.ndarray:
    """A logistic regression per class on standardised features (Adam, full batch, weight decay
    1e-3), fitted on the training views: held-out probabilities (n, 150)."""
    import torch

    torch.manual_seed(0)
    mu, sd = train_x.mean(0), train_x.std(0) + 1e-6
    x, v = torch.from_numpy((train_x - mu) / sd), torch.from_numpy((val_x - mu) / sd)
    y = torch.from_numpy(train_y)
    lin = torch.nn.Linear(x.shape[1], y.shape[1])
    opt = torch.optim.Adam(lin.parameters(), lr=1e-2, weight_decay=1e-3)
    for _ in range(steps):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(lin(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return torch.sigmoid(lin(v)).numpy()


def main() -> int:
    import torch

    from vln3d.models.resnet import load_backbone, view_features, write_random_checkpoint
    from vln3d.models.tagger import presence, scores

    args = parser(__doc__).parse_args()
    print_kernel_note()
    torch.set_num_threads(1)
    path, params = learned_backbone(args.store)
    eng = engine("segmenter.yaml", [], args.store, ROOT / "manifests" / "segmenter")
    m = metrics(eng, "train_backbone")
    seconds = unit_seconds(eng, "train_backbone")
    ids = sorted(part.id for part in eng.partitions(eng.pipeline.stage("segment")))
    images = {i: {"rgb": outputs(eng, f"seg_images@{i}")["rgb"]} for i in ids}
    maps = {i: {"labels": labels_of(eng, i)} for i in ids}
    held = [i for i in ids if i.split("/", 1)[0] in m["val_scans"]]
    train = [i for i in ids if i not in set(held)]
    views = {"train": gather(images, maps, train), "val": gather(images, maps, held)}
    ys = {k: presence(v.labels, params["min_fraction"]) for k, v in views.items()}
    random = args.store / "models" / "resnet18-random-seed0.safetensors"
    if not random.is_file():
        write_random_checkpoint("resnet18", 0, random)
    probes = {}
    for name, weights in (("learned (train_backbone)", path), ("random ResNet-18 (seed 0, the control)", random)):
        net = load_backbone(params["backbone"], weights)
        feats = {k: view_features(net, v.images, params["input_size"]) for k, v in views.items()}
        s = scores(probe(feats["train"], ys["train"], feats["val"]), ys["val"], ade_names())
        probes[name] = {k: s[k] for k in ("map", "f1", "classes", "views")}
    doc = {"command": "python studies/backbone.py", "config": "configs/segmenter.yaml",
           "train_backbone_seconds": seconds, "exported": path.name, "metrics": m,
           "linear_probe_on_frozen_features": probes}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "backbone.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    backbone_png({"metrics": m}, None, args.out / "backbone.png")
    val = m["final"]["val"]
    print(f"train_backbone: {m['train_views']} training views, held out {', '.join(m['val_scans'])} "
          f"({m['val_views']} views); {seconds / 60:.1f} min of CPU")
    print("| held-out views | mAP | micro F1 | classes |\n|---|---|---|---|\n"
          f"| train_backbone's own head | {val['map']} | {val['f1']} | {val['classes']} |\n"
          f"| class prior | {m['class_prior']['map']} | - | {m['class_prior']['classes']} |")
    for name, p in probes.items():
        print(f"| linear probe, {name} | {p['map']} | {p['f1']} | {p['classes']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
