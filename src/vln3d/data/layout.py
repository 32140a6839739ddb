"""The Matterport3D on-disk layout under ``<data-root>/v1/scans/<scan>/``.

Image files: ``<pano>_i<cam>_<yaw>.jpg`` (colour) and ``<pano>_d<cam>_<yaw>.png`` (depth) with
camera index 0..2 (0 tilted up, 1 level, 2 tilted down) and yaw index 0..5 (60 degree steps);
the Matterport docs swap the two ranges. View index k = cam * 6 + yaw (18 views).
Depth PNGs are uint16 z-depth in 0.25 mm units, 0 = no reading.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

CAMERAS = 3
YAWS = 6
VIEWS = CAMERAS * YAWS
DEPTH_UNITS_PER_M = 4000.0  # 0.25 mm
COLOR_RE = re.compile(r"^(?P<pano>[A-Za-z0-9]+)_i(?P<cam>[0-2])_(?P<yaw>[0-5])\.jpg$")
DEPTH_RE = re.compile(r"^(?P<pano>[A-Za-z0-9]+)_d(?P<cam>[0-2])_(?P<yaw>[0-5])\.png$")


def view_index(cam: int, yaw: int) -> int:
    """Position of image (cam, yaw) in every per-viewpoint (18, ...) array."""
    return cam * YAWS + yaw


def color_name(pano: str, cam: int, yaw: int) -> str:
    return f"{pano}_i{cam}_{yaw}.jpg"


def depth_name(pano: str, cam: int, yaw: int) -> str:
    return f"{pano}_d{cam}_{yaw}.png"


@dataclass(frozen=True)
class ScanLayout:
    """Paths of one scan's files; ``data_root`` is the folder that holds ``v1/``."""

    data_root: Path
    scan: str

    @property
    def scan_dir(self) -> Path:
        return Path(self.data_root) / "v1" / "scans" / self.scan

    @property
    def color_dir(self) -> Path:
        return self.scan_dir / "undistorted_color_images"

    @property
    def depth_dir(self) -> Path:
        return self.scan_dir / "undistorted_depth_images"

    @property
    def conf_path(self) -> Path:
        return self.scan_dir / "undistorted_camera_parameters" / f"{self.scan}.conf"

    @property
    def mesh_path(self) -> Path:
        return self.scan_dir / "house_segmentations" / f"{self.scan}.ply"

    def color_path(self, pano: str, cam: int, yaw: int) -> Path:
        return self.color_dir / color_name(pano, cam, yaw)

    def depth_path(self, pano: str, cam: int, yaw: int) -> Path:
        return self.depth_dir / depth_name(pano, cam, yaw)

    def view_files(self, pano: str) -> dict[str, Path]:
        """The 18 colour and 18 depth files of one viewpoint, by their names under the scan dir."""
        out = {}
        for cam in range(CAMERAS):
            for yaw in range(YAWS):
                for path in (self.color_path(pano, cam, yaw), self.depth_path(pano, cam, yaw)):
                    out[f"{path.parent.name}/{path.name}"] = path
        return out
