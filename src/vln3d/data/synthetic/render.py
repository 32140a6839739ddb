"""Ray-cast rendering of a labelled mesh, with the same bytes on every CPU.

Cameras follow the Matterport .conf convention: camera-to-world in OpenGL axes (x right, y up,
looking down -z), image origin at the bottom-left, so numpy row r, column c looks along
``((c + 0.5 - cx) / fx, (H - (r + 0.5) - cy) / fy, -1)`` in camera axes. Depth is z-depth
(along the optical axis) in metres; 0 where a ray hits nothing.

Every value that reaches a stored byte (depth, colour, the graph's visibility) is computed in
float64 with element-wise ``+ - * /`` and ``sqrt`` in a fixed order (:mod:`vln3d.data.raycast`):
no BLAS, no SIMD reduction, no approximate reciprocal, so ``pipeline synth`` writes the same
files on any x86-64 CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.data.geometry import pixel_rays_cam, rotate
from vln3d.data.raycast import TriangleCaster

# The light direction, a unit vector (0.35, 0.55, 0.76) / |.|, computed with plain float64 ops.
_L = (0.35, 0.55, 0.76)
_LN = float(np.sqrt(_L[0] * _L[0] + _L[1] * _L[1] + _L[2] * _L[2]))
LIGHT = (_L[0] / _LN, _L[1] / _LN, _L[2] / _LN)


@dataclass(frozen=True)
class View:
    """One rendered image: colour uint8 (H, W, 3), z-depth float32 (H, W) m, face id int64 (H, W)."""

    rgb: np.ndarray
    depth: np.ndarray
    face: np.ndarray


def camera_rays(intrinsics: np.ndarray, cam_to_world: np.ndarray, width: int,
                height: int) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), directions (H*W, 3)) float64 in world axes, row-major pixel order; each
    direction is the camera ray scaled to z = -1 in camera axes, so a hit's t is its z-depth."""
    d_cam = pixel_rays_cam(intrinsics, width, height).reshape(-1, 3)
    return np.asarray(cam_to_world[:3, 3], dtype=np.float64), rotate(d_cam, cam_to_world[:3, :3])


class Renderer:
    """Holds the mesh in an exact caster; renders colour, depth and face ids."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray) -> None:
        self.caster = TriangleCaster(vertices, faces)
        self.face_colors = np.asarray(face_colors, dtype=np.float64)
        n = self.caster.normals()
        self.face_shade = 0.45 + 0.55 * np.abs(n[:, 0] * LIGHT[0] + n[:, 1] * LIGHT[1] + n[:, 2] * LIGHT[2])

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t_hit (inf on miss, in units of each direction's length), face id (-1 on miss))."""
        return self.caster.cast(origins, directions)

    def render(self, intrinsics: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> View:
        origin, dirs = camera_rays(intrinsics, cam_to_world, width, height)
        t, prim = self.cast(origin, dirs)
        hit = prim >= 0
        tz = np.where(hit, t, 0.0)
        depth = tz.astype(np.float32)
        face = np.where(hit, prim, 0)
        # Texture cells of 4 cm from the hit point in integer micrometres: walls lie on cell borders
        # (x = 5.0 m is 125 cells), where a float floor would flip with the hit's last bit.
        pts = [origin[a] + dirs[:, a] * tz for a in range(3)]
        q = [np.rint(x * 1e6).astype(np.int64) // 40_000 for x in pts]
        texture = ((q[0] * 73856093) ^ (q[1] * 19349663) ^ (q[2] * 83492791)) % 17 - 8
        rgb = np.clip(self.face_colors[face] * self.face_shade[face][:, None] + texture[:, None], 0, 255)
        rgb[~hit] = 0
        shape = (height, width)
        return View(rgb.reshape(*shape, 3).astype(np.uint8), depth.reshape(shape), prim.reshape(shape))


def add_realism(view: View, rng: np.random.Generator, depth_noise: float, depth_holes: float,
                rgb_noise: float, lighting: float) -> View:
    """Sensor-like corruption: relative depth noise, missing depth, colour noise and exposure.

    The noise is a sum of four uniforms (zero mean, unit variance, bounded at +-2 sqrt 3 sigma)
    rather than ``rng.normal``, whose ziggurat tail calls libm's exp/log: CPU-specific bits."""
    depth = view.depth.copy()
    if depth_noise > 0:
        depth *= 1 + (depth_noise * _noise(rng, depth.shape)).astype(np.float32)
    if depth_holes > 0:
        depth[rng.random(depth.shape) < depth_holes] = 0
    rgb = view.rgb.astype(np.float32)
    if lighting > 0:
        rgb *= 1 + rng.uniform(-lighting, lighting)
    if rgb_noise > 0:
        rgb += rgb_noise * _noise(rng, rgb.shape)
    return View(np.clip(rgb, 0, 255).astype(np.uint8), depth, view.face)


_SQRT3 = float(np.sqrt(3.0))  # sqrt is correctly rounded (IEEE): the same bits everywhere


def _noise(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Zero-mean, unit-variance noise from plain float64 sums of uniforms (Irwin-Hall, n = 4)."""
    u = rng.random((4, *shape))
    return (((u[0] + u[1]) + u[2]) + u[3] - 2.0) * _SQRT3
