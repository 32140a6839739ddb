"""The Matterport camera rig: 3 cameras (0 tilted up, 1 level, 2 tilted down) x 6 yaws.

Yaw index j turns the heading by +60 degrees (clockwise seen from above: heading is measured
clockwise from world +y). Poses are camera-to-world in OpenGL axes as in a real .conf; the level
camera 1 sits exactly at the viewpoint position, cameras 0 and 2 a few centimetres below / above.
Angles go through :mod:`vln3d.data.synthetic.trig` (plain float64 arithmetic), so the poses are
the same bits on every CPU.
"""

from __future__ import annotations

import numpy as np

from vln3d.data.layout import CAMERAS, YAWS
from vln3d.data.synthetic import trig

TILT_DEG = (42.0, 0.0, -42.0)
CAM_DZ = (-0.033, 0.0, 0.033)
# Real undistorted intrinsics at 1280x1024 (scan 1LXtFkjw3qL), per camera.
REAL_K = ((1076.45, 1077.19, 631.116, 509.202), (1076.01, 1076.38, 635.509, 511.999),
          (1075.52, 1075.90, 633.844, 514.337))


def camera_to_world(position: np.ndarray, heading: float, tilt: float) -> np.ndarray:
    """4x4 OpenGL camera-to-world: columns right, up, -forward; heading/tilt in radians."""
    sh, ch = trig.sincos(heading)
    st, ct = trig.sincos(tilt)
    fwd = np.array([sh * ct, ch * ct, st])
    right = np.array([ch, -sh, 0.0])
    up = np.cross(right, fwd)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, up, -fwd, position
    return T


def intrinsics(cam: int, width: int, height: int) -> np.ndarray:
    """The real camera's intrinsics scaled to ``width`` x ``height``."""
    fx, fy, cx, cy = REAL_K[cam]
    sx, sy = width / 1280.0, height / 1024.0
    return np.array([[fx * sx, 0, cx * sx], [0, fy * sy, cy * sy], [0, 0, 1]], dtype=np.float64)


def rig(position: np.ndarray, heading0: float) -> dict[tuple[int, int], np.ndarray]:
    """(cam, yaw) -> camera-to-world for a viewpoint whose level camera sits at ``position``."""
    out = {}
    for cam in range(CAMERAS):
        for yaw in range(YAWS):
            p = np.asarray(position, dtype=np.float64) + np.array([0.0, 0.0, CAM_DZ[cam]])
            out[cam, yaw] = camera_to_world(p, heading0 + 60.0 * yaw * trig.DEG, TILT_DEG[cam] * trig.DEG)
    return out
