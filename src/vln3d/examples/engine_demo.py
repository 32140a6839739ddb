"""The engine's own demo: four small stages over synthetic partitions.

It exercises every engine feature — per-viewpoint, per-scan and per-all stages, ragged and
dense arrays, JSON and MCAP outputs, seeded randomness — in a few seconds (configs/engine-demo.yaml).
Frame: metres, z up, origin at the viewpoint.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.pipeline import Array, Dataset, Json, Mcap, McapLog, Partition, Pipeline, Ragged, RaggedValue, Schema, Stage


@dataclass(frozen=True)
class DatasetParams:
    scans: int = 2
    viewpoints: int = 12
    seed: int = 0


def demo_partitions(p: DatasetParams, data_root: Path) -> dict[str, list[str]]:
    """Synthetic scan ids ``demo_00..`` with 32-hex viewpoint ids, like Matterport's."""
    rng = np.random.default_rng(p.seed)
    return {f"demo_{s:02d}": [rng.bytes(16).hex() for _ in range(p.viewpoints)] for s in range(p.scans)}


@dataclass(frozen=True)
class ScatterParams:
    points: int = 20000
    classes: int = 12
    radius_m: float = 6.0
    seed: int = 0


def scatter(p: ScatterParams, partition: Partition) -> dict[str, np.ndarray]:
    """Seeded semantic points around one viewpoint: xyz float32 (n, 3) metres, labels uint8 (n,)."""
    rng = np.random.default_rng(partition.seed(p.seed))
    xy = rng.uniform(-p.radius_m, p.radius_m, size=(p.points, 2))
    z = rng.uniform(-1.5, 1.5, size=(p.points, 1))
    labels = (np.hypot(xy[:, 0], xy[:, 1]) / p.radius_m * p.classes).astype(np.int64)
    labels = np.clip(labels + rng.integers(0, 2, p.points), 0, p.classes - 1)
    return {"xyz": np.hstack([xy, z]).astype(np.float32), "labels": labels.astype(np.uint8)}


@dataclass(frozen=True)
class GridParams:
    cell_m: float = 0.5


def grid(xyz: np.ndarray, labels: np.ndarray, p: GridParams) -> dict[str, object]:
    """Occupied cells (k, 3) int16 and, per cell, the labels of its points (ragged)."""
    cells = np.floor(np.asarray(xyz) / p.cell_m).astype(np.int16)
    uniq, inverse = np.unique(cells, axis=0, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    counts = np.bincount(inverse, minlength=len(uniq))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return {"cells": uniq, "cell_labels": RaggedValue(np.asarray(labels)[order], offsets)}


@dataclass(frozen=True)
class HistogramParams:
    classes: int = 12


def scan_histogram(cell_labels: Mapping[str, RaggedValue], p: HistogramParams) -> dict[str, object]:
    """Per scan: how many points of each class all its viewpoints saw (int64, (classes,))."""
    hist = np.zeros(p.classes, dtype=np.int64)
    for pid in sorted(cell_labels):
        hist += np.bincount(cell_labels[pid].values, minlength=p.classes)[: p.classes]
    return {"histogram": hist, "viewpoints": {"count": len(cell_labels)}}


@dataclass(frozen=True)
class ReportParams:
    top: int = 3


SUMMARY_SCHEMA = Schema("vln3d.ScanSummary", {
    "type": "object", "title": "vln3d.ScanSummary",
    "properties": {"scan": {"type": "string"}, "points": {"type": "integer"},
                   "top_classes": {"type": "array", "items": {"type": "integer"}}},
})


def report(histogram: Mapping[str, np.ndarray], p: ReportParams) -> dict[str, object]:
    """All scans: a metrics document and an MCAP log with one summary message per scan."""
    log = McapLog()
    metrics: dict[str, object] = {}
    for i, scan in enumerate(sorted(histogram)):
        h = np.asarray(histogram[scan])
        top = [int(c) for c in np.argsort(-h, kind="stable")[: p.top]]
        metrics[scan] = {"points": int(h.sum()), "top_classes": top}
        log.add("/demo/scan_summary", SUMMARY_SCHEMA, {"scan": scan, **metrics[scan]}, i * 1_000_000_000)
    return {"metrics": metrics, "log": log}


STAGES = (
    Stage("scatter", scatter, version="1", per="viewpoint", params=ScatterParams,
          outputs={"xyz": Array(np.float32, ndim=2), "labels": Array(np.uint8, ndim=1)}),
    Stage("grid", grid, version="1", per="viewpoint", params=GridParams,
          inputs={"xyz": "scatter.xyz", "labels": "scatter.labels"},
          outputs={"cells": Array(np.int16, ndim=2), "cell_labels": Ragged(np.uint8)}),
    Stage("scan_histogram", scan_histogram, version="1", per="scan", params=HistogramParams,
          inputs={"cell_labels": "grid.cell_labels"},
          outputs={"histogram": Array(np.int64, ndim=1), "viewpoints": Json()}),
    Stage("report", report, version="1", per="all", params=ReportParams,
          inputs={"histogram": "scan_histogram.histogram"},
          outputs={"metrics": Json(), "log": Mcap()}),
)


def engine_demo() -> Pipeline:
    """The engine demo pipeline (2 synthetic scans x 12 viewpoints by default)."""
    return Pipeline(STAGES, Dataset(demo_partitions, DatasetParams))
