"""Pictures of a voxel grid: a bird's-eye view and a 3D view in the ADE20K palette with a legend
of the classes present; PLY export of voxel centres or of a semantic point cloud."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vln3d.colours import distinct_colours
from vln3d.data.categories import ade20k_classes, ade20k_palette

CEILING = 5  # ADE20K train id of "ceiling": hidden in the pictures so the rooms can be seen


def dominant_classes(outputs: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per occupied cell: coords (k, 3), dominant class (k,), point count (k,)."""
    coords = np.asarray(outputs["coords"])
    offsets = np.asarray(outputs["offsets"]).astype(np.int64)
    classes, counts = np.asarray(outputs["classes"]), np.asarray(outputs["counts"]).astype(np.int64)
    k = len(coords)
    cell = np.repeat(np.arange(k), np.diff(offsets))
    best = np.zeros(k, dtype=np.int64)
    dom = np.zeros(k, dtype=np.int64)
    order = np.lexsort((counts, cell))  # within a cell, the largest count comes last
    dom[cell[order]] = classes[order]
    np.add.at(best, cell, counts)
    return coords, dom, best


def voxel_png(outputs: dict[str, Any], params: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    coords, dom, n = dominant_classes(outputs)
    total, keep = len(coords), dom != CEILING
    coords, dom, n = coords[keep], dom[keep], n[keep]
    nx, ny, nz = params.shape
    names = ade20k_classes()
    totals = np.bincount(dom, weights=n, minlength=150)
    present = [int(c) for c in np.argsort(-totals) if totals[c] > 0][:24]
    pal = ade20k_palette() / 255.0
    for c, rgb in zip(present, distinct_colours([pal[c] for c in present]), strict=True):
        pal[c] = rgb  # the legend's classes in colours it can tell apart
    bev = np.ones((ny, nx, 3))
    # bird's-eye: per column the class of its highest non-ceiling cell
    order = np.lexsort((coords[:, 2], coords[:, 1], coords[:, 0]))
    for (ix, iy, _), c in zip(coords[order], dom[order], strict=True):
        bev[ny - 1 - iy, ix] = pal[c]
    fig = plt.figure(figsize=(13, 6), dpi=100)
    ax = fig.add_subplot(1, 2, 1)
    ext = [-params.half_extent_xy, params.half_extent_xy, -params.half_extent_xy, params.half_extent_xy]
    ax.imshow(bev, extent=ext, interpolation="nearest")
    ax.plot(0, 0, "k+", ms=12, label="the viewpoint")
    ax.set_title(f"bird's-eye view: the top non-ceiling cell of each of {len(np.unique(coords[:, :2], axis=0))} "
                 "columns\n(white: no occupied cell, free or unseen; +: the viewpoint)", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    sel = np.arange(len(coords))
    if len(sel) > 25000:
        sel = np.random.default_rng(0).choice(len(sel), 25000, replace=False)
    centre = (coords[sel] + 0.5) * [params.voxel_xy, params.voxel_xy, params.voxel_z] - [
        params.half_extent_xy, params.half_extent_xy, params.half_extent_z]
    ax3.scatter(centre[:, 0], centre[:, 1], centre[:, 2], c=pal[dom[sel]], s=2, depthshade=False)
    shown = f"{len(sel)} of " if len(sel) < len(coords) else ""
    ax3.set_title(f"{shown}{len(coords)} occupied cells shown, of {total} in the {nx}x{ny}x{nz} grid "
                  f"({total - len(coords)} ceiling cells hidden)", fontsize=9)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_box_aspect((1, 1, params.half_extent_z / params.half_extent_xy))
    fig.legend([Patch(color=pal[c]) for c in present], [names[c].name for c in present],
               loc="center right", fontsize=8, frameon=False, title="class (by points)", title_fontsize=8)
    fig.text(0.01, 0.01, "Cells coloured by their dominant ADE20K class (ADE20K palette; near-identical colours "
             "replaced so the legend is unambiguous). Axes in metres, centred on the viewpoint.", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 0.86, 1))
    fig.savefig(path)
    plt.close(fig)


def write_ply(path: Path, xyz: np.ndarray, labels: np.ndarray) -> None:
    """Points (metres) coloured by ADE20K class, with the class id itself as a vertex property
    ``class`` (binary little-endian PLY, numpy only; opens in MeshLab / CloudCompare / open3d,
    which reads the colours; plyfile and trimesh read ``class`` too)."""
    labels = np.asarray(labels).astype(np.int64)
    pal = np.vstack([ade20k_palette(), np.full((106, 3), 128, np.uint8)])
    rows = np.zeros(len(labels), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                        ("blue", "u1"), ("class", "<u2")])
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    rows["x"], rows["y"], rows["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    colours = pal[np.clip(labels, 0, len(pal) - 1)]
    rows["red"], rows["green"], rows["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    rows["class"] = labels
    header = ("ply\nformat binary_little_endian 1.0\ncomment vln3d: class = ADE20K class id (0-based)\n"
              f"element vertex {len(rows)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty ushort class\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rows.tobytes())


def voxel_ply(outputs: dict[str, Any], params: Any, path: Path) -> None:
    coords, dom, _ = dominant_classes(outputs)
    centre = (coords + 0.5) * [params.voxel_xy, params.voxel_xy, params.voxel_z] - [
        params.half_extent_xy, params.half_extent_xy, params.half_extent_z]
    write_ply(path, centre, dom)


def points_ply(outputs: dict[str, Any], params: Any, path: Path) -> None:
    write_ply(path, np.asarray(outputs["points"]) / 1000.0, outputs["labels"])
