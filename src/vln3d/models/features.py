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


def export_hdf5(store: FeatureStore, out: Path) -> int:
    """One dataset per "<scan>_<viewpoint>" (the VLN-HAMT / VLN-DUET layout); returns the count."""
    import h5py

    n = 0
    tmp = Path(out).with_name(Path(out).name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for scan, vp in store.viewpoints():
            f.create_dataset(f"{scan}_{vp}", data=np.asarray(store.get(scan, vp)))
            n += 1
    tmp.replace(out)
    return n
