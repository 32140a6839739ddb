"""A navigation-only dataset: the scans of the R2R annotations that have a connectivity graph.

For runs that need no images (the no-vision ablation on real R2R): ``--data-root`` holds
``r2r/R2R_<split>.json`` (or set ``dataset.r2r_dir``) and ``connectivity/`` (or set
``dataset.connectivity_dir``); each scan's partitions are its graph's included viewpoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vln3d.data.connectivity import list_scans, load_graph
from vln3d.data.dataset import connectivity_dir, r2r_dir
from vln3d.data.r2r import load_episodes
from vln3d.errors import ConfigError, DataError
from vln3d.pipeline.dag import Dataset, Partitions


@dataclass(frozen=True)
class NavDatasetParams:
    """Config section ``dataset`` of the navigation-only pipeline."""

    scans: tuple[str, ...] = ()  # default: every scan of the R2R files that has a graph
    connectivity_dir: str = ""  # default: <data-root>/connectivity
    r2r_dir: str = ""  # default: <data-root>/r2r
    splits: tuple[str, ...] = ("train", "val_seen", "val_unseen")


def prepare(p: NavDatasetParams, data_root: Path | None, store_root: Path) -> Path:
    if data_root is None:
        if p.connectivity_dir and p.r2r_dir:
            return Path(".")
        raise ConfigError("the navigation pipeline needs --data-root (or both dataset.connectivity_dir and "
                          "dataset.r2r_dir)")
    return Path(data_root)


def partitions(p: NavDatasetParams, root: Path) -> Partitions:
    conn = connectivity_dir(p, root)
    graphs = set(list_scans(conn))
    wanted: set[str] = set()
    for split in p.splits:
        wanted |= {e.scan for e in load_episodes(r2r_dir(p, root) / f"R2R_{split}.json")}  # dataset.splits
    scans = sorted(p.scans or wanted)
    missing = [s for s in scans if s not in graphs]
    if missing:
        raise DataError(f"no connectivity graph in {conn} for scan(s) {missing[:5]} ({len(missing)} in all)")
    return Partitions({s: load_graph(conn, s).included_ids for s in scans})


R2R_GRAPHS = Dataset(partitions, NavDatasetParams, prepare)
