"""R2R evaluation of trajectories in the official submission format (``tasks/R2R/eval.py`` rules).

A submission is ``[{"instr_id": "<path_id>_<k>", "trajectory": [[viewpoint, heading, elevation], ...]}]``.
Per instruction: NE = graph distance from the last viewpoint to the goal; SR = NE < 3 m; OSR = some
visited viewpoint within 3 m; TL = summed length of the moves; SPL = SR * d / max(TL, d) with d
the shortest start -> goal distance; nDTW = exp(-DTW(path, reference) / (|reference| * 3 m)) on
graph distances and SDTW = SR * nDTW (Ilharco et al. 2019). A trajectory that starts elsewhere
than its episode, moves between viewpoints without an edge, or names an unknown viewpoint is
rejected with an error naming its instr_id; so are missing and duplicate instr_ids.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.data.connectivity import NavGraph, load_graph
from vln3d.data.jsonfile import finite_number, read_json
from vln3d.data.r2r import Episode
from vln3d.errors import DataError

SUCCESS_M = 3.0
METRICS = ("ne", "sr", "osr", "spl", "tl", "ndtw", "sdtw", "steps")


@dataclass(frozen=True)
class Scores:
    """One instruction's metrics."""

    ne: float
    sr: float
    osr: float
    spl: float
    tl: float
    ndtw: float
    sdtw: float
    steps: int


def load_submission(path: Path) -> dict[str, list[str]]:
    """``instr_id -> visited viewpoints`` (headings dropped) from a submission file."""
    return parse_submission(read_json(path, f"trajectory file {path} does not exist"), str(path))


def parse_submission(data: Any, where: str) -> dict[str, list[str]]:
    if not isinstance(data, list):
        raise DataError(f"{where}: expected a JSON list of {{instr_id, trajectory}} objects")
    out: dict[str, list[str]] = {}
    for i, item in enumerate(data):
        if not isinstance(item, dict) or "instr_id" not in item or "trajectory" not in item:
            raise DataError(f"{where}: entry {i} needs 'instr_id' and 'trajectory'")
        iid = str(item["instr_id"])
        if iid in out:
            raise DataError(f"{where}: instr_id {iid} appears twice")
        traj = item["trajectory"]
        if not isinstance(traj, list) or not traj:
            raise DataError(f"{where}: instr_id {iid}: 'trajectory' must be a non-empty list")
        out[iid] = _visited(traj, f"{where}: instr_id {iid}")
    return out


def _visited(traj: list[Any], where: str) -> list[str]:
    """The viewpoints of one trajectory. A step is ``[viewpoint, heading, elevation]`` (the R2R
    leaderboard format) or, as VLN-DUET's ``submit_*.json`` writes it, the list of viewpoints one
    decision moved through (``[[vp], [vp, vp], ...]``), which DUET's evaluator concatenates."""
    vps: list[str] = []
    for j, step in enumerate(traj):
        if isinstance(step, list | tuple) and step and all(isinstance(v, str) for v in step):
            vps.extend(step)  # DUET: the graph path of one decision
            continue
        if not (isinstance(step, list | tuple) and len(step) == 3 and isinstance(step[0], str)):
            raise DataError(f"{where}: step {j} must be [viewpoint, heading, elevation] (R2R) or a list of "
                            "viewpoints (VLN-DUET)")
        if not (finite_number(step[1]) and finite_number(step[2])):
            raise DataError(f"{where}: step {j}: heading and elevation must be finite numbers "
                            f"(radians), got {step[1]!r}, {step[2]!r}")
        vps.append(step[0])
    return vps


def dtw(graph: NavGraph, path: Sequence[str], ref: Sequence[str]) -> float:
    """Dynamic time warping between two viewpoint sequences, graph distances as the cost."""
    n, m = len(path), len(ref)
    cost = np.full((n + 1, m + 1), np.inf)
    cost[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            d = graph.distance(path[i - 1], ref[j - 1])
            cost[i, j] = d + min(cost[i - 1, j], cost[i, j - 1], cost[i - 1, j - 1])
    return float(cost[n, m])


def score_path(graph: NavGraph, ep: Episode, path: Sequence[str], instr_id: str) -> Scores:
    """Metrics of one visited-viewpoint sequence against its episode; invalid moves are errors."""
    if path[0] != ep.path[0]:
        raise DataError(f"instr_id {instr_id}: the trajectory starts at {path[0]}, not at the episode's start "
                        f"{ep.path[0]}")
    moves = [(a, b) for a, b in itertools.pairwise(path) if a != b]
    for a, b in moves:
        if b not in graph.index or a not in graph.index:
            raise DataError(f"instr_id {instr_id}: viewpoint {b if b not in graph.index else a} is not in scan "
                            f"{ep.scan}")
        if not graph.adjacency[graph.index[a], graph.index[b]]:
            raise DataError(f"instr_id {instr_id}: moves from {a} to {b}, which the navigation graph does not join")
    goal = ep.path[-1]
    ne = graph.distance(path[-1], goal)
    tl = float(sum(graph.edge_length(a, b) for a, b in moves))
    shortest = graph.distance(ep.path[0], goal)
    sr = float(ne < SUCCESS_M)
    osr = float(min(graph.distance(v, goal) for v in path) < SUCCESS_M)
    spl = sr * shortest / max(tl, shortest) if max(tl, shortest) > 0 else sr
    dedup = [path[0]] + [b for _, b in moves]
    ndtw = math.exp(-dtw(graph, dedup, ep.path) / (len(ep.path) * SUCCESS_M))
    return Scores(ne, sr, osr, spl, tl, ndtw, sr * ndtw, len(moves))


def evaluate(submission: Mapping[str, Sequence[str]], episodes: Sequence[Episode],
             graph_of: Callable[[str], NavGraph], allow_missing: bool = False
             ) -> tuple[dict[str, float], dict[str, Scores]]:
    """(mean metrics, per-instruction scores). Every instr_id of ``episodes`` must be in the
    submission unless ``allow_missing``; ids of other episodes are errors."""
    by_id = {iid: ep for ep in episodes for iid in ep.instr_ids()}
    unknown = sorted(set(submission) - set(by_id))
    if unknown:
        raise DataError(f"instr_id {unknown[0]} is not in the split ({len(unknown)} unknown ids)")
    missing = sorted(set(by_id) - set(submission))
    if missing and not allow_missing:
        raise DataError(f"instr_id {missing[0]} has no trajectory ({len(missing)} of {len(by_id)} missing; "
                        "--allow-missing scores the rest)")
    per = {iid: score_path(graph_of(by_id[iid].scan), by_id[iid], list(path), iid)
           for iid, path in submission.items()}
    return summarize(per.values()), per


def summarize(scores: Sequence[Scores] | Any) -> dict[str, float]:
    rows = list(scores)
    out: dict[str, float] = {"episodes": float(len(rows))}
    for name in METRICS:
        out[name] = float(np.mean([getattr(s, name) for s in rows])) if rows else float("nan")
    return out


class GraphCache:
    """Loads each scan's graph once from ``connectivity_dir``."""

    def __init__(self, connectivity_dir: Path) -> None:
        self.dir = Path(connectivity_dir)
        self._graphs: dict[str, NavGraph] = {}

    def __call__(self, scan: str) -> NavGraph:
        if scan not in self._graphs:
            self._graphs[scan] = load_graph(self.dir, scan)
        return self._graphs[scan]
