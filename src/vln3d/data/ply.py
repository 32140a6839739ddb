"""A small PLY reader/writer for triangle meshes with per-face attributes (numpy only).

Matterport3D's ``house_segmentations/<scan>.ply`` is binary little-endian with vertex
``x y z nx ny nz tx ty red green blue`` and face ``vertex_indices material_id segment_id
category_id``; open3d drops the face attributes, hence this reader. ASCII files work too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln3d.errors import DataError

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


@dataclass
class Mesh:
    """Vertices (structured array) and triangles (m, 3) with face attributes (m,) each."""

    vertices: np.ndarray
    faces: np.ndarray
    face_data: dict[str, np.ndarray]

    @property
    def xyz(self) -> np.ndarray:
        v = self.vertices
        return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)


def read_ply(path: Path) -> Mesh:
    """Read a triangle mesh; anything else (quads, unknown format) is a DataError naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise DataError(f"cannot read mesh {path}: {e}") from None
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file")
    header = raw[:end].decode("ascii", "replace").splitlines()
    body = raw[raw.index(b"\n", end) + 1:]
    fmt, elements = None, []
    for line in header[1:]:
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format":
            fmt = t[1]
        elif t[0] == "element":
            elements.append((t[1], int(t[2]), []))
        elif t[0] == "property":
            elements[-1][2].append(t[1:])
    if fmt not in ("binary_little_endian", "ascii"):
        raise DataError(f"{path}: PLY format {fmt!r} is not supported (binary_little_endian or ascii)")
    try:
        return _parse(elements, body, fmt, path)
    except (ValueError, IndexError, KeyError) as e:
        raise DataError(f"{path}: malformed or truncated PLY ({e})") from None


def _parse(elements, body: bytes, fmt: str, path: Path) -> Mesh:
    verts = faces = None
    face_data: dict[str, np.ndarray] = {}
    tokens = body.split() if fmt == "ascii" else None
    pos = 0
    for name, count, props in elements:
        if name == "vertex":
            dt = np.dtype([(p[1], "<" + _TYPES[p[0]]) for p in props])
            if tokens is not None:
                vals = np.array(tokens[pos:pos + count * len(props)], dtype=np.float64).reshape(count, -1)
                verts = np.zeros(count, dtype=dt)
                for i, p in enumerate(props):
                    verts[p[1]] = vals[:, i]
                pos += count * len(props)
            else:
                verts = np.frombuffer(body, dtype=dt, count=count, offset=pos).copy()
                pos += dt.itemsize * count
        elif name == "face":
            fields = []
            for p in props:
                if p[0] == "list":
                    if p[1] not in ("uchar", "uint8"):
                        raise ValueError("face list counts must be uchar")
                    fields += [("n", "u1"), ("idx", "<" + _TYPES[p[2]], (3,))]
                else:
                    fields.append((p[1], "<" + _TYPES[p[0]]))
            dt = np.dtype(fields)
            if tokens is not None:
                width = sum(1 if len(f) == 2 else 3 for f in fields)
                vals = np.array(tokens[pos:pos + count * width], dtype=np.int64).reshape(count, width)
                arr = np.zeros(count, dtype=dt)
                col = 0
                for f in fields:
                    if len(f) == 3:
                        arr[f[0]] = vals[:, col:col + 3]
                        col += 3
                    else:
                        arr[f[0]] = vals[:, col]
                        col += 1
                pos += count * width
            else:
                if len(body) < pos + dt.itemsize * count:
                    raise ValueError(f"need {dt.itemsize * count} bytes of faces")
                arr = np.frombuffer(body, dtype=dt, count=count, offset=pos).copy()
                pos += dt.itemsize * count
            if np.any(arr["n"] != 3):
                raise ValueError("only triangle faces are supported")
            faces = arr["idx"].astype(np.int64)
            face_data = {f[0]: arr[f[0]].copy() for f in fields if f[0] not in ("n", "idx")}
        else:
            raise ValueError(f"unsupported element {name!r}")
    if verts is None or faces is None:
        raise ValueError("a mesh needs vertex and face elements")
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise ValueError("face indices out of range")
    return Mesh(verts, faces, face_data)


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, face_data: dict[str, np.ndarray]) -> None:
    """Write a binary little-endian PLY (vertices: structured array; faces: (m, 3))."""
    inv = {v: k for k, v in _TYPES.items() if k in ("uchar", "int", "float", "double", "ushort", "short", "uint")}
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    for name in vertices.dtype.names:
        lines.append(f"property {inv[vertices.dtype[name].str[1:]]} {name}")
    lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    fields = [("n", "u1"), ("idx", "<i4", (3,))]
    for name, arr in face_data.items():
        lines.append(f"property {inv[arr.dtype.str[1:]]} {name}")
        fields.append((name, arr.dtype.str))
    lines.append("end_header")
    rec = np.zeros(len(faces), dtype=np.dtype(fields))
    rec["n"] = 3
    rec["idx"] = faces
    for name, arr in face_data.items():
        rec[name] = arr
    with open(path, "wb") as f:
        f.write(("\n".join(lines) + "\n").encode("ascii"))
        f.write(vertices.astype(vertices.dtype.newbyteorder("<")).tobytes())
        f.write(rec.tobytes())
