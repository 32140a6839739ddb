"""Executors schedule tasks; they never know what a stage does.

The interface is deliberately narrow — ``map(tasks) -> results as they finish`` and
``close()`` — so a distributed engine (Ray) plugs in with a task per partition, publishing
through the same worker and store protocol on a shared filesystem.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol

from vln3d.config import RemoteOptions
from vln3d.errors import Vln3dError
from vln3d.pipeline.cores import per_worker, share_cores
from vln3d.pipeline.dag import Pipeline, load_pipeline
from vln3d.pipeline.schedule import Task
from vln3d.pipeline.states import Status
from vln3d.pipeline.worker import Result, execute


class Executor(Protocol):
    """Runs tasks and yields their results in completion order. ``survives_worker_death``: a task
    whose worker died comes back failed and the executor goes on (Ray); a local pool breaks."""

    survives_worker_death: bool
    publishes_remotely: bool  # outputs go to the remote, not to the driver's store (Ray, no shared disk)

    def map(self, tasks: Sequence[Task]) -> Iterator[Result]: ...

    def close(self) -> None: ...


class InlineExecutor:
    """Runs tasks one after another in this process (``--jobs 1``)."""

    survives_worker_death = False
    publishes_remotely = False

    def __init__(self, pipeline: Pipeline, store_root: Path, remote: RemoteOptions | None = None) -> None:
        self.pipeline, self.store_root, self.remote = pipeline, Path(store_root), remote

    def map(self, tasks: Sequence[Task]) -> Iterator[Result]:
        for t in tasks:
            yield execute(self.pipeline, self.store_root, t, self.remote)

    def close(self) -> None:
        pass


_WORKER_PIPELINE: Pipeline | None = None


def _init_worker(ref: str, parent: int, threads: int) -> None:
    global _WORKER_PIPELINE  # one per worker process, set once by the pool initializer
    _die_with(parent)
    share_cores(threads)  # before any kernel loads: the workers share the cores
    _WORKER_PIPELINE = load_pipeline(ref)


def _die_with(parent: int) -> None:
    """Ask Linux to send this worker SIGTERM when its parent dies (even by ``kill -9``), so a
    killed ``pipeline run --jobs N`` leaves no worker computing on; elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # the parent died before the request was in place
        os._exit(1)


def _run_in_worker(store_root: str, task: Task, remote: RemoteOptions | None) -> Result:
    assert _WORKER_PIPELINE is not None
    return execute(_WORKER_PIPELINE, Path(store_root), task, remote)


class ProcessExecutor:
    """A pool of ``jobs`` spawned processes; the pipeline is re-imported by reference in each."""

    survives_worker_death = False
    publishes_remotely = False

    def __init__(self, pipeline: Pipeline, store_root: Path, jobs: int, remote: RemoteOptions | None = None) -> None:
        if not pipeline.ref:
            raise Vln3dError("--jobs > 1 needs a pipeline importable as 'module:attr' (run.pipeline)")
        self.store_root = str(store_root)
        self.pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                        initializer=_init_worker,
                                        initargs=(pipeline.ref, os.getpid(), per_worker(jobs)))
        self.jobs, self.remote = jobs, remote

    def map(self, tasks: Sequence[Task]) -> Iterator[Result]:
        queue = list(reversed(tasks))
        running: dict[Future, Task] = {}
        try:
            while queue or running:
                while queue and len(running) < 2 * self.jobs:
                    t = queue.pop()
                    running[self.pool.submit(_run_in_worker, self.store_root, t, self.remote)] = t
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    task = running.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        yield Result(task.head.stage, task.head.partition, task.head.key or "", Status.FAILED,
                                     error="the worker process died (killed, or out of memory)")
                        raise
        except BrokenProcessPool:
            for task in [*running.values(), *queue]:
                yield Result(task.head.stage, task.head.partition, task.head.key or "", Status.FAILED,
                             error="not run: the process pool broke")
        finally:
            for fut in running:
                fut.cancel()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def make_executor(kind: str, pipeline: Pipeline, store_root: Path, jobs: int, address: str = "",
                  resources: Mapping[str, Any] | None = None, retries: int = 2,
                  remote: RemoteOptions | None = None) -> Executor:
    """The executor named by ``--executor``: ``local`` (inline for one job, else a process pool)
    or ``ray`` (:mod:`vln3d.pipeline.ray_executor`; ``address``, ``resources`` and ``retries``
    apply to it). With a ``remote``, workers fetch inputs missing from the store from it; Ray's
    workers then use a store of their own and publish to the remote (no shared filesystem)."""
    if kind not in ("local", "ray"):
        raise Vln3dError(f"unknown executor {kind!r} (available: local, ray)")
    if jobs < 1:
        raise Vln3dError(f"--jobs must be at least 1, got {jobs}")
    if kind == "ray":
        from vln3d.pipeline.ray_executor import RayExecutor

        return RayExecutor(pipeline, store_root, jobs, address, resources, retries, remote)
    if address:
        raise Vln3dError("--address is for --executor ray")
    if jobs == 1:
        return InlineExecutor(pipeline, store_root, remote)
    return ProcessExecutor(pipeline, store_root, jobs, remote)
