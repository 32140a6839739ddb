"""The log of one ``pipeline run``: ``<store>/logs/runs/<UTC time>-<pid>.log``.

The terminal gets one line per failure; the log keeps what a bug report needs: the command, the
config's stages and params digests, each stage's counts and time, and every failure with its
traceback. Plain text, appended as the run goes, so a killed run's log ends where it stopped.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import TextIO

import vln3d


class RunLog:
    """Appends to one run's log file; never fails the run (a full or read-only disk: no log)."""

    def __init__(self, store_root: Path) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.path = Path(store_root) / "logs" / "runs" / f"{stamp}-{os.getpid()}.log"
        self._f: TextIO | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        except OSError:
            self._f = None
        self.t0 = time.monotonic()
        self.write(f"vln3d {vln3d.__version__}  pid {os.getpid()}  started {stamp}")
        self.write("command: " + " ".join(sys.argv))

    def write(self, line: str) -> None:
        if self._f is None:
            return
        try:
            self._f.write(f"[{time.monotonic() - self.t0:9.2f}s] {line}\n")
            self._f.flush()
        except OSError:
            self._f = None

    def failure(self, address: str, error: str, traceback: str = "") -> None:
        self.write(f"FAILED {address}: {error}")
        if traceback and self._f is not None:
            self.write("  " + traceback.rstrip().replace("\n", "\n  "))

    def close(self) -> None:
        if self._f is not None:
            self.write("end")
            self._f.close()
            self._f = None
