"""The datasets the pipelines bind: what the engine's partitions are, read from the data layer.

``MATTERPORT`` (the default pipelines): scans and their included viewpoints.

``source``: ``matterport`` reads ``--data-root`` (the folder holding ``v1/scans``);
``synthetic`` builds a synthetic dataset in that same layout once, cached in the store under
``datasets/``; ``auto`` (the default) means ``matterport`` when a data root is given and
``synthetic`` otherwise. Connectivity graphs come from ``connectivity_dir``, by default
``<data-root>/connectivity`` (for real data: Matterport3DSimulator's ``connectivity/``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

from vln3d.data.connectivity import graph_path, list_scans, load_graph, misnamed_graphs, parse_graph, scans_on_disk
from vln3d.data.jsonfile import finite_number
from vln3d.data.layout import ScanLayout
from vln3d.data.r2r import load_episodes
from vln3d.data.synthetic.params import GENERATOR_VERSION, SynthParams
from vln3d.errors import ConfigError, DataError
from vln3d.hashing import canonical_bytes, sha256_hex
from vln3d.ids import check_id
from vln3d.pipeline.dag import Dataset, Partitions


@dataclass(frozen=True)
class MatterportParams:
    """Config section ``dataset``."""

    source: Literal["auto", "synthetic", "matterport"] = "auto"
    scans: tuple[str, ...] = ()  # default: every scan with a graph and a scan folder
    connectivity_dir: str = ""  # default: <data-root>/connectivity
    r2r_dir: str = ""  # R2R_<split>.json files; default: <data-root>/r2r (synthetic scans write theirs there)
    synthetic: SynthParams = field(default_factory=SynthParams)


def resolve_source(p: MatterportParams, data_root: Path | None) -> str:
    if p.source == "auto":
        return "matterport" if data_root is not None else "synthetic"
    return p.source


def connectivity_dir(p: MatterportParams, data_root: Path) -> Path:
    return Path(p.connectivity_dir) if p.connectivity_dir else Path(data_root) / "connectivity"


def r2r_dir(p: object, data_root: Path) -> Path:
    """Where the R2R annotations of a dataset live (``dataset.r2r_dir`` or ``<data-root>/r2r``)."""
    configured = getattr(p, "r2r_dir", "")
    return Path(configured) if configured else Path(data_root) / "r2r"


def synthetic_root(store_root: Path, sp: SynthParams) -> Path:
    """Where a synthetic dataset with these parameters lives in a store."""
    digest = sha256_hex(canonical_bytes({"generator": GENERATOR_VERSION, "params": asdict(sp)}))
    return Path(store_root) / "datasets" / f"synthetic-{digest[7:23]}"


def locate(p: MatterportParams, data_root: Path | None, store_root: Path) -> Path | None:
    """The data root without building anything: the given one, the store's synthetic dataset if
    it is built, else None."""
    if resolve_source(p, data_root) == "matterport":
        if data_root is None:
            raise ConfigError("dataset.source is 'matterport' but no --data-root was given")
        if not (Path(data_root) / "v1" / "scans").is_dir():
            raise DataError(f"{data_root} has no v1/scans folder: pass the folder that holds v1/")
        return Path(data_root)
    out = synthetic_root(store_root, p.synthetic)
    return out if out.is_dir() else None


def prepare(p: MatterportParams, data_root: Path | None, store_root: Path) -> Path:
    """The data root to read: the given one, or a synthetic dataset built once per store."""
    found = locate(p, data_root, store_root)
    if found is not None:
        return found
    out = synthetic_root(store_root, p.synthetic)
    out.parent.mkdir(parents=True, exist_ok=True)
    lock = os.open(out.parent / f".{out.name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a concurrent run builds it once
        if not out.is_dir():
            from vln3d.data.synthetic.generate import generate  # the renderer: only to build one

            generate(out, p.synthetic)
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(lock, fcntl.LOCK_UN)
        os.close(lock)
    return out


def partitions(p: MatterportParams, root: Path) -> Partitions:
    """Included viewpoints of each selected scan; invalid viewpoint ids are reported, not used."""
    conn = connectivity_dir(p, root)
    known = list_scans(conn)
    if p.scans:
        missing = [s for s in p.scans if s not in known]
        if missing:
            raise DataError(f"no connectivity graph for scan(s) {missing} in {conn}{misnamed_graphs(conn)}")
        scans = list(p.scans)
        for s in scans:
            if not ScanLayout(root, s).scan_dir.is_dir():
                raise DataError(f"scan {s}: {ScanLayout(root, s).scan_dir} does not exist")
    else:
        scans = scans_on_disk(root, conn)
        if not scans:
            raise DataError(f"no scan under {Path(root) / 'v1' / 'scans'} has a graph in {conn}{misnamed_graphs(conn)}")
    out, problems = {}, []
    for scan in scans:
        try:
            graph = load_graph(conn, scan)
        except DataError as e:
            bad = _bad_ids(graph_path(conn, scan))
            if not bad:
                raise
            problems += [(scan, vp, f"{graph_path(conn, scan)}: {why or e}") for vp, why in bad.items()]
            graph = load_graph_skipping(conn, scan, list(bad))
        out[scan] = graph.included_ids
    return Partitions(out, problems)


def _bad_ids(path: Path) -> dict[str, str]:
    """Entries that fail on their own (an invalid id, a non-finite pose or height) -> why ("" for
    an id: the loader's message says it), so that the rest of the scan runs; parsed leniently,
    since NaN is what is being looked for."""
    try:
        items = [item for item in json.loads(path.read_text()) if isinstance(item, dict)]
    except (OSError, ValueError, AttributeError, TypeError, RecursionError):
        return {}
    bad = {}
    for k, item in enumerate(items):
        vp = item.get("image_id")
        try:
            check_id("viewpoint", vp)
        except (ValueError, TypeError):
            bad[str(vp)] = ""
            continue
        pose, height = item.get("pose"), item.get("height")
        if isinstance(pose, list) and not all(finite_number(v) for v in pose):
            bad[vp] = f"entry {k} ({vp}): 'pose' must be 16 finite numbers"
        elif height is not None and not finite_number(height):
            bad[vp] = f"entry {k} ({vp}): 'height' must be a finite number"
    return bad


def load_graph_skipping(conn: Path, scan: str, bad: list[str]):
    """The graph without entries whose ids are invalid (their edges dropped with them)."""
    path = graph_path(conn, scan)
    data = json.loads(path.read_text())  # _bad_ids read it a moment ago
    keep = [i for i, item in enumerate(data) if str(item.get("image_id")) not in bad]
    trimmed = []
    for i in keep:
        item = dict(data[i])
        for k in ("visible", "unobstructed"):
            item[k] = [item[k][j] for j in keep] if isinstance(item[k], list) and len(item[k]) == len(data) else item[k]
        trimmed.append(item)
    return parse_graph(trimmed, scan, str(path))


MATTERPORT = Dataset(partitions, MatterportParams, prepare, locate)

# -- navigation only: the scans of the R2R annotations that have a connectivity graph ---------------
# For runs that need no images (the no-vision ablation on real R2R): ``--data-root`` holds
# ``r2r/R2R_<split>.json`` (or set ``dataset.r2r_dir``) and ``connectivity/`` (or set
# ``dataset.connectivity_dir``); each scan's partitions are its graph's included viewpoints.


@dataclass(frozen=True)
class NavDatasetParams:
    """Config section ``dataset`` of the navigation-only pipeline."""

    scans: tuple[str, ...] = ()  # default: every scan of the R2R files that has a graph
    connectivity_dir: str = ""  # default: <data-root>/connectivity
    r2r_dir: str = ""  # default: <data-root>/r2r
    splits: tuple[str, ...] = ("train", "val_seen", "val_unseen")


def nav_prepare(p: NavDatasetParams, data_root: Path | None, store_root: Path) -> Path:
    if data_root is None:
        if p.connectivity_dir and p.r2r_dir:
            return Path(".")
        raise ConfigError("the navigation pipeline needs --data-root (or both dataset.connectivity_dir and "
                          "dataset.r2r_dir)")
    return Path(data_root)


def nav_partitions(p: NavDatasetParams, root: Path) -> Partitions:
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


R2R_GRAPHS = Dataset(nav_partitions, NavDatasetParams, nav_prepare)
