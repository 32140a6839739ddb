"""Navigation graphs in the Matterport3DSimulator schema (``<scan>_connectivity.json``).

Each file is a list of viewpoints ``{image_id, pose[16], included, visible[n], unobstructed[n],
height}``; ``pose`` is the row-major camera-to-world of image ``<pano>_i1_2`` in OpenCV axes,
world z up, so the viewpoint's position is (pose[3], pose[7], pose[11]). Edges join included
viewpoints with ``unobstructed`` true (undirected, as the R2R tools build them), weighted by the
Euclidean distance between positions.
"""

from __future__ import annotations

import functools
import heapq
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.data.geometry import norm3
from vln3d.data.jsonfile import finite_number, read_json
from vln3d.errors import DataError
from vln3d.ids import check_id

KEYS = ("image_id", "pose", "included", "visible", "unobstructed", "height")


def graph_path(connectivity_dir: Path, scan: str) -> Path:
    return Path(connectivity_dir) / f"{scan}_connectivity.json"


def list_scans(connectivity_dir: Path) -> list[str]:
    """Scans with a connectivity file, sorted."""
    d = Path(connectivity_dir)
    if not d.is_dir():
        raise DataError(f"connectivity folder {d} does not exist (pass its path: dataset.connectivity_dir in a "
                        "config, --connectivity-dir for check-data)")
    return sorted(p.name.removesuffix("_connectivity.json") for p in d.glob("*_connectivity.json"))


def scans_on_disk(data_root: Path, connectivity_dir: Path) -> list[str]:
    """Scans that have both a graph in ``connectivity_dir`` and a folder ``<data_root>/v1/scans/<scan>``."""
    return [s for s in list_scans(connectivity_dir) if (Path(data_root) / "v1" / "scans" / s).is_dir()]


def misnamed_graphs(connectivity_dir: Path) -> str:
    """A hint naming the JSON files of a connectivity folder that are not read because their name
    is not ``<scan>_connectivity.json`` (empty when there are none)."""
    odd = sorted(p.name for p in Path(connectivity_dir).glob("*.json") if not p.name.endswith("_connectivity.json"))
    if not odd:
        return ""
    shown = ", ".join(odd[:3]) + (f" and {len(odd) - 3} more" if len(odd) > 3 else "")
    return f"; {shown} not read: a graph file must be named <scan>_connectivity.json"


@dataclass
class NavGraph:
    """One scan's viewpoints, positions (world, metres, z up) and navigable edges."""

    scan: str
    ids: tuple[str, ...]
    poses: np.ndarray  # (n, 4, 4) camera-to-world of i1_2, OpenCV axes
    included: np.ndarray  # (n,) bool
    heights: np.ndarray  # (n,) camera height above the floor, metres
    visible: np.ndarray  # (n, n) bool
    unobstructed: np.ndarray  # (n, n) bool
    _dist: dict[str, tuple[dict[str, float], dict[str, str | None]]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.index = {v: i for i, v in enumerate(self.ids)}
        self.positions = self.poses[:, :3, 3].copy()
        inc = self.included
        adj = (self.unobstructed | self.unobstructed.T) & inc[:, None] & inc[None, :]
        np.fill_diagonal(adj, False)
        self.adjacency = adj
        self._neighbors = {self.ids[i]: [self.ids[j] for j in np.flatnonzero(adj[i])] for i in range(len(self.ids))}

    @property
    def included_ids(self) -> list[str]:
        return [v for v, ok in zip(self.ids, self.included, strict=True) if ok]

    def position(self, vp: str) -> np.ndarray:
        return self.positions[self._idx(vp)]

    def neighbors(self, vp: str) -> list[str]:
        """Viewpoints reachable in one move from ``vp``."""
        return self._neighbors[self.ids[self._idx(vp)]]

    def edge_length(self, a: str, b: str) -> float:
        return float(norm3(self.position(a) - self.position(b)))

    def _idx(self, vp: str) -> int:
        try:
            return self.index[vp]
        except KeyError:
            raise DataError(f"viewpoint {vp!r} is not in the graph of scan {self.scan}") from None

    def _dijkstra(self, src: str) -> tuple[dict[str, float], dict[str, str | None]]:
        if src not in self._dist:
            self._idx(src)
            dist: dict[str, float] = {src: 0.0}
            prev: dict[str, str | None] = {src: None}
            heap = [(0.0, src)]
            while heap:
                d, u = heapq.heappop(heap)
                if d > dist[u]:
                    continue
                for v in self._neighbors[u]:
                    nd = d + self.edge_length(u, v)
                    if nd < dist.get(v, np.inf) - 1e-12:
                        dist[v], prev[v] = nd, u
                        heapq.heappush(heap, (nd, v))
            self._dist[src] = (dist, prev)
        return self._dist[src]

    def distance(self, a: str, b: str) -> float:
        """Shortest-path length along the graph (metres); inf when unreachable."""
        return float(self.distances[self._idx(a), self._idx(b)])

    @functools.cached_property
    def distances(self) -> np.ndarray:
        """All-pairs shortest-path lengths (n, n), metres (Floyd-Warshall, computed once)."""
        diff = self.positions[:, None, :] - self.positions[None, :, :]
        d = np.where(self.adjacency, norm3(diff), np.inf)
        np.fill_diagonal(d, 0.0)
        for k in range(len(d)):
            np.minimum(d, d[:, k, None] + d[None, k, :], out=d)
        return d

    def shortest_path(self, a: str, b: str) -> list[str]:
        """Viewpoints from ``a`` to ``b`` inclusive; a DataError when unreachable."""
        dist, prev = self._dijkstra(a)
        if b not in dist:
            raise DataError(f"scan {self.scan}: no path from {a} to {b}")
        path = [b]
        while path[-1] != a:
            path.append(prev[path[-1]])  # type: ignore[arg-type]
        return path[::-1]


def parse_graph(data: Any, scan: str, where: str) -> NavGraph:
    """Validate the simulator schema; errors name ``where`` and the entry."""
    if not isinstance(data, list) or not data:
        raise DataError(f"{where}: expected a non-empty JSON list of viewpoints")
    n = len(data)
    ids, poses, inc, heights, vis, unob = [], [], [], [], [], []
    for i, item in enumerate(data):
        at = f"{where}: entry {i}"
        if not isinstance(item, dict):
            raise DataError(f"{at}: expected an object")
        missing = [k for k in KEYS if k not in item]
        if missing:
            raise DataError(f"{at}: missing keys {missing}")
        try:
            ids.append(check_id("viewpoint", item["image_id"]))
        except ValueError as e:
            raise DataError(f"{at}: {e}") from None
        pose = item["pose"]
        if not (isinstance(pose, list) and len(pose) == 16 and all(finite_number(v) for v in pose)):
            raise DataError(f"{at} ({item['image_id']}): 'pose' must be 16 finite numbers")
        poses.append(np.array(pose, dtype=np.float64).reshape(4, 4))
        for k in ("visible", "unobstructed"):
            v = item[k]
            if not (isinstance(v, list) and len(v) == n and all(isinstance(b, bool) for b in v)):
                raise DataError(f"{at} ({item['image_id']}): {k!r} must be {n} booleans")
        if not isinstance(item["included"], bool):
            raise DataError(f"{at} ({item['image_id']}): 'included' must be a boolean")
        if not finite_number(item["height"]):
            raise DataError(f"{at} ({item['image_id']}): 'height' must be a finite number")
        inc.append(item["included"])
        heights.append(float(item["height"]))
        vis.append(item["visible"])
        unob.append(item["unobstructed"])
    if len(set(ids)) != n:
        raise DataError(f"{where}: duplicate image_id")
    return NavGraph(scan, tuple(ids), np.stack(poses), np.array(inc), np.array(heights),
                    np.array(vis, dtype=bool), np.array(unob, dtype=bool))


def load_graph(connectivity_dir: Path, scan: str) -> NavGraph:
    """Read ``<connectivity_dir>/<scan>_connectivity.json``."""
    check_id("scan", scan)
    path = graph_path(connectivity_dir, scan)
    data = read_json(path, f"no connectivity graph for scan {scan}: {path} does not exist")
    return parse_graph(data, scan, str(path))


def graph_to_json(ids: list[str], poses: np.ndarray, included: list[bool], heights: list[float],
                  visible: np.ndarray, unobstructed: np.ndarray) -> list[dict[str, Any]]:
    """The simulator-schema document of a graph (for synthetic scans)."""
    return [{"image_id": v, "pose": [round(float(x), 9) for x in poses[i].reshape(-1)],
             "included": bool(included[i]), "visible": [bool(b) for b in visible[i]],
             "unobstructed": [bool(b) for b in unobstructed[i]], "height": round(float(heights[i]), 6)}
            for i, v in enumerate(ids)]


def viewpoint_pose(path: Path, vp: str) -> np.ndarray:
    """The 4x4 pose of one viewpoint, read without validating the other entries (so one bad
    entry in a graph fails only that viewpoint)."""
    try:  # lenient on purpose: a NaN in another viewpoint's entry must not fail this one
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError, RecursionError) as e:
        raise DataError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(data, list):
        raise DataError(f"{path}: expected a non-empty JSON list of viewpoints")
    for item in data:
        if isinstance(item, dict) and item.get("image_id") == vp:
            pose = item.get("pose")
            if not (isinstance(pose, list) and len(pose) == 16 and all(finite_number(v) for v in pose)):
                raise DataError(f"{path} ({vp}): 'pose' must be 16 finite numbers")
            return np.array(pose, dtype=np.float64).reshape(4, 4)
    raise DataError(f"{path}: viewpoint {vp} is not in the graph")
