"""``pipeline verify`` and ``pipeline gc``: integrity and garbage of a store."""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vln3d.store.artifacts import object_refs
from vln3d.store.manifests import MACHINE, full_entry, iter_manifests, names_objects, read_manifest
from vln3d.store.objects import ObjectStore, digest_file
from vln3d.store.records import RecordStore


@dataclass
class VerifyReport:
    """Corrupt objects (bytes do not match the name), missing ones (a record points at nothing)."""

    objects: int = 0
    records: int = 0
    corrupt: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    absent_records: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.corrupt and not self.missing

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__, ok=self.ok)


def verify(store_root: Path, manifests_root: Path | None = None) -> VerifyReport:
    """Re-hash every object and check that every run record's objects exist. An unreadable run
    record (damaged from outside: records are written atomically) is moved aside to
    ``<hex>.corrupt``, so that the next run recomputes its unit instead of trusting it."""
    objects, records = ObjectStore(store_root), RecordStore(store_root)
    rep = VerifyReport()
    present = set()
    for digest, path in objects.iter_objects():
        rep.objects += 1
        present.add(digest)
        if digest_file(path) != digest:
            rep.corrupt.append(f"{digest} ({path})")
    unreadable: list[str] = []
    for rec in records.iter_records(unreadable):
        rep.records += 1
        for name, meta in rec["outputs"].items():
            for digest, ext in object_refs(meta):
                if digest not in present:
                    rep.missing.append(f"{digest}.{ext}: output {name!r} of "
                                       f"{rec['stage']}@{rec['partition']}")
    for p in unreadable:  # it holds nothing usable: moved aside, so the next run recomputes its unit
        aside = Path(p).with_suffix(".corrupt")
        os.replace(p, aside)
        rep.corrupt.append(f"run record {p} is unreadable: moved to {aside.name}; the next run recomputes its unit")
    if manifests_root is not None:
        for stage, scan, path in iter_manifests(manifests_root):
            doc = read_manifest(path) or {}
            for pid, entry in sorted(doc.get("partitions", {}).items()):
                # a machine-dependent key is found in this store's full lock of the same run
                full = entry if entry["key"] != MACHINE else full_entry(store_root, manifests_root, stage, scan,
                                                                        pid, entry)
                if full is None or not records.exists(full["key"]):
                    rep.absent_records.append(f"{stage}@{pid} ({scan})")
    return rep


@dataclass
class GcReport:
    removed: list[str] = field(default_factory=list)
    bytes: int = 0
    tmp_removed: int = 0
    dry: bool = False

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def gc(store_root: Path, manifests_root: Path | None = None, *, dry: bool = False,
       tmp_age_s: float = 3600.0) -> GcReport:
    """Remove objects that no run record references, and staging files older than an hour
    (younger ones may belong to a run in progress)."""
    objects, records = ObjectStore(store_root), RecordStore(store_root)
    referenced: set[str] = set()
    for rec in records.iter_records():
        for meta in rec["outputs"].values():
            referenced.update(d for d, _ in object_refs(meta))
    if manifests_root is not None:
        for _, _, path in iter_manifests(manifests_root):
            for entry in (read_manifest(path) or {}).get("partitions", {}).values():
                for meta in entry["outputs"].values():
                    if names_objects(meta):
                        referenced.update(d for d, _ in object_refs(meta))
    rep = GcReport(dry=dry)
    for digest, path in objects.iter_objects():
        if digest not in referenced:
            rep.removed.append(digest)
            rep.bytes += path.stat().st_size
            if not dry:
                path.unlink()
    now = time.time()
    for folder in (objects.tmp, records.locks):
        if not folder.is_dir():
            continue
        for p in folder.rglob("*"):
            if p.is_file() and now - p.stat().st_mtime > tmp_age_s:
                rep.tmp_removed += 1
                if not dry:
                    p.unlink()
    work = Path(store_root) / "work"
    if work.is_dir():  # scratch of finished keys (a crash between commit and cleanup)
        for d in work.iterdir():
            if records.exists("sha256:" + d.name):
                rep.tmp_removed += 1
                if not dry:
                    shutil.rmtree(d, ignore_errors=True)
    if not dry and (Path(store_root) / "failed").is_dir():
        for p in (Path(store_root) / "failed").rglob("*.json"):
            if records.exists("sha256:" + p.stem):
                os.unlink(p)
    return rep
