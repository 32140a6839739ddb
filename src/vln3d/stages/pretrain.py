"""pretrain: the sparse 3D encoder trained on region queries (per="all").

Training viewpoints are every viewpoint not held out; held-out viewpoints are those of
``val_scans`` or, when it is empty, a ``val_fraction`` of viewpoints chosen by a hash of their
id. Outputs: ``weights`` (safetensors of encoder + head), ``config`` (their configs, so
``encode`` rebuilds the same network) and ``metrics`` (accuracy and balanced
accuracy on train and held-out viewpoints, on paper-style and matched queries, plus the loss
curve). Resumable: checkpoints go to the unit's work folder, so a killed run continues from its
last checkpoint. TensorBoard event files go to ``workdir/logs``, which the engine keeps under
``<store>/logs/pretrain@all-<12 hex of the key>/`` (they hold wall times, so they are logs, not
content-addressed outputs).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vln3d.distributed import DistParams, is_main, launch
from vln3d.models.augment import AugmentParams
from vln3d.models.configs import EncoderConfig, HeadConfig
from vln3d.models.voxels import GRID_KEYS, grids_of
from vln3d.pipeline import Blob, Group, Json, Stage


@dataclass(frozen=True)
class Params:
    seed: int = 0
    steps: int = 200  # the demo's: held-out accuracy rises above chance (configs/paper.yaml trains for real)
    batch_size: int = 4  # viewpoints per step
    queries_per_viewpoint: int = 64
    lr: float = 1e-3  # the paper: 4e-5 (configs/paper.yaml)
    weight_decay: float = 0.01
    train_on: Literal["paper", "matched", "both"] = "paper"
    dense_weight: float = 0.0  # box head only: weight of the per-map-cell presence loss
    dense_pos_weight: float = 0.0  # its weight on present cells (0 = positives and negatives balanced)
    fsem_weight: float = 1.0  # box head with a skip stage: weight of the F_sem-only path's losses
    baselines: bool = True  # also fit and score the non-encoder baselines on the same held-out queries
    val_fraction: float = 0.35  # the demo's scan: 5 of its 19 viewpoints held out
    val_scans: tuple[str, ...] = ()
    checkpoint_every: int = 50
    eval_every: int = 50
    augment: bool = True
    augmentation: AugmentParams = field(default_factory=AugmentParams)
    encoder: EncoderConfig = field(default_factory=lambda: EncoderConfig(widths=(16, 32, 64, 64, 128)))
    head: HeadConfig = field(default_factory=lambda: HeadConfig(heads=64, hidden=256))
    # 1 keeps the weights bit-reproducible from run to run; more threads (0 = all cores) are
    # faster, but their parallel reductions can differ in the last bits between runs.
    threads: int = field(default=1, metadata={"key": False})
    # auto: CUDA when available; backend auto: spconv on CUDA when installed, else the pure-PyTorch
    # convolutions (the same weights either way, equal to float tolerance: not keyed, like threads)
    device: str = field(default="auto", metadata={"key": False})
    backend: Literal["auto", "torch", "spconv"] = field(default="auto", metadata={"key": False})
    # bf16 autocast and TF32 matmuls (vln3d.devices): they change the weights, keyed when set
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})
    # world_size > 1: data-parallel ranks on this machine (vln3d.distributed); keyed only when set
    distributed: DistParams = field(default_factory=DistParams, metadata={"key": "non_default"})


def held_out(pid: str, p: Params) -> bool:
    scan = pid.split("/", 1)[0]
    if p.val_scans:
        return scan in p.val_scans
    h = int.from_bytes(hashlib.sha256(f"{p.seed}:{pid}".encode()).digest()[:8], "little") / 2**64
    return h < p.val_fraction


def pretrain(grid: Mapping, paper: Mapping, paper_labels: Mapping, matched: Mapping, matched_labels: Mapping,
             p: Params, workdir: Path) -> dict[str, object]:
    """Train the encoder and region-query head; evaluate on train and held-out viewpoints."""
    from vln3d.devices import matmul_precision, torch_threads

    with torch_threads(p.threads), matmul_precision(p.tf32):
        return launch(_pretrain, p.distributed, workdir, grid, paper, paper_labels, matched, matched_labels, p,
                      workdir, device=p.device)


def _pretrain(grid, paper, paper_labels, matched, matched_labels, p: Params, workdir: Path) -> dict[str, object]:
    import torch
    from torch.utils.tensorboard import SummaryWriter

    from vln3d.devices import resolve_device
    from vln3d.models.pretraining import Batch, RegionQueryModel, augmented, evaluate, train
    from vln3d.progress import Progress
    from vln3d.runtime import compute_note

    torch.manual_seed(p.seed)
    ids = sorted(grid)
    grids = grids_of(grid, ids, p.encoder.grid)
    train_ids = [i for i in ids if not held_out(i, p)]
    val_ids = [i for i in ids if held_out(i, p)]
    if not train_ids:
        raise ValueError("no training viewpoints: lower val_fraction or change val_scans")
    q_train = {i: _select(paper, paper_labels, matched, matched_labels, i, p.train_on) for i in train_ids}
    device = resolve_device(p.device, "pretrain.device")
    model = RegionQueryModel(p.encoder, p.head).to(device)
    backend = model.encoder.use_backend(p.backend, "pretrain.backend", training=True)
    compute_note(device, p.precision, p.tf32, backend=backend)
    aug = p.augmentation if p.augment else None

    def draw(rng: np.random.Generator) -> Batch:
        batch = Batch([], [], [])
        for i in rng.choice(train_ids, size=min(p.batch_size, len(train_ids)), replace=False):
            q, lab = q_train[i]
            pick = rng.permutation(len(q))[: p.queries_per_viewpoint]
            g, q2, lab2 = augmented(grids[i], q[pick], rng, aug)
            batch.grids.append(g)
            batch.queries.append(q2)
            batch.labels.append(lab[pick] if lab2 is None else lab2)
        return batch

    def items(which: list[str], kind: str):
        src = (paper, paper_labels) if kind == "paper" else (matched, matched_labels)
        return [(grids[i], np.asarray(src[0][i]), np.asarray(src[1][i])) for i in which]

    def on_eval(step: int) -> dict[str, object]:
        out = {}
        for split, which in (("train", train_ids[:64]), ("val", val_ids)):
            for kind in ("paper", "matched"):
                out[f"{split}_{kind}"] = evaluate(model, items(which, kind), p.batch_size, p.precision)
        if model.skip_stage >= 0:  # the same held-out queries answered from F_sem alone
            model.use_skip = False
            try:
                for kind in ("paper", "matched"):
                    out[f"val_{kind}_fsem"] = evaluate(model, items(val_ids, kind), p.batch_size, p.precision)
            finally:
                model.use_skip = True
        return out

    loss_args = {"dense_weight": p.dense_weight, "dense_pos_weight": p.dense_pos_weight, "fsem_weight": p.fsem_weight}
    if not is_main():  # another rank: train, and leave evaluation and outputs to rank 0
        train(model, draw, p.steps, p.lr, p.weight_decay, p.seed, workdir, p.checkpoint_every, loss_args=loss_args,
              precision=p.precision)
        return {}
    writer = SummaryWriter(str(workdir / "logs" / "tensorboard"))
    progress = Progress("pretrain", p.steps, unit="step")
    try:
        curve = train(model, draw, p.steps, p.lr, p.weight_decay, p.seed, workdir, p.checkpoint_every,
                      on_eval, p.eval_every, log=lambda s, v: writer.add_scalar("loss/train", v, s),
                      progress=progress, loss_args=loss_args, precision=p.precision)
        progress.close()
        final = {k: v for k, v in curve[-1].items() if k not in ("step", "loss")}
        for name, m in final.items():
            writer.add_scalar(f"bacc/{name}", m["bacc"], p.steps)
    finally:
        writer.close()
    from safetensors.torch import save

    metrics = {"final": final, "curve": curve, "train_viewpoints": len(train_ids), "val_viewpoints": len(val_ids),
               "runtime": {"device": device.type, "backend": backend}}  # what computed it (not keyed)
    if p.baselines and val_ids:
        from vln3d.models.baselines import all_baselines

        metrics["baselines"] = {f"val_{kind}": all_baselines(items(train_ids, kind), items(val_ids, kind), p.seed)
                                for kind in ("paper", "matched")}
    config = {"encoder": p.encoder.record(), "head": dataclasses.asdict(p.head)}
    return {"weights": save({k: v.cpu() for k, v in model.state_dict().items()}), "config": config,
            "metrics": metrics}


def _select(paper, paper_labels, matched, matched_labels, i: str, which: str):
    parts = []
    if which in ("paper", "both"):
        parts.append((np.asarray(paper[i]), np.asarray(paper_labels[i])))
    if which in ("matched", "both"):
        parts.append((np.asarray(matched[i]), np.asarray(matched_labels[i])))
    return np.concatenate([q for q, _ in parts]), np.concatenate([lab for _, lab in parts])


def _png(outputs: dict, params: Params, path: Path) -> None:
    from vln3d.viz.curves import training_png

    training_png(outputs["metrics"], path)


STAGE = Stage(
    "pretrain", pretrain, version="2", per="all", params=Params,
    inputs={"grid": Group("voxelize", GRID_KEYS),
            **{k: f"sample_queries.{k}" for k in ("paper", "paper_labels", "matched", "matched_labels")}},
    outputs={"weights": Blob("safetensors"), "config": Json(), "metrics": Json()},
    views={"png": _png}, resumable=True,
    code=("vln3d.models.pretraining", "vln3d.models.encoder", "vln3d.models.region_query",
          "vln3d.models.sparse_conv", "vln3d.models.spconv_backend", "vln3d.models.augment", "vln3d.models.voxels",
          "vln3d.distributed"),
    portable=False,  # float training in torch: same-machine deterministic
)
