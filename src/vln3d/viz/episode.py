"""One episode seen from above: the floor plan, the navigation graph, the reference path and the
path an agent took (`pipeline evaluate ... --draw INSTR_ID --png FILE`).

The floor plan is drawn from the scan's house mesh (``house_segmentations/<scan>.ply``, which
real Matterport3D scans and the synthetic ones both have) when it is given: the floor's
triangles near the start viewpoint's floor (its camera height below it, from the graph) filled,
and the walls' triangles in the two metres above that floor drawn as their footprints. Without
a mesh the graph alone is drawn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

SUCCESS_M = 3.0  # R2R's success radius


def floor_plan(xyz: np.ndarray, faces: np.ndarray, floor_z: float) -> tuple[np.ndarray, np.ndarray]:
    """The mesh as a plan at ``floor_z``: (floor triangles (f, 3, 2), wall segments (w, 2, 2)).
    A floor triangle faces up (normal within 25 degrees of +z) with its centre within 0.3 m of
    the floor; a wall triangle is near-vertical (normal within 17 degrees of horizontal) with its
    centre 0.2-2.0 m above the floor, drawn as its longest edge seen from above."""
    tri = xyz[faces]  # (m, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-12
    nz = np.zeros(len(tri))
    nz[ok] = np.abs(n[ok, 2]) / length[ok]
    cz = tri[:, :, 2].mean(axis=1) - floor_z
    floors = tri[(nz > 0.9) & (np.abs(cz) < 0.3)][:, :, :2]
    walls = tri[ok & (nz < 0.3) & (cz > 0.2) & (cz < 2.0)][:, :, :2]
    if len(walls):
        edges = np.stack([walls[:, [0, 1]], walls[:, [1, 2]], walls[:, [2, 0]]], axis=1)  # (w, 3, 2, 2)
        longest = np.linalg.norm(edges[:, :, 1] - edges[:, :, 0], axis=2).argmax(axis=1)
        walls = edges[np.arange(len(edges)), longest]
    return floors, walls.reshape(-1, 2, 2)


def episode_png(graph: Any, reference: Sequence[str], taken: Sequence[str], scores: Mapping[str, float],
                instr_id: str, instruction: str, out: Path, mesh_xyz: np.ndarray | None = None,
                mesh_faces: np.ndarray | None = None) -> None:
    """Write the picture of one episode: ``graph`` (a NavGraph), the ``reference`` path, the
    path ``taken``, its ``scores`` (ne, sr, spl, ...) and, with a mesh, the floor plan under them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(8.5, 8.0), dpi=110)
    start = graph.index[reference[0]]
    floor_z = float(graph.positions[start, 2] - graph.heights[start])
    if mesh_xyz is not None and mesh_faces is not None:
        floors, walls = floor_plan(mesh_xyz, mesh_faces, floor_z)
        ax.add_collection(PolyCollection(floors, facecolor="0.92", edgecolor="none", zorder=0))
        ax.add_collection(LineCollection(walls, colors="0.35", linewidths=0.8, zorder=1))
    ids = graph.included_ids
    pos = {v: graph.position(v)[:2] for v in ids}
    same_floor = {v for v in ids if abs(graph.position(v)[2] - graph.positions[start, 2]) < 1.5}
    edges = [(pos[a], pos[b]) for a in same_floor for b in graph.neighbors(a) if b in same_floor and a < b]
    ax.add_collection(LineCollection(edges, colors="0.75", linewidths=0.6, zorder=2, label="navigable edge"))
    xy = np.array([pos[v] for v in sorted(same_floor)])
    ax.scatter(xy[:, 0], xy[:, 1], s=9, color="0.55", zorder=3, label="viewpoint")
    goal = pos[reference[-1]]
    ax.add_patch(Circle(goal, SUCCESS_M, fill=False, ls="--", color="tab:green", lw=1, zorder=3,
                        label=f"success radius ({SUCCESS_M:.0f} m)"))
    ref = np.array([pos[v] for v in reference])
    ax.plot(ref[:, 0], ref[:, 1], "-", color="tab:green", lw=3, alpha=0.75, zorder=4, label="reference path")
    went = np.array([graph.position(v)[:2] for v in taken])
    ax.plot(went[:, 0], went[:, 1], "-o", color="tab:red", lw=1.6, ms=3.5, zorder=5, label="predicted path")
    ax.scatter(*ref[0], marker="^", s=120, color="black", zorder=6, label="start")
    ax.scatter(*goal, marker="*", s=220, color="tab:green", edgecolor="black", zorder=6, label="goal")
    ax.scatter(*went[-1], marker="X", s=110, color="tab:red", edgecolor="black", zorder=6, label="stopped")
    every = np.concatenate([xy, ref, went])
    lo, hi = every.min(axis=0) - SUCCESS_M - 0.5, every.max(axis=0) + SUCCESS_M + 0.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, world)")
    ax.set_ylabel("y (m, world)")
    ax.legend(fontsize=7, loc="upper right", framealpha=0.9)
    shown = ", ".join(f"{k.upper()} {scores[k]:.2f}{' m' if k == 'ne' else ''}"
                      for k in ("sr", "spl", "ne", "cls", "ndtw") if k in scores)
    ax.set_title(f"{graph.scan} · {instr_id}: {shown}", fontsize=10)
    text = instruction if len(instruction) <= 240 else instruction[:239] + "…"
    plan = ("floor plan from the house mesh (grey: floor; dark: walls and the sides of objects, 0.2-2 m above the "
            "floor), " if mesh_xyz is not None else "")
    fig.text(0.01, 0.01, f"\"{text}\"\n{plan}the viewpoints on the start's floor and their edges; NE in metres.",
             fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(out)
    plt.close(fig)
