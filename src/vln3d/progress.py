"""A dependency-free progress line: done / cached / failed, rate and ETA, on stderr."""

from __future__ import annotations

import os
import shutil
import sys
import time
from enum import StrEnum
from typing import TextIO

# Set (to "1") by `pipeline --quiet`; inherited by the workers and training loops a run starts.
QUIET_ENV = "VLN3D_QUIET"


class Tick(StrEnum):
    """What became of one unit of work, as a progress line counts it."""

    DONE = "ok"
    CACHED = "cached"
    FAILED = "failed"


def fmt_seconds(s: float) -> str:
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """Counts one stage's units. On a terminal it redraws one line; elsewhere it prints a line
    every ``interval`` seconds and a final one, so CI logs stay short."""

    def __init__(self, label: str, total: int, stream: TextIO | None = None,
                 interval: float = 5.0, enabled: bool = True, live: bool = True) -> None:
        self.label, self.total = label, total
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = 0.1 if self.tty else interval
        self.enabled = enabled and os.environ.get(QUIET_ENV) != "1"
        self.live = live  # False: only the final line (units counted inside another stage's tasks)
        self.done = self.cached = self.failed = 0
        self.t0 = self._last = time.monotonic()

    @property
    def count(self) -> int:
        return self.done + self.cached + self.failed

    def update(self, tick: Tick | str, n: int = 1) -> None:
        """Count ``n`` units done, cached or failed (a word that is none of them is an error)."""
        tick = Tick(tick)
        if tick is Tick.DONE:
            self.done += n
        elif tick is Tick.CACHED:
            self.cached += n
        else:
            self.failed += n
        now = time.monotonic()
        if self.enabled and self.live and now - self._last >= self.interval and self.count < self.total:
            self._last = now
            self._draw(final=False)

    def line(self) -> str:
        """``label [bar] n/total`` then what is not zero of done / cached / failed, the rate, the
        ETA and the time taken (a count that is 0 is left out: a training loop has no cached steps)."""
        elapsed = time.monotonic() - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = self.total - self.count
        eta = fmt_seconds(left / rate) if rate > 0 and left else "-"
        width = 20
        filled = int(width * self.count / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        counts = "  ".join(f"{word} {n}" for word, n in (("done", self.done), ("cached", self.cached),
                                                          ("failed", self.failed)) if n)
        return (f"{self.label:<18} [{bar}] {self.count}/{self.total}  {counts + '  ' if counts else ''}"
                f"{rate:.1f}/s  ETA {eta}  ({fmt_seconds(elapsed)})")

    def _draw(self, final: bool) -> None:
        text = self.line()
        if self.tty:  # one line that fits the terminal: a longer one would wrap and scroll on each redraw
            cols = shutil.get_terminal_size((100, 24)).columns
            if len(text) >= cols:
                text = text[:max(cols - 2, 10)] + "…"
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K" + ("\n" if final else ""))  # clear the longer line's rest
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(final=True)
