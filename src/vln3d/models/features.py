"""The feature store: F_sem per viewpoint, one memory-mapped float16 array per scan.

``encode`` writes, per scan, ``features`` (N, 16, 2048) float16 — row i is viewpoint
``index["viewpoints"][i]``, its 16 tokens (the 4 x 4 cells of F_sem, row-major) of 2048
channels — and ``index``. :class:`FeatureStore` gives random access by (scan, viewpoint), the
navigator's access pattern: each scan's array is opened once (its bytes hashed once per
process) and then read as a memmap view, never loaded whole.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.errors import Vln3dError
from vln3d.store.artifacts import load_artifact
from vln3d.store.manifests import full_entry, iter_manifests, read_manifest
from vln3d.store.objects import ObjectStore


class FeatureStore:
    """(scan, viewpoint) -> (16, 2048) float16 view, from the ``encode`` manifests of a store."""

    def __init__(self, store_root: Path, manifests_root: Path, stage: str = "encode") -> None:
        self.objects = ObjectStore(Path(store_root))
        self._entries: dict[str, Mapping[str, Any]] = {}
        # A portable manifest may say "machine-dependent" where this store's full lock names the
        # objects (F_sem is float inference: vln3d.pipeline.portability).
        for st, scan, path in iter_manifests(manifests_root):
            if st == stage:
                entry = (read_manifest(path) or {}).get("partitions", {}).get(scan)
                full = entry and full_entry(Path(store_root), Path(manifests_root), stage, scan, scan, entry)
                if full:
                    self._entries[scan] = full["outputs"]
        self._open: dict[str, tuple[np.ndarray, dict[str, int]]] = {}

    @classmethod
    def from_records(cls, objects: ObjectStore, records: Mapping[str, Mapping[str, Any]]) -> FeatureStore:
        """The features of the given run records (scan -> record of a per-scan stage)."""
        self = cls.__new__(cls)
        self.objects, self._open = objects, {}
        self._entries = {scan: rec["outputs"] for scan, rec in records.items()}
        return self

    @property
    def scans(self) -> list[str]:
        return sorted(self._entries)

    def _scan(self, scan: str) -> tuple[np.ndarray, dict[str, int]]:
        got = self._open.get(scan)
        if got is None:
            outputs = self._entries.get(scan)
            if outputs is None:
                raise Vln3dError(f"no encoded features for scan {scan!r} (encoded: {', '.join(self.scans) or 'none'})")
            arr = load_artifact(self.objects, outputs["features"])
            index = load_artifact(self.objects, outputs["index"])
            got = (arr, {vp: i for i, vp in enumerate(index["viewpoints"])})
            self._open[scan] = got
        return got

    def get(self, scan: str, viewpoint: str) -> np.ndarray:
        """The viewpoint's F_sem tokens, a read-only (16, 2048) float16 memmap view."""
        arr, index = self._scan(scan)
        try:
            return arr[index[viewpoint]]
        except KeyError:
            raise Vln3dError(f"viewpoint {viewpoint!r} has no features in scan {scan}") from None

    def index(self, scan: str) -> dict[str, Any]:
        """The scan's ``index`` output (its viewpoints in row order, and what else the stage records)."""
        self._scan(scan)
        return load_artifact(self.objects, self._entries[scan]["index"])

    def viewpoints(self) -> Iterator[tuple[str, str]]:
        """Every (scan, viewpoint) with features, scan by scan."""
        for scan in self.scans:
            for vp in self._scan(scan)[1]:
                yield scan, vp


def export_rgb_tsv(store: FeatureStore, out: Path) -> int:
    """The ``rgb_features`` store as an R2R feature TSV (sorted by scan, then viewpoint); returns the count."""
    from vln3d.data.rgb_tsv import Row, write_tsv

    def rows() -> Iterator[Row]:
        for scan in store.scans:
            idx = store.index(scan)
            for vp in sorted(idx["viewpoints"]):
                yield Row(scan, vp, int(idx["image_w"]), int(idx["image_h"]), int(idx["vfov"]),
                          np.asarray(store.get(scan, vp)))

    return write_tsv(rows(), Path(out))


# What a reader of an exported HDF5 file needs to know, written on the file (HAMT's precompute
# script writes scanId / viewpointId / image_w / image_h / vfov; DUET's reader takes rows as views).
LAYOUTS = {
    "encode": {"rows": "tokens", "tokens": 16, "channels": 2048, "dtype": "float16",
               "token_layout": "row i is cell (i // 4, i % 4) of F_sem's 4 x 4 grid over the viewpoint's "
                               "voxel grid (x, then y; world-aligned, centred on the viewpoint)",
               "not_views": "rows are 16 world-fixed cells of ONE viewpoint, not the 36 views a VLN-DUET / "
                            "VLN-HAMT reader indexes: such a reader needs a token type and a cell position "
                            "instead of the view angle, and must read all 2048 channels"},
    "rgb_features": {"rows": "views", "tokens": 36, "dtype": "float32",
                     "token_layout": "row ix is the view at heading (ix % 12) * 30 deg, elevation "
                                     "(ix // 12 - 1) * 30 deg (the simulator's order)"},
}


def export_hdf5(store: FeatureStore, out: Path, stage: str = "encode",
                records: Mapping[str, Mapping[str, Any]] | None = None) -> int:
    """One dataset per "<scan>_<viewpoint>" (the keys VLN-HAMT / VLN-DUET read), with attributes
    saying what the rows are (:data:`LAYOUTS`) and which run made them; returns the count."""
    import h5py

    import vln3d

    n = 0
    tmp = Path(out).with_name(Path(out).name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs.update({"producer": f"vln3d {vln3d.__version__}", "stage": stage, **LAYOUTS.get(stage, {})})
        for scan, vp in store.viewpoints():
            d = f.create_dataset(f"{scan}_{vp}", data=np.asarray(store.get(scan, vp)))
            d.attrs.update({"scanId": scan, "viewpointId": vp})
            if records is not None:
                d.attrs.update({"unit_key": records[scan]["key"], "stage_version": records[scan]["version"]})
            n += 1
    tmp.replace(out)
    return n
