"""Content-addressed immutable objects with an atomic publish protocol.

Layout: ``<root>/objects/ab/<62 hex>.<ext>`` (read-only), staging in ``<root>/tmp/``.
Publish = write to tmp -> flush/fsync -> hash -> hard-link into objects/ (identical content
already there: discard the copy) -> fsync the directory. Content decides the path, so two
writers racing on the same bytes are harmless.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from vln3d import digests
from vln3d.atomic import fsync_dir
from vln3d.digests import is_digest  # re-exported
from vln3d.errors import CorruptObjectError
from vln3d.hashing import sha256_hex

_CHUNK = 1 << 20

_PREFIX_LEN = len(digests.PREFIX)  # sliced off on the hot paths (a method call per unit costs)
_FOLDER_RE = re.compile(r"^[0-9a-f]{2}$")
_NAME_RE = re.compile(r"^[0-9a-f]{62}\.[A-Za-z0-9][A-Za-z0-9.]*$")


digest_bytes = sha256_hex  # ``sha256:<hex>`` of a byte string (vln3d.hashing)


def digest_file(path: Path) -> str:
    """``sha256:<hex>`` of a file's content, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return digests.name(h)


class HashingWriter:
    """A write-only file wrapper that hashes what passes through (for np.save and friends)."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self._h = hashlib.sha256()
        self.nbytes = 0

    def write(self, data: bytes | memoryview) -> int:
        self._h.update(data)
        self.nbytes += len(data)
        return self._f.write(data)

    def flush(self) -> None:
        self._f.flush()

    @property
    def digest(self) -> str:
        return digests.name(self._h)


class ObjectStore:
    """Immutable blobs named by the sha256 of their bytes. A :class:`~vln3d.store.transfer.Store`
    (has, size, open, put): a transfer moves objects between it and a remote cache."""

    local = True
    jobs = 8

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.where = str(self.root)
        self.objects = self.root / "objects"
        self.tmp = self.root / "tmp"
        self._verified: set[str] = set()
        self._lock = threading.Lock()

    def ensure(self) -> None:
        self.objects.mkdir(parents=True, exist_ok=True)
        self.tmp.mkdir(parents=True, exist_ok=True)

    def path(self, digest: str, ext: str) -> Path:
        """Where an object with this digest and extension lives (it may not exist)."""
        hexd = digests.hex_of(digest)
        return self.objects / hexd[:2] / f"{hexd[2:]}.{ext}"

    def has(self, digest: str, ext: str) -> bool:
        """Whether the object is in the store (not whether it is intact: :meth:`check`)."""
        hexd = digest[_PREFIX_LEN:]
        return os.path.exists(f"{self.objects}/{hexd[:2]}/{hexd[2:]}.{ext}")

    def intact(self, digest: str, ext: str) -> bool | None:
        """Whether the stored copy hashes to its name (None when there is none)."""
        try:
            return digest_file(self.path(digest, ext)) == digest
        except FileNotFoundError:
            return None

    def reachable(self, digest: str, ext: str) -> bool:
        """Whether a read can have it: here (a tiered store also counts its remote's)."""
        return self.has(digest, ext)

    def size(self, digest: str, ext: str, few: bool = False) -> int | None:
        """The stored copy's size, or None when there is none."""
        try:
            return self.path(digest, ext).stat().st_size
        except FileNotFoundError:
            return None

    @contextlib.contextmanager
    def open(self, digest: str, ext: str, scratch: Path | None = None) -> Iterator[Path]:
        """The object's file, to copy elsewhere (the store it goes to hashes it on the way in)."""
        p = self.path(digest, ext)
        if not p.exists():
            raise CorruptObjectError(f"object {digest} is missing from the store ({p})")
        yield p

    def put(self, digest: str, ext: str, src: Path) -> int:
        """Take in a copy of an object made elsewhere (a transfer), hashed before it is published:
        one that does not hash to ``digest`` is refused (CorruptObjectError) and nothing changes. A
        file in this store's tmp/ is consumed, any other copied. Its size."""
        src = Path(src)
        staged = src if src.parent == self.tmp else self.new_tmp_path(ext)
        try:
            if staged is not src:
                shutil.copyfile(src, staged)
                with open(staged, "rb") as f:
                    os.fsync(f.fileno())
            actual = digest_file(staged)
            if actual != digest:
                raise CorruptObjectError(f"a copy of {digest}.{ext} offered to {self.root} hashes to {actual}: "
                                         "not taken")
            n = staged.stat().st_size
            self._publish(staged, digest, ext)
            return n
        finally:
            staged.unlink(missing_ok=True)

    def scratch(self) -> Path:
        """Where a download into this store is written (then published without another copy)."""
        self.ensure()
        return self.tmp

    def find(self, digest: str) -> Path | None:
        """The path of an object given only its digest (any extension), or None."""
        if not is_digest(digest):
            raise ValueError(f"not a digest: {digest!r} (expected sha256:<64 hex>)")
        hexd = digests.hex_of(digest)
        folder = self.objects / hexd[:2]
        if not folder.is_dir():
            return None
        for p in folder.glob(hexd[2:] + ".*"):
            return p
        return None

    @contextlib.contextmanager
    def writer(self, ext: str) -> Iterator[HashingWriter]:
        """Stage a new object: write into the yielded file, it is published on exit.

        After the block, ``w.digest`` names the published object. On an exception the staged
        file is removed and nothing is published.
        """
        self.ensure()
        fd, tmp_name = tempfile.mkstemp(dir=self.tmp, suffix="." + ext)
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as f:
                w = HashingWriter(f)
                yield w
                f.flush()
                os.fsync(f.fileno())
            self._publish(tmp, w.digest, ext)
        finally:
            tmp.unlink(missing_ok=True)

    def put_bytes(self, data: bytes, ext: str) -> str:
        """Publish a byte string; returns its digest."""
        with self.writer(ext) as w:
            w.write(data)
        return w.digest

    def put_file(self, src: Path, ext: str) -> str:
        """Publish a finished file written elsewhere in tmp/ (it is consumed)."""
        src = Path(src)
        with open(src, "rb") as f:
            os.fsync(f.fileno())
        digest = digest_file(src)
        try:
            self._publish(src, digest, ext)
        finally:
            src.unlink(missing_ok=True)
        return digest

    def new_tmp_path(self, ext: str) -> Path:
        """A fresh path in tmp/ for writers that need a filename (MCAP, safetensors)."""
        self.ensure()
        fd, name = tempfile.mkstemp(dir=self.tmp, suffix="." + ext)
        os.close(fd)
        return Path(name)

    def _publish(self, tmp: Path, digest: str, ext: str) -> None:
        final = self.path(digest, ext)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.chmod(tmp, 0o444)
        try:
            os.link(tmp, final)
        except FileExistsError:
            if digest_file(final) == digest:
                return  # identical content already published: discard our copy
            os.replace(tmp, final)  # the stored copy is corrupt: this publish repairs it
        fsync_dir(final.parent)
        with self._lock:
            self._verified.add(digest)

    def check(self, digest: str, ext: str) -> Path:
        """Return the object's path after hashing it once per process; raise if corrupt."""
        p = self.path(digest, ext)
        with self._lock:
            if digest in self._verified and p.exists():
                return p
        if not p.exists():
            raise CorruptObjectError(f"object {digest} is missing from the store ({p})")
        actual = digest_file(p)
        if actual != digest:
            raise CorruptObjectError(
                f"object {p} is corrupt: its content hashes to {actual}, not {digest}; "
                "run `pipeline verify`, then rerun the stage that made it with --force"
            )
        with self._lock:
            self._verified.add(digest)
        return p

    def iter_objects(self, strays: list[Path] | None = None) -> Iterator[tuple[str, Path]]:
        """Every stored object as (digest, path). Anything else under objects/ (a file or folder not
        named ``ab/<62 hex>.<ext>``) is no object: skipped, and listed in ``strays`` when given."""
        if not self.objects.is_dir():
            return
        for folder in sorted(self.objects.iterdir()):
            if not (folder.is_dir() and _FOLDER_RE.match(folder.name)):
                if strays is not None:
                    strays.append(folder)
                continue
            for p in sorted(folder.iterdir()):
                if not (_NAME_RE.match(p.name) and p.is_file()):
                    if strays is not None:
                        strays.append(p)
                    continue
                stem = p.name.split(".", 1)[0]  # extensions may have dots (npy.zst)
                yield digests.name(folder.name + stem), p


class _Discard:
    """A binary sink that keeps nothing (what :class:`DigestOnlyStore` writes into)."""

    def write(self, data: bytes | memoryview) -> int:
        return len(data)

    def flush(self) -> None:
        pass


class DigestOnlyStore(ObjectStore):
    """An object store that names objects without keeping them: a transient output's digests
    (the same bytes, so the same digests, as a published one) with nothing written to the store."""

    def __init__(self) -> None:
        super().__init__(Path(tempfile.gettempdir()) / "vln3d-digest-only")

    def ensure(self) -> None:
        pass

    @contextlib.contextmanager
    def writer(self, ext: str) -> Iterator[HashingWriter]:
        yield HashingWriter(_Discard())  # type: ignore[arg-type]

    def put_file(self, src: Path, ext: str) -> str:
        try:
            return digest_file(Path(src))
        finally:
            Path(src).unlink(missing_ok=True)

    def new_tmp_path(self, ext: str) -> Path:
        fd, name = tempfile.mkstemp(suffix="." + ext)
        os.close(fd)
        return Path(name)
