"""``pipeline verify --remote`` and ``pipeline gc --remote``: a remote cache's integrity and garbage.

verify re-hashes every object on the remote (S3's stored SHA-256 or the folder's file where
cheap, else a download) and checks every run record: it parses, it is filed under its own key,
that key is what its content makes, each object it names is there and whole, and (with a team
key) it is signed. ``--repair`` re-sends from the local store what it holds of what is damaged.
A record it cannot repair is named; nothing is deleted by verify.

gc removes objects no run record on the remote names and partial uploads (a killed push's
hidden ``.part`` files), each older than a grace period, under a remote lease that no push holds
(:mod:`vln3d.store.remote_lease`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import orjson

from vln3d import digests
from vln3d.errors import CorruptObjectError
from vln3d.pipeline.keys import key_problem
from vln3d.store.codecs import object_refs, published_refs, unstored
from vln3d.store.maintenance import note_claim, suspects
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.remote_cache import RemoteCache, object_rel, record_rel
from vln3d.store.remote_lease import remote_lease
from vln3d.store.signing import signature_problem, unsigned

GRACE_S = 3600.0


@dataclass
class RemoteVerifyReport:
    """What ``verify --remote`` found, one line each, and what ``--repair`` re-sent."""

    where: str
    objects: int = 0
    records: int = 0
    damaged: list[str] = field(default_factory=list)  # objects whose bytes hash to something else
    bad_records: list[str] = field(default_factory=list)  # records that are not what they claim
    missing: list[str] = field(default_factory=list)  # objects a record names that are not there
    suspect: list[str] = field(default_factory=list)  # units of one stage whose records claim the same objects
    unsigned: int = 0  # records without a valid signature under the team key (when one is set)
    repaired: list[str] = field(default_factory=list)
    unrepaired: list[str] = field(default_factory=list)
    repair: bool = False

    @property
    def ok(self) -> bool:
        """Nothing wrong, or (``--repair``) everything wrong mended."""
        found = bool(self.damaged or self.bad_records or self.missing or self.suspect)
        return not (self.unrepaired or self.suspect) if self.repair else not found

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__, ok=self.ok)


def _parse_object(rel: str) -> tuple[str, str] | None:
    """``objects/ab/<62 hex>.<ext>`` -> (digest, ext); None for anything else."""
    parts = rel.split("/")
    if len(parts) != 3 or "." not in parts[2]:
        return None
    rest, ext = parts[2].split(".", 1)
    hexd = parts[1] + rest
    return (digests.name(hexd), ext) if digests.is_digest(digests.name(hexd)) else None


def _whole(remote: RemoteCache, digest: str, ext: str) -> bool:
    ok = remote.intact(digest, ext)
    if ok is not None:
        return ok
    try:
        with remote.open(digest, ext):
            return True
    except CorruptObjectError:
        return False


def _record_problem(remote: RemoteCache, rel: str, data: bytes | None) -> tuple[dict[str, Any] | None, str]:
    try:
        rec = orjson.loads(data or b"")
    except orjson.JSONDecodeError:
        return None, "it is not JSON"
    if not isinstance(rec, dict) or not isinstance(rec.get("outputs"), dict) or "key" not in rec:
        return None, "it is not a run record"
    if record_rel(str(rec["key"])) != rel:
        return rec, f"it is the record of {rec['key']}, filed under another key's name"
    key, why = key_problem(rec)
    if why:
        return rec, why
    if key != rec["key"]:
        return rec, f"its content makes the key {key}, not its own"
    return rec, ""


def verify_remote(remote: RemoteCache, store: ObjectStore | None = None, records: RecordStore | None = None,
                  *, repair: bool = False) -> RemoteVerifyReport:
    """Check every object and record on ``remote``; with ``repair``, re-send from ``store`` /
    ``records`` (the local store) what they hold of what is damaged, missing or wrong."""
    rep = RemoteVerifyReport(remote.where, repair=repair)
    claims: dict[tuple[str, bytes], dict[str, bytes]] = {}
    remote.forget()
    whole: set[tuple[str, str]] = set()
    for rel in sorted(remote.backend.list("objects/")):
        ref = _parse_object(rel)
        rep.objects += 1
        if ref is not None and _whole(remote, *ref):
            whole.add(ref)
            continue
        rep.damaged.append(f"{rel}: {'its bytes hash to something else' if ref else 'not an object name'}")
        if ref is not None and repair:
            _resend(remote, store, ref, rep)
    for rel in sorted(remote.backend.list("runs/")):
        rep.records += 1
        rec, why = _record_problem(remote, rel, remote.backend.read(rel))
        where = f"{rel} ({rec.get('stage')}@{rec.get('partition')})" if rec else rel
        if why:
            rep.bad_records.append(f"{where}: {why}")
            mine = records.read(str(rec["key"])) if repair and records is not None and rec and "key" in rec else None
            if mine is not None and record_rel(mine["key"]) == rel:
                remote.put_record(mine)
                rep.repaired.append(f"{where}: the local store's record sent")
            elif repair:
                rep.unrepaired.append(f"{where}: the local store has no record of that key")
            continue
        assert rec is not None
        if remote.key is not None and signature_problem(rec, remote.key):
            rep.unsigned += 1
        mine = records.read(str(rec["key"])) if repair and records is not None else None
        if mine is not None and unsigned(mine) != unsigned(rec):  # this store's record of that key says otherwise
            remote.put_record(mine)
            rep.repaired.append(f"{where}: differed from the local store's record of its key; that one sent")
            rec = mine
        note_claim(claims, rec, [(n, d) for n, meta in rec["outputs"].items() if n not in unstored(rec)
                                 for d, _ in object_refs(meta)])
        for ref in published_refs(rec):
            if ref not in whole and not any(line.startswith(object_rel(*ref)) for line in rep.damaged):
                rep.missing.append(f"{object_rel(*ref)}: named by {where}, not on the remote")
                if repair:
                    _resend(remote, store, ref, rep)
    for stage, units in suspects(claims):
        rep.suspect.append(f"{', '.join(units)} claim the same objects for every output although they read different "
                           "inputs: copied, swapped or forged records? `pipeline run --remote --check 1.0 --stage "
                           f"{stage}` recomputes what it takes from the remote before trusting it")
    return rep


def _resend(remote: RemoteCache, store: ObjectStore | None, ref: tuple[str, str], rep: RemoteVerifyReport) -> None:
    rel = object_rel(*ref)
    if store is not None and store.intact(*ref):
        remote.put(ref[0], ref[1], store.path(*ref))
        rep.repaired.append(f"{rel}: sent again from the local store")
    else:
        rep.unrepaired.append(f"{rel}: the local store does not hold it whole")


@dataclass
class RemoteGcReport:
    where: str
    removed: list[str] = field(default_factory=list)
    bytes: int = 0
    partial: int = 0  # partial uploads removed
    spared: int = 0  # unreferenced but younger than the grace period
    dry: bool = False

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def gc_remote(remote: RemoteCache, *, dry: bool, grace_s: float = GRACE_S) -> RemoteGcReport:
    """Remove what no record on the remote names, and partial uploads, older than ``grace_s``;
    refused while a push holds the remote (and a push is refused while this runs)."""
    rep = RemoteGcReport(remote.where, dry=dry)
    with remote_lease(remote, "gc", against="push"):
        remote.forget()
        referenced: set[str] = set()
        for rel in remote.backend.list("runs/"):
            rec, _ = _record_problem(remote, rel, remote.backend.read(rel))
            if rec is not None:  # even a wrong record's objects stay: verify names it, a person decides
                referenced.update(object_rel(*r) for r in published_refs(rec))
        sizes = remote.backend.list("objects/")
        for rel, age in sorted(remote.backend.ages("objects/").items()):
            partial = rel.rsplit("/", 1)[-1].startswith(".")
            if rel in referenced or (not partial and rel not in sizes):
                continue
            if age < grace_s:
                rep.spared += 1
                continue
            if partial:
                rep.partial += 1
            else:
                rep.removed.append(rel)
                rep.bytes += sizes.get(rel, 0)
            if not dry:
                remote.delete(rel)
        for rel, age in remote.backend.ages("runs/").items():
            if rel.rsplit("/", 1)[-1].startswith(".") and age >= grace_s:
                rep.partial += 1
                if not dry:
                    remote.delete(rel)
    return rep
