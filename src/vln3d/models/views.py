"""The 36 discretised views of a viewpoint, as the Matterport3D simulator and R2R's precomputed
features index them: view ix looks at heading (ix % 12) x 30 deg (clockwise from world +y) and
elevation (ix // 12 - 1) x 30 deg, a 640 x 480 pinhole image with a 60 deg vertical field of view.

:func:`render_views` resamples them from a viewpoint's 18 undistorted images (rotation only: the
cameras share the viewpoint's centre to a few centimetres), taking each ray from the camera that
sees it closest to its optical axis.
"""

from __future__ import annotations

import numpy as np

from vln3d.data.geometry import angle_feature

VIEW_COUNT = 36
WIDTH, HEIGHT, VFOV_DEG = 640, 480, 60.0


def view_angles() -> tuple[np.ndarray, np.ndarray]:
    """(36,) absolute headings and (36,) elevations, radians."""
    ix = np.arange(VIEW_COUNT)
    return np.deg2rad(30.0 * (ix % 12)), np.deg2rad(30.0 * (ix // 12 - 1))


def view_angle_features(headings: np.ndarray) -> np.ndarray:
    """(B,) agent headings -> (B, 36, 128) angle features of the 36 views relative to each agent."""
    h, e = view_angles()
    rel = h[None, :] - np.asarray(headings, np.float64)[:, None]
    return angle_feature(rel, np.broadcast_to(e, rel.shape))


def view_rays(ix: int, width: int = WIDTH, height: int = HEIGHT, vfov_deg: float = VFOV_DEG) -> np.ndarray:
    """(H, W, 3) unit ray directions (viewpoint frame: world axes, z up) of view ``ix``, row 0 on top."""
    heading, elevation = (a[ix] for a in view_angles())
    fwd = np.array([np.sin(heading) * np.cos(elevation), np.cos(heading) * np.cos(elevation), np.sin(elevation)])
    right = np.array([np.cos(heading), -np.sin(heading), 0.0])
    up = np.cross(right, fwd)
    f = (height / 2) / np.tan(np.deg2rad(vfov_deg) / 2)
    u = (np.arange(width) + 0.5 - width / 2) / f
    v = (height / 2 - np.arange(height) - 0.5) / f
    d = fwd + u[None, :, None] * right + v[:, None, None] * up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def render_views(images: np.ndarray, intrinsics: np.ndarray, cam_to_vp: np.ndarray, width: int = WIDTH,
                 height: int = HEIGHT, vfov_deg: float = VFOV_DEG) -> np.ndarray:
    """(18, h, w, 3) undistorted images with their intrinsics (18, 3, 3) and camera-to-viewpoint
    poses (18, 4, 4, OpenGL axes, image origin bottom-left) -> (36, height, width, 3) uint8
    (nearest pixel). Rays no camera sees stay black."""
    n, h, w, _ = images.shape
    rot = cam_to_vp[:, :3, :3]
    out = np.zeros((VIEW_COUNT, height, width, 3), np.uint8)
    for ix in range(VIEW_COUNT):
        rays = view_rays(ix, width, height, vfov_deg).reshape(-1, 3)
        best = np.full(len(rays), -np.inf)
        pick = np.zeros((len(rays), 3), np.uint8)
        for k in range(n):
            p = rays @ rot[k]  # camera axes: x right, y up, looking down -z
            depth = -p[:, 2]
            ok = depth > 1e-6
            z = np.where(ok, depth, 1.0)
            fx, fy, cx, cy = intrinsics[k, 0, 0], intrinsics[k, 1, 1], intrinsics[k, 0, 2], intrinsics[k, 1, 2]
            col = np.floor(fx * p[:, 0] / z + cx).astype(np.int64)
            row = np.floor(h - (fy * p[:, 1] / z + cy)).astype(np.int64)
            centred = depth  # cosine to the optical axis (rays are unit)
            ok &= (col >= 0) & (col < w) & (row >= 0) & (row < h) & (centred > best)
            best[ok] = centred[ok]
            pick[ok] = images[k, row[ok], col[ok]]
        out[ix] = pick.reshape(height, width, 3)
    return out
