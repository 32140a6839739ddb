"""The hand-written shortest paths are networkx's, as every VLN codebase computes them
(Matterport3DSimulator's eval, EnvDrop, HAMT, DUET: ``nx.all_pairs_dijkstra_path`` over the
unobstructed edges between included viewpoints, weighted by the 3D distance of their poses),
ties included: the same distance to 1e-9 m and the same path for every ordered pair."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import pytest

from realdata import SAMPLE_ROOT, full_data
from vln3d.data.connectivity import load_graph


def simulator_graph(path: Path) -> nx.Graph:
    """The graph as Matterport3DSimulator's ``tasks/R2R/eval.py`` builds it (the same edge order)."""
    data = json.loads(path.read_text())
    g = nx.Graph()
    for item in data:
        if item["included"]:
            for j, conn in enumerate(item["unobstructed"]):
                if conn and data[j]["included"]:
                    a, b = item["pose"], data[j]["pose"]
                    w = ((a[3] - b[3]) ** 2 + (a[7] - b[7]) ** 2 + (a[11] - b[11]) ** 2) ** 0.5
                    g.add_edge(item["image_id"], data[j]["image_id"], weight=w)
    return g


def disagreements(conn: Path, scan: str) -> tuple[int, list[str]]:
    """(pairs compared, those whose distance or path differs) of one scan's graph."""
    ours, theirs = load_graph(conn, scan), simulator_graph(conn / f"{scan}_connectivity.json")
    n, bad = 0, []
    for src in theirs.nodes:
        length, paths = nx.single_source_dijkstra(theirs, src)
        for dst, path in paths.items():
            n += 1
            if abs(ours.distance(src, dst) - length[dst]) > 1e-9 or ours.shortest_path(src, dst) != path:
                bad.append(f"{scan}: {src} -> {dst}")
    return n, bad


@pytest.mark.parametrize("scan", sorted(p.name.split("_")[0] for p in (SAMPLE_ROOT / "connectivity").glob("*.json")))
def test_paths_equal_networkx_on_the_committed_sample(scan):
    n, bad = disagreements(SAMPLE_ROOT / "connectivity", scan)
    assert n >= 64 and bad == [], bad[:5]


@pytest.mark.slow
def test_paths_equal_networkx_on_every_r2r_graph():
    """All 90 graphs of the release: 1,699,919 ordered pairs (about 80 s here)."""
    conn = full_data().connectivity
    scans = sorted(p.name.split("_")[0] for p in conn.glob("*_connectivity.json"))
    assert len(scans) == 90
    total, bad = 0, []
    for scan in scans:
        n, b = disagreements(conn, scan)
        total, bad = total + n, bad + b
    assert total == 1_699_919 and bad == [], bad[:5]
