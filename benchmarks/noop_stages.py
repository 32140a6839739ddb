"""Six chained per-viewpoint stages of trivial work, for the no-op overhead benchmark."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.pipeline import Array, Dataset, Partition, Pipeline, Stage


@dataclass(frozen=True)
class DataParams:
    viewpoints: int = 100
    per_scan: int = 100


def partitions(p: DataParams, data_root: Path) -> dict[str, list[str]]:
    scans = max(1, p.viewpoints // p.per_scan)
    return {f"scan{s:04d}": [f"vp{s:04d}x{v:03d}" for v in range(min(p.per_scan, p.viewpoints))]
            for s in range(scans)}


@dataclass(frozen=True)
class Params:
    add: int = 1


def first(p: Params, partition: Partition) -> dict[str, np.ndarray]:
    """A 4-element array seeded by the partition."""
    return {"x": np.full(4, partition.seed(0) % 1000, dtype=np.int64)}


def step(x: np.ndarray, p: Params) -> dict[str, np.ndarray]:
    """x + add."""
    return {"x": np.asarray(x) + p.add}


STAGES = [Stage("s1", first, version="1", per="viewpoint", params=Params, outputs={"x": Array(np.int64, ndim=1)})]
for i in range(2, 7):
    STAGES.append(Stage(f"s{i}", step, version="1", per="viewpoint", params=Params,
                        inputs={"x": f"s{i - 1}.x"}, outputs={"x": Array(np.int64, ndim=1)}))

PIPELINE = Pipeline(tuple(STAGES), Dataset(partitions, DataParams))
