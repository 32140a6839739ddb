"""Workers die with their parent: `kill -9` (or TERM) of `pipeline run --jobs 2` leaves no worker
process computing on (issue 16, "Errors with a cause")."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import HELPERS, REPO

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")]


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_the_run_kills_its_workers(tmp_path: Path, sig: signal.Signals) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(HELPERS)])}
    cmd = [sys.executable, "-m", "vln3d.cli", "run", "--pipeline", "engine_stages:PIPELINE", "--jobs", "2",
           "--store", str(tmp_path / "store"), "--manifests", str(tmp_path / "m"), "--data-root", str(tmp_path),
           "--set", "gen.sleep_s=60", "--stage", "gen"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers: list[int] = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)
            # the spawn context starts a resource tracker too; workers are the ones that import vln3d
            workers = [c for c in _children(proc.pid)
                       if b"resource_tracker" not in (Path("/proc") / str(c) / "cmdline").read_bytes()]
        assert len(workers) >= 2, "the pool did not start"
        time.sleep(2)  # let them reach the stage (60 s of sleep each)
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not [w for w in workers if _alive(w)], "workers outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in _children(proc.pid):
            os.kill(w, signal.SIGKILL)
