"""The head comparison of docs/results.md section 1 is fair: the paper's head (paper-head-fair) and
the box head (box-skip) get the same pretraining budget and data, and differ only in the head."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
import region_query  # studies/ is a folder of scripts, not a package
from common import engine


def _pretrain(name: str, tmp_path: Path):
    config, overrides = region_query.VARIANTS[name]
    return engine(config, overrides, tmp_path / "s", tmp_path / "m").params["pretrain"]


def test_the_two_heads_share_steps_widths_queries_and_schedule(tmp_path: Path) -> None:
    paper, box = _pretrain("paper-head-fair", tmp_path), _pretrain("box-skip", tmp_path)
    assert paper.head.kind == "attention" and box.head.kind == "box"
    same = ("steps", "batch_size", "queries_per_viewpoint", "lr", "weight_decay", "train_on", "val_scans",
            "val_fraction", "augment", "augmentation", "encoder", "seed")
    for f in same:
        assert getattr(paper, f) == getattr(box, f), f
    assert paper.train_on == "both" and paper.steps == 3000
    # what differs is the head and the losses only the box head's decoded map can take
    differ = {f.name for f in dataclasses.fields(paper) if getattr(paper, f.name) != getattr(box, f.name)}
    assert differ <= {"head", "dense_weight", "baselines"}, differ


def test_the_fold_differs_from_box_skip_only_in_where_the_1m_stage_goes(tmp_path: Path) -> None:
    """configs/fold.yaml (issue 31): box-skip's pretraining with the 1 m stage folded into F_sem
    instead of skipped past it; every other setting the same, so the two rows compare that alone."""
    fold, box = _pretrain("fold", tmp_path), _pretrain("box-skip", tmp_path)
    assert (fold.encoder.fold_stage, fold.encoder.fold_channels, fold.head.skip_stage) == (2, 16, -1)
    assert dataclasses.replace(fold.encoder, fold_stage=-1, fold_channels=0) == box.encoder
    assert dataclasses.replace(fold.head, skip_stage=box.head.skip_stage) == box.head
    differ = {f.name for f in dataclasses.fields(fold) if getattr(fold, f.name) != getattr(box, f.name)}
    assert differ == {"encoder", "head", "fsem_weight"}, differ  # fsem_weight: unused without a skip
