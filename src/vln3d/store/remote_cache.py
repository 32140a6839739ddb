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

import os
import tempfile
import threading
from pathlib import Path
from typing import Any

import orjson

from vln3d.errors import CorruptObjectError
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.remote import Backend, RemoteError, open_backend


def object_rel(digest: str, ext: str) -> str:
    hexd = digest.removeprefix("sha256:")
    return f"objects/{hexd[:2]}/{hexd[2:]}.{ext}"


def record_rel(key: str) -> str:
    hexd = key.removeprefix("sha256:")
    return f"runs/{hexd[:2]}/{hexd}.json"


class RemoteCache:
    """Objects and run records on one remote; thread-safe (transfers run in a pool)."""

    def __init__(self, backend: Backend, jobs: int = 8, listed: bool = True) -> None:
        # listed: what the remote holds is listed once (a command); else asked object by object
        # (a long-lived worker process, which must see what others pushed since it started)
        self.backend, self.jobs, self.listed = backend, jobs, listed
        self.where = backend.where
        self._lock = threading.Lock()
        self._index: dict[str, dict[str, int]] = {}

    @classmethod
    def open(cls, url: str, endpoint_url: str = "", region: str = "", jobs: int = 8,
             listed: bool = True) -> RemoteCache:
        """The remote cache at ``url`` (:func:`vln3d.store.remote.open_backend`)."""
        return cls(open_backend(url, endpoint_url, region, jobs), jobs, listed)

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

    # Below this many names, asking for each (in parallel) is cheaper than listing the whole remote.
    FEW = 256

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
        """The remote's run record of ``key`` (None when it has none); an unreadable one, or one
        that names another key, is a RemoteError naming it."""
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
                              f"{key}); push it again from a store that has it")
        return rec

    def fetch(self, objects: ObjectStore, digest: str, ext: str) -> int:
        """Download one object into ``objects``, hashed before it is published; its size. A copy that
        does not hash to its name is refused (CorruptObjectError), leaving the local store as it was."""
        objects.ensure()
        fd, name = tempfile.mkstemp(dir=objects.tmp, suffix=".part")
        os.close(fd)
        tmp = Path(name)
        try:
            actual = self.backend.download(object_rel(digest, ext), tmp)
            if actual is None:
                raise CorruptObjectError(f"object {digest}.{ext} is not on the remote {self.where} "
                                         f"(nor in {objects.root}); push it from a store that has it")
            if actual != digest:
                raise CorruptObjectError(
                    f"the remote's copy of {digest}.{ext} ({self.where}/{object_rel(digest, ext)}) is corrupt or "
                    f"truncated: its {tmp.stat().st_size} bytes hash to {actual}; it was not taken into "
                    f"{objects.root} (push it again from a store that has it)")
            n = tmp.stat().st_size
            objects.adopt(tmp, digest, ext)  # hashed, and fsynced by the download: durable before any record
            return n
        finally:
            tmp.unlink(missing_ok=True)

    def send(self, objects: ObjectStore, digest: str, ext: str) -> int:
        """Upload one local object (hashed as it is read: a damaged local copy is never sent); its size."""
        path = objects.path(digest, ext)
        n = path.stat().st_size
        self.backend.upload(path, object_rel(digest, ext), expect=digest)
        with self._lock:
            if "objects/" in self._index:
                self._index["objects/"][object_rel(digest, ext)] = n
        return n

    def send_record(self, records: RecordStore, key: str) -> None:
        """Upload one local run record (after the objects it names)."""
        self.backend.upload(records.path(key), record_rel(key))
        with self._lock:
            if "runs/" in self._index:
                self._index["runs/"][record_rel(key)] = records.path(key).stat().st_size
