"""A progress line on stderr: tqdm's meter (rate, ETA, fitted to the terminal), done / cached /
failed, and what a training loop shows (its loss, an evaluation's SR)."""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Mapping
from enum import StrEnum
from typing import Any, TextIO

# Set (to "1") by `pipeline --quiet`; inherited by the workers and training loops a run starts.
QUIET_ENV = "VLN3D_QUIET"
# the names of the losses in a training loop's curve points (Progress.track shows them)
LOSSES = frozenset({"loss", "il", "rl", "distill"})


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

    WORDS = ("done", "cached", "failed")  # how the line names the three counts

    def __init__(self, label: str, total: int, stream: TextIO | None = None,
                 interval: float = 5.0, enabled: bool = True, live: bool = True, unit: str = "it") -> None:
        self.label, self.total, self.unit = label, total, unit
        self.shown: dict[str, str] = {}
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

    def show(self, **values: float | str) -> None:
        """Values to show after the counts until changed (a training loop's loss, a split's SR):
        floats with 3 significant digits."""
        for k, v in values.items():
            self.shown[k] = f"{v:.3g}" if isinstance(v, float) else str(v)

    def track(self, point: Mapping[str, Any]) -> None:
        """Show what a training loop's curve point holds that a person watches: its losses
        (``loss``, and the navigator's ``il`` / ``rl`` / ``distill``), success rates (``*_sr``:
        the sampled episodes', each evaluated split's), a segmenter's ``*_miou``, a backbone's
        ``*_map`` and balanced
        accuracies (``{"bacc": ..}``: pretraining's held-out query sets, ``val_*``). An evaluation's
        values stay until the next one."""
        for key, value in point.items():
            if isinstance(value, Mapping) and isinstance(value.get("bacc"), float) and key.startswith("val_"):
                self.show(**{f"{key} bacc": value["bacc"]})
            elif isinstance(value, float) and (key in LOSSES or key.endswith(("_sr", "_miou", "_map"))):
                name = key
                for suffix, shown in (("_sr", " SR"), ("_miou", " mIoU"), ("_map", " mAP")):
                    if key.endswith(suffix):
                        name = key.removesuffix(suffix) + shown
                self.show(**{name: value})

    def line(self, ncols: int | None = None) -> str:
        """tqdm's meter (``label: 30%|###   | 30/100 [00:12<00:28, 2.50it/s, ...]``, ``ncols``
        wide when given), its postfix the values :meth:`show` set, then what is not zero of done /
        cached / failed (a training loop has no cached steps). The rate and ETA count only work
        done here: cached units take no time."""
        from tqdm import tqdm

        elapsed = time.monotonic() - self.t0
        counts = [f"{word} {n}" for word, n in zip(self.WORDS, (self.done, self.cached, self.failed), strict=True)
                  if n and n != self.count]  # all of one kind: the n/total says it
        postfix = ", ".join([*(f"{k} {v}" for k, v in self.shown.items()), *counts])
        return tqdm.format_meter(self.count, self.total, elapsed, ncols=ncols, prefix=self.label, ascii=not self.tty,
                                 unit=self.unit, rate=self.done / elapsed if elapsed > 0 and self.done else None,
                                 postfix=postfix or None)

    def _draw(self, final: bool) -> None:
        if self.tty:  # one line that fits the terminal: a longer one would wrap and scroll on each redraw
            text = self.line(ncols=shutil.get_terminal_size((100, 24)).columns - 1)
            self.stream.write("\r" + text + "\x1b[K" + ("\n" if final else ""))  # clear the longer line's rest
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(final=True)
