"""``pipeline run``: plan each selected stage, run what is not fresh, write manifests.

Stages are planned in topological order; a partition's key is known from its inputs' content
digests before it is computed, so an upstream rerun that reproduces identical bytes stops there
(early cutoff). A stage that a later selected stage of the same partitions consumes is chained:
its units that must be computed go into that consumer's tasks, so one worker runs a viewpoint's
``cameras -> segment -> project -> voxelize -> sample_queries`` back to back, keys computed in the
worker as each input appears, with no barrier between the stages (:class:`vln3d.pipeline.worker.Task`).
Counts, failures and manifests stay per stage.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from vln3d.errors import ConfigError, SourceError
from vln3d.pipeline.code import save_known
from vln3d.pipeline.dag import Pipeline, relation
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.executors import Executor, make_executor
from vln3d.pipeline.keys import keyed_params
from vln3d.pipeline.plan import ManifestCache, Planner, Unit, group_by_scan
from vln3d.pipeline.portability import portable_entry
from vln3d.pipeline.runlog import RunLog
from vln3d.pipeline.stage import Partition, SourceContext, Stage
from vln3d.pipeline.states import Direction, State, Status
from vln3d.pipeline.sync import input_refs, push_records
from vln3d.pipeline.through import ReadThrough
from vln3d.pipeline.transfer import TransferReport, move
from vln3d.pipeline.worker import Result
from vln3d.progress import Progress, Tick
from vln3d.store.codecs import unstored
from vln3d.store.lease import folder_lock, run_lease
from vln3d.store.manifests import (
    ALL_SCANS,
    entry_from_record,
    full_locks_root,
    manifest_path,
    read_manifest,
    write_manifest,
)


@dataclass
class StageSummary:
    """Counts for one stage in one run (or, with --dry, what would happen)."""

    stage: str
    partitions: int = 0
    ran: int = 0
    cached: int = 0
    failed: int = 0
    skipped: int = 0
    remote: int = 0  # of the cached: taken from the remote cache (read through) instead of computed
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class RunReport:
    """The outcome of :func:`run`: per-stage counts, failures with causes, changed manifests."""

    stages: list[StageSummary] = field(default_factory=list)
    failures: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    manifests_changed: list[str] = field(default_factory=list)
    dry: bool = False
    log: str = ""  # the run's log file (tracebacks of failures are there)
    remote: str = ""  # the remote cache read through (redacted), "" for none
    pulled: TransferReport | None = None  # what reading through fetched
    pushed: TransferReport | None = None  # what --push sent

    @property
    def ok(self) -> bool:
        return not self.failures and not self.skipped

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "dry": self.dry, "stages": [s.as_dict() for s in self.stages],
                "failures": [{"unit": a, "cause": c} for a, c in self.failures],
                "skipped": [{"unit": a, "cause": c} for a, c in self.skipped],
                "manifests_changed": self.manifests_changed, "log": self.log, "remote": self.remote,
                "pulled": self.pulled.as_dict() if self.pulled else None,
                "pushed": self.pushed.as_dict() if self.pushed else None}


def shared_source_problems(engine: Engine, stage: Stage) -> list[str]:
    """Why each of ``stage``'s shared sources (a model, a checkpoint) cannot be resolved, by key."""
    ctx = SourceContext(engine.data_root or Path("."), engine.dataset_params)
    problems = []
    for src in stage.sources.values():
        if src.shared:
            try:
                src.resolve(Partition(), engine.params[stage.name], ctx)
            except SourceError as e:
                problems.append(str(e))
    return problems


def preflight(engine: Engine, stages: set[str]) -> None:
    """Resolve the shared sources (models, checkpoints) of ``stages`` and make the pipeline's run
    checks (a device the machine has) before anything runs: one that is missing is a ConfigError
    naming its key, not a failure after the stages before it."""
    selected = {name: p for name, p in engine.params.items() if name in stages}
    problems = [msg for check in engine.pipeline.run_checks for msg in check(selected)]
    for stage in engine.pipeline.order:
        problems += shared_source_problems(engine, stage) if stage.name in stages else []
    if problems:
        raise ConfigError("cannot run: " + "; ".join(problems))


def run(engine: Engine, *, stages: Sequence[str] = (), force: bool = False, dry: bool = False,
        keep_going: bool | None = None, jobs: int | None = None, executor: str | None = None,
        address: str | None = None, progress: bool = True, stream: TextIO | None = None,
        push: bool = False) -> RunReport:
    """Bring the selected stages (default: all) and what they need up to date.

    ``force`` recomputes the named stages (all when none are named) even when fresh. Without
    ``keep_going`` the first failure stops the run; with it, only the failed partitions'
    dependents are skipped. Manifests are written for every stage that ran. ``executor`` "ray"
    (with ``address``, and the engine's ``run.resources`` / ``run.ray_retries``) schedules
    partitions as Ray tasks. ``keep_going``, ``jobs``, ``executor`` and ``address`` left as None
    come from the engine's ``run`` options (the config's ``run:`` section): resolved here, once.
    With a remote cache (``engine.remote``) a unit whose key the remote holds is taken from it
    instead of computed (:mod:`vln3d.pipeline.through`); ``push`` sends what this run computed.
    """
    opts = engine.run_options
    keep_going = opts.keep_going if keep_going is None else keep_going
    jobs = opts.jobs if jobs is None else jobs
    executor = opts.executor if executor is None else executor
    address = opts.ray_address if address is None else address
    pipe = engine.pipeline
    targets = list(stages) or [s.name for s in pipe.stages]
    for t in targets:
        pipe.stage(t)
    selected = pipe.ancestors(targets)
    preflight(engine, selected)
    forced = set(targets) if force else set()
    report = RunReport(dry=dry)
    report.failures += [(f"dataset@{scan}", f"{vp!r}: {why}") for scan, vp, why in engine.problems]
    if report.failures and not keep_going and not dry:
        return report
    chain = set() if dry or not opts.chain else chained_stages(pipe, selected)
    out = stream or sys.stderr
    through = None
    if engine.remote is not None:
        if push and dry:
            raise ConfigError("--push and --dry: a dry run computes nothing to push")
        through = ReadThrough(engine, pull_objects=not dry, progress=progress, stream=out)
        report.remote, report.pulled = engine.remote.where, through.report
    elif push:
        raise ConfigError("--push needs a remote: --remote URL, or remote.url in the config")
    planner = Planner(engine, chain=chain, through=through)
    lease = contextlib.ExitStack()
    log: RunLog | None = None
    ctx: _Run | None = None
    try:
        if not dry:  # gc waits while any run may hold objects it has published but not yet recorded
            lease.enter_context(run_lease(engine.store_root))
            log = RunLog(engine.store_root)
            report.log = str(log.path)
            log.write(f"store {engine.store_root}  manifests {engine.manifests_root}  pipeline "
                      f"{engine.run_options.pipeline}  stages {', '.join(targets)}  force {force}  jobs {jobs}  "
                      f"executor {executor}")
            for unit, cause in report.failures:  # the dataset's rejected entries
                log.failure(unit, cause)
        remote = engine.remote_options if engine.remote is not None else None
        ctx = _Run(engine, planner, report, keep_going, log, out, progress,
                   lambda: make_executor(executor, pipe, engine.store_root, jobs, address,
                                         engine.run_options.resources, engine.run_options.ray_retries, remote))
        order = [s for s in pipe.order if s.name in selected]
        for i, stage in enumerate(order):
            for x in ctx.open_stages():  # deferred units this stage reads other than one-to-one: settle them first
                if any(inp.stage == x and relation(stage, pipe.by_name[x]) != "same" for inp in stage.inputs.values()):
                    ctx.settle(x)
            units = planner.plan_stage(stage, force=stage.name in forced)
            summary = StageSummary(stage.name, partitions=len(units),
                                   remote=through.taken[stage.name] if through is not None else 0)
            report.stages.append(summary)
            if not units:
                summary.note = "no partitions selected (--viewpoint selects part of a scan)"
                continue
            if dry:
                _dry_counts(summary, units)
                continue
            if log is not None:
                states = Counter(u.state for u in units)
                log.write(f"{stage.name} v{stage.version}: {len(units)} units ("
                          + ", ".join(f"{n} {k}" for k, n in sorted(states.items()))
                          + f"), params {engine.params_digests[stage.name][:19]}..."
                          + (" (computed in its consumers' tasks)" if stage.name in chain else ""))
            ctx.stage(stage, summary, units)
            later = order[i + 1:]
            for x in reversed(ctx.open_stages()):  # no later stage takes its units into a task: settle now
                if not _absorbable(pipe, x, later, ctx.open_stages()):
                    ctx.settle(x)
            if report.failures and not keep_going:
                break
        if report.failures and not keep_going:  # the stages the run reached before it stopped
            report.stages = [s for s in report.stages if s.ran or s.cached or s.failed or s.skipped or s.note]
        if push and ctx is not None:
            if ctx.ex is not None and ctx.ex.publishes_remotely:
                report.pushed = TransferReport(Direction.PUSH, engine.remote.where)  # the workers sent it
            else:
                report.pushed = push_records(engine, ctx.computed, progress=progress, stream=out)
            if log is not None:
                log.write(report.pushed.line())
    finally:
        try:
            if ctx is not None:  # what did run is recorded in the manifests, also after a failure
                for x in ctx.open_stages():
                    ctx.settle(x, run_leftovers=False)
        finally:
            planner.close()
            if ctx is not None:
                ctx.close()
            if not dry:  # what status reads to tell drift without parsing (cheap once cached)
                for stage in pipe.order:
                    stage.code_digest if stage.name in selected else None  # noqa: B018
                save_known(engine.code_cache)
            if log is not None:
                log.write(f"{'OK' if report.ok else f'{len(report.failures)} failed, {len(report.skipped)} skipped'}; "
                          f"manifests changed: {len(report.manifests_changed)}")
                log.close()
            lease.close()
    return report


def chained_stages(pipe: Pipeline, selected: set[str]) -> set[str]:
    """The selected stages that a selected stage of the same partitions consumes: their units are
    computed in that consumer's tasks (one worker runs a viewpoint's chain, no stage barrier)."""
    return {inp.stage for s in pipe.order if s.name in selected for inp in s.inputs.values()
            if relation(s, pipe.by_name[inp.stage]) == "same"}


def _reads_one_to_one(pipe: Pipeline, consumer: Stage, producer: str) -> bool:
    return any(inp.stage == producer and relation(consumer, pipe.by_name[producer]) == "same"
               for inp in consumer.inputs.values())


def _absorbable(pipe: Pipeline, x: str, later: Sequence[Stage], open_: Sequence[str]) -> bool:
    """Whether a later stage's tasks can still take in ``x``'s deferred units: it reads ``x`` one
    to one, or reads a deferred stage whose units carry ``x``'s in their own chains."""
    return (any(_reads_one_to_one(pipe, s, x) for s in later)
            or any(y != x and _reads_one_to_one(pipe, pipe.by_name[y], x) and _absorbable(pipe, y, later, open_)
                   for y in open_))


def _dry_counts(summary: StageSummary, units: list[Unit]) -> None:
    for u in units:
        if u.state is State.FRESH:
            summary.cached += 1
        elif u.state is State.ERROR:
            summary.failed += 1
        else:
            summary.ran += 1  # would run (BLOCKED ones run after their upstream)


@dataclass
class _StageRun:
    stage: Stage
    summary: StageSummary
    units: list[Unit]
    progress: Progress
    t0: float
    entries: dict[str, dict[str, Any]] = field(default_factory=dict)


class _Run:
    """One run's bookkeeping: each stage's counts, progress and manifest entries, filled from the
    results of tasks, whichever stage's task computed a unit."""

    def __init__(self, engine: Engine, planner: Planner, report: RunReport, keep_going: bool,
                 log: RunLog | None, out: TextIO, progress: bool, new_executor: Callable[[], Executor]) -> None:
        self.engine, self.planner, self.report, self.keep_going, self.log = engine, planner, report, keep_going, log
        self.out, self.progress, self.new_executor = out, progress, new_executor
        self.runs: dict[str, _StageRun] = {}
        self.open: list[str] = []  # stages whose manifests are not written yet, in order
        self.ex: Executor | None = None
        self.computed: list[dict[str, Any]] = []  # the records of the units this run computed

    def open_stages(self) -> list[str]:
        return list(self.open)

    def stage(self, stage: Stage, summary: StageSummary, units: list[Unit]) -> None:
        """Count what planning settled, run the units that are tasks of their own; a chained stage's
        other units wait for the tasks of their consumers (or :meth:`settle`)."""
        chained = stage.name in self.planner.chain
        label = stage.name if not chained else f"{stage.name}*"
        sr = _StageRun(stage, summary, units, Progress(label, len(units), self.out, enabled=self.progress,
                                                       live=not chained), time.monotonic())
        self.runs[stage.name] = sr
        self.open.append(stage.name)
        tasks = []
        for u in units:
            if u.state is State.FRESH:
                summary.cached += 1
            elif u.state is State.BLOCKED:
                summary.skipped += 1
                self.report.skipped.append((u.address, u.cause))
            elif u.state is State.ERROR:
                summary.failed += 1
                self.report.failures.append((u.address, u.cause))
                if self.log is not None:
                    self.log.failure(u.address, u.cause)
            elif (u.stage, u.partition.id) not in self.planner.deferred:
                tasks.append(u)  # the planned unit is the task: one shape from plan to worker
        sr.progress.update(Tick.CACHED, summary.cached)
        sr.progress.update(Tick.FAILED, summary.failed + summary.skipped)
        self._execute(tasks)
        if not chained:
            self.settle(stage.name)

    def settle(self, name: str, run_leftovers: bool = True) -> None:
        """Finish a stage: run its deferred units no consumer's task took (each a task of its
        own), then write its manifests."""
        if name not in self.open:
            return
        sr = self.runs[name]
        if run_leftovers:
            self._execute([u for u in sr.units if (name, u.partition.id) in self.planner.deferred])
        self.open.remove(name)
        sr.progress.close()
        s = sr.summary
        self.report.manifests_changed += _write_manifests(self.engine, sr.stage, sr.units, sr.entries,
                                                          self.planner.manifests)
        if self.log is not None:
            self.log.write(f"{name}: ran {s.ran}, cached {s.cached}, failed {s.failed}, skipped {s.skipped} "
                           f"in {time.monotonic() - sr.t0:.1f} s")

    def _execute(self, tasks: list[Unit]) -> None:
        if not tasks or (self.report.failures and not self.keep_going):
            return
        if self.ex is None:
            self.engine.objects.ensure()
            self.ex = self.new_executor()
        units = {u.address: u for u in tasks}
        bundles = self._bundles(tasks)
        if self.ex.publishes_remotely:  # the workers read their inputs from the remote: send what only we have
            self._send_inputs(bundles)
        for r in self.ex.map(bundles):
            head = units[r.address]
            if r.status is Status.FAILED and not r.chained and head.siblings:  # a bundle's worker died
                results = [(dataclasses.replace(r, stage=m.stage, partition=m.partition, key=m.key or ""), m)
                           for m in (head, *head.siblings)]
            else:
                results = [(res, units[res.address]) for res in (r, *r.bundled)]
            failed = False
            for res, unit in results:
                failed |= self._absorb(res, unit)
            if failed and not self.keep_going:
                break
        if self.ex.publishes_remotely and self.engine.remote is not None:
            self.engine.remote.forget()  # the workers have written to it

    def _send_inputs(self, tasks: list[Unit]) -> None:
        remote = self.engine.remote
        assert remote is not None
        refs = {r for r in input_refs(tasks) if not remote.holds(*r) and self.engine.objects.has(*r)}
        if refs:
            rep, _ = move(Direction.PUSH, refs, self.engine.objects, remote, progress=self.progress, stream=self.out)
            if self.log is not None:
                self.log.write("inputs for the workers: " + rep.line())

    def _bundles(self, tasks: list[Unit]) -> list[Unit]:
        """Tasks whose chains hold a unit of a batchable stage (``Stage.batch``), so many to a
        worker task as one batch call takes (the first of each bundle carries the rest as
        ``siblings``); the others as they are."""
        out: list[Unit] = []
        filling: dict[int, Unit] = {}
        for t in tasks:
            t.siblings = []
            k = max(self.engine.pipeline.stage(u.stage).units_per_call(u.params) for u in (*t.upstream, t))
            head = filling.get(k)
            if k > 1 and head is not None and len(head.siblings) + 1 < k:
                head.siblings.append(t)
                continue
            out.append(t)
            if k > 1:
                filling[k] = t
        return out

    def _absorb(self, r: Result, task: Unit) -> bool:
        """Count a task's results (its chained units' too); True when one failed."""
        if r.status is Status.FAILED and task.upstream and not r.chained:
            return self._lost(r, task)
        return self._count(r, task)

    def _count(self, r: Result, task: Unit) -> bool:
        failed = False
        for res in (*r.chained, r):
            where = (res.stage, res.partition.id)
            unit = task if res is r else self.planner.deferred.get(where)
            if unit is None:
                continue  # a FRESH unit its task only read (counted when planned)
            self.planner.deferred.pop(where, None)
            sr = self.runs[res.stage]
            s = sr.summary
            if res is not r and res.stage != r.stage:
                s.note = f"computed in the tasks of {r.stage} (same worker, no stage barrier)"
            sr.progress.update(res.status.tick)
            if res.status is Status.FAILED:
                failed = True
                s.failed += 1
                self.report.failures.append((res.address, res.error))
                if self.log is not None:
                    self.log.failure(res.address, res.error, res.traceback)
            elif res.status is Status.SKIPPED:
                if self.keep_going:  # without it the run stops at the failure: its dependents are not reached
                    s.skipped += 1
                    self.report.skipped.append((res.address, res.error))
            else:
                s.ran += res.status is Status.OK
                s.cached += res.status is Status.CACHED
                assert res.record is not None
                if res.status is Status.OK:
                    self.computed.append(res.record)
                if self.ex is not None and self.ex.publishes_remotely:  # computed or found by a worker: on the remote
                    self.engine.records.write(res.record)
                self.planner.computed(unit, res.key, res.outputs, unstored(res.record))
                sr.entries[res.partition.id] = entry_from_record(res.record)
        return failed

    def _lost(self, r: Result, task: Unit) -> bool:
        """A chained task whose worker died. Where the executor goes on (Ray), its units are tried
        again one task each, in order, so the failure lands on the unit that kills its worker and
        the units before it are kept; a local pool is broken: each unit of the chain is failed."""
        chain = [u for u in task.upstream if (u.stage, u.partition.id) in self.planner.deferred] + [task]
        assert self.ex is not None
        if not self.ex.survives_worker_death:
            for u in chain:
                self._count(Result(u.stage, u.partition, u.key or "", Status.FAILED,
                                    error=f"{r.error} (computing the task of {task.address})"), u)
            return True
        failed = False
        for unit in chain:
            single = self.planner.replan(unit)
            if single.state is State.BLOCKED:
                self._absorb(Result(unit.stage, unit.partition, "", Status.SKIPPED, error=single.cause), unit)
                continue
            for res in self.ex.map([single]):
                failed |= self._absorb(res, single)
        return failed

    def close(self) -> None:
        if self.ex is not None:
            self.ex.close()


def _valid_ids(engine: Engine, stage: Stage, scan: str) -> set[str]:
    if scan == ALL_SCANS:
        return {Partition().id}
    if stage.per == "scan":
        return {scan}
    return {Partition(scan, v).id for v in engine.universe.get(scan, ())}


def _write_manifests(engine: Engine, stage: Stage, units: list[Unit],
                     entries: dict[str, dict[str, Any]], cache: ManifestCache) -> list[str]:
    """Merge this run's entries into the stage's manifests (and this store's full locks), one scan
    at a time under a lock on the stage's manifest folder, re-reading what is on disk: a concurrent
    run on other viewpoints may have written it since this one planned."""
    changed = []
    for scan, group in sorted(group_by_scan(units).items()):
        path = manifest_path(engine.manifests_root, stage.name, scan)
        with folder_lock(path.parent):
            cache.forget(stage.name, scan)
            if _merge_manifest(engine, stage, scan, group, entries, cache.get(stage.name, scan) or {}):
                changed.append(str(Path(path)))
            cache.forget(stage.name, scan)
    return changed


def _merge_manifest(engine: Engine, stage: Stage, scan: str, group: list[Unit],
                    entries: dict[str, dict[str, Any]], old: dict[str, Any]) -> bool:
    path = manifest_path(engine.manifests_root, stage.name, scan)
    lock_path = manifest_path(full_locks_root(engine.store_root, engine.manifests_root), stage.name, scan)
    full, port = engine.run_options.manifest_detail == "full", engine.portability[stage.name]
    valid = _valid_ids(engine, stage, scan)
    parts = {k: v for k, v in old.get("partitions", {}).items() if k in valid}
    full_parts = {k: v for k, v in (read_manifest(lock_path) or {}).get("partitions", {}).items() if k in valid}
    for u in group:
        e = entries.get(u.partition.id) or (u.entry if u.state is State.FRESH else None)
        if e is not None:  # complete: from the run record
            full_parts[u.partition.id] = e
            parts[u.partition.id] = e if full else portable_entry(e, port)
    if not parts:
        return False
    pd = engine.params_digests[stage.name]
    table = {**old.get("params", {}), pd: keyed_params(engine.params[stage.name], stage.name)}
    changed = write_manifest(path, _doc(stage.name, scan, parts, table))
    write_manifest(lock_path, _doc(stage.name, scan, full_parts, table))  # this store's digests
    return changed


def _doc(stage: str, scan: str, parts: dict[str, Any], table: dict[str, Any]) -> dict[str, Any]:
    used = {e["params"] for e in parts.values()}
    return {"schema": 1, "stage": stage, "scan": scan, "partitions": parts,
            "params": {k: v for k, v in table.items() if k in used}}
