"""Moving objects and run records between two stores, many at a time, with progress.

The local object store and a remote cache are the same kind of thing (:class:`Store`: has,
size, open, put, and the same for records), so push, pull and reading through are one
:func:`transfer` whose direction is which store is the source. It copies a set of objects in a
thread pool, skipping those already at the destination (so an interrupted transfer resumes where
it stopped), and counts sent / already there / failed with the bytes moved; every object is
hashed by the store it enters. Records go after the objects they name, and only when all of them
made it (:func:`transfer_records`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor, as_completed
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol, TextIO, TypeVar, runtime_checkable

from vln3d.errors import Vln3dError
from vln3d.progress import Progress, Tick

Ref = tuple[str, str]  # (digest, ext)
T, R = TypeVar("T"), TypeVar("R")
FEW = 256  # below this many names, asking for each (in parallel) is cheaper than listing the whole remote


class Direction(StrEnum):
    """A transfer between the store and a remote: push (from the store) or pull (into it)."""

    PUSH = "push"
    PULL = "pull"


@dataclass
class TransferReport:
    """What one push or pull did: objects and records sent (or fetched), already there, failed."""

    direction: Direction
    where: str  # the remote, redacted
    sent: int = 0
    there: int = 0
    bytes: int = 0
    records_sent: int = 0
    records_there: int = 0
    repaired: int = 0  # push: copies on the remote that were damaged (objects) or differed (records), replaced
    failed: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def mb_per_s(self) -> float:
        return self.bytes / 1e6 / self.seconds if self.seconds > 0 else 0.0

    def add(self, other: TransferReport) -> None:
        for name in ("sent", "there", "bytes", "records_sent", "records_there", "repaired", "seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.failed += other.failed

    def line(self) -> str:
        verb = "sent" if self.direction is Direction.PUSH else "fetched"
        where = "to" if self.direction is Direction.PUSH else "from"
        return (f"{self.direction} {where} {self.where}: {self.sent} objects {verb} ({self.bytes / 1e6:.2f} MB, "
                f"{self.mb_per_s:.1f} MB/s), {self.there} already there, {len(self.failed)} failed; "
                f"{self.records_sent} run records {verb}, {self.records_there} already there"
                + (f"; {self.repaired} damaged or different copies there replaced" if self.repaired else "")
                + f" ({self.seconds:.1f} s)")

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "ok": self.ok, "mb_per_s": round(self.mb_per_s, 3)}


class TransferProgress(Progress):
    """The run's progress line for a transfer: objects done / there / failed, MB, MB/s and ETA."""

    WORDS = ("done", "there", "failed")

    def __init__(self, label: str, total: int, stream: TextIO | None = None, enabled: bool = True) -> None:
        super().__init__(label, total, stream, enabled=enabled and total > 0, unit="obj")
        self.bytes = 0

    def moved(self, tick: Tick, n: int = 0) -> None:
        """One object: moved (``Tick.DONE``, ``n`` bytes), already there (``Tick.CACHED``) or failed."""
        self.bytes += n
        self.update(tick)

    def line(self, ncols: int | None = None) -> str:
        """The meter (objects), then MB moved, MB/s and the objects moved / already there / failed."""
        elapsed = time.monotonic() - self.t0
        self.show(MB=f"{self.bytes / 1e6:.1f}",
                  **{"MB/s": f"{self.bytes / 1e6 / elapsed if elapsed > 0 else 0.0:.1f}"})
        return super().line(ncols)


@runtime_checkable
class Store(Protocol):
    """What a transfer reads from and writes to: the local object store and every remote cache
    (:class:`~vln3d.store.objects.ObjectStore`, :class:`~vln3d.store.remote_cache.RemoteCache`)
    implement it. ``put`` is the one way in, and it checks the bytes against their name."""

    where: str
    local: bool  # this machine's store (a transfer from it is a push, into it a pull)
    jobs: int  # how many objects to move at once

    def has(self, digest: str, ext: str) -> bool: ...

    def size(self, digest: str, ext: str, few: bool = False) -> int | None: ...

    def open(self, digest: str, ext: str, scratch: Path | None = None) -> AbstractContextManager[Path]: ...

    def put(self, digest: str, ext: str, src: Path) -> int: ...

    def intact(self, digest: str, ext: str) -> bool | None: ...  # its copy hashes to its name (None: not cheaply known)

    def scratch(self) -> Path | None: ...  # where a download into this store is best written


@runtime_checkable
class Records(Protocol):
    """A place that holds run records: the local record store and every remote cache."""

    where: str
    local: bool
    jobs: int

    def has_record(self, key: str, few: bool = False) -> bool: ...

    def read_record(self, key: str) -> dict[str, Any] | None: ...

    def put_record(self, record: dict[str, Any]) -> None: ...

    def same_record(self, record: dict[str, Any]) -> bool: ...  # it holds this record of its key, as it is


def copy(src: Store, dst: Store, digest: str, ext: str) -> int:
    """One object from ``src`` into ``dst`` (hashed on the way in by ``dst.put``); its size."""
    with src.open(digest, ext, scratch=dst.scratch()) as path:
        return dst.put(digest, ext, path)


def transfer(src: Store, dst: Store, refs: Iterable[Ref], *, progress: bool = True,
             stream: TextIO | None = None) -> tuple[TransferReport, set[Ref]]:
    """Copy objects from ``src`` to ``dst`` in a thread pool, skipping those ``dst`` holds at the same
    size (a copy of another size is a truncated one: copied again); push when ``src`` is the local
    store, pull when ``dst`` is. A push also compares content where the remote tells it cheaply
    (``dst.intact``: S3's SHA-256, hashing for a folder) and replaces a damaged copy. Returns the
    report and the refs that did not make it."""
    todo = sorted(set(refs))
    direction = Direction.PUSH if src.local else Direction.PULL
    remote = dst if src.local else src
    rep = TransferReport(direction, remote.where)
    t0 = time.monotonic()
    bar = TransferProgress(f"{direction} objects", len(todo), stream, progress)
    few = len(todo) <= FEW  # ask for each name (in the pool) rather than list the whole remote

    def there(r: Ref) -> bool:
        n = dst.size(*r, few=few)
        return n is not None and n == src.size(*r, few=few)

    content = src.local and not dst.local  # a push: is the remote's copy what its name says?
    repaired: list[Ref] = []

    def one(r: Ref) -> int:
        if (few or content) and there(r):
            if not content or dst.intact(*r) is not False:
                return -1
            repaired.append(r)
        return copy(src, dst, *r)

    bad: set[Ref] = set()
    pending = []
    for r in todo:  # many names: the listings answer at once; few (or content checked): asked in the pool
        if not few and not content and there(r):
            rep.there += 1
            bar.moved(Tick.CACHED)
        else:
            pending.append(r)
    for r, n in _pooled(one, pending, remote.jobs):
        if isinstance(n, Exception):
            bad.add(r)
            rep.failed.append(str(n))
            bar.moved(Tick.FAILED)
        elif n < 0:  # found there when asked
            rep.there += 1
            bar.moved(Tick.CACHED)
        else:
            rep.sent += 1
            rep.bytes += n
            bar.moved(Tick.DONE, n)
    bar.close()
    rep.repaired += len(set(repaired) - bad)
    rep.seconds = time.monotonic() - t0
    return rep, bad


def transfer_records(src: Records, dst: Records, keys: Iterable[str], rep: TransferReport,
                     records: Mapping[str, dict[str, Any]] | None = None) -> None:
    """Copy run records from ``src`` to ``dst`` (after the objects they name) into ``rep``'s counts:
    those ``dst`` has are counted there (a push: only when its copy is this record, else it is
    replaced); ``records``: the records to write, already read (and checked) from ``src``, else
    each is read from it."""
    t0 = time.monotonic()
    keys = sorted(set(keys))
    remote = dst if src.local else src
    few = len(keys) <= FEW

    push = src.local and not dst.local
    repaired: list[str] = []

    def one(key: str) -> bool:
        if not push and dst.has_record(key, few=few):
            return False
        rec = records[key] if records is not None else src.read_record(key)
        if rec is None:
            raise Vln3dError(f"{src.where} has no run record {key}")
        if push and dst.has_record(key, few=few):
            if dst.same_record(rec):
                return False
            repaired.append(key)
        dst.put_record(rec)
        return True

    for key, moved in _pooled(one, keys, remote.jobs):
        if isinstance(moved, Exception):
            rep.failed.append(f"run record {key}: {moved}")
        elif moved:
            rep.records_sent += 1
        else:
            rep.records_there += 1
    rep.repaired += len(repaired)
    rep.seconds += time.monotonic() - t0


def _pooled(fn: Callable[[T], R], items: Iterable[T], jobs: int) -> Iterator[tuple[T, R | Exception]]:
    """``(item, fn(item))`` in a pool of ``jobs`` threads, as each finishes; a store's error (a
    Vln3dError, an OSError) comes back in place of its result, anything else is raised."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(fn, x): x for x in items}
        for fut in as_completed(futures):
            try:
                yield futures[fut], fut.result()
            except (Vln3dError, OSError) as e:
                yield futures[fut], e
