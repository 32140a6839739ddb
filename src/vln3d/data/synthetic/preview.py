"""A top-down picture of a synthetic scan: rooms, furniture in the ADE20K palette, doorways,
viewpoints (grey: not included) with their navigation edges, and one episode in red."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vln3d.colours import distinct_colours
from vln3d.data.categories import ade20k_index, ade20k_palette

if TYPE_CHECKING:
    from vln3d.data.synthetic.generate import SynthScan


def draw_plan(s: SynthScan, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    palette, index = ade20k_palette() / 255.0, ade20k_index()
    fig, ax = plt.subplots(figsize=(8, 8 * s.plan.depth / s.plan.width + 0.6), dpi=110)
    for r in s.plan.rooms:
        ax.add_patch(Rectangle((r.x0, r.y0), r.x1 - r.x0, r.y1 - r.y0, fill=False, lw=2, ec="0.25"))
        ax.text(*r.center, r.kind, ha="center", va="center", fontsize=9, color="0.3", alpha=0.8)
    furniture = [o for o in s.mesh.objects if o.ade20k not in ("wall", "floor", "ceiling", "windowpane", "door")]
    kinds = list(dict.fromkeys(o.ade20k for o in furniture))
    colour = dict(zip(kinds, distinct_colours([palette[index[k]] for k in kinds]), strict=True))
    for o in furniture:
        b = o.bounds
        ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color=colour[o.ade20k], alpha=0.85, lw=0))
    for d in s.plan.doors:
        ax.plot(d.x, d.y, "s", color="saddlebrown", ms=6)
    pos, inc, unob = s.placed.positions, s.placed.included, s.placed.unobstructed
    i, j = np.nonzero(np.triu(unob))
    for a, b in zip(i, j, strict=True):
        ax.plot(pos[[a, b], 0], pos[[a, b], 1], "-", color="tab:blue", lw=0.7, alpha=0.6)
    ax.plot(pos[inc, 0], pos[inc, 1], "o", color="tab:blue", ms=4)
    ax.plot(pos[~inc, 0], pos[~inc, 1], "o", color="0.6", ms=4)
    marks = [Line2D([], [], marker="s", color="saddlebrown", ls="", label="doorway"),
             Line2D([], [], marker="o", color="tab:blue", label="viewpoint, navigation edge"),
             Line2D([], [], marker="o", color="0.6", ls="", label="viewpoint not included")]
    if s.episodes:
        ep = s.episodes[0]
        xy = np.array([pos[s.ids.index(v), :2] for v in ep.path])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="red", lw=2.5)
        ax.plot(*xy[0], "o", color="red", ms=9, mfc="white", mew=2)
        ax.plot(*xy[-1], "*", color="red", ms=14)
        marks += [Line2D([], [], color="red", lw=2.5, label="episode 0: ground-truth path"),
                  Line2D([], [], marker="o", color="red", mfc="white", mew=2, ls="", label="its start"),
                  Line2D([], [], marker="*", color="red", ms=12, ls="", label="its goal")]
        said = textwrap.fill(f"red: {ep.instructions[0]}", 100)
        ax.set_title(f"{s.scan}: {int(inc.sum())} viewpoints, {len(s.episodes)} episodes\n{said}", fontsize=8)
    handles = marks + [Rectangle((0, 0), 1, 1, color=colour[k]) for k in kinds]
    ax.legend(handles, [h.get_label() for h in marks] + kinds, loc="upper left", bbox_to_anchor=(1.01, 1),
              fontsize=7, frameon=False)
    ax.set_xlim(-0.3, s.plan.width + 0.3)
    ax.set_ylim(-0.3, s.plan.depth + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
