"""voxelize: a viewpoint's semantic cloud -> the paper's sparse class-count grid.

Default grid (the paper): 0.125 m in x and y, 0.25 m in z, +-8 m and +-4 m around the viewpoint
-> 128 x 128 x 32 cells, 150 classes. Cell (ix, iy, iz) covers [-8 + 0.125 ix, -8 + 0.125 (ix+1))
in x (half-open: a point exactly on a border belongs to the upper cell; +8 m is outside), likewise
y and z. Stored sparse, per occupied cell the count of each class present (void ignored):
``coords`` (k, 3) int16 in row-major (x, y, z) order, ``offsets`` (k+1,) int32 into ``classes``
(m,) uint8 and ``counts`` (m,) uint32 — no dense k x 150 matrix — and ``shape`` (3,) int16, the
grid's size in cells, so the artifact describes itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.errors import StageError
from vln3d.pipeline import Array, Stage


@dataclass(frozen=True)
class Params:
    voxel_xy: float = 0.125  # metres (paper)
    voxel_z: float = 0.25
    half_extent_xy: float = 8.0
    half_extent_z: float = 4.0
    num_classes: int = 150

    def grid_mm(self) -> tuple[int, int, int, int, int, int]:
        """(voxel_xy, voxel_z, half_xy, half_z) in integer millimetres, and (nx, nz) cells."""
        vals = [self.voxel_xy, self.voxel_z, self.half_extent_xy, self.half_extent_z]
        mm = [round(v * 1000) for v in vals]
        if any(abs(m - v * 1000) > 1e-6 or m <= 0 for m, v in zip(mm, vals, strict=True)):
            raise StageError(f"voxelize: sizes must be whole positive millimetres, got {vals}")
        vxy, vz, hxy, hz = mm
        if (2 * hxy) % vxy or (2 * hz) % vz:
            raise StageError("voxelize: 2 * half_extent must be a multiple of the voxel size")
        if not 1 <= self.num_classes <= 255:
            raise StageError(f"voxelize.num_classes must be in 1..255, got {self.num_classes}")
        return vxy, vz, hxy, hz, 2 * hxy // vxy, 2 * hz // vz

    @property
    def shape(self) -> tuple[int, int, int]:
        _, _, _, _, nx, nz = self.grid_mm()
        return nx, nx, nz


def voxelize(points: np.ndarray, labels: np.ndarray, p: Params) -> dict[str, np.ndarray]:
    """Quantise one viewpoint's cloud (int16 mm) into the sparse 128x128x32 class-count grid."""
    from vln3d.models.kernels import voxel_counts  # numba: loaded to compute, not to plan

    vxy, vz, hxy, hz, nx, nz = p.grid_mm()
    coords, offsets, classes, counts = voxel_counts(np.asarray(points), np.asarray(labels), vxy, vz, hxy, hz, nx, nz,
                                                    p.num_classes)
    return {"coords": coords, "offsets": offsets, "classes": classes, "counts": counts,
            "shape": np.array([nx, nx, nz], dtype=np.int16)}


def _png(outputs: dict, params: Params, path) -> None:
    from vln3d.viz.voxels import voxel_png

    voxel_png(outputs, params, path)


def _ply(outputs: dict, params: Params, path) -> None:
    from vln3d.viz.voxels import voxel_ply

    voxel_ply(outputs, params, path)


STAGE = Stage(
    "voxelize", voxelize, version="2", per="viewpoint", params=Params,
    inputs={"points": "project.points", "labels": "project.labels"},
    outputs={"coords": Array(np.int16, shape=(None, 3)), "offsets": Array(np.int32, ndim=1),
             "classes": Array(np.uint8, ndim=1), "counts": Array(np.uint32, ndim=1),
             "shape": Array(np.int16, shape=(3,))},
    views={"png": _png, "ply": _ply},
    code=("vln3d.models.kernels",),
)
