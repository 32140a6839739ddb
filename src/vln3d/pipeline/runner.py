"""``pipeline run``: plan each selected stage, run what is not fresh, write manifests.

Stages run in topological order with a barrier between them, so a partition's key is known
(from its inputs' content digests) before it is scheduled and an upstream rerun that
reproduces identical bytes stops there (early cutoff).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from vln3d.errors import ConfigError, SourceError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.executors import Executor, make_executor
from vln3d.pipeline.keys import keyed_params
from vln3d.pipeline.plan import ManifestCache, Planner, Unit, group_by_scan
from vln3d.pipeline.portability import portable_entry
from vln3d.pipeline.runlog import RunLog
from vln3d.pipeline.stage import Partition, SourceContext, Stage
from vln3d.progress import Progress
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

    @property
    def ok(self) -> bool:
        return not self.failures and not self.skipped

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "dry": self.dry, "stages": [s.as_dict() for s in self.stages],
                "failures": [{"unit": a, "cause": c} for a, c in self.failures],
                "skipped": [{"unit": a, "cause": c} for a, c in self.skipped],
                "manifests_changed": self.manifests_changed, "log": self.log}


def preflight(engine: Engine, stages: set[str]) -> None:
    """Resolve the shared sources (models, checkpoints) of ``stages`` before anything runs: one
    that is missing is a ConfigError naming its key, not a failure after the stages before it."""
    ctx = SourceContext(engine.data_root or Path("."), engine.dataset_params)
    problems = []
    for stage in engine.pipeline.order:
        for src in stage.sources.values() if stage.name in stages else ():
            if src.shared:
                try:
                    src.resolve(Partition(), engine.params[stage.name], ctx)
                except SourceError as e:
                    problems.append(str(e))
    if problems:
        raise ConfigError("cannot run: " + "; ".join(problems))


def run(engine: Engine, *, stages: Sequence[str] = (), force: bool = False, dry: bool = False,
        keep_going: bool | None = None, jobs: int | None = None, executor: str | None = None,
        address: str | None = None, progress: bool = True, stream: TextIO | None = None) -> RunReport:
    """Bring the selected stages (default: all) and what they need up to date.

    ``force`` recomputes the named stages (all when none are named) even when fresh. Without
    ``keep_going`` the first failure stops the run; with it, only the failed partitions'
    dependents are skipped. Manifests are written for every stage that ran. ``executor`` "ray"
    (with ``address``, and the engine's ``run.resources`` / ``run.ray_retries``) schedules
    partitions as Ray tasks. ``keep_going``, ``jobs``, ``executor`` and ``address`` left as None
    come from the engine's ``run`` options (the config's ``run:`` section): resolved here, once.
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
    planner = Planner(engine)
    ex: Executor | None = None
    out = stream or sys.stderr
    lease = contextlib.ExitStack()
    log: RunLog | None = None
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
        for stage in pipe.order:
            if stage.name not in selected:
                continue
            units = planner.plan_stage(stage, force=stage.name in forced)
            summary = StageSummary(stage.name, partitions=len(units))
            report.stages.append(summary)
            if not units:
                summary.note = "no partitions selected (--viewpoint selects part of a scan)"
                continue
            if dry:
                _dry_counts(summary, units)
                continue
            if ex is None and any(u.state in ("STALE", "MISSING") for u in units):
                engine.objects.ensure()
                ex = make_executor(executor, pipe, engine.store_root, jobs, address, engine.run_options.resources,
                                   engine.run_options.ray_retries)
            t0 = time.monotonic()
            if log is not None:
                states = Counter(u.state for u in units)
                log.write(f"{stage.name} v{stage.version}: {len(units)} units ("
                          + ", ".join(f"{n} {k}" for k, n in sorted(states.items()))
                          + f"), params {engine.params_digests[stage.name][:19]}...")
            entries = _run_stage(engine, stage, units, ex, planner, summary, report,
                                 keep_going, Progress(stage.name, len(units), out, enabled=progress), log)
            report.manifests_changed += _write_manifests(engine, stage, units, entries, planner.manifests)
            if log is not None:
                log.write(f"{stage.name}: ran {summary.ran}, cached {summary.cached}, failed {summary.failed}, "
                          f"skipped {summary.skipped} in {time.monotonic() - t0:.1f} s")
            if report.failures and not keep_going:
                break
    finally:
        planner.close()
        if ex is not None:
            ex.close()
        if log is not None:
            log.write(f"{'OK' if report.ok else f'{len(report.failures)} failed, {len(report.skipped)} skipped'}; "
                      f"manifests changed: {len(report.manifests_changed)}")
            log.close()
        lease.close()
    return report


def _dry_counts(summary: StageSummary, units: list[Unit]) -> None:
    for u in units:
        if u.state == "FRESH":
            summary.cached += 1
        elif u.state == "ERROR":
            summary.failed += 1
        else:
            summary.ran += 1  # would run (BLOCKED ones run after their upstream)


def _run_stage(engine: Engine, stage: Stage, units: list[Unit], ex: Executor | None,
               planner: Planner, summary: StageSummary, report: RunReport, keep_going: bool,
               prog: Progress, log: RunLog | None) -> dict[str, dict[str, Any]]:
    entries: dict[str, dict[str, Any]] = {}
    tasks = []
    for u in units:
        if u.state == "FRESH":
            summary.cached += 1
        elif u.state == "BLOCKED":
            summary.skipped += 1
            report.skipped.append((u.address, u.cause))
        elif u.state == "ERROR":
            summary.failed += 1
            report.failures.append((u.address, u.cause))
            if log is not None:
                log.failure(u.address, u.cause)
        else:
            tasks.append(u)  # the planned unit is the task: one shape from plan to worker
    prog.update("cached", summary.cached)
    prog.update("failed", summary.failed)
    if summary.skipped:
        prog.update("failed", summary.skipped)
    if tasks and (keep_going or not report.failures):
        assert ex is not None
        for r in ex.map(tasks):
            prog.update(r.status)
            if r.status == "failed":
                summary.failed += 1
                report.failures.append((r.address, r.error))
                if log is not None:
                    log.failure(r.address, r.error, r.traceback)
                if not keep_going:
                    break
                continue
            summary.ran += r.status == "ok"
            summary.cached += r.status == "cached"
            planner.available[(stage.name, r.partition.id)] = r.outputs
            assert r.record is not None
            entries[r.partition.id] = entry_from_record(r.record)
    prog.close()
    return entries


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
        e = entries.get(u.partition.id) or (u.entry if u.state == "FRESH" else None)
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
