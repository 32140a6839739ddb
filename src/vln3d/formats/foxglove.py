"""Foxglove message schemas (JSON encoding) for MCAP artifacts, so files open in Foxglove.

Field names follow Foxglove's schemas; in JSON encoding ``bytes`` fields are base64 strings.
"""

from __future__ import annotations

import base64

import numpy as np

from vln3d.formats.mcap_log import Schema

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

COMPRESSED_IMAGE = Schema("foxglove.CompressedImage", {
    "title": "foxglove.CompressedImage", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                   "data": {"type": "string", "contentEncoding": "base64"}, "format": {"type": "string"}},
})
FRAME_TRANSFORM = Schema("foxglove.FrameTransform", {
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                   "translation": _VEC3, "rotation": _QUAT},
})
CAMERA_CALIBRATION = Schema("foxglove.CameraCalibration", {
    "title": "foxglove.CameraCalibration", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "width": {"type": "integer"},
                   "height": {"type": "integer"}, "distortion_model": {"type": "string"},
                   "D": {"type": "array", "items": {"type": "number"}},
                   "K": {"type": "array", "items": {"type": "number"}},
                   "R": {"type": "array", "items": {"type": "number"}},
                   "P": {"type": "array", "items": {"type": "number"}}},
})


def timestamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def compressed_image(ns: int, frame: str, data: bytes, fmt: str) -> dict:
    return {"timestamp": timestamp(ns), "frame_id": frame, "data": base64.b64encode(data).decode(), "format": fmt}


def quaternion(R: np.ndarray) -> dict[str, float]:
    """A rotation matrix as a unit quaternion {x, y, z, w}."""
    m = np.asarray(R, dtype=np.float64)
    w = np.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def frame_transform(ns: int, parent: str, child: str, T: np.ndarray) -> dict:
    t = T[:3, 3]
    return {"timestamp": timestamp(ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])}, "rotation": quaternion(T[:3, :3])}
