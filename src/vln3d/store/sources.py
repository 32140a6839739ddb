"""Content digests of external files, cached by (inode, size, mtime, ctime) in SQLite.

Sources (images under --data-root, model weights, annotations) are keyed by content, so a
swapped checkpoint invalidates exactly what used it and a touched-but-identical file does not.
The cache only saves re-reading unchanged files; any change of the file's status re-hashes it.
``ctime`` is part of the check because a program can restore ``mtime`` after an in-place edit
(``touch -r``, ``os.utime``), but the kernel moves ``ctime`` on every change, those included.

The cache is a convenience, never the truth: an unreadable one is set aside and rebuilt, and a
store that cannot be written (read-only, full) hashes without saving, saying so once.
"""

from __future__ import annotations

import os
import sqlite3
import sys
from pathlib import Path

from vln3d.errors import SourceError
from vln3d.store.objects import digest_file

Stat = tuple[int, int, int, int]  # inode, size, mtime_ns, ctime_ns
_SCHEMA = ("CREATE TABLE IF NOT EXISTS sources (path TEXT PRIMARY KEY, ino INTEGER, size INTEGER, "
           "mtime_ns INTEGER, ctime_ns INTEGER, digest TEXT)")


def file_stat(path: str | Path) -> Stat:
    """What the cache compares: a file whose content changed has a different one (ctime moves)."""
    st = os.stat(path)
    return st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


class SourceHashCache:
    """Maps absolute path -> content digest, trusted only while the file's :func:`file_stat` matches."""

    def __init__(self, db_path: Path) -> None:
        self.path = Path(db_path)
        self._pending: list[tuple[str, int, int, int, int, str]] = []
        self._seen: dict[str, tuple[Stat, str]] = {}
        self._db = self._open()

    def _open(self) -> sqlite3.Connection:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(self.path, timeout=60, isolation_level=None)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")  # a cache: WAL stays consistent, a crash may lose the last rows
            db.execute(_SCHEMA)
            db.execute("DROP TABLE IF EXISTS files")  # the cache before ctime was checked
            return db
        except sqlite3.OperationalError as e:  # cannot open or write it: a read-only or full store
            return self._in_memory(str(e))
        except sqlite3.DatabaseError as e:  # corrupt, or not a database at all
            aside = self.path.with_name(self.path.name + ".corrupt")
            try:
                os.replace(self.path, aside)
            except OSError:
                return self._in_memory(str(e))
            for suffix in ("-wal", "-shm"):
                Path(str(self.path) + suffix).unlink(missing_ok=True)
            print(f"note: the source-digest cache {self.path} was unreadable ({e}): moved it to {aside.name} "
                  "and rebuilt it (sources are re-hashed once)", file=sys.stderr)
            return self._open()
        except OSError as e:
            return self._in_memory(e.strerror or str(e))

    def _in_memory(self, why: str) -> sqlite3.Connection:
        print(f"note: cannot write the source-digest cache {self.path} ({why}): hashing sources without it",
              file=sys.stderr)
        db = sqlite3.connect(":memory:", isolation_level=None)
        db.execute(_SCHEMA)
        return db

    def digest_and_stat(self, path: Path) -> tuple[str, Stat]:
        """The content digest of ``path`` and the :func:`file_stat` it belongs to (a stage that
        reads the file later checks the file still has it: :func:`check_unchanged`); a missing or
        unreadable file is a SourceError."""
        key = os.path.abspath(path)
        try:
            st = file_stat(key)
        except FileNotFoundError:
            raise SourceError(f"missing input file: {path}") from None
        except OSError as e:
            raise SourceError(f"cannot read input file {path}: {e}") from None
        if not os.path.isfile(key):
            raise SourceError(f"input {path} is not a regular file")
        seen = self._seen.get(key)  # hashed earlier in this run (another stage reads the same file)
        if seen is not None and seen[0] == st:
            return seen[1], st
        row = self._lookup(key)
        if row is not None and tuple(row[:4]) == st:
            self._seen[key] = (st, row[4])
            return row[4], st
        try:
            digest = digest_file(Path(key))
            after = file_stat(key)
        except OSError as e:
            raise SourceError(f"cannot read input file {path}: {e}") from None
        if after != st:
            raise SourceError(f"input file {path} changed while being read (hashing it); rerun when it is stable")
        self._pending.append((key, *st, digest))
        self._seen[key] = (st, digest)
        if len(self._pending) >= 512:
            self.flush()
        return digest, st

    def _lookup(self, key: str) -> tuple | None:
        try:
            return self._db.execute("SELECT ino, size, mtime_ns, ctime_ns, digest FROM sources WHERE path = ?",
                                    (key,)).fetchone()
        except sqlite3.DatabaseError as e:  # damaged under us: start again without it
            self._db = self._in_memory(str(e))
            return None

    def flush(self) -> None:
        if self._pending:
            try:
                with self._db:  # one transaction, not one per row (autocommit would commit each)
                    self._db.execute("BEGIN")
                    self._db.executemany("INSERT OR REPLACE INTO sources VALUES (?, ?, ?, ?, ?, ?)", self._pending)
            except sqlite3.DatabaseError as e:  # read-only or full store, damaged file: the cache is optional
                self._db = self._in_memory(str(e))
            self._pending.clear()

    def close(self) -> None:
        self.flush()
        self._db.close()


def check_unchanged(stats: dict[str, Stat]) -> None:
    """Fail (SourceError) when a source file is not the file that was hashed for the unit's key:
    its outputs would then come from other bytes than the key names."""
    for path, st in stats.items():
        try:
            now = file_stat(path)
        except OSError:
            now = None
        if now != tuple(st):
            raise SourceError(f"input file {path} changed while being read (after it was hashed for this unit's "
                              "key): nothing was kept; rerun when it is stable")
