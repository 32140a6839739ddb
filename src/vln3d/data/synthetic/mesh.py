"""Triangle soup built from labelled boxes, with per-face category, object and colour."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# The 12 triangles of a unit box, outward-facing (counter-clockwise seen from outside).
_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64)
_TRIS = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int64)


@dataclass
class SceneObject:
    """One labelled object: its Matterport category, ADE20K name, room and footprint."""

    index: int
    kind: str
    category_id: int
    ade20k: str
    room: int
    bounds: tuple[float, float, float, float, float, float]  # x0 y0 z0 x1 y1 z1
    color: tuple[int, int, int]


@dataclass
class MeshBuilder:
    """Accumulates boxes; every triangle remembers its object."""

    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    face_object: list[np.ndarray] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)
    _nv: int = 0

    def new_object(self, kind: str, category_id: int, ade20k: str, room: int,
                   color: tuple[int, int, int]) -> SceneObject:
        obj = SceneObject(len(self.objects), kind, category_id, ade20k, room, (np.inf,) * 3 + (-np.inf,) * 3, color)
        self.objects.append(obj)
        return obj

    def box(self, obj: SceneObject, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> None:
        lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if np.any(hi_a - lo_a <= 1e-4):
            return
        self.vertices.append(lo_a + _CORNERS * (hi_a - lo_a))
        self.faces.append(_TRIS + self._nv)
        self.face_object.append(np.full(len(_TRIS), obj.index, dtype=np.int32))
        self._nv += 8
        b = obj.bounds
        obj.bounds = (min(b[0], lo[0]), min(b[1], lo[1]), min(b[2], lo[2]),
                      max(b[3], hi[0]), max(b[4], hi[1]), max(b[5], hi[2]))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (n, 3) float64, faces (m, 3) int64, face object index (m,) int32)."""
        return np.concatenate(self.vertices), np.concatenate(self.faces), np.concatenate(self.face_object)
