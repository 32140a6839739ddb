"""The R2R precomputed view-feature TSV (``ResNet-152-imagenet.tsv``, ``ResNet-152-places365.tsv``).

One line per viewpoint, tab-separated, no header: scanId, viewpointId, image_w, image_h, vfov,
features = base64 of 36 x D float32 (D = 2048 for ResNet-152), views in the simulator's order
(:mod:`vln3d.models.views`). Written by Python's csv module, so lines end in CRLF. Reading
streams line by line and validates every field; an error names the file and line.
"""

from __future__ import annotations

import base64
import binascii
import csv
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.errors import DataError

FIELDS = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")
VIEWS = 36


@dataclass(frozen=True)
class Row:
    scan: str
    viewpoint: str
    image_w: int
    image_h: int
    vfov: int
    features: np.ndarray  # (36, D) float32


def read_tsv(path: Path, dim: int = 2048, scan: str | None = None) -> Iterator[Row]:
    """Rows of ``path`` (only ``scan``'s, when given: other lines are checked for their key only).
    Raises DataError naming the line for a wrong field count, a bad number, bad base64, a feature
    size other than 36 x ``dim`` float32, or a (scan, viewpoint) seen before."""
    csv.field_size_limit(sys.maxsize)
    seen: dict[tuple[str, str], int] = {}
    with open(path, newline="") as f:
        for n, rec in enumerate(csv.reader(f, delimiter="\t"), 1):
            where = f"{path} line {n}"
            if len(rec) != len(FIELDS):
                raise DataError(f"{where}: {len(rec)} fields, expected {len(FIELDS)} ({', '.join(FIELDS)})")
            key = (rec[0], rec[1])
            if key in seen:
                raise DataError(f"{where}: duplicate viewpoint {key[0]}/{key[1]} (first on line {seen[key]})")
            seen[key] = n
            if scan is not None and rec[0] != scan:
                continue
            try:
                w, h, vfov = (int(float(v)) for v in rec[2:5])
            except ValueError:
                raise DataError(f"{where}: image_w, image_h, vfov {rec[2:5]} are not numbers") from None
            try:
                raw = base64.b64decode(rec[5], validate=True)
            except (binascii.Error, ValueError) as e:
                raise DataError(f"{where}: features of {key[0]}/{key[1]} are not valid base64 ({e})") from None
            if len(raw) != VIEWS * dim * 4:
                raise DataError(f"{where}: features of {key[0]}/{key[1]} decode to {len(raw):,} bytes, expected "
                                f"{VIEWS * dim * 4:,} (36 x {dim} float32)")
            feats = np.frombuffer(raw, dtype="<f4").reshape(VIEWS, dim)
            if not np.isfinite(feats).all():
                raise DataError(f"{where}: features of {key[0]}/{key[1]} contain NaN or inf")
            yield Row(rec[0], rec[1], w, h, vfov, feats)


def write_tsv(rows: Iterable[Row], path: Path) -> int:
    """Write rows in the release format (atomically: a temp file renamed); returns the count."""
    tmp = path.with_name(path.name + ".partial")
    count = 0
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f, delimiter="\t")
        for r in rows:
            data = np.ascontiguousarray(r.features, dtype="<f4")
            w.writerow([r.scan, r.viewpoint, r.image_w, r.image_h, r.vfov, base64.b64encode(data.tobytes()).decode()])
            count += 1
    tmp.replace(path)
    return count
