"""Run records: the only commit marker of a computed partition.

``<root>/runs/ab/<hex>.json`` maps a cache key to its output digests, params, inputs,
environment and timings. It is written last, atomically (tmp + fsync + rename), after every
object it names is durable, so a record never points at missing or partial data.
Failures go to ``<root>/failed/`` and are informational only.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import orjson

from vln3d import digests
from vln3d.atomic import write_bytes as atomic_write_bytes
from vln3d.store.signing import unsigned

_PREFIX_LEN = len(digests.PREFIX)  # sliced off on the hot paths (a method call per unit costs)


def record_bytes(record: dict[str, Any]) -> bytes:
    """A run record as every store writes it (indented JSON)."""
    return orjson.dumps(record, option=orjson.OPT_INDENT_2)


def _split(key: str) -> tuple[str, str]:
    hexd = digests.hex_of(key)
    return hexd[:2], hexd


class RecordStore:
    """Run records, failure notes and per-key locks under one store root."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.runs = self.root / "runs"
        self.failed = self.root / "failed"
        self.locks = self.root / "locks"
        self._runs_str = str(self.runs)

    # What a transfer asks of a place that holds run records (vln3d.store.transfer.Records).
    local = True
    jobs = 8

    @property
    def where(self) -> str:
        return str(self.root)

    def has_record(self, key: str, few: bool = False) -> bool:
        return self.exists(key)

    def read_record(self, key: str) -> dict[str, Any] | None:
        return self.read(key)

    def put_record(self, record: dict[str, Any]) -> None:
        self.write(record)

    def same_record(self, record: dict[str, Any]) -> bool:
        mine = self.read(record["key"])
        return mine is not None and unsigned(mine) == unsigned(record)

    def path(self, key: str) -> Path:
        a, hexd = _split(key)
        return self.runs / a / f"{hexd}.json"

    def exists(self, key: str) -> bool:
        hexd = key[_PREFIX_LEN:]  # string paths: this runs once per unit in every no-op plan
        return os.path.exists(f"{self._runs_str}/{hexd[:2]}/{hexd}.json")

    def read(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None when that key was never committed — or when its file is
        unreadable (a record is written atomically, so only damage from outside makes one): the
        unit is then missing, the next run recomputes it and rewrites the record, and
        ``pipeline verify`` names the file."""
        try:
            return _parse_record(self.path(key).read_bytes())
        except FileNotFoundError:
            return None
        except ValueError:
            return None

    def write(self, record: dict[str, Any]) -> None:
        """Commit a record (the last step of publishing a partition)."""
        atomic_write_bytes(self.path(record["key"]), record_bytes(record))

    def write_failure(self, key: str, note: dict[str, Any]) -> None:
        a, hexd = _split(key)
        atomic_write_bytes(self.failed / a / f"{hexd}.json", orjson.dumps(note), durable=False)

    def clear_failure(self, key: str) -> None:
        a, hexd = _split(key)
        with contextlib.suppress(FileNotFoundError):
            (self.failed / a / f"{hexd}.json").unlink()

    def read_failure(self, key: str) -> dict[str, Any] | None:
        a, hexd = _split(key)
        try:
            return orjson.loads((self.failed / a / f"{hexd}.json").read_bytes())
        except FileNotFoundError:
            return None

    @contextlib.contextmanager
    def lock(self, key: str) -> Iterator[None]:
        """Hold an exclusive advisory lock on one key, so concurrent runs compute it once."""
        a, hexd = _split(key)
        path = self.locks / a / f"{hexd}.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def iter_records(self, corrupt: list[str] | None = None) -> Iterator[dict[str, Any]]:
        """Every readable record; the paths of unreadable ones are appended to ``corrupt``."""
        if not self.runs.is_dir():
            return
        for folder in sorted(self.runs.iterdir()):
            for p in sorted(folder.glob("*.json")):
                try:
                    yield _parse_record(p.read_bytes())
                except ValueError:
                    if corrupt is not None:
                        corrupt.append(str(p))


def _parse_record(data: bytes) -> dict[str, Any]:
    rec = orjson.loads(data)  # orjson.JSONDecodeError is a ValueError
    if not isinstance(rec, dict) or not {"key", "outputs"} <= rec.keys():
        raise ValueError("not a run record")
    return rec
