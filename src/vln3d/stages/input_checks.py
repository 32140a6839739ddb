"""Checks of the files a unit reads, made by the worker just before the stage function runs
(``Pipeline.input_checks``): bad input fails its unit there, in one line naming the file.

They only refuse input, never change an output, so they are not part of any stage's code
digest: adding one leaves every cached unit as it was.

- ``segment`` (mesh segmenter): the house mesh holds what its header declares. The reader reads
  the declared elements and stops, so a face count cut short would silently drop faces.
- ``encode_instructions``: every viewpoint of every episode of the scan is in the scan's graph;
  otherwise the navigator would be trained and scored on paths its environment cannot walk.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

from vln3d.data.connectivity import parse_graph
from vln3d.data.jsonfile import read_json
from vln3d.data.ply_extent import extent_problem
from vln3d.data.r2r import Episode, load_episodes
from vln3d.errors import DataError
from vln3d.pipeline import Partition


def mesh_holds_what_it_declares(sources: Mapping[str, Mapping[str, Any]], partition: Partition) -> None:
    """The segment unit's house mesh (when the mesh segmenter reads one) is whole."""
    for name, path in sources.get("mesh", {}).items():
        if name.endswith(".ply"):
            problem = _extent(*_stamp(Path(path)))
            if problem:
                raise DataError(problem)


def episodes_on_the_graph(sources: Mapping[str, Mapping[str, Any]], partition: Partition) -> None:
    """Each viewpoint of the scan's R2R episodes is a viewpoint of its connectivity graph."""
    (graph_file,) = (Path(p) for p in sources["graph"].values())
    known = _viewpoints(*_stamp(graph_file), partition.scan or "")
    for path in sorted(sources.get("r2r", {}).values()):
        for e in _episodes(*_stamp(Path(path))):
            unknown = [v for v in e.path if v not in known] if e.scan == partition.scan else []
            if unknown:
                raise DataError(f"{path}: episode {e.path_id} of scan {e.scan} goes through viewpoint "
                                f"{unknown[0]!r}, which is not in its graph {graph_file}")


def _stamp(path: Path) -> tuple[Path, int, int]:
    """A file with what tells its versions apart (read once per version in a worker)."""
    st = path.stat()
    return path, st.st_mtime_ns, st.st_size


@lru_cache(maxsize=64)
def _extent(path: Path, mtime_ns: int, size: int) -> str:
    return extent_problem(path)


@lru_cache(maxsize=256)
def _viewpoints(path: Path, mtime_ns: int, size: int, scan: str) -> frozenset[str]:
    raw = read_json(path, f"no connectivity graph for scan {scan}: {path} does not exist")
    return frozenset(parse_graph(raw, scan, str(path)).ids)


@lru_cache(maxsize=8)
def _episodes(path: Path, mtime_ns: int, size: int) -> tuple[Episode, ...]:
    return tuple(load_episodes(path))


INPUT_CHECKS: dict[str, tuple[Callable[[Mapping[str, Mapping[str, Any]], Partition], None], ...]] = {
    "segment": (mesh_holds_what_it_declares,),
    "encode_instructions": (episodes_on_the_graph,),
}
