"""Source resolvers more than one stage declares: a scan's connectivity graph and a viewpoint's
18 undistorted colour images (names as the keys, so moving the data root invalidates nothing)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vln3d.data.connectivity import graph_path
from vln3d.data.layout import CAMERAS, YAWS, ScanLayout, color_name
from vln3d.pipeline import Partition, SourceContext
from vln3d.stages.datasets import connectivity_dir


def graph_file(part: Partition, p: Any, ctx: SourceContext) -> dict[str, Path]:
    """``<scan>_connectivity.json`` from the dataset's connectivity folder."""
    path = graph_path(connectivity_dir(ctx.dataset, ctx.data_root), part.scan)
    return {path.name: path}


def colour_images(part: Partition, p: Any, ctx: SourceContext) -> dict[str, Path]:
    """The viewpoint's 18 ``undistorted_color_images``, by file name."""
    lay = ScanLayout(ctx.data_root, part.scan)
    return {color_name(part.viewpoint, c, y): lay.color_path(part.viewpoint, c, y)
            for c in range(CAMERAS) for y in range(YAWS)}
