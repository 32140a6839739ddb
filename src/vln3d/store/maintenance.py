"""``pipeline verify`` and ``pipeline gc``: integrity and garbage of a store."""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from vln3d import digests
from vln3d.digests import is_digest
from vln3d.store.codecs import object_refs, unstored
from vln3d.store.lease import exclusive_store, try_remove_lock
from vln3d.store.manifests import (
    MACHINE,
    entry_from_record,
    full_entry,
    iter_manifests,
    masks,
    names_objects,
    read_manifest,
)
from vln3d.store.objects import ObjectStore, digest_file
from vln3d.store.records import RecordStore

if TYPE_CHECKING:
    from vln3d.store.remote_cache import RemoteCache


@dataclass
class VerifyReport:
    """Corrupt objects (bytes do not match the name; set aside), missing ones (a record points at
    nothing), manifest entries that disagree with their run record, and entries with no record."""

    objects: int = 0
    records: int = 0
    corrupt: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    disagree: list[str] = field(default_factory=list)
    absent_records: list[str] = field(default_factory=list)
    on_remote: int = 0  # objects named by records that are on the remote cache, not here
    bad_records: list[str] = field(default_factory=list)  # a record whose outputs cannot be what it says
    suspect: list[str] = field(default_factory=list)  # one object claimed by two units whose inputs differ
    suspect_units: list[str] = field(default_factory=list)  # their addresses (verify --recompute takes them)
    recomputed: list[str] = field(default_factory=list)  # verify --recompute: records checked and right
    differ: list[str] = field(default_factory=list)  # ... whose outputs are not what the unit computes
    unchecked: list[str] = field(default_factory=list)  # ... that could not be decided
    seed: int | None = None  # --recompute: the sample's seed

    @property
    def ok(self) -> bool:
        return not (self.corrupt or self.missing or self.disagree or self.bad_records or self.differ
                    or set(self.suspect_units) - {line.split(" ", 1)[0] for line in self.recomputed})

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__, ok=self.ok)


def quarantine_dir(store_root: Path) -> Path:
    """Where ``verify`` moves corrupt objects and unreadable records: out of the store's sight, so
    the units that made them are MISSING and the next plain run recomputes them."""
    return Path(store_root) / "corrupt"


def quarantine_record(store_root: Path, key: str, why: str) -> Path:
    """Set a run record aside (``<store>/corrupt/runs/<hex>.json``, with ``<hex>.why`` saying
    why): its unit is MISSING for every command, and the next run recomputes it."""
    src = RecordStore(store_root).path(key)
    dest = quarantine_dir(store_root) / "runs" / src.name
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.with_suffix(".why").write_text(why + "\n", encoding="utf-8")
    os.replace(src, dest)
    return dest


def verify(store_root: Path, manifests_root: Path | None = None, remote: RemoteCache | None = None) -> VerifyReport:
    """Re-hash every object, check that every run record's objects exist and that every manifest
    entry is a view of its run record. What is damaged is set aside (corrupt objects to
    ``<store>/corrupt/``, unreadable records to ``<hex>.corrupt``), so the next run recomputes
    exactly those units instead of trusting them. With a ``remote``, an object that is not here but
    on the remote (left there by ``pipeline pull --stage``) is counted in ``on_remote``, not missing."""
    objects, records = ObjectStore(store_root), RecordStore(store_root)
    rep = VerifyReport()
    present = set()
    aside = quarantine_dir(store_root)
    strays: list[Path] = []
    for digest, path in objects.iter_objects(strays):
        rep.objects += 1
        if digest_file(path) == digest:
            present.add(digest)
            continue
        aside.mkdir(parents=True, exist_ok=True)
        dest = aside / (digests.hex_of(digest) + "." + path.name.split(".", 1)[1])
        os.replace(path, dest)
        rep.corrupt.append(f"{digest} ({path}): its bytes hash to something else; moved to {dest}, "
                           "the next run recomputes the units that made it")
    for p in strays:  # not an object: set aside, so the store holds only what it names
        aside.mkdir(parents=True, exist_ok=True)
        dest = aside / f"stray-{p.parent.name}-{p.name}"
        os.replace(p, dest)
        rep.corrupt.append(f"{p}: not an object of this store (objects/ holds only ab/<62 hex>.<ext> files); "
                           f"moved to {dest}")
    unreadable: list[str] = []
    claims: dict[tuple[str, bytes], dict[str, bytes]] = {}  # (stage, objects claimed) -> partition -> what it read
    for rec in records.iter_records(unreadable):
        rep.records += 1
        _check_record(store_root, objects, rec, present, remote, claims, rep)
    _suspects(claims, rep)
    for p in unreadable:  # it holds nothing usable: moved aside, so the next run recomputes its unit
        moved = Path(p).with_suffix(".corrupt")
        os.replace(p, moved)
        rep.corrupt.append(f"run record {p} is unreadable: moved to {moved.name}; the next run recomputes its unit")
    if manifests_root is not None:
        _check_manifests(Path(store_root), Path(manifests_root), records, rep)
    return rep


def _check_record(store_root: Path, objects: ObjectStore, rec: dict[str, Any], present: set[str],
                  remote: RemoteCache | None, claims: dict[tuple[str, bytes], dict[str, bytes]],
                  rep: VerifyReport) -> None:
    """One record against the objects: each it names is here (or on the remote), a JSON one
    parses (else the record is set aside), and what the unit claims as a whole is noted for
    :func:`_suspects`."""
    where = f"{rec.get('stage')}@{rec.get('partition')}"
    claimed = []
    for name, meta in rec["outputs"].items():
        for digest, ext in object_refs(meta) if name not in unstored(rec) else ():
            claimed.append((name, digest))
            if digest not in present and remote is not None and remote.holds(digest, ext):
                rep.on_remote += 1
            elif digest not in present:
                rep.missing.append(f"{digest}.{ext}: output {name!r} of {where} (the next run recomputes it)")
            elif ext == "json" and not _parses(objects, digest):
                _set_aside(store_root, rec, f"output {name!r} ({digest}.json) is not JSON", rep)
                return
    if claimed:
        note_claim(claims, rec, claimed)


def note_claim(claims: dict[tuple[str, bytes], dict[str, bytes]], rec: dict[str, Any],
               claimed: list[tuple[str, str]]) -> None:
    """Note what one record claims as a whole (its published (output, object) pairs), and what its
    unit read, for :func:`suspects`."""
    # two units that read the same may well make the same bytes; one that reads nothing (no
    # inputs, no sources) makes what its partition alone decides
    read = {"inputs": rec.get("inputs", {}), "sources": rec.get("sources", {})}
    what = orjson.dumps(read if any(read.values()) else rec.get("partition"), option=orjson.OPT_SORT_KEYS)
    claims.setdefault((str(rec.get("stage")), orjson.dumps(sorted(claimed))), {})[str(rec.get("partition"))] = what


def _parses(objects: ObjectStore, digest: str) -> bool:
    try:
        orjson.loads(objects.path(digest, "json").read_bytes())
    except (OSError, ValueError):
        return False
    return True


def _set_aside(store_root: Path, rec: dict[str, Any], why: str, rep: VerifyReport) -> None:
    where = f"{rec.get('stage')}@{rec.get('partition')}"
    dest = quarantine_record(store_root, str(rec["key"]), why)
    rep.bad_records.append(f"{where}: run record {rec['key']}: {why}; set aside ({dest}), the next run recomputes it")


def suspects(claims: dict[tuple[str, bytes], dict[str, bytes]]) -> list[tuple[str, list[str]]]:
    """(stage, units) of the partitions of one stage whose records claim the very same objects,
    every output, although they read different inputs: one record is likely wrong (copied,
    swapped or forged outputs); recomputing them decides. (One output alike, an image size, a
    shape, is common and not named.)"""
    return [(stage, [f"{stage}@{pid}" for pid in sorted(parts)]) for (stage, _), parts in sorted(claims.items())
            if len(parts) > 1 and len(set(parts.values())) > 1]


def _suspects(claims: dict[tuple[str, bytes], dict[str, bytes]], rep: VerifyReport) -> None:
    for stage, units in suspects(claims):
        rep.suspect_units += [u for u in units if u not in rep.suspect_units]
        rep.suspect.append(f"{', '.join(units)} claim the same objects for every output although they read "
                           "different inputs: copied, swapped or forged outputs? "
                           f"`pipeline verify --recompute 1 --stage {stage}` recomputes them and sets aside the wrong")


def _check_manifests(store_root: Path, manifests_root: Path, records: RecordStore, rep: VerifyReport) -> None:
    """Each manifest entry must be what its run record says (the record is the truth)."""
    for stage, scan, path in iter_manifests(manifests_root):
        doc = read_manifest(path) or {}
        for pid, entry in sorted(doc.get("partitions", {}).items()):
            # a machine-dependent key is found in this store's full lock of the same run
            full = entry if entry.get("key") != MACHINE else full_entry(store_root, manifests_root, stage, scan,
                                                                        pid, entry)
            rec = records.read(full["key"]) if full is not None and is_digest(str(full.get("key"))) else None
            if rec is None:
                rep.absent_records.append(f"{stage}@{pid} ({scan})")
                continue
            wrong = [f for f, v in entry_from_record(rec).items() if f != "code" and not masks(entry.get(f), v)]
            if rec.get("stage") != stage or rec.get("partition") != pid:
                wrong.insert(0, f"record of {rec.get('stage')}@{rec.get('partition')}")
            if wrong:
                rep.disagree.append(f"{path}: entry {pid!r} disagrees with its run record ({', '.join(wrong)}); "
                                    "a plain `pipeline run` rewrites it from the records")


@dataclass
class GcReport:
    removed: list[str] = field(default_factory=list)
    bytes: int = 0
    tmp_removed: int = 0
    dry: bool = False
    strays: list[str] = field(default_factory=list)  # under objects/ but no object: left, for verify

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def gc(store_root: Path, manifests_root: Path | None = None, *, dry: bool = False,
       tmp_age_s: float = 3600.0, wait: bool = False) -> GcReport:
    """Remove objects that no run record references, staging files older than an hour and
    per-key lock files nobody holds. It holds the store exclusively (:mod:`vln3d.store.lease`):
    with a run in progress it refuses (:class:`StoreBusyError`), or with ``wait`` waits for it."""
    with exclusive_store(store_root, wait=wait):
        return _gc(store_root, manifests_root, dry, tmp_age_s)


def _gc(store_root: Path, manifests_root: Path | None, dry: bool, tmp_age_s: float) -> GcReport:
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
    strays: list[Path] = []
    for digest, path in objects.iter_objects(strays):
        if digest not in referenced:
            rep.removed.append(digest)
            rep.bytes += path.stat().st_size
            if not dry:
                path.unlink()
    rep.strays = [str(p) for p in strays]
    now = time.time()
    if objects.tmp.is_dir():
        for p in objects.tmp.rglob("*"):
            if p.is_file() and now - p.stat().st_mtime > tmp_age_s:
                rep.tmp_removed += 1
                if not dry:
                    p.unlink()
    if records.locks.is_dir():  # a lock someone holds stays, whatever its age
        for p in records.locks.glob("*/*.lock"):
            if now - p.stat().st_mtime > tmp_age_s and (dry or try_remove_lock(p)):
                rep.tmp_removed += 1
    work = Path(store_root) / "work"
    if work.is_dir():  # scratch of finished keys (a crash between commit and cleanup)
        for d in work.iterdir():
            if records.exists(digests.name(d.name)):
                rep.tmp_removed += 1
                if not dry:
                    shutil.rmtree(d, ignore_errors=True)
    if not dry and (Path(store_root) / "failed").is_dir():
        for p in (Path(store_root) / "failed").rglob("*.json"):
            if records.exists(digests.name(p.stem)):
                os.unlink(p)
    return rep
