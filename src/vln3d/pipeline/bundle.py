"""Bundles: several partitions' chains run side by side in one worker, so that a batchable
stage (``Stage.batch``: segment's learned model) computes the units of several viewpoints in one
call. Everything else is as in a chain of its own: keys, cache checks, records and failures are
per unit, and one unit that fails inside a batch is retried alone, so it fails alone.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

from vln3d.config import RemoteOptions
from vln3d.pipeline.dag import Pipeline
from vln3d.pipeline.driver import DriverToken
from vln3d.pipeline.schedule import Task
from vln3d.pipeline.stage import Stage
from vln3d.pipeline.unit import Unit
from vln3d.pipeline.worker import Result, TaskRun
from vln3d.runtime import recording


def execute_bundle(pipeline: Pipeline, store_root: Path, tasks: list[Task],
                   remote: RemoteOptions | None = None, driver: DriverToken | None = None) -> list[Result]:
    """Run the chains of ``tasks`` stage by stage; a batchable stage's units in one call. One
    Result per task, in order, each with its chain's results in ``chained``."""
    chains = [(TaskRun(pipeline, Path(store_root), remote, driver=driver), t) for t in tasks]
    results: dict[str, Result] = {}
    for stage in pipeline.order:
        group = [(worker, u) for worker, t in chains for u in t.steps if u.stage == stage.name]
        if stage.batch is not None and len(group) > 1:
            results.update(_batched(stage, group))
        else:
            for worker, u in group:
                results[u.address] = worker.step(u)
    out = []
    for _, t in chains:
        r = results[t.address]
        r.chained = [results[u.address] for u in t.steps[:-1]]
        out.append(r)
    return out


def _batched(stage: Stage, group: list[tuple[TaskRun, Unit]]) -> dict[str, Result]:
    """One stage's units of several chains: found or computed under their locks, computed in
    calls of ``stage.units_per_call`` units."""
    results: dict[str, Result] = {}
    ready = []
    for worker, planned in group:  # keyed; skipped: an input of its chain is missing
        u, r = worker.prepare(planned)
        if r is None:
            ready.append((worker, u))
        else:
            results[u.address] = worker.settle(u, r)
    with contextlib.ExitStack() as locks:
        for worker, u in sorted(ready, key=lambda wu: wu[1].key or ""):  # one order: no deadlock between runs
            locks.enter_context(worker.records.lock(u.key or ""))
        todo = _sift(ready, TaskRun.cached, results)  # found: another run made it meanwhile
        size = stage.units_per_call(todo[0][1].params) if todo else 1
        for i in range(0, len(todo), size):
            results.update(_call(stage, todo[i:i + size]))
    return results


def _sift(pairs: list[tuple[TaskRun, Unit]], check: Callable[[TaskRun, Unit], Result | None],
          results: dict[str, Result]) -> list[tuple[TaskRun, Unit]]:
    """The pairs ``check`` has no result for; the others' results settled into ``results``."""
    left = []
    for worker, u in pairs:
        r = check(worker, u)
        if r is None:
            left.append((worker, u))
        else:
            results[u.address] = worker.settle(u, r)
    return left


def _call(stage: Stage, part: list[tuple[TaskRun, Unit]]) -> dict[str, Result]:
    """One batch call (its locks held); on an exception each unit is computed alone."""
    assert stage.batch is not None
    code = stage.code_digest  # the source that runs, read before it runs
    started, t0 = time.time(), time.perf_counter()
    try:
        with recording() as notes:
            outs = stage.batch([worker.kwargs(stage, u) for worker, u in part])
        for worker, u in part:
            worker.runtime[u.address] = notes
        if len(outs) != len(part):
            raise ValueError(f"{stage.name}: batch() returned {len(outs)} results for {len(part)} units")
    except Exception:  # which unit failed is found by computing each alone
        return {u.address: worker.settle(u, worker.locked_execute(u)) for worker, u in part}
    seconds = (time.perf_counter() - t0) / len(part)
    return {u.address: worker.settle(u, worker.commit(stage, u, out, seconds, started, code, batch=len(part)))
            for (worker, u), out in zip(part, outs, strict=True)}
