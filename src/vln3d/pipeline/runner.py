"""``pipeline run``: plan, schedule, execute and tally; then push.

1. :class:`~vln3d.pipeline.plan.Planner` makes the plan (data: every unit's state, and its key
   unless an input is computed in this run), reading through a remote cache when one is given.
2. :func:`~vln3d.pipeline.schedule.schedule` turns it into steps of frozen tasks: chains (a
   viewpoint's ``cameras -> segment -> project -> voxelize -> sample_queries`` in one worker, keys
   computed there as each input appears: early cutoff), recompute steps for unpublished inputs,
   bundles for batchable stages, and when each stage settles.
3. The driver here runs each step's tasks through an executor, each task first resolved against
   what the run has computed so far; 4. the :class:`~vln3d.pipeline.tally.Tally` folds the
   results into counts, progress, the report, the run log and the manifests.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from vln3d.errors import ConfigError, SourceError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.executors import Executor, make_executor
from vln3d.pipeline.plan import Plan, Planner
from vln3d.pipeline.runlog import RunLog
from vln3d.pipeline.schedule import Open, Run, Step, Task, alone, chained_stages, resolve, schedule
from vln3d.pipeline.stage import Partition, SourceContext, Stage
from vln3d.pipeline.states import Direction, Status
from vln3d.pipeline.sync import input_refs, push_records
from vln3d.pipeline.tally import RunReport, StageSummary, Tally, dry_summaries
from vln3d.pipeline.through import ReadThrough
from vln3d.pipeline.worker import Result
from vln3d.store.lease import run_lease
from vln3d.store.transfer import TransferReport, transfer

__all__ = ["RunReport", "StageSummary", "chained_stages", "preflight", "run", "shared_source_problems"]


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


MAX_JOBS_PER_CORE = 8  # more worker processes than this per core is no plan, a typo


@dataclass(frozen=True)
class _Options:
    keep_going: bool
    jobs: int
    executor: str
    address: str
    chain: bool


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
    o = _options(engine, keep_going, jobs, executor, address)
    targets = _targets(engine, stages)
    report = RunReport(dry=dry, notes=engine.notes())
    report.failures += [(f"dataset@{scan}", f"{vp!r}: {why}") for scan, vp, why in engine.problems]
    if report.failures and not o.keep_going and not dry:
        return report
    out = stream or sys.stderr
    through = _read_through(engine, report, dry=dry, push=push, progress=progress, stream=out)
    with contextlib.ExitStack() as held, Planner(engine, through=through) as planner:
        if not dry:  # gc waits while any run may hold objects it has published but not yet recorded
            held.enter_context(run_lease(engine.store_root))
        forced = set(targets) if force else set()
        plan = planner.plan(targets, force=forced)
        if through is not None and through.share:  # run --remote --check: recomputed before trusted
            plan = through.check(plan, lambda: planner.plan(targets, force=forced))
        if dry:
            report.stages = dry_summaries(plan)
            return report
        steps = schedule(plan, engine.pipeline, chained_stages(engine.pipeline, set(plan.order)) if o.chain else set())
        log = _open_log(engine, report, targets, force, o)
        tally = Tally(engine, plan, planner.manifests, report, log, out, progress, o.keep_going)
        driver = _Driver(engine, plan, tally, o, lambda: _new_executor(engine, o))
        try:
            driver.run(steps)
            if push:
                report.pushed = _push(engine, driver, tally, progress, out)
                log.write(report.pushed.line())
        finally:
            _finish(engine, plan, tally, driver, log)
    return report


def _finish(engine: Engine, plan: Plan, tally: Tally, driver: _Driver, log: RunLog) -> None:
    """After the run, also after a failure: what did run recorded in the manifests, the executor
    closed, the code digests saved, the log's last line."""
    report = tally.report
    try:
        tally.settle_all()
    finally:
        driver.close()
        _save_code_digests(engine, plan)
        log.write(f"{'OK' if report.ok else f'{len(report.failures)} failed, {len(report.skipped)} skipped'}; "
                  f"manifests changed: {len(report.manifests_changed)}")
        log.close()


def _options(engine: Engine, keep_going: bool | None, jobs: int | None, executor: str | None,
             address: str | None) -> _Options:
    """The run's options: those given, else the engine's ``run`` options (the config's ``run:``)."""
    opts = engine.run_options
    jobs = opts.jobs if jobs is None else jobs
    cores = os.cpu_count() or 1
    if not isinstance(jobs, int) or jobs < 1 or jobs > MAX_JOBS_PER_CORE * cores:
        raise ConfigError(f"--jobs (run.jobs) {jobs!r}: give 1 to {MAX_JOBS_PER_CORE * cores} worker processes "
                          f"(this machine has {cores} cores)")
    return _Options(opts.keep_going if keep_going is None else keep_going, jobs,
                    opts.executor if executor is None else executor,
                    opts.ray_address if address is None else address, opts.chain)


def _targets(engine: Engine, stages: Sequence[str]) -> list[str]:
    """The stages asked for (all by default), each checked; their shared sources and run checks too."""
    pipe = engine.pipeline
    targets = list(stages) or [s.name for s in pipe.stages]
    for t in targets:
        pipe.stage(t)
    preflight(engine, pipe.ancestors(targets))
    return targets


def _read_through(engine: Engine, report: RunReport, *, dry: bool, push: bool, progress: bool,
                  stream: TextIO) -> ReadThrough | None:
    """The remote cache the planner reads through (None without a remote); --push checked."""
    if engine.remote is None:
        if push:
            raise ConfigError("--push needs a remote: --remote URL, or remote.url in the config")
        return None
    if push and dry:
        raise ConfigError("--push and --dry: a dry run computes nothing to push")
    if dry and engine.remote_options.check:
        raise ConfigError("--check and --dry: a dry run fetches nothing to check")
    through = ReadThrough(engine, pull_objects=not dry, progress=progress, stream=stream)
    report.remote, report.pulled, report.checked = engine.remote.where, through.report, through.checked
    return through


def _open_log(engine: Engine, report: RunReport, targets: list[str], force: bool, o: _Options) -> RunLog:
    log = RunLog(engine.store_root)
    report.log = str(log.path)
    log.write(f"store {engine.store_root}  manifests {engine.manifests_root}  pipeline "
              f"{engine.run_options.pipeline}  stages {', '.join(targets)}  force {force}  jobs {o.jobs}  "
              f"executor {o.executor}")
    for unit, cause in report.failures:  # the dataset's rejected entries
        log.failure(unit, cause)
    return log


def _new_executor(engine: Engine, o: _Options) -> Executor:
    remote = engine.remote_options if engine.remote is not None else None
    return make_executor(o.executor, engine.pipeline, engine.store_root, o.jobs, o.address,
                         engine.run_options.resources, engine.run_options.ray_retries, remote)


def _push(engine: Engine, driver: _Driver, tally: Tally, progress: bool, out: TextIO) -> TransferReport:
    """What --push sends: the records this run computed (Ray's workers without a shared disk sent them)."""
    assert engine.remote is not None
    if driver.ex is not None and driver.ex.publishes_remotely:
        return TransferReport(Direction.PUSH, engine.remote.where)
    return push_records(engine, tally.computed, progress=progress, stream=out)


def _save_code_digests(engine: Engine, plan: Plan) -> None:
    """What status reads to tell drift without parsing (cheap once cached)."""
    engine.code.save([engine.pipeline.by_name[name] for name in plan.order])


class _Driver:
    """Runs the steps: each Run's tasks resolved against what the tally knows, sent to the
    executor (made when the first task is), their results folded into the tally."""

    def __init__(self, engine: Engine, plan: Plan, tally: Tally, o: _Options,
                 new_executor: Callable[[], Executor]) -> None:
        self.engine, self.plan, self.tally, self.o, self.new_executor = engine, plan, tally, o, new_executor
        self.ex: Executor | None = None

    def run(self, steps: Sequence[Step]) -> None:
        """Each step in order, until a failure stops the run (without --keep-going)."""
        self._steps(steps)
        if self.tally.stopped:  # the stages the run reached before it stopped
            report = self.tally.report
            report.stages = [s for s in report.stages if s.ran or s.cached or s.failed or s.skipped or s.note]

    def _steps(self, steps: Sequence[Step]) -> None:
        for step in steps:
            if isinstance(step, Open):
                if self.tally.stopped:
                    return
                self.tally.open(step)
            elif isinstance(step, Run):
                self._run(step.tasks)
            else:
                self.tally.settle(step.stage)

    def _executor(self) -> Executor:
        if self.ex is None:
            self.engine.objects.ensure()
            self.ex = self.new_executor()
            self.tally.publishes_remotely = self.ex.publishes_remotely
        return self.ex

    def _run(self, tasks: Sequence[Task]) -> None:
        if not tasks or self.tally.stopped:
            return
        ex, pipe = self._executor(), self.engine.pipeline
        ready = [resolve(t, pipe, self.tally.known, self.tally.why) for t in tasks]
        by_address = {t.address: t for t in ready}
        if ex.publishes_remotely:  # the workers read their inputs from the remote: send what only we have
            self._send_inputs(ready)
        for r in ex.map(ready):
            if self._absorb(r, by_address[r.address]) and not self.o.keep_going:
                break
        if ex.publishes_remotely and self.engine.remote is not None:
            self.engine.remote.forget()  # the workers have written to it

    def _absorb(self, r: Result, task: Task) -> bool:
        """Fold a task's results (a bundle's chain by chain); True when a unit failed."""
        chains = {c.address: c for c in task.chains()}
        if r.status is Status.FAILED and not r.chained and len(chains) > 1:  # a bundle's worker died
            got = [(dataclasses.replace(r, stage=c.head.stage, partition=c.head.partition, key=c.head.key or ""), c)
                   for c in chains.values()]
        else:
            got = [(res, chains[res.address]) for res in (r, *r.bundled)]
        return any([self._one(res, chain) for res, chain in got])

    def _one(self, r: Result, chain: Task) -> bool:
        if r.status is Status.FAILED and len(chain.steps) > 1 and not r.chained:
            return self._lost(r, chain)
        return self.tally.fold(r)

    def _lost(self, r: Result, chain: Task) -> bool:
        """A chained task whose worker died. Where the executor goes on (Ray), its units are tried
        again one task each, in order, so the failure lands on the unit that kills its worker and
        the units before it are kept; a local pool is broken: each unit of the chain is failed."""
        todo = [u for u in chain.steps if u.computes and u.address not in self.tally.counted]
        assert self.ex is not None
        if not self.ex.survives_worker_death:
            return any([self.tally.fold(Result(u.stage, u.partition, u.key or "", Status.FAILED,
                                               error=f"{r.error} (computing the task of {chain.address})"))
                        for u in todo])
        failed = False
        for unit in todo:
            single = resolve(alone(self.plan, unit), self.engine.pipeline, self.tally.known, self.tally.why)
            if single.head.blocked_by:
                self.tally.fold(Result(unit.stage, unit.partition, "", Status.SKIPPED,
                                       error=f"inputs: {single.head.blocked_by}"))
                continue
            for res in self.ex.map([single]):
                failed |= self._one(res, single)
        return failed

    def _send_inputs(self, tasks: list[Task]) -> None:
        remote = self.engine.remote
        assert remote is not None
        refs = {r for r in input_refs(tasks) if not remote.holds(*r) and self.engine.objects.has(*r)}
        if refs:
            rep, _ = transfer(self.engine.objects, remote, refs, progress=self.tally.progress, stream=self.tally.out)
            if self.tally.log is not None:
                self.tally.log.write("inputs for the workers: " + rep.line())

    def close(self) -> None:
        if self.ex is not None:
            self.ex.close()
