"""The log of one ``pipeline run``: ``<store>/logs/runs/<UTC time>-<pid>.log``.

The terminal gets one line per failure; the log keeps what a bug report needs: the command, the
config's stages and params digests, each stage's counts and time, and every failure with its
traceback. Plain text, appended as the run goes, so a killed run's log ends where it stopped.
Written through stdlib logging (``vln3d.run``, INFO): the file is a handler of that logger, and
``pipeline -v`` shows the same lines on stderr.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from pathlib import Path

import vln3d
from vln3d.log import DETAIL, get

LOG = get("run")


class _Elapsed(logging.Formatter):
    """``[   12.34s] message``: seconds since the run began."""

    def __init__(self, t0: float) -> None:
        super().__init__()
        self.t0 = t0

    def format(self, record: logging.LogRecord) -> str:
        return f"[{time.monotonic() - self.t0:9.2f}s] {record.getMessage()}"


class _FileHandler(logging.FileHandler):
    """A run log's file: a full or read-only disk ends the log, never the run."""

    failed = False

    def emit(self, record: logging.LogRecord) -> None:
        if not self.failed:
            super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        self.failed = True  # nothing more is written; the file is closed without a flush that fails again
        with contextlib.suppress(OSError):
            if self.stream is not None:
                self.stream.close()
        self.stream = None  # type: ignore[assignment]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            super().close()


class RunLog:
    """Appends to one run's log file; never fails the run (a full or read-only disk: no log)."""

    def __init__(self, store_root: Path) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.path = Path(store_root) / "logs" / "runs" / f"{stamp}-{os.getpid()}.log"
        self.t0 = time.monotonic()
        self._handler: logging.Handler | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handler = _FileHandler(self.path, encoding="utf-8")
        except OSError:
            self._handler = None
        if self._handler is not None:
            self._handler.setFormatter(_Elapsed(self.t0))
            self._handler.setLevel(logging.INFO)
            LOG.addHandler(self._handler)
            if LOG.getEffectiveLevel() > logging.INFO:  # the file keeps INFO whatever else is configured
                LOG.setLevel(logging.INFO)
        self.write(f"vln3d {vln3d.__version__}  pid {os.getpid()}  started {stamp}")
        self.write("command: " + " ".join(sys.argv))

    def write(self, line: str) -> None:
        LOG.info(line)

    def failure(self, address: str, error: str, traceback: str = "") -> None:
        LOG.info(f"FAILED {address}: {error}")
        if traceback:  # in the file; on stderr only with -vv (vln3d.log: a DETAIL record)
            LOG.info("  " + traceback.rstrip().replace("\n", "\n  "), extra={DETAIL: True})

    def close(self) -> None:
        if self._handler is not None:
            self.write("end")
            LOG.removeHandler(self._handler)
            self._handler.close()
            self._handler = None
