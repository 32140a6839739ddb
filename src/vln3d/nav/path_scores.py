"""The metrics VLN-DUET and HAMT report beyond Matterport3DSimulator's eval.py: CLS and the
oracle error, per instruction.

- **CLS** (Jain et al. 2019, "Stay on the Path"): path coverage PC = the mean over the reference's
  viewpoints r of exp(-d(r, P) / 3 m), d(r, P) the graph distance from r to the nearest visited
  viewpoint; expected length EPL = PC x the reference's length; length score LS = EPL / (EPL +
  |EPL - PL|), PL the predicted path's length; CLS = PC x LS. As DUET's ``cal_cls``: lengths are
  summed graph distances between consecutive viewpoints, the predicted path without repeats.
- **Oracle error**: the graph distance to the goal of the nearest viewpoint visited (OSR is
  oracle error < 3 m).

Not imported by the navigator's stage: these are read-side metrics (``pipeline evaluate``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

from vln3d.data.connectivity import NavGraph

SUCCESS_M = 3.0


def _length(graph: NavGraph, nodes: Sequence[str]) -> float:
    return float(sum(graph.distance(a, b) for a, b in itertools.pairwise(nodes)))


def cls(graph: NavGraph, path: Sequence[str], reference: Sequence[str], threshold: float = SUCCESS_M) -> float:
    """Coverage weighted by length score of ``path`` against ``reference`` (viewpoint ids)."""
    pc = sum(math.exp(-min(graph.distance(r, v) for v in path) / threshold) for r in reference) / len(reference)
    expected = pc * _length(graph, reference)
    taken = _length(graph, path)
    denom = expected + abs(expected - taken)
    return pc * (expected / denom if denom > 0 else 1.0)


def oracle_error(graph: NavGraph, path: Sequence[str], goal: str) -> float:
    """The graph distance to ``goal`` of the nearest viewpoint of ``path`` (metres)."""
    return min(graph.distance(v, goal) for v in path)


def without_repeats(path: Sequence[str]) -> list[str]:
    """The visited viewpoints with staying in place dropped (a stop repeats the last one)."""
    return [v for i, v in enumerate(path) if i == 0 or v != path[i - 1]]
