"""Leases on a remote cache: ``pipeline gc --remote`` never runs during a push.

A remote has no locks that die with their holder, so each side writes a small lease file under
``leases/`` before it starts, looks for the other side's, and removes its own when done (Dekker's
order: write, then look, so of two that start at once at least one sees the other). A lease left
by a killed process counts until it is :data:`LEASE_TTL_S` old; the message names it, so a user
who knows that process is dead may delete it. gc also spares whatever was written within its
grace period, so even an object whose push began before gc looked is safe.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import orjson

from vln3d.store.lease import StoreBusyError
from vln3d.store.remote_cache import RemoteCache

LEASES = "leases/"
LEASE_TTL_S = 24 * 3600.0


def live_leases(remote: RemoteCache, kind: str) -> list[str]:
    """The leases of ``kind`` ("push", "gc") on the remote younger than :data:`LEASE_TTL_S`."""
    return sorted(rel for rel, age in remote.backend.ages(LEASES).items()
                  if rel.rsplit("/", 1)[-1].startswith(f"{kind}-") and age < LEASE_TTL_S)


@contextlib.contextmanager
def remote_lease(remote: RemoteCache, kind: str, against: str) -> Iterator[str]:
    """Hold a lease of ``kind`` on the remote while the block runs; refused (StoreBusyError, naming
    the other's lease) while one of ``against`` is live."""
    rel = f"{LEASES}{kind}-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}.json"
    body = orjson.dumps({"kind": kind, "host": socket.gethostname(), "pid": os.getpid(),
                         "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    fd, name = tempfile.mkstemp(suffix=".json")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(body)
        remote.backend.upload(Path(name), rel)
    finally:
        Path(name).unlink(missing_ok=True)
    try:
        others = live_leases(remote, against)
        if others:
            raise StoreBusyError(f"remote {remote.where}: a {against} holds it ({others[0]}): {kind} refused; try "
                                 f"again when it is done (a lease of a process that died counts for "
                                 f"{LEASE_TTL_S / 3600:.0f} h: delete that file if you know it is dead)")
        yield rel
    finally:
        remote.backend.delete(rel)
