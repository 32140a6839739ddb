"""Does a PLY hold what its header declares, no more and no less?

:func:`vln3d.data.ply.read_ply` reads the elements its header declares and stops, so a header
whose face count was cut (a file grown, or damaged) loses faces without a word. This checks the
body's length against the header: for a binary file the declared elements' bytes (a face's list
of 3 indices, as Matterport3D's meshes have), for an ASCII one their lines.
"""

from __future__ import annotations

from pathlib import Path

from vln3d.errors import DataError

_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
          "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _header(path: Path) -> tuple[str, list[tuple[str, int, list[list[str]]]], bytes]:
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file")
    fmt, elements = "", []
    for line in raw[:end].decode("ascii", "replace").splitlines()[1:]:
        t = line.split()
        if t and t[0] == "format":
            fmt = t[1]
        elif t and t[0] == "element":
            elements.append((t[1], int(t[2]), []))
        elif t and t[0] == "property" and elements:
            elements[-1][2].append(t[1:])
    return fmt, elements, raw[raw.index(b"\n", end) + 1:]


def extent_problem(path: Path) -> str:
    """Why the PLY at ``path`` holds other than its header declares ("" when it holds just that)."""
    try:
        fmt, elements, body = _header(Path(path))
        declared = sum(count for _, count, _ in elements)
        if fmt == "ascii":
            held = sum(1 for line in body.splitlines() if line.strip())
            what = f"{held} element lines"
            size = declared
        else:
            size = 0
            for _, count, props in elements:
                per = sum(1 + 3 * _SIZES[p[2]] if p[0] == "list" else _SIZES[p[0]] for p in props)
                size += count * per
            held, what = len(body), f"{len(body)} bytes"
    except DataError as e:
        return str(e)
    except (OSError, ValueError, KeyError, IndexError) as e:
        return f"{path}: cannot read its header ({type(e).__name__}: {e})"
    if held == size:
        return ""
    counts = ", ".join(f"{name} {count}" for name, count, _ in elements)
    more = "more" if held > size else "less"
    return (f"{path}: its header declares element {counts} ({size} {'lines' if fmt == 'ascii' else 'bytes'}), but it "
            f"holds {what}: {more} than declared (a count cut short, or a truncated file)")
