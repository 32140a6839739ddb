"""Matterport category tables and the ADE20K class list, shipped in ``vln3d/resources``."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np


@dataclass(frozen=True)
class Ade20kClass:
    train_id: int  # 0..149, the model's output channel
    name: str
    rgb: tuple[int, int, int]


def _text(name: str) -> str:
    return resources.files("vln3d.resources").joinpath(name).read_text()


@cache
def ade20k_classes() -> tuple[Ade20kClass, ...]:
    """The 150 ADE20K classes in train-id order, with the standard palette."""
    rows = csv.DictReader(_text("ade20k_150_id2label.csv").splitlines())
    out = tuple(Ade20kClass(int(r["train_id"]), r["short_name"], (int(r["r"]), int(r["g"]), int(r["b"])))
                for r in rows)
    assert [c.train_id for c in out] == list(range(150))
    return out


@cache
def ade20k_index() -> dict[str, int]:
    return {c.name: c.train_id for c in ade20k_classes()}


def ade20k_palette() -> np.ndarray:
    """(150, 3) uint8 colours by train id."""
    return np.array([c.rgb for c in ade20k_classes()], dtype=np.uint8)


@cache
def matterport_categories() -> dict[int, dict[str, str]]:
    """category_mapping.tsv rows by ``index`` (the house_segmentations category_id)."""
    rows = csv.DictReader(_text("category_mapping.tsv").splitlines(), delimiter="\t")
    return {int(r["index"]): dict(r) for r in rows}


@cache
def matterport_category_index() -> dict[str, int]:
    """raw_category name -> index (the first index where a name repeats)."""
    out: dict[str, int] = {}
    for idx, row in sorted(matterport_categories().items()):
        out.setdefault(row["raw_category"], idx)
    return out


@cache
def mpcat40() -> tuple[tuple[int, str, str], ...]:
    """(mpcat40index, name, hex colour) rows."""
    rows = csv.DictReader(_text("mpcat40.tsv").splitlines(), delimiter="\t")
    return tuple((int(r["mpcat40index"]), r["mpcat40"], r["hex"]) for r in rows)
