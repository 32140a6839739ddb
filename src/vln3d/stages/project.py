"""project: a viewpoint's 18 depth images + labels -> one panoramic semantic point cloud.

Frame: the viewpoint frame (metres: world axes, z up, origin at the viewpoint camera; see
:mod:`vln3d.stages.cameras`). Points are stored as int16 millimetres (+-32.7 m, 1 mm
resolution: far below the 0.125 m voxels, and voxelization becomes exact integer arithmetic).
Pixels with no depth reading (0) or z-depth outside [near_m, far_m] are dropped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.data.images import read_depth
from vln3d.data.layout import CAMERAS, DEPTH_UNITS_PER_M, VIEWS, YAWS, ScanLayout, depth_name
from vln3d.errors import StageError
from vln3d.pipeline import Array, Partition, Source, SourceContext, Stage


@dataclass(frozen=True)
class Params:
    near_m: float = 0.1  # z-depth limits (metres)
    far_m: float = 10.0
    stride: int = 1  # use every stride-th pixel in each direction (2: a quarter of the points)


def _depth(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    lay = ScanLayout(ctx.data_root, part.scan)
    return {depth_name(part.viewpoint, c, y): lay.depth_path(part.viewpoint, c, y)
            for c in range(CAMERAS) for y in range(YAWS)}


def project_views(depths: list[np.ndarray], labels: np.ndarray, intrinsics: np.ndarray, cam_to_vp: np.ndarray,
                  p: Params) -> tuple[np.ndarray, np.ndarray]:
    """The kernel over 18 views: (points int16 (n, 3) mm, labels uint8 (n,))."""
    from vln3d.models.kernels import project_view  # numba: loaded to compute, not to plan

    if not 0 < p.near_m < p.far_m <= 32.0:
        raise StageError(f"project: need 0 < near_m < far_m <= 32 m (int16 millimetres), got {p.near_m}, {p.far_m}")
    if p.stride < 1:
        raise StageError(f"project.stride must be >= 1, got {p.stride}")
    cap = sum(((d.shape[0] + p.stride - 1) // p.stride) * ((d.shape[1] + p.stride - 1) // p.stride) for d in depths)
    xyz = np.empty((cap, 3), np.int16)
    lab = np.empty(cap, np.uint8)
    n = 0
    near, far = round(p.near_m * DEPTH_UNITS_PER_M), round(p.far_m * DEPTH_UNITS_PER_M)
    for k, d in enumerate(depths):
        if labels[k].shape != d.shape:
            raise StageError(f"view {k}: label map {labels[k].shape} and depth {d.shape} differ in size")
        n = project_view(d, labels[k], intrinsics[k], cam_to_vp[k], near, far, p.stride, DEPTH_UNITS_PER_M,
                         xyz, lab, n)
    return xyz[:n].copy(), lab[:n].copy()


def project(depth: Mapping[str, Path], labels: np.ndarray, intrinsics: np.ndarray, cam_to_vp: np.ndarray,
            image_size: np.ndarray, p: Params, partition: Partition) -> dict[str, np.ndarray]:
    """Points (n, 3) int16 mm and labels (n,) uint8 in the viewpoint frame."""
    size = (int(image_size[0]), int(image_size[1]))
    vp = partition.viewpoint
    depths = [read_depth(depth[depth_name(vp, k // YAWS, k % YAWS)], size) for k in range(VIEWS)]
    xyz, lab = project_views(depths, np.asarray(labels), np.asarray(intrinsics), np.asarray(cam_to_vp), p)
    return {"points": xyz, "labels": lab}


def _ply(outputs: dict, params: Params, path: Path) -> None:
    from vln3d.viz.voxels import points_ply

    points_ply(outputs, params, path)


STAGE = Stage(
    "project", project, version="1", per="viewpoint", params=Params,
    inputs={"labels": "segment.labels", "intrinsics": "cameras.intrinsics", "cam_to_vp": "cameras.cam_to_vp",
            "image_size": "cameras.image_size"},
    sources={"depth": Source(_depth, "18 depth images")},
    outputs={"points": Array(np.int16, shape=(None, 3)), "labels": Array(np.uint8, ndim=1)},
    views={"ply": _ply},
    code=("vln3d.models.kernels", "vln3d.data.images"),
    # the cloud (165 MB a viewpoint at 1280 x 1024) is handed to voxelize in the same worker and
    # not stored; `run: {keep: [project]}` or `--keep project` stores it, inspect recomputes it
    transient=True,
)
