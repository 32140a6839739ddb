"""What ``pipeline check-data`` checks of a scan beyond its viewpoints: the house mesh, and .conf
lines that belong to no viewpoint (an unknown keyword, a line cut short).

:func:`vln3d.data.check.check_scan` checks each included viewpoint's camera lines and images; a
problem no viewpoint owns would pass it. These are the scan's own files.
"""

from __future__ import annotations

from pathlib import Path

from vln3d.data.conf import read_conf
from vln3d.data.layout import ScanLayout
from vln3d.data.ply import read_ply
from vln3d.data.ply_extent import extent_problem
from vln3d.errors import DataError


def scan_file_problems(data_root: Path, scan: str, viewpoints: list[str], read_mesh: bool = True) -> list[str]:
    """One line per problem: the mesh missing, or malformed (``read_mesh``: it is read whole), a
    .conf line that is an error and names none of ``viewpoints``."""
    layout = ScanLayout(data_root, scan)
    problems = []
    if not layout.mesh_path.is_file():
        problems.append(f"missing {layout.mesh_path} (the house mesh: the mesh segmenter, the floor plans and "
                        "region queries read it)")
    elif read_mesh:
        try:
            read_ply(layout.mesh_path)
            extent = extent_problem(layout.mesh_path)
        except DataError as e:
            extent = str(e)
        if extent:
            problems.append(extent)
    try:
        conf = read_conf(layout.conf_path, strict=False)
    except DataError:
        return problems  # check_scan names an unreadable .conf
    problems += [f"{conf.path}: line {no}: {msg} ({raw[:60]!r})" for no, raw, msg in conf.errors
                 if not any(vp in raw for vp in viewpoints)]
    return problems
