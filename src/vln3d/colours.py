"""Colours a legend can tell apart: the ADE20K palette, minus its near-duplicates in one picture.

Several ADE20K classes have almost the same colour (wardrobe, pillow and armchair are three
cyans). In one picture, a class whose colour is within ``min_dist`` of a class drawn before it
gets the next colour of a qualitative fallback list that is far from every colour in use.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _fallback() -> np.ndarray:
    import matplotlib

    cmaps = [matplotlib.colormaps[n] for n in ("tab20", "tab20b", "tab20c", "Set1", "Dark2")]
    return np.array([c.colors[i][:3] for c in cmaps for i in range(c.N)], dtype=np.float64)


def distinct_colours(colours: Sequence[Sequence[float]], min_dist: float = 0.3,
                     reserved: Sequence[Sequence[float]] = ((1.0, 1.0, 1.0),)) -> list[tuple[float, float, float]]:
    """``colours`` (RGB in [0, 1], in legend order) with every near-duplicate of an earlier one (or
    of a ``reserved`` colour: the white background) replaced by a fallback colour at least
    ``min_dist`` (Euclidean, RGB) from all colours in use."""
    used = [np.asarray(r, dtype=np.float64) for r in reserved]
    out: list[np.ndarray] = []
    spare = list(_fallback())
    for c in np.asarray(colours, dtype=np.float64).reshape(-1, 3):
        if all(np.linalg.norm(c - o) >= min_dist for o in (*used, *out)):
            out.append(c)
            continue
        taken = [*used, *out]
        pick = next((s for s in spare if all(np.linalg.norm(s - o) >= min_dist for o in taken)), None)
        if pick is None:  # more classes than colours that far apart: the one farthest from all in use
            pick = max([c, *spare], key=lambda s: min(np.linalg.norm(s - o) for o in taken))
        spare = [s for s in spare if s is not pick]
        out.append(pick)
    return [(float(r), float(g), float(b)) for r, g, b in out]
