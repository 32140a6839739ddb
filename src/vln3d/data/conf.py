"""``undistorted_camera_parameters/<scan>.conf``: intrinsics and camera-to-world poses.

Format: header lines (``dataset``, ``n_images``, ``depth_directory``, ``color_directory``), then
``intrinsics_matrix fx 0 cx 0 fy cy 0 0 1`` lines that apply to the ``scan`` lines after them;
each ``scan <depth>.png <color>.jpg <16 numbers>`` gives a row-major 4x4 camera-to-world pose
in OpenGL axes (x right, y up, looking down -z) with the image origin at the bottom-left:
for numpy row r, column c and z = raw / 4000 m,
``p = ((c + 0.5 - cx) z / fx, (H - (r + 0.5) - cy) z / fy, -z)``, ``X_world = T @ [p, 1]``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.data.layout import COLOR_RE, DEPTH_RE
from vln3d.errors import DataError

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class CameraImage:
    """One ``scan`` line: file names, 3x3 intrinsics (pixels), 4x4 camera-to-world (OpenGL)."""

    pano: str
    cam: int
    yaw: int
    depth: str
    color: str
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    line: int


@dataclass(frozen=True)
class ConfFile:
    """A parsed .conf: images by pano then (cam, yaw), the header's ``n_images``, and (when
    parsed leniently) the lines that failed, so one bad line only fails its own viewpoint."""

    path: Path
    images: dict[str, dict[tuple[int, int], CameraImage]]
    n_images: int | None
    errors: tuple[tuple[int, str, str], ...] = ()  # (line number, raw line, message)

    def views(self, pano: str) -> dict[tuple[int, int], CameraImage]:
        return self.images.get(pano, {})

    def errors_for(self, pano: str) -> list[str]:
        """Messages of the malformed lines that mention ``pano``."""
        return [msg for _, raw, msg in self.errors if pano in raw]


def _floats(tokens: list[str], n: int, where: str) -> np.ndarray:
    if len(tokens) != n:
        raise DataError(f"{where}: expected {n} numbers, got {len(tokens)}")
    try:
        vals = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise DataError(f"{where}: not a number in {' '.join(tokens)!r}") from None
    if not np.all(np.isfinite(vals)):
        raise DataError(f"{where}: non-finite number")
    return vals


def parse_conf(lines: Iterable[str], path: Path, strict: bool = True) -> ConfFile:
    """Parse .conf text; every error names ``path`` and the line number. With ``strict=False``
    malformed lines are collected in ``errors`` instead of raising."""
    state: dict = {"intr": None, "n_images": None}
    images: dict[str, dict[tuple[int, int], CameraImage]] = {}
    errors = []
    for no, raw in enumerate(lines, start=1):
        try:
            _parse_line(raw, no, path, images, state)
        except DataError as e:
            if strict:
                raise
            errors.append((no, raw.strip(), str(e)))
    return ConfFile(Path(path), images, state["n_images"], tuple(errors))


def _parse_line(raw: str, no: int, path: Path, images: dict, state: dict) -> None:
    tokens = raw.split()
    where = f"{path}:{no}"
    intr = state["intr"]
    if tokens:
        kw = tokens[0]
        if kw in ("dataset", "depth_directory", "color_directory"):
            return
        if kw == "n_images":
            state["n_images"] = int(_floats(tokens[1:], 1, where)[0])
        elif kw == "intrinsics_matrix":
            state["intr"] = None
            intr = _floats(tokens[1:], 9, where).reshape(3, 3)
            if intr[0, 0] <= 0 or intr[1, 1] <= 0 or not np.allclose(intr[2], [0, 0, 1]):
                raise DataError(f"{where}: intrinsics_matrix must be 'fx 0 cx 0 fy cy 0 0 1' with fx, fy > 0")
            state["intr"] = intr
        elif kw == "scan":
            if intr is None:
                raise DataError(f"{where}: a 'scan' line before any 'intrinsics_matrix' line")
            if len(tokens) != 19:
                raise DataError(f"{where}: a 'scan' line has a depth name, a colour name and 16 numbers "
                                f"({len(tokens) - 1} fields found)")
            depth, color = tokens[1], tokens[2]
            md, mc = DEPTH_RE.match(depth), COLOR_RE.match(color)
            if not md or not mc:
                raise DataError(f"{where}: file names {depth!r}, {color!r} are not <pano>_d<cam>_<yaw>.png "
                                "and <pano>_i<cam>_<yaw>.jpg (cam 0..2, yaw 0..5)")
            if md.groupdict() != mc.groupdict():
                raise DataError(f"{where}: depth {depth!r} and colour {color!r} are different views")
            pose = _floats(tokens[3:], 16, where).reshape(4, 4)
            _check_pose(pose, where)
            pano, cam, yaw = mc["pano"], int(mc["cam"]), int(mc["yaw"])
            views = images.setdefault(pano, {})
            if (cam, yaw) in views:
                raise DataError(f"{where}: view {color} is listed twice (first on line {views[cam, yaw].line})")
            views[cam, yaw] = CameraImage(pano, cam, yaw, depth, color, intr.copy(), pose, no)
        else:
            raise DataError(f"{where}: unknown keyword {kw!r}")


def _check_pose(pose: np.ndarray, where: str) -> None:
    if not np.allclose(pose[3], [0, 0, 0, 1]):
        raise DataError(f"{where}: the pose's last row must be 0 0 0 1")
    rot = pose[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or np.linalg.det(rot) < 0:
        raise DataError(f"{where}: the pose's rotation is not orthonormal and right-handed")


def read_conf(path: Path, strict: bool = True) -> ConfFile:
    """Read and parse a .conf file (missing or unreadable: a DataError naming it)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"cannot read camera parameters {path}: {e}") from None
    return parse_conf(text.splitlines(), Path(path), strict)


def write_conf(path: Path, images: list[CameraImage], n_images: int | None = None) -> None:
    """Write images in the real format (an ``intrinsics_matrix`` line whenever K changes)."""
    out = ["dataset matterport", f"n_images {n_images if n_images is not None else len(images)}",
           "depth_directory undistorted_depth_images", "color_directory undistorted_color_images", ""]
    last = None
    for im in images:
        if last is None or not np.array_equal(last, im.intrinsics):
            k = im.intrinsics
            out.append(f"intrinsics_matrix {k[0, 0]:.6g} 0 {k[0, 2]:.6g}  0 {k[1, 1]:.6g} {k[1, 2]:.6g}  0 0 1")
            last = im.intrinsics
        pose = " ".join(f"{v:.9g}" for v in im.cam_to_world.reshape(-1))
        out.append(f"scan {im.depth} {im.color} {pose}")
    Path(path).write_text("\n".join(out) + "\n")


def connectivity_pose(cam_to_world_i1_2: np.ndarray) -> np.ndarray:
    """The connectivity graph's pose of a viewpoint: T(i1_2) in OpenCV axes."""
    return np.asarray(cam_to_world_i1_2) @ OPENGL_TO_OPENCV
