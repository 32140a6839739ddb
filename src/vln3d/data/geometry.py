"""Camera geometry in the Matterport .conf convention.

Camera-to-world poses in OpenGL axes (x right, y up, looking down -z); image origin at the
bottom-left. For numpy row r (0 = top), column c and z-depth z (metres):
``p_cam = ((c + 0.5 - cx) z / fx, (H - (r + 0.5) - cy) z / fy, -z)``, ``X = T @ [p_cam, 1]``.
"""

from __future__ import annotations

import math

import numpy as np


def pixel_rays_cam(intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) camera-axis directions scaled so that z = -1 (multiply by z-depth)."""
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    c = np.arange(width, dtype=np.float64) + 0.5
    r = np.arange(height, dtype=np.float64) + 0.5
    x = np.broadcast_to((c - cx) / fx, (height, width))
    y = np.broadcast_to(((height - r - cy) / fy)[:, None], (height, width))
    return np.stack([x, y, -np.ones((height, width))], axis=-1)


def backproject(depth_m: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray,
                mask: np.ndarray | None = None) -> np.ndarray:
    """World points (n, 3) of the pixels with depth > 0 (and ``mask``), in row-major order."""
    h, w = depth_m.shape
    keep = depth_m > 0 if mask is None else (depth_m > 0) & mask
    rays = pixel_rays_cam(intrinsics, w, h)[keep]
    p = rays * depth_m[keep][:, None]
    return p @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def norm3(x: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis (size 3), summed in a fixed order: sqrt(x^2 + y^2 + z^2).
    (``np.linalg.norm`` may go through BLAS or a SIMD reduction, whose rounding is the CPU's.)"""
    return np.sqrt(x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1] + x[..., 2] * x[..., 2])


def rotate(directions: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``directions @ rotation.T`` for (n, 3) x (3, 3), summed in a fixed order (no BLAS)."""
    d, R = np.asarray(directions, dtype=np.float64), np.asarray(rotation, dtype=np.float64)
    return np.stack([d[:, 0] * R[a, 0] + d[:, 1] * R[a, 1] + d[:, 2] * R[a, 2] for a in range(3)], axis=1)


# Heading / elevation encodings of the VLN navigators (R2R-EnvDrop's angle feature).
ANGLE_DIM = 128


def angle_feature(heading: float | np.ndarray, elevation: float | np.ndarray) -> np.ndarray:
    """(..., 128) float32: [sin h, cos h, sin e, cos e] x 32."""
    h, e = np.asarray(heading, dtype=np.float64), np.asarray(elevation, dtype=np.float64)
    base = np.stack([np.sin(h), np.cos(h), np.sin(e), np.cos(e)], axis=-1)
    return np.tile(base, ANGLE_DIM // 4).astype(np.float32)


def normalize_angle(a: float) -> float:
    """To [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
