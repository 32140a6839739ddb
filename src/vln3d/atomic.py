"""Writing files so readers see the old one or the new one, never a mix (a leaf module).

Every file vln3d replaces goes through here: run records and manifests, training checkpoints,
exports and written checkpoints; a folder written once for others to read (an exported model)
goes through :func:`publishing_dir`. ``durable`` also fsyncs the file and its folder, so a power cut
cannot leave a renamed but empty file (the store's commit markers need that; scratch files not).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


def fsync_dir(path: Path) -> None:
    """Make a rename or link inside ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: Path, *, durable: bool = False) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` to write; on success it replaces ``path``, on an
    exception it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if durable:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)


def write_bytes(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Replace ``path`` by ``data`` atomically."""
    with replacing(path, durable=durable) as tmp:
        tmp.write_bytes(data)


@contextlib.contextmanager
def publishing_dir(path: Path) -> Iterator[Path]:
    """A fresh folder beside ``path`` to fill; on success it is renamed to ``path``, so a reader
    sees no folder or a whole one. For a folder whose content is fixed by its name (a unit's
    export): if ``path`` appeared meanwhile (another writer landed first) it stays and the new
    folder is removed. On an exception the new folder is removed and ``path`` left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}-"))
    try:
        yield tmp
        try:
            os.rename(tmp, path)
        except OSError:
            if not path.is_dir():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
