"""sample_queries: region queries "is class c inside this box?" per viewpoint (seeded per
partition), for pretraining and evaluating the 3D encoder.

Outputs, in cell units of the viewpoint's voxel grid (half-open boxes, rows
``(x1, y1, z1, x2, y2, z2, c)``): ``paper`` / ``paper_labels`` from the paper's sampler and
``matched`` / ``matched_labels`` from the size- and height-matched sampler (see
:mod:`vln3d.models.queries`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.models.queries import BoxCounter, matched_queries, paper_queries
from vln3d.models.voxels import GRID_KEYS
from vln3d.pipeline import Array, Group, Partition, Stage


@dataclass(frozen=True)
class Params:
    seed: int = 0
    boxes: int = 64  # paper-style boxes per viewpoint (each asked about every class present)
    min_cells: tuple[int, int, int] = (4, 4, 2)  # box size range, cells (x, y, z)
    max_cells: tuple[int, int, int] = (48, 48, 16)
    matched_per_class: int = 8  # matched positive/negative pairs per class and viewpoint (at most)
    tries: int = 64  # placements tried for each matched negative
    num_classes: int = 150  # derived from voxelize.num_classes (stages/consistency.py)


def sample_queries(grid: dict[str, np.ndarray], p: Params, partition: Partition) -> dict[str, np.ndarray]:
    """Paper-style and matched region queries with their labels, for one viewpoint's grid."""
    counter = BoxCounter(grid, p.num_classes)
    rng = np.random.default_rng(partition.seed(p.seed))
    paper, paper_labels = paper_queries(counter, rng, p.boxes, p.min_cells, p.max_cells)
    matched, matched_labels = matched_queries(counter, rng, p.boxes, p.min_cells, p.max_cells,
                                              p.matched_per_class, p.tries)
    return {"paper": paper, "paper_labels": paper_labels, "matched": matched, "matched_labels": matched_labels}


STAGE = Stage(
    "sample_queries", sample_queries, version="1", per="viewpoint", params=Params,
    inputs={"grid": Group("voxelize", GRID_KEYS)},
    outputs={"paper": Array(np.int16, shape=(None, 7)), "paper_labels": Array(np.uint8, ndim=1),
             "matched": Array(np.int16, shape=(None, 7)), "matched_labels": Array(np.uint8, ndim=1)},
    code=("vln3d.models.queries",),
)
