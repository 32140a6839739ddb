"""Image IO at Matterport resolution: OpenCV against Pillow (the baseline), measured in one run.

Decodes a 1280 x 1024 colour JPEG (quality 95, written by vln3d.data.images.write_color) and a
16-bit depth PNG (vln3d.data.png) with Pillow and with vln3d's readers (OpenCV's imdecode),
checks that both give the same pixels, and prints medians and the ratio. Then resamples the 36
views of a viewpoint from 18 colour images: the numpy gather of vln3d.models.views.render_views
against the same camera choice gathered by cv2.remap (INTER_NEAREST, integer coordinates:
identical pixels).

    python benchmarks/image_io.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from timing import median_time
from vln3d.data.images import read_color, read_depth, write_color, write_depth
from vln3d.models.views import VIEW_COUNT, render_views, view_rays


def _images(tmp: Path) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:1024, 0:1280]
    smooth = np.stack([(x * 0.2 + y * 0.1) % 256, (x * 0.05 + 60) % 256, (y * 0.3) % 256], -1)
    rgb = np.clip(smooth + rng.normal(0, 12, smooth.shape), 0, 255).astype(np.uint8)
    depth = (8000 + 4000 * np.sin(x / 90.0) + rng.integers(0, 50, x.shape)).astype(np.uint16)
    write_color(tmp / "c.jpg", rgb)
    write_depth(tmp / "d.png", depth)
    return tmp / "c.jpg", tmp / "d.png"


def remap_views(images: np.ndarray, intrinsics: np.ndarray, cam_to_vp: np.ndarray, width: int = 640,
                height: int = 480, vfov_deg: float = 60.0) -> np.ndarray:
    """render_views' camera choice, its gather done by cv2.remap, one call per camera and view."""
    n, h, w, _ = images.shape
    rot = cam_to_vp[:, :3, :3]
    out = np.zeros((VIEW_COUNT, height, width, 3), np.uint8)
    for ix in range(VIEW_COUNT):
        rays = view_rays(ix, width, height, vfov_deg).reshape(-1, 3)
        best, cam = np.full(len(rays), -np.inf), np.full(len(rays), -1)
        cols, rows = np.zeros(len(rays), np.float32), np.zeros(len(rays), np.float32)
        for k in range(n):
            p = rays @ rot[k]
            depth = -p[:, 2]
            ok = depth > 1e-6
            z = np.where(ok, depth, 1.0)
            col = np.floor(intrinsics[k, 0, 0] * p[:, 0] / z + intrinsics[k, 0, 2])
            row = np.floor(h - (intrinsics[k, 1, 1] * p[:, 1] / z + intrinsics[k, 1, 2]))
            ok &= (col >= 0) & (col < w) & (row >= 0) & (row < h) & (depth > best)
            best[ok], cam[ok], cols[ok], rows[ok] = depth[ok], k, col[ok], row[ok]
        view = np.zeros((height * width, 3), np.uint8)
        for k in np.unique(cam[cam >= 0]):
            sel = cam == k
            mx = np.where(sel, cols, -1).astype(np.float32).reshape(height, width)
            my = np.where(sel, rows, -1).astype(np.float32).reshape(height, width)
            got = cv2.remap(images[k], mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            view[sel] = got.reshape(-1, 3)[sel]
        out[ix] = view.reshape(height, width, 3)
    return out


def _rig() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """18 random 1280 x 1024 images on a Matterport-like rig (6 yaws x 3 pitches)."""
    imgs = np.random.default_rng(1).integers(0, 255, (18, 1024, 1280, 3), dtype=np.uint8)
    k = np.array([[1075.0, 0, 640], [0, 1075.0, 512], [0, 0, 1]])
    poses = []
    for i in range(18):
        yaw, pitch = np.deg2rad(60 * (i // 3)), np.deg2rad([-30, 0, 30][i % 3]) + np.pi / 2
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
        t = np.eye(4)
        t[:3, :3] = rz @ rx
        poses.append(t)
    return imgs, np.stack([k] * 18), np.stack(poses)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, Pillow {Image.__version__}, "
          f"OpenCV {cv2.__version__}, cv2 threads {cv2.getNumThreads()}")
    with tempfile.TemporaryDirectory() as d:
        jpg, png = _images(Path(d))
        cases = {
            "JPEG 1280x1024 colour": (lambda: np.asarray(Image.open(jpg).convert("RGB")), lambda: read_color(jpg)),
            "PNG 1280x1024 16-bit depth": (lambda: np.asarray(Image.open(png)), lambda: read_depth(png)),
        }
        for name, (pil, ocv) in cases.items():
            assert np.array_equal(np.asarray(pil()).astype(np.uint16), ocv().astype(np.uint16)), name
            tp, to = median_time(pil, args.repeats), median_time(ocv, args.repeats)
            print(f"{name:<28} Pillow {tp * 1e3:6.1f} ms   OpenCV {to * 1e3:6.1f} ms   "
                  f"Pillow / OpenCV = {tp / to:.2f}x   (medians of {args.repeats}; same pixels)")
    imgs, ks, poses = _rig()
    reps = max(3, args.repeats // 5)
    assert np.array_equal(render_views(imgs, ks, poses), remap_views(imgs, ks, poses))
    tn = median_time(lambda: render_views(imgs, ks, poses), reps)
    tr = median_time(lambda: remap_views(imgs, ks, poses), reps)
    print(f"{'36 views from 18 images':<28} numpy {tn:6.2f} s    cv2.remap {tr:6.2f} s  "
          f"numpy / remap = {tn / tr:.2f}x   (medians of {reps}; same pixels)")


if __name__ == "__main__":
    main()
