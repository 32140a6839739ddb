"""An out-of-tree stage: a per-viewpoint bird's-eye occupancy map from the voxel grid.

Run it on the demo without changing the package (docs/engine.md, "Adding a stage"):

    PYTHONPATH=docs/examples pipeline run --pipeline occupancy:pipeline --stage occupancy
    PYTHONPATH=docs/examples pipeline inspect occupancy --pipeline occupancy:pipeline
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.pipeline import Array, Pipeline, Stage
from vln3d.stages import default_pipeline


@dataclass(frozen=True)
class Params:
    min_points: int = 1  # a column is occupied when one of its cells holds at least this many points


def occupancy(coords: np.ndarray, offsets: np.ndarray, counts: np.ndarray, shape: np.ndarray,
              p: Params) -> dict[str, np.ndarray]:
    """(nx, ny) uint8: 1 where some cell of the column holds at least ``min_points`` points."""
    per_cell = np.add.reduceat(np.asarray(counts, np.int64), np.asarray(offsets[:-1], np.int64)) \
        if len(coords) else np.zeros(0, np.int64)
    occ = np.zeros(tuple(int(v) for v in np.asarray(shape)[:2]), np.uint8)
    keep = np.asarray(coords)[per_cell >= p.min_points]
    occ[keep[:, 0], keep[:, 1]] = 1
    return {"occupancy": occ}


STAGE = Stage("occupancy", occupancy, version="1", per="viewpoint", params=Params,
              inputs={k: f"voxelize.{k}" for k in ("coords", "offsets", "counts", "shape")},
              outputs={"occupancy": Array(np.uint8, ndim=2)})


def pipeline() -> Pipeline:
    """The default pipeline plus this stage."""
    base = default_pipeline()
    return Pipeline((*base.stages, STAGE), base.dataset, checks=base.checks, derived=base.derived)
