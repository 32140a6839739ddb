"""cameras: one viewpoint's 18 cameras from the scan's .conf, in the viewpoint frame.

The viewpoint frame (used by every later stage): metres, axes = the Matterport world axes
(x, y horizontal, z up: gravity-aligned and world-oriented, not turned to any heading), origin
= the viewpoint's camera position, i.e. the translation of its connectivity pose (= camera
i1_2). One cached artifact therefore serves every episode that passes the viewpoint.
View index k = cam * 6 + yaw (cam 0 up, 1 level, 2 down; yaw 0..5). Poses stay in the .conf's
OpenGL axes (x right, y up, looking down -z; image origin bottom-left).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.data.check import check_viewpoint
from vln3d.data.conf import ConfFile, read_conf
from vln3d.data.connectivity import viewpoint_pose
from vln3d.data.images import image_size
from vln3d.data.layout import CAMERAS, VIEWS, YAWS, ScanLayout, color_name, view_index
from vln3d.errors import DataError
from vln3d.pipeline import Array, Partition, Source, SourceContext, Stage
from vln3d.stages.sources import graph_file


@dataclass(frozen=True)
class Params:
    decode_images: bool = True  # decode all 36 images (catches truncated files), else headers only
    max_offset_m: float = 0.05  # allowed gap between the conf's i1_2 camera and the graph position


def _conf_file(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    path = ScanLayout(ctx.data_root, part.scan).conf_path
    return {f"undistorted_camera_parameters/{path.name}": path}


def _image_files(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    return ScanLayout(ctx.data_root, part.scan).view_files(part.viewpoint)


@functools.lru_cache(maxsize=4)
def _read_conf(path: Path, stamp: tuple[int, int]) -> ConfFile:
    return read_conf(path, strict=False)


def cameras(conf: Mapping[str, Path], graph: Mapping[str, Path], images: Mapping[str, Path], p: Params,
            partition: Partition) -> dict[str, np.ndarray]:
    """Intrinsics (18, 3, 3), camera-to-viewpoint poses (18, 4, 4), the viewpoint's world
    position (3,) and the image size (width, height), after validating its 36 images."""
    scan, vp = partition.scan, partition.viewpoint
    (conf_path,) = conf.values()
    st = conf_path.stat()
    cf = _read_conf(conf_path, (st.st_mtime_ns, st.st_size))
    (graph_file,) = graph.values()
    origin = viewpoint_pose(graph_file, vp)[:3, 3]
    rep = check_viewpoint(images, cf, scan, vp, decode=p.decode_images)
    if not rep.ok:
        raise DataError("; ".join(rep.messages()))
    views = cf.views(vp)
    K = np.zeros((VIEWS, 3, 3))
    T = np.zeros((VIEWS, 4, 4))
    for cam in range(CAMERAS):
        for yaw in range(YAWS):
            im = views[cam, yaw]
            k = view_index(cam, yaw)
            K[k], T[k] = im.intrinsics, im.cam_to_world
    gap = float(np.linalg.norm(T[view_index(1, 2), :3, 3] - origin))
    if gap > p.max_offset_m:
        raise DataError(f"{scan}/{vp}: camera i1_2 in {conf_path} is {gap:.3f} m from the graph position "
                        f"(allowed {p.max_offset_m} m): the .conf and the connectivity graph disagree")
    T[:, :3, 3] -= origin
    w, h = image_size(images[f"undistorted_color_images/{color_name(vp, 0, 0)}"])
    return {"intrinsics": K, "cam_to_vp": T, "origin": origin.astype(np.float64),
            "image_size": np.array([w, h], dtype=np.int32)}


STAGE = Stage(
    "cameras", cameras, version="1", per="viewpoint", params=Params,
    sources={"conf": Source(_conf_file, "the scan's .conf"), "graph": Source(graph_file, "connectivity graph"),
             "images": Source(_image_files, "18 colour + 18 depth images")},
    outputs={"intrinsics": Array(np.float64, shape=(VIEWS, 3, 3)),
             "cam_to_vp": Array(np.float64, shape=(VIEWS, 4, 4)),
             "origin": Array(np.float64, shape=(3,)), "image_size": Array(np.int32, shape=(2,))},
    code=("vln3d.data.check", "vln3d.data.conf", "vln3d.data.images"),
)
