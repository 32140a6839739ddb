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
    return engine("study.yaml", region_query.VARIANTS[name], tmp_path / "s", tmp_path / "m").params["pretrain"]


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
