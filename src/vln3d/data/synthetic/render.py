"""Ray-cast rendering of a labelled mesh with open3d's RaycastingScene.

Cameras follow the Matterport .conf convention: camera-to-world in OpenGL axes (x right, y up,
looking down -z), image origin at the bottom-left, so numpy row r, column c looks along
``((c + 0.5 - cx) / fx, (H - (r + 0.5) - cy) / fy, -1)`` in camera axes. Depth is z-depth
(along the optical axis) in metres; 0 where a ray hits nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.data.geometry import pixel_rays_cam

LIGHT = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])


@dataclass(frozen=True)
class View:
    """One rendered image: colour uint8 (H, W, 3), z-depth float32 (H, W) m, face id int64 (H, W)."""

    rgb: np.ndarray
    depth: np.ndarray
    face: np.ndarray


def camera_rays(intrinsics: np.ndarray, cam_to_world: np.ndarray, width: int,
                height: int) -> tuple[np.ndarray, np.ndarray]:
    """(H*W, 6) float32 rays (origin, unit direction) in row-major pixel order, and the length
    of each un-normalised camera direction (z-depth = hit distance / that length)."""
    d_cam = pixel_rays_cam(intrinsics, width, height).reshape(-1, 3)
    d_world = d_cam @ cam_to_world[:3, :3].T
    d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
    origin = np.broadcast_to(cam_to_world[:3, 3], d_world.shape)
    return np.hstack([origin, d_world]).astype(np.float32), np.linalg.norm(d_cam, axis=1)


class Renderer:
    """Holds the mesh in a RaycastingScene; renders colour, depth and face ids."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray) -> None:
        import open3d as o3d  # heavy: imported only where rendering happens

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                                 o3d.core.Tensor(faces.astype(np.uint32)))
        self.face_colors = np.asarray(face_colors, dtype=np.float32)

    def cast(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_hit (inf on miss), face id (-1 on miss), normals) for (n, 6) float32 rays."""
        ans = self.scene.cast_rays(self._o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        prim[~np.isfinite(t)] = -1
        return t, prim, ans["primitive_normals"].numpy()

    def render(self, intrinsics: np.ndarray, cam_to_world: np.ndarray, width: int, height: int) -> View:
        rays, norm = camera_rays(intrinsics, cam_to_world, width, height)
        t, prim, normals = self.cast(rays)
        hit = prim >= 0
        depth = np.where(hit, t / norm, 0.0).astype(np.float32)
        shade = 0.45 + 0.55 * np.abs(normals @ LIGHT)
        pts = rays[:, :3] + rays[:, 3:] * np.where(hit, t, 0.0)[:, None]
        q = np.floor(pts / 0.04).astype(np.int64)
        texture = ((q[:, 0] * 73856093) ^ (q[:, 1] * 19349663) ^ (q[:, 2] * 83492791)) % 17 - 8
        base = self.face_colors[np.where(hit, prim, 0)]
        rgb = np.clip(base * shade[:, None] + texture[:, None], 0, 255)
        rgb[~hit] = 0
        shape = (height, width)
        return View(rgb.reshape(*shape, 3).astype(np.uint8), depth.reshape(shape), prim.reshape(shape))


def add_realism(view: View, rng: np.random.Generator, depth_noise: float, depth_holes: float,
                rgb_noise: float, lighting: float) -> View:
    """Sensor-like corruption: relative depth noise, missing depth, colour noise and exposure."""
    depth = view.depth.copy()
    if depth_noise > 0:
        depth *= 1 + rng.normal(0, depth_noise, depth.shape).astype(np.float32)
    if depth_holes > 0:
        depth[rng.random(depth.shape) < depth_holes] = 0
    rgb = view.rgb.astype(np.float32)
    if lighting > 0:
        rgb *= 1 + rng.uniform(-lighting, lighting)
    if rgb_noise > 0:
        rgb += rng.normal(0, rgb_noise, rgb.shape)
    return View(np.clip(rgb, 0, 255).astype(np.uint8), depth, view.face)
