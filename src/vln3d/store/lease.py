"""Store-wide and folder locks: runs share the store, ``gc`` takes it alone.

A unit publishes its objects first and commits the run record that names them last, so for a
moment its objects are referenced by nothing. ``gc`` deleting them then would leave a record that
points at nothing. Every ``pipeline run`` therefore holds ``<store>/locks/store.lock`` shared for
its whole duration, and ``gc`` holds it exclusive: gc runs only while no run is active. (A grace
period on young objects was the alternative; it trusts clocks to agree, a shared filesystem's
included, and a guess at how long a unit may sit between publishing and committing.)

The locks are ``flock`` advisory locks: the kernel drops them when their holder dies, so a killed
run never leaves the store locked.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from vln3d.errors import StoreError

STORE_LOCK = "store.lock"


class StoreBusyError(StoreError):
    """The store is in use by a run, and the caller asked not to wait."""


def store_lock_path(store_root: Path) -> Path:
    return Path(store_root) / "locks" / STORE_LOCK


def _open_lock(path: Path) -> int:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise StoreError(f"cannot open the store lock {path}: {e.strerror} (is the store writable?)") from None


@contextlib.contextmanager
def _flock(fd: int, mode: int) -> Iterator[None]:
    try:
        fcntl.flock(fd, mode)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def run_lease(store_root: Path) -> Iterator[None]:
    """Held (shared) by every run for as long as it may publish objects; many runs share it."""
    with _flock(_open_lock(store_lock_path(store_root)), fcntl.LOCK_SH):
        yield


@contextlib.contextmanager
def exclusive_store(store_root: Path, *, wait: bool = False) -> Iterator[None]:
    """Held by ``gc``: no run is active while it is held. Without ``wait`` a busy store is a
    :class:`StoreBusyError` naming the lock."""
    path = store_lock_path(store_root)
    fd = _open_lock(path)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        raise StoreBusyError(
            f"a `pipeline run` is using the store {store_root} (it holds {path} shared): gc could delete "
            "objects that run has published but not yet recorded; wait for it to end, or pass --wait") from None
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def try_remove_lock(path: Path) -> bool:
    """Unlink a per-key lock file unless someone holds it; True when it was removed."""
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return False
    try:
        path.unlink(missing_ok=True)
        return True
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on a folder itself (no lock file is created, so nothing shows in git):
    writers of the manifests in one folder re-read and merge under it."""
    folder.mkdir(parents=True, exist_ok=True)
    with _flock(os.open(folder, os.O_RDONLY | os.O_DIRECTORY), fcntl.LOCK_EX):
        yield
