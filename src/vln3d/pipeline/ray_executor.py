"""The Ray executor (``pipeline run --executor ray [--address ADDR]``).

Each task (one stage@partition) becomes a Ray task that imports the pipeline by reference and
runs the same worker code as the local executors (:func:`vln3d.pipeline.worker.execute`), so
outputs are published with the same atomic store protocol: the store must be a filesystem path
every Ray node sees (NFS, Lustre, a shared disk) — or, with a remote (``--remote URL``), no shared
filesystem at all: each worker keeps a store of its own (:func:`vln3d.store.remote.scratch_root`),
fetches its inputs from the remote, and publishes each unit it computes there (objects, then the
run record) before it reports it; the driver writes the records and manifests as usual. Each
stage's Ray resources come from ``run.resources`` (``{stage: {num_cpus, num_gpus}}``; default 1
CPU, no GPU). A stage that fails is reported for its partition as with the local executor (not retried: stage code is
deterministic); a Ray worker that dies (killed, out of memory, a lost node) is retried
``run.ray_retries`` times by Ray, then reported failed for its partition. Without ``--address``
a local Ray instance is started with ``--jobs`` CPUs and stopped at the end, on SIGTERM / SIGINT,
and (by :mod:`vln3d.pipeline.ray_reaper`) after a ``kill -9`` of the driver; a worker commits
nothing once its driver is gone (:mod:`vln3d.pipeline.driver`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from vln3d.config import RemoteOptions, StageResources
from vln3d.errors import Vln3dError
from vln3d.pipeline.cores import share_cores
from vln3d.pipeline.dag import Pipeline, load_pipeline
from vln3d.pipeline.driver import DriverToken, Heartbeat, start_time
from vln3d.pipeline.ray_reaper import children
from vln3d.pipeline.schedule import Task
from vln3d.pipeline.states import Status
from vln3d.pipeline.worker import Result, execute, remote_cache
from vln3d.store.codecs import published_refs
from vln3d.store.objects import ObjectStore
from vln3d.store.remote import scratch_root
from vln3d.store.remote_cache import RemoteCache
from vln3d.store.transfer import copy

_PIPELINES: dict[str, Pipeline] = {}


def _run_remote(ref: str, store_root: str, task: Task, threads: int = 1,
                remote: RemoteOptions | None = None, driver: DriverToken | None = None) -> Result:
    """Runs inside a Ray worker: the pipeline is imported once per worker process; its kernels
    use the task's CPUs. With a remote, the worker's own store and the remote stand in for a
    shared one. Nothing is committed or published once the ``driver`` is gone."""
    share_cores(threads)
    pipe = _PIPELINES.get(ref)
    if pipe is None:
        pipe = _PIPELINES[ref] = load_pipeline(ref)
    if remote is None:
        return execute(pipe, Path(store_root), task, driver=driver)
    root = scratch_root(remote.url)
    result = execute(pipe, root, task, remote, driver)
    cache = remote_cache(remote)
    if driver is None or driver.alive(cache):
        publish(ObjectStore(root), cache, result)
    return result


def publish(objects: ObjectStore, remote: RemoteCache, result: Result) -> None:
    """Send what a task computed to the remote: each unit's published objects, then its record (and a
    unit found in this worker's own store that the remote lacks). A unit that cannot be sent is
    reported failed (the driver must not record what others cannot read)."""
    for r in result.tree():
        if r.record is None or not r.status.done or (r.status is Status.CACHED and remote.has_record(r.key)):
            continue
        try:
            for digest, ext in published_refs(r.record):
                copy(objects, remote, digest, ext)
            remote.put_record(r.record)
        except (Vln3dError, OSError) as e:
            r.status, r.error = Status.FAILED, f"computed, but not published to the remote: {e}"


class RayExecutor:
    """Runs tasks as Ray tasks and yields their results in completion order."""

    survives_worker_death = True

    def __init__(self, pipeline: Pipeline, store_root: Path, jobs: int, address: str = "",
                 resources: Mapping[str, StageResources] | None = None, retries: int = 2,
                 remote: RemoteOptions | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise Vln3dError("--executor ray needs Ray: pip install 'vln3d[ray]'") from None
        if not pipeline.ref:
            raise Vln3dError("--executor ray needs a pipeline importable as 'module:attr' (run.pipeline)")
        unknown = [s for s in (resources or {}) if s not in pipeline.by_name]
        if unknown:
            raise Vln3dError(f"run.resources names unknown stage(s) {unknown} (stages: {sorted(pipeline.by_name)})")
        self.ray, self.ref, self.store_root = ray, pipeline.ref, str(Path(store_root).resolve())
        self.resources, self.retries = dict(resources or {}), retries
        self.remote_options = remote if remote is not None and remote.url else None
        self.publishes_remotely = self.remote_options is not None
        self.owns = not ray.is_initialized()
        self._reaper: subprocess.Popen[bytes] | None = None
        self._old_term: Any = None
        if self.owns:
            kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": jobs}
            before = set(children().get(os.getpid(), []))
            ray.init(**kwargs, include_dashboard=False, log_to_driver=False, configure_logging=False)
            if not address:  # a cluster of this run's own: stopped whatever way the driver ends
                self._reaper = _start_reaper(sorted(set(children().get(os.getpid(), [])) - before))
            if threading.current_thread() is threading.main_thread():
                self._old_term = signal.signal(signal.SIGTERM, _exit_on_term)
        self.heartbeat = Heartbeat(Path(store_root), remote_cache(remote) if self.remote_options else None)
        self.remote = ray.remote(_run_remote)

    def _options(self, task: Task) -> dict[str, Any]:
        """A task's resources: the most any unit of its chain asks for (segment's GPU, say)."""
        rs = [self.resources.get(s, StageResources()) for s in {u.stage for u in task.units()}]
        return {"num_cpus": max(r.num_cpus for r in rs), "num_gpus": max(r.num_gpus for r in rs),
                "max_retries": self.retries, "retry_exceptions": False}

    def map(self, tasks: Sequence[Task]) -> Iterator[Result]:
        ray = self.ray
        pending = {}
        for t in tasks:
            opts = self._options(t)
            pending[self.remote.options(**opts).remote(self.ref, self.store_root, t, int(opts["num_cpus"]) or 1,
                                                         self.remote_options, self.heartbeat.token)] = t
        try:
            while pending:  # waits of a second: a signal is handled between them
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    task = pending.pop(ref)
                    try:
                        yield ray.get(ref)
                    except ray.exceptions.RayError as e:
                        yield Result(task.head.stage, task.head.partition, task.head.key or "", Status.FAILED,
                                     error=f"the Ray worker failed after {self.retries} retries "
                                           f"({type(e).__name__}: {str(e).splitlines()[0][:300]})")
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        self.heartbeat.stop()
        if self.owns:
            self.ray.shutdown()
            if self._old_term is not None:
                signal.signal(signal.SIGTERM, self._old_term)
        if self._reaper is not None:
            self._reaper.terminate()
            self._reaper.wait(timeout=10)


def _exit_on_term(signum: int, frame: FrameType | None) -> None:
    """SIGTERM as an exit: the run's finally blocks shut Ray down and write what finished."""
    raise SystemExit(128 + signum)


def _start_reaper(roots: list[int]) -> subprocess.Popen[bytes] | None:
    """The process that stops ``roots`` (the cluster's) if the driver dies without closing."""
    if not roots:
        return None
    return subprocess.Popen([sys.executable, "-m", "vln3d.pipeline.ray_reaper", str(os.getpid()),
                             start_time(os.getpid()), *map(str, roots)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
