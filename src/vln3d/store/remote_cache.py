"""A remote cache: a store's objects and run records on a backend, in the store's own layout.

``objects/ab/<62 hex>.<ext>`` and ``runs/ab/<64 hex>.json``, as in a local store, so a
directory remote is itself readable as a store. Objects are immutable and named by their
sha256: two machines pushing the same unit write the same bytes to the same names, which is
harmless. What the remote holds is listed once per command (one LIST per prefix, not a request
per object) and kept up to date with what this process sends.

Every object that comes down is hashed before it enters the local store: a corrupt or truncated
one is refused (:class:`~vln3d.errors.CorruptObjectError`, naming it) and never becomes
visible. A run record is sent only after every object it names, so the remote never holds a
record whose data is not there.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import orjson

from vln3d import digests
from vln3d.errors import ConfigError, CorruptObjectError
from vln3d.store.records import record_bytes
from vln3d.store.remote import Backend, RemoteError, open_backend
from vln3d.store.signing import TEAM_KEY_ENV, signature_problem, signed, team_key, unsigned


def object_rel(digest: str, ext: str) -> str:
    hexd = digests.hex_of(digest)
    return f"objects/{hexd[:2]}/{hexd[2:]}.{ext}"


def record_rel(key: str) -> str:
    hexd = digests.hex_of(key)
    return f"runs/{hexd[:2]}/{hexd}.json"


class RemoteCache:
    """Objects and run records on one remote; thread-safe (transfers run in a pool). A
    :class:`~vln3d.store.transfer.Store` and :class:`~vln3d.store.transfer.Records`, as the
    local stores are: one transfer moves either way."""

    local = False

    def __init__(self, backend: Backend, jobs: int = 8, listed: bool = True, *, require_signed: bool = False,
                 key: bytes | None = None) -> None:
        # listed: what the remote holds is listed once (a command); else asked object by object
        # (a long-lived worker process, which must see what others pushed since it started)
        self.backend, self.jobs, self.listed = backend, jobs, listed
        # the team key ($VLN3D_TEAM_KEY): records sent are signed with it; with require_signed a
        # record read that is not signed with it is refused (vln3d.store.signing)
        self.key = key if key is not None else team_key()
        self.require_signed = require_signed
        if require_signed and self.key is None:
            raise ConfigError(f"remote.require_signed: records on {backend.where} must be signed with the team key, "
                              f"and ${TEAM_KEY_ENV} is not set: set it to the team's key")
        self.where = backend.where
        self._lock = threading.Lock()
        self._index: dict[str, dict[str, int]] = {}

    @classmethod
    def at(cls, url: str, endpoint_url: str = "", region: str = "", jobs: int = 8,
           listed: bool = True, require_signed: bool = False) -> RemoteCache:
        """The remote cache at ``url`` (:func:`vln3d.store.remote.open_backend`)."""
        return cls(open_backend(url, endpoint_url, region, jobs), jobs, listed, require_signed=require_signed)

    def _listed(self, prefix: str) -> dict[str, int]:
        with self._lock:
            have = self._index.get(prefix)
        if have is None:
            have = self.backend.list(prefix)
            with self._lock:
                have = self._index.setdefault(prefix, have)
        return have

    def forget(self) -> None:
        """Drop what was listed (others have written to the remote since): listed again when asked."""
        with self._lock:
            self._index.clear()

    def size(self, digest: str, ext: str, few: bool = False) -> int | None:
        """The size of the remote's copy of an object, or None when it holds none: from the listing,
        or asked for this one name (``few``, or a remote that is not listed) until it is listed."""
        rel = object_rel(digest, ext)
        with self._lock:
            listed = self._index.get("objects/")
        if listed is not None:
            return listed.get(rel)
        if few or not self.listed:
            return self.backend.size(rel)
        return self._listed("objects/").get(rel)

    def has(self, digest: str, ext: str) -> bool:
        """Whether the remote holds the object (listed, or asked)."""
        return self.holds(digest, ext)

    def holds(self, digest: str, ext: str) -> bool:
        if not self.listed:
            return self.backend.exists(object_rel(digest, ext))
        return self.size(digest, ext) is not None

    def has_record(self, key: str, few: bool = False) -> bool:
        with self._lock:
            listed = self._index.get("runs/")
        if listed is not None:
            return record_rel(key) in listed
        if few or not self.listed:
            return self.backend.exists(record_rel(key))
        return record_rel(key) in self._listed("runs/")

    def counts(self) -> tuple[int, int, int]:
        """(objects, their bytes, run records) the remote holds."""
        objs = self._listed("objects/")
        return len(objs), sum(objs.values()), len(self._listed("runs/"))

    def read_record(self, key: str) -> dict[str, Any] | None:
        """The remote's run record of ``key`` (None when it has none); an unreadable one, one that
        names another key, or (``require_signed``) one not signed with the team key is a
        RemoteError naming it."""
        if self.listed and not self.has_record(key):
            return None
        data = self.backend.read(record_rel(key))
        if data is None:
            return None
        try:
            rec = orjson.loads(data)
        except orjson.JSONDecodeError:
            rec = None
        if not isinstance(rec, dict) or rec.get("key") != key or not isinstance(rec.get("outputs"), dict):
            raise RemoteError(f"remote {self.where}: run record {record_rel(key)} is corrupt (not the record of "
                              f"{key}); `pipeline push` or `verify --remote --repair` from a store that has it "
                              "replaces it")
        if self.require_signed:
            assert self.key is not None
            why = signature_problem(rec, self.key)
            if why:
                raise RemoteError(f"remote {self.where}: run record {record_rel(key)} ({rec.get('stage')}@"
                                  f"{rec.get('partition')}) is refused: {why} (remote.require_signed)")
        return rec

    @contextlib.contextmanager
    def open(self, digest: str, ext: str, scratch: Path | None = None) -> Iterator[Path]:
        """The remote's copy of an object, downloaded into ``scratch`` (a temporary file, removed
        after): one that does not hash to its name is refused (CorruptObjectError, naming it)."""
        fd, name = tempfile.mkstemp(dir=scratch, suffix=".part")
        os.close(fd)
        tmp = Path(name)
        try:
            actual = self.backend.download(object_rel(digest, ext), tmp)
            if actual is None:
                raise CorruptObjectError(f"object {digest}.{ext} is not on the remote {self.where}; "
                                         "push it from a store that has it")
            if actual != digest:
                raise CorruptObjectError(
                    f"the remote's copy of {digest}.{ext} ({self.where}/{object_rel(digest, ext)}) is corrupt or "
                    f"truncated: its {tmp.stat().st_size} bytes hash to {actual}; it was not taken "
                    "(`pipeline push` or `verify --remote --repair` from a store that has it replaces it)")
            yield tmp
        finally:
            tmp.unlink(missing_ok=True)

    def put(self, digest: str, ext: str, src: Path) -> int:
        """Upload one object's file, hashed as it is read (a damaged copy is never sent); its size."""
        n = Path(src).stat().st_size
        self.backend.upload(Path(src), object_rel(digest, ext), expect=digest)
        with self._lock:
            if "objects/" in self._index:
                self._index["objects/"][object_rel(digest, ext)] = n
        return n

    def scratch(self) -> None:
        return None  # the remote takes uploads from any local file

    def intact(self, digest: str, ext: str) -> bool | None:
        """Whether the remote's copy hashes to its name, where the backend says so cheaply (S3's
        SHA-256 of a single-part upload, hashing a folder's file); None when it cannot."""
        got = self.backend.checksum(object_rel(digest, ext))
        return None if got is None else got == digest

    def _bytes(self, record: dict[str, Any]) -> bytes:
        return record_bytes(signed(record, self.key) if self.key is not None else record)

    def same_record(self, record: dict[str, Any]) -> bool:
        """Whether the remote's record of ``record``'s key is this one (as this process would send
        it): compared by checksum where the backend gives one, else read and compared."""
        rel = record_rel(record["key"])
        got = self.backend.checksum(rel)
        if got is not None:
            return got == digests.name(hashlib.sha256(self._bytes(record)).hexdigest())
        data = self.backend.read(rel)
        try:
            there = orjson.loads(data) if data is not None else None
        except orjson.JSONDecodeError:
            return False
        return isinstance(there, dict) and unsigned(there) == unsigned(record) and (
            self.key is None or not signature_problem(there, self.key))

    def delete(self, rel: str) -> None:
        """Remove one file of the remote (``pipeline gc --remote``)."""
        self.backend.delete(rel)
        self.forget()

    def put_record(self, record: dict[str, Any]) -> None:
        """Upload one run record (after the objects it names), as the local store writes it; signed
        with the team key when there is one."""
        data = self._bytes(record)
        fd, name = tempfile.mkstemp(suffix=".json")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            self.backend.upload(Path(name), record_rel(record["key"]))
        finally:
            Path(name).unlink(missing_ok=True)
        with self._lock:
            if "runs/" in self._index:
                self._index["runs/"][record_rel(record["key"])] = len(data)
