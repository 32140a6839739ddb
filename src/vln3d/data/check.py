"""Validating one viewpoint's files: camera lines, images present, decodable, right size.

Shared by the ``cameras`` stage (which fails the viewpoint on the first problem) and
``pipeline check-data`` (which lists them all).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from vln3d.data.conf import ConfFile, read_conf
from vln3d.data.connectivity import load_graph
from vln3d.data.images import image_size, read_color, read_depth
from vln3d.data.layout import CAMERAS, YAWS, ScanLayout, color_name, depth_name
from vln3d.errors import DataError
from vln3d.progress import Progress


@dataclass
class ViewpointReport:
    """Problems of one viewpoint; empty when it is complete."""

    scan: str
    viewpoint: str
    missing_camera_lines: list[str] = field(default_factory=list)
    missing_files: list[str] = field(default_factory=list)
    unreadable: list[str] = field(default_factory=list)
    wrong_size: list[str] = field(default_factory=list)
    conf_errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.missing_camera_lines or self.missing_files or self.unreadable or self.wrong_size
                    or self.conf_errors)

    def messages(self) -> list[str]:
        at = f"{self.scan}/{self.viewpoint}"
        out = [f"{at}: {m}" for m in self.conf_errors]
        if self.missing_camera_lines:
            out.append(f"{at}: no camera line for {', '.join(self.missing_camera_lines)}")
        out += [f"{at}: missing {f}" for f in self.missing_files]
        out += [f"{at}: {m}" for m in self.unreadable + self.wrong_size]
        return out


def check_viewpoint(files: Mapping[str, Path], conf: ConfFile, scan: str, vp: str,
                    decode: bool = True) -> ViewpointReport:
    """Every problem of one viewpoint's 18 camera lines and 36 images; ``files`` maps
    ``undistorted_{color,depth}_images/<name>`` to paths (:meth:`ScanLayout.view_files`)."""
    rep = ViewpointReport(scan, vp, conf_errors=conf.errors_for(vp))
    views = conf.views(vp)
    size = None
    for cam in range(CAMERAS):
        for yaw in range(YAWS):
            im = views.get((cam, yaw))
            if im is None:
                rep.missing_camera_lines.append(f"i{cam}_{yaw}")
            for path, reader in ((files[f"undistorted_color_images/{color_name(vp, cam, yaw)}"], read_color),
                                 (files[f"undistorted_depth_images/{depth_name(vp, cam, yaw)}"], read_depth)):
                if not path.is_file():
                    rep.missing_files.append(str(path))
                    continue
                try:
                    got = (reader(path).shape[1::-1]) if decode else image_size(path)
                except DataError as e:
                    rep.unreadable.append(str(e))
                    continue
                size = size or tuple(got)
                if tuple(got) != size:
                    rep.wrong_size.append(f"{path}: {got[0]}x{got[1]}, the viewpoint's other images are "
                                          f"{size[0]}x{size[1]}")
                elif im is not None and not (0 < im.intrinsics[0, 2] < got[0] and 0 < im.intrinsics[1, 2] < got[1]):
                    rep.wrong_size.append(f"{path}: {got[0]}x{got[1]} does not fit the principal point "
                                          f"({im.intrinsics[0, 2]:.1f}, {im.intrinsics[1, 2]:.1f}) of line {im.line}")
    return rep


@dataclass
class ScanReport:
    scan: str
    conf: str = ""
    graph: str = ""
    viewpoints: list[ViewpointReport] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.conf and not self.graph and all(v.ok for v in self.viewpoints)


def check_scan(data_root: Path, scan: str, connectivity_dir: Path, decode: bool = True,
               progress: bool = True) -> ScanReport:
    """Check every included viewpoint of one scan."""
    rep = ScanReport(scan)
    layout = ScanLayout(data_root, scan)
    try:
        graph = load_graph(connectivity_dir, scan)
    except DataError as e:
        rep.graph = str(e)
        return rep
    try:
        conf = read_conf(layout.conf_path, strict=False)
    except DataError as e:
        rep.conf = str(e)
        return rep
    if conf.n_images is not None and conf.n_images != sum(len(v) for v in conf.images.values()):
        rep.conf = (f"{layout.conf_path}: header says n_images {conf.n_images}, "
                    f"{sum(len(v) for v in conf.images.values())} valid scan lines found")
    bar = Progress(f"check {scan}", len(graph.included_ids), enabled=progress)
    for vp in graph.included_ids:
        v = check_viewpoint(layout.view_files(vp), conf, scan, vp, decode)
        rep.viewpoints.append(v)
        bar.update("ok" if v.ok else "failed")
    bar.close()
    return rep
