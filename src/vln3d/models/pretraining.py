"""The region-query pretraining loop: encoder + head, AdamW, checkpoints in a work folder.

Deterministic and resumable: the batch of step t is drawn from rng([seed, t]), so a run resumed
from its last checkpoint (weights, optimizer state and step, written atomically) continues
exactly where it stopped.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vln3d.checkpoint import load_checkpoint, save_checkpoint
from vln3d.devices import autocast
from vln3d.distributed import is_main, shard, share_weighted, wrap
from vln3d.models.augment import AugmentParams, augment
from vln3d.models.box_head import BoxPoolHead, dense_targets
from vln3d.models.encoder import EncoderConfig, SemanticEncoder
from vln3d.models.region_query import HeadConfig, RegionQueryHead, tokens
from vln3d.models.voxels import sparse_batch
from vln3d.progress import Progress


class RegionQueryModel(nn.Module):
    """F_sem encoder + region-query head (the paper's attention head or the box-pooling head)."""

    def __init__(self, enc: EncoderConfig, head: HeadConfig) -> None:
        super().__init__()
        if head.dim != enc.out_channels:
            raise ValueError(f"head.dim {head.dim} must equal encoder.out_channels {enc.out_channels}")
        if head.kind not in ("attention", "box"):
            raise ValueError(f"head.kind {head.kind!r}: use 'attention' or 'box'")
        self.encoder = SemanticEncoder(enc)
        self.kind = head.kind
        if head.kind == "attention":
            self.head = RegionQueryHead(head)
        else:
            self.head = BoxPoolHead(head.dim, head.num_classes, enc.out_xy, head.decode_xy, head.decode_z,
                                    head.decode_width, head.pool)
        self.skip_stage = head.skip_stage if head.kind == "box" else -1
        if self.skip_stage >= 0:
            if not 0 <= self.skip_stage < len(enc.widths):
                raise ValueError(f"head.skip_stage {self.skip_stage}: the encoder has stages 0..{len(enc.widths) - 1}")
            ch, size = self.encoder.stage_shape(self.skip_stage)
            if size != (head.decode_xy, head.decode_xy, head.decode_z):
                raise ValueError(f"head.skip_stage {self.skip_stage} is {size}, not the map's "
                                 f"{(head.decode_xy, head.decode_xy, head.decode_z)}: change decode_xy / decode_z")
            self.head.add_skip(ch)
        self.fold = head.kind == "box" and enc.fold_stage >= 0
        if self.fold:
            size = self.encoder.stage_shape(enc.fold_stage)[1]
            if size != (head.decode_xy, head.decode_xy, head.decode_z):
                raise ValueError(f"encoder.fold_stage {enc.fold_stage} is {size}, not the box head's map "
                                 f"{(head.decode_xy, head.decode_xy, head.decode_z)}: change decode_xy / decode_z")
            self.head.add_unfold(enc.fold_channels)
        self.use_skip = self.skip_stage >= 0  # False: answer from F_sem alone (evaluation of F_sem)

    @property
    def device(self) -> torch.device:
        """Where the model's parameters are; inputs are moved there."""
        return self.encoder.head.weight.device

    def encode(self, grids: Sequence[Mapping[str, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(F_sem, the skip stage's dense features or None)."""
        coords, feats = sparse_batch(grids, self.encoder.cfg.in_channels)
        dev = self.device
        return self.encoder.features(torch.from_numpy(coords).to(dev), torch.from_numpy(feats).to(dev), len(grids),
                                     self.skip_stage)

    def f_sem(self, grids: Sequence[Mapping[str, np.ndarray]]) -> torch.Tensor:
        return self.encode(grids)[0]

    def forward(self, grids: Sequence[Mapping[str, np.ndarray]], queries: torch.Tensor) -> torch.Tensor:
        """Two-way answer logits (B, Q, 2) for query rows (B, Q, 7)."""
        f_sem, skip = self.encode(grids)
        return self.answer(f_sem, queries.to(f_sem.device), skip if self.use_skip else None)[0]

    def answer(self, f_sem: torch.Tensor, queries: torch.Tensor, skip: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(answer logits, the box head's decoded map or None)."""
        grid = tuple(self.encoder.cfg.grid)
        if self.kind == "attention":
            return self.head(tokens(f_sem), queries, grid), None
        maps = self.head.decode(f_sem, skip, self.encoder.unfold(f_sem) if self.fold else None)
        return self.head.pool(maps, queries, grid), maps

    def loss(self, grids: Sequence[Mapping[str, np.ndarray]], queries: torch.Tensor, labels: torch.Tensor,
             mask: torch.Tensor, dense_weight: float = 0.0, dense_pos_weight: float = 0.0,
             fsem_weight: float = 1.0) -> torch.Tensor:
        """Cross-entropy on the queries, plus ``dense_weight`` x the box head's per-map-cell loss
        (binary cross-entropy with positives weighted ``dense_pos_weight``; 0 = balanced).
        With a skip stage, both the full head and the F_sem-only path are trained (the same
        losses on each, the latter weighted ``fsem_weight``), so F_sem has to carry what it can
        on its own."""
        f_sem, skip = self.encode(grids)
        dev = f_sem.device
        queries, labels, mask = queries.to(dev), labels.to(dev), mask.to(dev)
        paths = [(None, 1.0)] if skip is None else [(skip, 1.0), (None, fsem_weight)]
        loss = torch.zeros((), device=dev)
        target = None
        for s, weight in paths:
            if weight <= 0:
                continue
            part = torch.zeros((), device=dev)
            logits, maps = self.answer(f_sem, queries, s)
            part = part + nn.functional.cross_entropy(logits[mask], labels[mask])
            if dense_weight > 0:
                if maps is None:
                    raise ValueError("pretrain.dense_weight needs head.kind: box")
                if target is None:
                    target = dense_targets(grids, maps.shape[1], tuple(maps.shape[2:])).to(dev)
                if dense_pos_weight > 0:
                    dense = nn.functional.binary_cross_entropy_with_logits(
                        maps, target, pos_weight=torch.tensor(dense_pos_weight, device=dev))
                else:
                    dense = balanced_bce(maps, target)
                part = part + dense_weight * dense
            loss = loss + weight * part
        return loss


def balanced_bce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy with positives and negatives weighted equally (positives are rare)."""
    per = nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pos = target > 0.5
    parts = [per[m].mean() for m in (pos, ~pos) if bool(m.any())]
    return torch.stack(parts).mean()


def pad_queries(qs: Sequence[np.ndarray], labels: Sequence[np.ndarray]) -> tuple[torch.Tensor, ...]:
    n = max((len(q) for q in qs), default=0)
    # host staging buffers: the model moves them to its device
    Q = torch.zeros((len(qs), max(n, 1), 7), dtype=torch.long, device="cpu")
    L = torch.zeros((len(qs), max(n, 1)), dtype=torch.long, device="cpu")
    M = torch.zeros((len(qs), max(n, 1)), dtype=torch.bool, device="cpu")
    for i, (q, lab) in enumerate(zip(qs, labels, strict=True)):
        Q[i, : len(q)] = torch.from_numpy(np.asarray(q).astype(np.int64))
        L[i, : len(q)] = torch.from_numpy(np.asarray(lab).astype(np.int64))
        M[i, : len(q)] = True
    return Q, L, M


def balanced_accuracy(pred: np.ndarray, label: np.ndarray) -> tuple[float, float]:
    """(accuracy, balanced accuracy = mean of the true-positive and true-negative rates)."""
    if len(label) == 0:
        return float("nan"), float("nan")
    acc = float(np.mean(pred == label))
    rates = [float(np.mean(pred[label == v] == v)) for v in (0, 1) if np.any(label == v)]
    return acc, float(np.mean(rates))


@dataclass
class Batch:
    grids: list
    queries: list
    labels: list


def evaluate(model: RegionQueryModel, items: Sequence[tuple[Mapping, np.ndarray, np.ndarray]],
             batch_size: int = 4, precision: str = "fp32") -> dict[str, float]:
    """Accuracy and balanced accuracy over (grid, queries, labels) items, no augmentation."""
    model.eval()
    preds, labs = [], []
    with torch.no_grad(), autocast(model.device, precision):
        for i in range(0, len(items), batch_size):
            chunk = [it for it in items[i:i + batch_size] if len(it[1])]
            if not chunk:
                continue
            Q, L, M = pad_queries([c[1] for c in chunk], [c[2] for c in chunk])
            logits = model([c[0] for c in chunk], Q)
            preds.append(logits.argmax(-1)[M.to(logits.device)].cpu().numpy())
            labs.append(L[M].numpy())
    model.train()
    if not preds:
        return {"acc": float("nan"), "bacc": float("nan"), "n": 0}
    acc, bacc = balanced_accuracy(np.concatenate(preds), np.concatenate(labs))
    return {"acc": round(acc, 4), "bacc": round(bacc, 4), "n": int(sum(len(x) for x in labs))}


def train(model: RegionQueryModel, draw: Callable[[np.random.Generator], Batch], steps: int, lr: float,
          weight_decay: float, seed: int, workdir: Path, checkpoint_every: int,
          on_eval: Callable[[int], dict[str, Any]] | None = None, eval_every: int = 0,
          log: Callable[[int, float], None] | None = None, progress: Progress | None = None,
          loss_args: Mapping[str, float] | None = None, precision: str = "fp32") -> list[dict[str, Any]]:
    """Train for ``steps``, resuming from ``workdir`` if a checkpoint is there; returns the curve.
    ``loss_args`` go to :meth:`RegionQueryModel.loss` (dense_weight, dense_pos_weight, fsem_weight).
    ``precision`` bf16: each step's forward under autocast (vln3d.devices).
    A non-finite loss stops the run with an error naming the step (its last checkpoint stays)."""
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    state = load_checkpoint(workdir, model, opt, "model.safetensors")
    start, curve = (state["step"], state["curve"]) if state else (0, [])
    main = is_main()
    if progress is not None and start:
        progress.update("cached", start)
    model.train()
    run = wrap(model)  # DistributedDataParallel in a process group (vln3d.distributed)
    for step in range(start, steps):
        torch.manual_seed(seed * 1_000_003 + step)
        b = draw(np.random.default_rng([seed, step]))
        b = Batch(shard(b.grids), shard(b.queries), shard(b.labels))  # this rank's share (all of it in one process)
        with autocast(model.device, precision):
            loss, value = run(functools.partial(_step_loss, model, b, loss_args or {}))
        if not torch.isfinite(loss):
            last = start_of(step, checkpoint_every)
            raise FloatingPointError(f"training loss is {float(loss)} at step {step + 1}: lower the learning rate "
                                     f"(a rerun resumes from the checkpoint of step {last})")
        opt.zero_grad()
        loss.backward()
        opt.step()
        point: dict[str, Any] = {"step": step + 1, "loss": round(value, 5)}
        if main and on_eval is not None and eval_every and ((step + 1) % eval_every == 0 or step + 1 == steps):
            point.update(on_eval(step + 1))
        curve.append(point)
        if main and log is not None:
            log(step + 1, value)
        if progress is not None:
            progress.track(point)
            progress.update("ok")
        if main and ((step + 1) % checkpoint_every == 0 or step + 1 == steps):
            save_checkpoint(workdir, model, opt, "model.safetensors", {"step": step + 1, "curve": curve})
    return curve


def _step_loss(model: RegionQueryModel, b: Batch, loss_args: Mapping[str, float]) -> tuple[torch.Tensor, float]:
    """The rank's loss, weighted by its share of the batch's queries so that the ranks' averaged
    gradient is (up to the balanced weighting within each share) the whole batch's; and the
    global loss value. In one process: the loss and its value."""
    Q, L, M = pad_queries(b.queries, b.labels)
    return share_weighted(model.loss(b.grids, Q, L, M, **loss_args), sum(len(q) for q in b.queries))


def start_of(step: int, every: int) -> int:
    """The step of the last checkpoint written before 0-based ``step``."""
    return step // every * every


def augmented(grid: Mapping, queries: np.ndarray, rng: np.random.Generator, p: AugmentParams | None):
    """``augment`` when ``p`` is given; else the inputs unchanged (labels None: keep the stored ones)."""
    if p is None:
        return grid, queries, None
    return augment(grid, queries, rng, p)
