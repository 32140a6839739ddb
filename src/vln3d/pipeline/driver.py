"""A run's driver, as its Ray workers see it: is the run that sent this task still there?

A Ray task outlives the process that submitted it; a worker whose driver was killed would go on
committing records no run will ever tally (issue 29: 9 -> 16 after ``kill -9``). So each task
carries a :class:`DriverToken` and the worker asks :meth:`DriverToken.alive` before it commits
each unit: on the driver's own machine by its pid (and the pid's start time, so a reused pid is
not taken for it); elsewhere by a heartbeat the driver writes every :data:`BEAT_S` seconds
(a file in the shared store, or a lease file on the remote when there is none), which must be
younger than :data:`STALE_S`.

A Ray cluster the driver started is shut down when the run ends, on SIGTERM and SIGINT (the
executor turns them into an exit), and after ``kill -9`` by :mod:`vln3d.pipeline.ray_reaper`, a
small process that outlives the driver to stop what it started.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from vln3d.store.remote_cache import RemoteCache

BEAT_S = 5.0
STALE_S = 30.0


def start_time(pid: int) -> str:
    """The start time of process ``pid`` (clock ticks since boot, from /proc), "" when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rsplit(")", 1)[1].split()[19]  # field 22 of proc(5), counted after the command name


@dataclass(frozen=True)
class DriverToken:
    """Who sent a task: the driver's host, pid and start time, and where its heartbeat is."""

    host: str
    pid: int
    started: str
    beat: str  # a file in the shared store, or "remote:<rel>" on the remote cache

    def alive(self, remote: RemoteCache | None = None) -> bool:
        """Whether the driver is still running (a worker asks before each commit)."""
        if self.host == socket.gethostname():
            return start_time(self.pid) == self.started
        if self.beat.startswith("remote:"):
            if remote is None:
                return True  # nothing to ask: the remote's lease is where the heartbeat is
            rel = self.beat.removeprefix("remote:")
            age = remote.backend.ages(rel).get(rel)
        else:
            try:
                age = time.time() - os.stat(self.beat).st_mtime
            except FileNotFoundError:
                age = None
        return age is not None and age < STALE_S


class Heartbeat:
    """The driver's side: writes the heartbeat until stopped, and makes the token tasks carry."""

    def __init__(self, store_root: Path, remote: RemoteCache | None) -> None:
        name = f"run-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.remote = remote
        if remote is not None:
            self.path, beat = None, f"remote:leases/{name}.json"
        else:
            self.path = Path(store_root).resolve() / "locks" / f"{name}.alive"
            self.path.parent.mkdir(parents=True, exist_ok=True)
            beat = str(self.path)
        self.token = DriverToken(socket.gethostname(), os.getpid(), start_time(os.getpid()), beat)
        self._stop = threading.Event()
        self._beat()
        self._thread = threading.Thread(target=self._loop, name="vln3d-heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        with contextlib.suppress(OSError):
            if self.path is not None:
                self.path.touch()
            elif self.remote is not None:
                fd, name = tempfile.mkstemp(suffix=".json")
                os.close(fd)
                try:
                    self.remote.backend.upload(Path(name), self.token.beat.removeprefix("remote:"))
                finally:
                    Path(name).unlink(missing_ok=True)

    def _loop(self) -> None:
        while not self._stop.wait(BEAT_S):
            self._beat()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=BEAT_S)
        with contextlib.suppress(OSError):
            if self.path is not None:
                self.path.unlink(missing_ok=True)
            elif self.remote is not None:
                self.remote.backend.delete(self.token.beat.removeprefix("remote:"))
