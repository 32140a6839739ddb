"""Moving objects and run records between a store and its remote, many at a time, with progress.

:func:`move` sends (push) or fetches (pull) a set of objects in a thread pool, skipping those
already at the destination (so an interrupted transfer resumes where it stopped), and counts
sent / already there / failed with the bytes moved. Records go after the objects they name,
and only when all of them made it (:func:`move_records`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, TextIO

from vln3d.errors import Vln3dError
from vln3d.pipeline.states import Direction
from vln3d.progress import Progress, Tick, fmt_seconds
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.remote_cache import RemoteCache

Ref = tuple[str, str]  # (digest, ext)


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
    failed: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def mb_per_s(self) -> float:
        return self.bytes / 1e6 / self.seconds if self.seconds > 0 else 0.0

    def add(self, other: TransferReport) -> None:
        for name in ("sent", "there", "bytes", "records_sent", "records_there", "seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.failed += other.failed

    def line(self) -> str:
        verb = "sent" if self.direction is Direction.PUSH else "fetched"
        where = "to" if self.direction is Direction.PUSH else "from"
        return (f"{self.direction} {where} {self.where}: {self.sent} objects {verb} ({self.bytes / 1e6:.2f} MB, "
                f"{self.mb_per_s:.1f} MB/s), {self.there} already there, {len(self.failed)} failed; "
                f"{self.records_sent} run records {verb}, {self.records_there} already there ({self.seconds:.1f} s)")

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "ok": self.ok, "mb_per_s": round(self.mb_per_s, 3)}


class TransferProgress(Progress):
    """The run's progress line for a transfer: objects done / there / failed, MB, MB/s and ETA."""

    def __init__(self, label: str, total: int, stream: TextIO | None = None, enabled: bool = True) -> None:
        super().__init__(label, total, stream, enabled=enabled and total > 0)
        self.bytes = 0

    def moved(self, tick: Tick, n: int = 0) -> None:
        """One object: moved (``Tick.DONE``, ``n`` bytes), already there (``Tick.CACHED``) or failed."""
        self.bytes += n
        self.update(tick)

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        per = self.count / elapsed if elapsed > 0 else 0.0
        eta = fmt_seconds((self.total - self.count) / per) if per > 0 and self.count < self.total else "-"
        filled = int(20 * self.count / self.total) if self.total else 20
        return (f"{self.label:<18} [{'#' * filled}{'.' * (20 - filled)}] {self.count}/{self.total}  done {self.done}  "
                f"there {self.cached}  failed {self.failed}  {self.bytes / 1e6:.1f} MB  "
                f"{self.bytes / 1e6 / elapsed if elapsed > 0 else 0.0:.1f} MB/s  ETA {eta}")


def move(direction: Direction, refs: Iterable[Ref], objects: ObjectStore, remote: RemoteCache, *,
         progress: bool = True, stream: TextIO | None = None) -> tuple[TransferReport, set[Ref]]:
    """Push or pull objects; returns the report and the refs that did not make it."""
    todo = sorted(set(refs))
    rep = TransferReport(direction, remote.where)
    t0 = time.monotonic()
    bar = TransferProgress(f"{direction} objects", len(todo), stream, progress)
    few = len(todo) <= remote.FEW  # ask for each name (in the pool) rather than list the whole remote
    if direction is Direction.PUSH:
        def there(r: Ref) -> bool:
            size = remote.size(*r, few=few)  # a copy of another size is a truncated one: sent again
            return size is not None and size == objects.path(*r).stat().st_size

        def one(r: Ref) -> int:
            return -1 if few and there(r) else remote.send(objects, *r)
    else:
        def there(r: Ref) -> bool:
            return objects.has(*r)

        def one(r: Ref) -> int:
            return remote.fetch(objects, *r)
    bad: set[Ref] = set()
    pending = []
    for r in todo:
        if not (few and direction is Direction.PUSH) and there(r):
            rep.there += 1
            bar.moved(Tick.CACHED)
        else:
            pending.append(r)
    with ThreadPoolExecutor(max_workers=remote.jobs) as pool:
        futures = {pool.submit(one, r): r for r in pending}
        for fut in as_completed(futures):
            r = futures[fut]
            try:
                n = fut.result()
            except (Vln3dError, OSError) as e:
                bad.add(r)
                rep.failed.append(str(e))
                bar.moved(Tick.FAILED)
            else:
                if n < 0:  # found there when asked
                    rep.there += 1
                    bar.moved(Tick.CACHED)
                    continue
                rep.sent += 1
                rep.bytes += n
                bar.moved(Tick.DONE, n)
    bar.close()
    rep.seconds = time.monotonic() - t0
    return rep, bad


def move_records(direction: Direction, keys: Iterable[str], records: RecordStore, remote: RemoteCache,
                 rep: TransferReport, fetch: Callable[[str], bool] | None = None) -> None:
    """Push (or, with ``fetch``, pull) run records into ``rep``'s counts. ``fetch(key)`` writes the
    remote's record locally and says whether it did (False: it was there already)."""
    t0 = time.monotonic()
    keys = sorted(set(keys))
    few = len(keys) <= remote.FEW

    def one(key: str) -> bool:
        if direction is Direction.PUSH:
            if remote.has_record(key, few=few):
                return False
            remote.send_record(records, key)
            return True
        assert fetch is not None
        return fetch(key)

    with ThreadPoolExecutor(max_workers=remote.jobs) as pool:
        futures = {pool.submit(one, k): k for k in keys}
        for fut in as_completed(futures):
            try:
                moved = fut.result()
            except (Vln3dError, OSError) as e:
                rep.failed.append(f"run record {futures[fut]}: {e}")
                continue
            if moved:
                rep.records_sent += 1
            else:
                rep.records_there += 1
    rep.seconds += time.monotonic() - t0
