"""Matterport categories -> ADE20K train ids through a mapping table (raw_category, then
category, then mpcat40; unmatched -> :data:`VOID`). The default table ships in
``vln3d/resources/matterport_to_ade20k.tsv`` (``configs/mappings/`` links to it)."""

from __future__ import annotations

import csv
from importlib import resources
from pathlib import Path

import numpy as np

from vln3d.data.categories import ade20k_index, matterport_categories
from vln3d.errors import DataError

VOID = 255  # label of pixels/points with no ADE20K class; ignored by the voxelizer
LEVELS = ("raw_category", "category", "mpcat40")


def default_table() -> Path:
    """The shipped mapping table."""
    return Path(str(resources.files("vln3d.resources").joinpath("matterport_to_ade20k.tsv")))


def read_table(path: Path) -> dict[str, dict[str, int]]:
    """level -> {name: ADE20K train id}; unknown levels or class names name the line."""
    try:
        lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    except OSError as e:
        raise DataError(f"cannot read the category mapping table {path}: {e}") from None
    ade = ade20k_index()
    out: dict[str, dict[str, int]] = {lv: {} for lv in LEVELS}
    for no, row in enumerate(csv.DictReader(lines, delimiter="\t"), start=2):
        level, name, cls = row.get("level"), row.get("name"), row.get("ade20k")
        if level not in out:
            raise DataError(f"{path}: row {no}: level {level!r} is not one of {LEVELS}")
        if cls not in ade:
            raise DataError(f"{path}: row {no}: {cls!r} is not an ADE20K class name")
        out[level][name] = ade[cls]
    return out


def category_lookup(table: dict[str, dict[str, int]]) -> np.ndarray:
    """uint8 array indexed by Matterport category_id (category_mapping.tsv index) -> ADE id;
    ids < 1 or unknown -> VOID."""
    cats = matterport_categories()
    lut = np.full(max(cats) + 1, VOID, dtype=np.uint8)
    for idx, row in cats.items():
        for level in LEVELS:
            hit = table[level].get(row.get(level, ""))
            if hit is not None:
                lut[idx] = hit
                break
    return lut


def map_categories(category_ids: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """Map an array of Matterport category ids (any int dtype; <= 0 or out of range = void)."""
    ids = np.asarray(category_ids).astype(np.int64)
    ok = (ids >= 0) & (ids < len(lut))
    out = np.full(ids.shape, VOID, dtype=np.uint8)
    out[ok] = lut[ids[ok]]
    return out


def color_render_labels(rgb: np.ndarray, label2color: dict[str, dict[str, int]],
                        table: dict[str, dict[str, int]]) -> tuple[np.ndarray, int]:
    """ADE20K ids of a colour-coded semantic render whose names are mpcat40 classes (as the
    R2R-EnvDrop semantic views with their label2color.json). Returns (labels uint8 (H, W), the
    number of pixels whose colour is in no entry, which are void)."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    code = (rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8) | rgb[..., 2]
    out = np.full(code.shape, VOID, dtype=np.uint8)
    known = np.zeros(code.shape, dtype=bool)
    for name, c in label2color.items():
        hit = code == ((int(c["R"]) << 16) | (int(c["G"]) << 8) | int(c["B"]))
        known |= hit
        ade = table["mpcat40"].get(name)
        if ade is not None:
            out[hit] = ade
    return out, int((~known).sum())
