"""`inspect --png` pictures of segment, sample_queries, encode, train_segmenter and train_backbone units.

Attached to the stages by the built-in pipelines (``vln3d.stages``), not by the stage modules,
so a picture added or changed never touches a stage's code digest. Each takes the unit's
outputs, its params and the file to write, as every stage view does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vln3d.colours import distinct_colours
from vln3d.data.categories import ade20k_classes, ade20k_palette


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _palette(present: list[int]) -> dict[int, np.ndarray]:
    base = ade20k_palette() / 255.0
    colours = distinct_colours([base[c] if c < len(base) else (0.5, 0.5, 0.5) for c in present])
    return dict(zip(present, colours, strict=True))


def segment_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    """The 18 label maps of one viewpoint (3 camera heights x 6 headings), in the ADE20K palette,
    with a legend of the classes by pixels."""
    from matplotlib.patches import Patch

    plt = _plt()
    labels = np.asarray(outputs["labels"])
    classes, counts = np.unique(labels, return_counts=True)
    present = [int(c) for c in classes[np.argsort(-counts)]][:20]
    pal = _palette(present)
    lut = np.full((256, 3), 0.5)
    for c, colour in pal.items():
        lut[c] = colour
    rows, cols = 3, int(np.ceil(len(labels) / 3))
    fig, axes = plt.subplots(rows, cols, figsize=(2.0 * cols + 2.2, 2.0 * rows * labels.shape[1] / labels.shape[2]
                                                  + 0.8), dpi=100, squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i < len(labels):
            ax.imshow(lut[labels[i]], interpolation="nearest")
            ax.set_title(f"camera {i // cols}, view {i % cols}", fontsize=7)
    names = ade20k_classes()
    fig.legend([Patch(color=pal[c]) for c in present], [names[c].name for c in present], loc="center right",
               fontsize=7, frameon=False, title="class (by pixels)", title_fontsize=7)
    fig.text(0.01, 0.01, f"segment ({getattr(params, 'segmenter', '?')}): each image's ADE20K class per pixel, "
             "in the ADE20K palette (near-identical colours replaced); rows: the 3 cameras, columns: the headings.",
             fontsize=7)
    fig.tight_layout(rect=(0, 0.04, 0.83, 1))
    fig.savefig(path)
    plt.close(fig)


def queries_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    """One viewpoint's region queries seen from above: each box's footprint on the voxel grid,
    green where the class is inside, red where it is not; paper-style and matched side by side."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 5.2), dpi=100)
    for ax, name in zip(axes, ("paper", "matched"), strict=True):
        boxes, labels = np.asarray(outputs[name]), np.asarray(outputs[f"{name}_labels"])
        for (x1, y1, _, x2, y2, _, _), yes in zip(boxes, labels, strict=True):
            ax.add_patch(plt.Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, lw=0.6,
                                       color="tab:green" if yes else "tab:red", alpha=0.6))
        grid = max([128, *(int(b[3]) for b in boxes), *(int(b[4]) for b in boxes)])
        ax.set_xlim(0, grid)
        ax.set_ylim(0, grid)
        ax.set_aspect("equal")
        ax.set_xlabel("x (voxel cells)")
        ax.set_ylabel("y (voxel cells)")
        ax.set_title(f"{name}: {len(boxes)} queries, {int(labels.sum())} positive", fontsize=10)
    fig.text(0.01, 0.01, "Region queries 'is class c inside this box?' as box footprints over the viewpoint's "
             "grid (centre = the viewpoint): green, the class is inside (positive); red, it is not.", fontsize=8)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def encode_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    """F_sem of a scan's viewpoints: each token's L2 norm on the 4 x 4 grid (world-aligned, x
    right, y up, centred on the viewpoint), for the first viewpoints and their mean."""
    plt = _plt()
    feats = np.asarray(outputs["features"], np.float32)
    vps = outputs["index"]["viewpoints"]
    n = int(np.sqrt(feats.shape[1]))
    norms = np.linalg.norm(feats, axis=2).reshape(len(feats), n, n)  # token t = (ix, iy) = (t // n, t % n)
    show = list(range(min(5, len(feats))))
    fig, axes = plt.subplots(1, len(show) + 1, figsize=(2.4 * (len(show) + 1) + 1.2, 3.4), dpi=100, squeeze=False,
                             layout="constrained")
    vmax = float(norms.max()) if norms.size else 1.0
    panels = [(f"viewpoint {vps[i][:8]}", norms[i]) for i in show] + [(f"mean of {len(feats)}", norms.mean(0))]
    for k, (ax, (title, grid)) in enumerate(zip(axes[0], panels, strict=True)):
        im = ax.imshow(grid.T, origin="lower", cmap="viridis", vmin=0.0, vmax=vmax, extent=(-8, 8, -8, 8))
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (m)")
        if k == 0:
            ax.set_ylabel("y (m)")
    fig.colorbar(im, ax=list(axes[0]), shrink=0.8, label="token L2 norm")
    fig.suptitle(f"encode: F_sem's {n * n} tokens per viewpoint as a {n} x {n} grid over +-8 m (world axes, centred on "
                 "the viewpoint); colour = the token's L2 norm", fontsize=9)
    fig.savefig(path)
    plt.close(fig)


def _learner_png(curve: list[dict[str, Any]], loss_label: str, score: str, score_label: str,
                 per_class: dict[str, float], bar_label: str, caption: str, path: Path,
                 reference: tuple[float, str] | None = None) -> None:
    """A view learner's picture: its loss and held-out / training ``score`` over the steps
    (``val_<score>``, ``train_<score>``), and its held-out per-class scores at the end."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2), dpi=100, gridspec_kw={"width_ratios": [1, 1.3]})
    a.plot([c["step"] for c in curve], [c["loss"] for c in curve], lw=0.7, color="tab:blue", label="training loss")
    a.set_xlabel("step")
    a.set_ylabel(loss_label)
    r = a.twinx()
    evals = [c for c in curve if c.get(f"val_{score}") is not None]
    for split, colour, where in (("val", "tab:red", "held-out scans"), ("train", "tab:green", "training views")):
        r.plot([c["step"] for c in evals], [c[f"{split}_{score}"] for c in evals], marker="o", color=colour,
               label=f"{score_label}, {where}")
    if reference is not None:
        r.axhline(reference[0], ls=":", color="0.4", label=reference[1])
    r.set_ylabel(f"{score_label} (fraction)")
    r.set_ylim(0, 1)
    lines = a.get_lines() + r.get_lines()
    a.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="upper right")
    a.set_title("training", fontsize=10)
    per = sorted(per_class.items(), key=lambda kv: -kv[1])
    b.barh([k for k, _ in per][::-1], [v for _, v in per][::-1], color="tab:red")
    b.set_xlim(0, 1)
    b.set_xlabel(bar_label)
    b.tick_params(axis="y", labelsize=6)
    b.set_title(f"per class ({len(per)} scored)", fontsize=10)
    fig.text(0.01, 0.01, caption, fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def segmenter_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    """train_segmenter: its loss and mIoU (held-out and training views) over the steps, and the
    held-out per-class IoU at the end."""
    m = outputs["metrics"]
    final = m["final"]["val"]
    _learner_png(m["curve"], "per-pixel cross entropy (nats)", "miou", "mIoU", final["per_class_iou"],
                 "IoU on the held-out scans' views (classes with pixels or predictions)",
                 f"train_segmenter: a SegFormer learned from {m['train_views']} views of the training scans' "
                 f"mesh labels; held out: {', '.join(m['val_scans'])} ({m['val_views']} views): mIoU {final['miou']}, "
                 f"pixel accuracy {final['pixel_acc']} (mIoU over classes with a non-empty union).", path)


def backbone_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    """train_backbone: its loss and mAP (held-out and training views) over the steps, and the
    held-out per-class average precision at the end."""
    m = outputs["metrics"]
    final, prior = m["final"]["val"], m["class_prior"]["map"]
    _learner_png(m["curve"], "binary cross entropy per class (nats)", "map", "mAP", final["per_class_ap"],
                 "average precision on the held-out scans' views (classes in some, not all, views)",
                 f"train_backbone: a ResNet taught which ADE20K classes each of {m['train_views']} training views "
                 f"shows (mesh labels); held out: {', '.join(m['val_scans'])} ({m['val_views']} views): mAP "
                 f"{final['map']} (class prior {prior}), micro F1 {final['f1']}.", path,
                 None if prior is None else (prior, "class prior, held-out"))


VIEWS = {"segment": {"png": segment_png}, "sample_queries": {"png": queries_png}, "encode": {"png": encode_png},
         "train_segmenter": {"png": segmenter_png}, "train_backbone": {"png": backbone_png}}
