"""``pipeline download r2r``: the public R2R annotations and connectivity graphs, checksummed.

The files, their official locations and their pinned sha256 and sizes are in
``vln3d/resources/public_data.tsv``. Each file is fetched to ``<out>/<path>.part``, checked,
and renamed into place only when its digest and size match, so ``<out>`` never holds a wrong
or partial file under a real name; files already there with the right digest are kept. The
result is a folder ``pipeline run --data-root`` and the navigation stages read directly:
``<out>/r2r/R2R_<split>.json`` and ``<out>/connectivity/<scan>_connectivity.json``.
This is the only command of vln3d that uses the network, and only when asked to.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from vln3d.errors import DataError
from vln3d.progress import Progress

Fetch = Callable[[str], bytes]


@dataclass(frozen=True)
class PublicFile:
    """One pinned file: where it goes under ``<out>``, its sha256 (hex), size and official URL."""

    path: str
    sha256: str
    bytes: int
    url: str


@dataclass
class DownloadReport:
    fetched: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)  # already present with the pinned digest
    failed: list[tuple[str, str]] = field(default_factory=list)  # (path, why)

    @property
    def ok(self) -> bool:
        return not self.failed


def pinned_files(table: Path | None = None) -> list[PublicFile]:
    """The pinned table (the shipped one by default); malformed rows are a DataError."""
    path = table or Path(str(resources.files("vln3d.resources").joinpath("public_data.tsv")))
    out = []
    for no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        cols = line.split("\t")
        if len(cols) != 4 or len(cols[1]) != 64 or not cols[2].isdigit():
            raise DataError(f"{path}:{no}: expected 'path<TAB>sha256<TAB>bytes<TAB>url'")
        out.append(PublicFile(cols[0], cols[1], int(cols[2]), cols[3]))
    return out


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check(out: Path, files: list[PublicFile]) -> list[tuple[str, str]]:
    """(path, problem) for every pinned file that is missing or differs under ``out``."""
    bad = []
    for f in files:
        p = Path(out) / f.path
        if not p.is_file():
            bad.append((f.path, "missing"))
        elif p.stat().st_size != f.bytes or file_sha256(p) != f.sha256:
            bad.append((f.path, f"differs from the pinned sha256:{f.sha256[:12]}... ({f.bytes} bytes)"))
    return bad


def _urlopen(url: str) -> bytes:
    req = urllib.request.Request(url, headers={"User-Agent": "vln3d"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return r.read()


def download(out: Path, files: list[PublicFile], fetch: Fetch = _urlopen, progress: bool = True) -> DownloadReport:
    """Fetch every file not already present and correct; a wrong one is never kept."""
    out = Path(out)
    rep = DownloadReport()
    bar = Progress("download", len(files), enabled=progress)
    unreachable: dict[str, str] = {}  # host -> why: its other files are not tried
    for f in files:
        dest = out / f.path
        host = urllib.parse.urlsplit(f.url).netloc
        if dest.is_file() and dest.stat().st_size == f.bytes and file_sha256(dest) == f.sha256:
            rep.kept.append(f.path)
            bar.update("cached")
            continue
        if host in unreachable:
            rep.failed.append((f.path, f"not tried: {unreachable[host]}"))
            bar.update("failed")
            continue
        try:
            data = fetch(f.url)
        except (urllib.error.URLError, OSError, TimeoutError) as e:
            why = f"cannot fetch {f.url}: {getattr(e, 'reason', e)}"
            if not isinstance(e, urllib.error.HTTPError):  # no answer at all: the host is out of reach
                unreachable[host] = f"{host} did not answer ({getattr(e, 'reason', e)})"
            rep.failed.append((f.path, why))
            bar.update("failed")
            continue
        got = hashlib.sha256(data).hexdigest()
        if got != f.sha256 or len(data) != f.bytes:
            rep.failed.append((f.path, f"{f.url} gave sha256:{got[:12]}... ({len(data)} bytes), pinned "
                                       f"sha256:{f.sha256[:12]}... ({f.bytes} bytes): not kept"))
            bar.update("failed")
            continue
        part = dest.with_name(dest.name + ".part")
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            part.write_bytes(data)
            os.replace(part, dest)
        except OSError as e:  # --out is a file, read-only, full: say so, keep nothing partial
            with contextlib.suppress(OSError):
                part.unlink()
            rep.failed.append((f.path, f"cannot write {dest}: {e.strerror or e}"))
            bar.update("failed")
            continue
        rep.fetched.append(f.path)
        bar.update("ok")
    bar.close()
    return rep


def by_hand(out: Path, failed: list[tuple[str, str]], files: list[PublicFile]) -> str:
    """What to fetch by hand and where to put it, for the failed files."""
    urls = {f.path: f.url for f in files}
    lines = [f"  {urls[p]}\n    -> {Path(out) / p}" for p, _ in failed]
    return ("Fetch these by hand (a browser or another machine), put each at the path shown, then run "
            f"'pipeline download r2r --out {out} --check' (docs/data.md):\n" + "\n".join(lines))
