"""Stop the Ray processes a driver started once the driver is gone, even after ``kill -9``.

    python -m vln3d.pipeline.ray_reaper DRIVER_PID DRIVER_START PID [PID ...]

Started by the Ray executor right after it started a local cluster, with the pids of the
processes that cluster started (the driver's children then: the GCS server, the raylet, ...). It
polls the driver, noting every process below those; when the driver is gone (or its pid belongs
to another process), it sends SIGTERM to all it noted, then SIGKILL to what is left 3 s later.
A driver that ends normally shuts Ray down itself and then stops the reaper.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from pathlib import Path

from vln3d.pipeline.driver import start_time

POLL_S = 0.5


def children() -> dict[int, list[int]]:
    """parent pid -> its children's pids, from /proc."""
    out: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        out.setdefault(ppid, []).append(int(d.name))
    return out


def tree(roots: list[int]) -> list[int]:
    """``roots`` and every process below them."""
    kids, seen, todo = children(), [], list(roots)
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.append(pid)
        todo += kids.get(pid, [])
    return seen


def _signal(pids: list[int], sig: int) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)


def reap(driver: int, started: str, roots: list[int]) -> None:
    """Wait for the driver to go, then stop ``roots`` and every process that was ever below them
    (watched while the driver lives: a child whose parent exits first is reparented, not lost)."""
    known: dict[int, str] = {}
    while start_time(driver) == started:
        for pid in tree([*roots, *known]):
            known.setdefault(pid, start_time(pid))
        time.sleep(POLL_S)
    for pid in tree([*roots, *known]):
        known.setdefault(pid, start_time(pid))
    alive = [p for p, t in known.items() if t and start_time(p) == t]  # the same process, not a reused pid
    _signal(alive, signal.SIGTERM)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and any(start_time(p) == known[p] for p in alive):
        time.sleep(0.1)
    _signal([p for p in alive if start_time(p) == known[p]], signal.SIGKILL)


def main(argv: list[str]) -> int:
    driver, started, *roots = argv
    reap(int(driver), started, [int(p) for p in roots])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
