"""The learned segmenter of docs/results.md §4 (issue 31, item 1).

    python studies/segmenter.py

configs/segmenter.yaml through the pipeline (cached; manifests/segmenter): ``train_segmenter``
learns a SegFormer-B0 from the mesh labels of the study's 8 training scans and scores it on its
2 held-out scans. Then the check that the checkpoint it exports is what a run uses: the folder
``pipeline export segmenter`` writes (here through the same function, into
``<store>/models/segmenter-<key>``) runs as ``segment.segmenter: hf`` on the held-out scans
(the default pipeline's segment stage, unchanged; manifests
``<store>/study-manifests/segment-learned``), and its labels are scored against the mesh
oracle's with the same counting. Writes docs/results/segmenter.json and segmenter.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from common import ROOT, engine, learned_segmenter, metrics, parser, print_kernel_note, unit_seconds

from vln3d.config import apply_overrides, load_config
from vln3d.models.seg_training import NUM_CLASSES, ade_names, confusion, iou_scores
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import unit_record
from vln3d.store.codecs import load_artifact
from vln3d.viz.stage_views import segmenter_png


def labels_of(eng: Engine, unit: str) -> np.ndarray:
    """A segment unit's label maps alone (its transient MCAP log, which reading every output
    would recompute, is left alone)."""
    _, rec = unit_record(eng, f"segment@{unit}")
    return np.asarray(load_artifact(eng.objects, rec["outputs"]["labels"]))


def through_hf(model_dir: Path, scans: list[str], store: Path) -> Engine:
    """The study's default pipeline with the learned segmenter, on the held-out scans only."""
    cfg = apply_overrides(load_config(str(ROOT / "configs" / "study.yaml")),
                          ["segment.segmenter=hf", f"segment.model_dir={model_dir}"])
    eng = Engine.from_config(cfg, store=str(store), manifests=str(store / "study-manifests" / "segment-learned"),
                             scans=scans)
    report = run(eng, stages=["segment"])
    if report.failures:
        raise SystemExit(f"segment (learned): {report.failures}")
    return eng


def main() -> int:
    args = parser(__doc__).parse_args()
    print_kernel_note()
    folder = learned_segmenter(args.store)
    eng = engine("segmenter.yaml", [], args.store, ROOT / "manifests" / "segmenter")
    m = metrics(eng, "train_segmenter")
    seconds = unit_seconds(eng, "train_segmenter")
    learned = through_hf(folder, m["val_scans"], args.store)
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    units = [p for p in learned.partitions(learned.pipeline.stage("segment")) if p.scan in m["val_scans"]]
    for part in units:
        conf += confusion(labels_of(eng, part.id), labels_of(learned, part.id))
    via_hf = iou_scores(conf, ade_names())
    doc = {"command": "python studies/segmenter.py", "config": "configs/segmenter.yaml",
           "train_segmenter_seconds": seconds, "metrics": m,
           "through_segment_hf": {"viewpoints": len(units), "miou": via_hf["miou"], "pixel_acc": via_hf["pixel_acc"],
                                  "per_class_iou": via_hf["per_class_iou"]}}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "segmenter.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    segmenter_png({"metrics": m}, None, args.out / "segmenter.png")
    val = m["final"]["val"]
    print(f"train_segmenter: {m['train_views']} training views, held out {', '.join(m['val_scans'])} "
          f"({m['val_views']} views); {seconds / 60:.1f} min of CPU")
    print(f"| held-out | mIoU | pixel accuracy | classes |\n|---|---|---|---|\n"
          f"| train_segmenter's own scoring | {val['miou']} | {val['pixel_acc']} | {val['classes']} |\n"
          f"| its export through segment.segmenter: hf ({len(units)} viewpoints) | {via_hf['miou']} | "
          f"{via_hf['pixel_acc']} | {via_hf['classes']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
