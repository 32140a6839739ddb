"""What the two learners of camera views share (the segmenter, :mod:`vln3d.models.seg_training`,
and the RGB backbone, :mod:`vln3d.models.tagger`): which viewpoints are held out, and the
minibatch loop — AdamW, random batches with left-right flips, resumable checkpoints, evaluations
on the way, progress.

The batch of step t comes from rng([seed, t]) (the views, then their flips) and torch's seed
from (seed, t), so a run resumed from its last checkpoint continues exactly as one never stopped.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.checkpoint import load_checkpoint, save_checkpoint
from vln3d.progress import Progress


def held_out(unit: str, val_scans: Sequence[str], val_fraction: float, salt: str) -> bool:
    """Whether the viewpoint ``unit`` (``scan/viewpoint``) is held out: its scan is in
    ``val_scans``, or (when that is empty) a hash of ``salt`` and its id falls below ``val_fraction``."""
    scan = unit.split("/", 1)[0]
    if val_scans:
        return scan in val_scans
    h = int.from_bytes(hashlib.sha256(f"{salt}:{unit}".encode()).digest()[:8], "little") / 2**64
    return h < val_fraction


def split_units(ids: Sequence[str], val_scans: Sequence[str], val_fraction: float, salt: str,
                stage: str) -> tuple[list[str], list[str]]:
    """(training ids, held-out ids); a ValueError naming ``stage`` when either is empty."""
    train = [i for i in ids if not held_out(i, val_scans, val_fraction, salt)]
    val = [i for i in ids if held_out(i, val_scans, val_fraction, salt)]
    if not train or not val:
        raise ValueError(f"{stage}: {len(train)} training and {len(val)} held-out viewpoints; both are needed "
                         "(val_scans: scans of this dataset; or val_fraction)")
    return train, val


def train_loop(model: Any, count: int, step_loss: Callable[[np.ndarray, np.ndarray], Any], steps: int,
               batch_size: int, lr: float, weight_decay: float, seed: int, workdir: Path, checkpoint_every: int,
               checkpoint: str, on_eval: Callable[[int], dict[str, Any]] | None = None, eval_every: int = 0,
               progress: Progress | None = None) -> list[dict[str, Any]]:
    """Train ``model`` for ``steps``: each step draws ``batch_size`` of the ``count`` views and
    their flips (bool per view), and ``step_loss(pick, flip)`` gives the loss; resumes from
    ``workdir / checkpoint``; returns the curve (loss per step, and ``on_eval``'s scores every
    ``eval_every`` steps and at the last)."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    state = load_checkpoint(workdir, model, opt, checkpoint)
    start, curve = (state["step"], state["curve"]) if state else (0, [])
    if progress is not None and start:
        progress.update("cached", start)
    model.train()
    for step in range(start, steps):
        torch.manual_seed(seed * 1_000_003 + step)
        rng = np.random.default_rng([seed, step])
        pick = rng.choice(count, size=min(batch_size, count), replace=False)
        flip = rng.random(len(pick)) < 0.5
        loss = step_loss(pick, flip)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{checkpoint.split('.')[0]} loss is {float(loss)} at step {step + 1}: "
                                     "lower the learning rate")
        opt.zero_grad()
        loss.backward()
        opt.step()
        point: dict[str, Any] = {"step": step + 1, "loss": round(float(loss.detach()), 5)}
        if on_eval is not None and eval_every and ((step + 1) % eval_every == 0 or step + 1 == steps):
            model.eval()
            point.update(on_eval(step + 1))
            model.train()
        curve.append(point)
        if progress is not None:
            progress.track(point)
            progress.update("ok")
        if (step + 1) % checkpoint_every == 0 or step + 1 == steps:
            save_checkpoint(workdir, model, opt, checkpoint, {"step": step + 1, "curve": curve})
    return curve
