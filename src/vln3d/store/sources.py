"""Content digests of external files, cached by (inode, mtime, size) in SQLite.

Sources (images under --data-root, model weights, annotations) are keyed by content, so a
swapped checkpoint invalidates exactly what used it and a touched-but-identical file does not.
The cache only saves re-reading unchanged files; a stat change always re-hashes.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

from vln3d.errors import SourceError
from vln3d.store.objects import digest_file


class SourceHashCache:
    """Maps absolute path -> content digest, trusted only while inode, mtime and size match."""

    def __init__(self, db_path: Path) -> None:
        db_path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(db_path, timeout=60, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS files (path TEXT PRIMARY KEY, ino INTEGER, "
            "mtime_ns INTEGER, size INTEGER, digest TEXT)"
        )
        self._pending: list[tuple[str, int, int, int, str]] = []

    def digest(self, path: Path) -> str:
        """The content digest of ``path``; a missing or unreadable file is a SourceError."""
        key = os.path.abspath(path)
        try:
            st = os.stat(key)
        except FileNotFoundError:
            raise SourceError(f"missing input file: {path}") from None
        except OSError as e:
            raise SourceError(f"cannot read input file {path}: {e}") from None
        if not os.path.isfile(key):
            raise SourceError(f"input {path} is not a regular file")
        row = self._db.execute(
            "SELECT ino, mtime_ns, size, digest FROM files WHERE path = ?", (key,)
        ).fetchone()
        if row is not None and tuple(row[:3]) == (st.st_ino, st.st_mtime_ns, st.st_size):
            return row[3]
        try:
            digest = digest_file(Path(key))
        except OSError as e:
            raise SourceError(f"cannot read input file {path}: {e}") from None
        self._pending.append((key, st.st_ino, st.st_mtime_ns, st.st_size, digest))
        if len(self._pending) >= 512:
            self.flush()
        return digest

    def flush(self) -> None:
        if self._pending:
            self._db.executemany("INSERT OR REPLACE INTO files VALUES (?, ?, ?, ?, ?)", self._pending)
            self._pending.clear()

    def close(self) -> None:
        self.flush()
        self._db.close()
