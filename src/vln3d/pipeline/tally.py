"""The tally of a run: results folded into per-stage counts, progress lines, the report, the run
log and the manifests. It keeps what the run has computed so far (``known``) for the inputs of
later tasks; it never changes a planned unit nor asks the planner anything."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from vln3d.errors import describe_os_error
from vln3d.pipeline.code import vouched
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.keys import keyed_params
from vln3d.pipeline.plan import ManifestCache, Plan, Unit, group_by_scan
from vln3d.pipeline.portability import portable_entry
from vln3d.pipeline.runlog import RunLog
from vln3d.pipeline.schedule import Open
from vln3d.pipeline.stage import Partition, Stage
from vln3d.pipeline.states import State, Status
from vln3d.pipeline.unit import Outputs
from vln3d.pipeline.worker import Result
from vln3d.progress import Progress, Tick
from vln3d.store.lease import folder_lock
from vln3d.store.manifests import (
    ALL_SCANS,
    entry_from_record,
    full_locks_root,
    manifest_path,
    read_manifest,
    same_run,
    write_manifest,
)
from vln3d.store.transfer import TransferReport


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
    """The outcome of :func:`vln3d.pipeline.runner.run`: per-stage counts, failures with causes,
    changed manifests."""

    stages: list[StageSummary] = field(default_factory=list)
    failures: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    manifests_changed: list[str] = field(default_factory=list)
    dry: bool = False
    log: str = ""  # the run's log file (tracebacks of failures are there)
    remote: str = ""  # the remote cache read through (redacted), "" for none
    pulled: TransferReport | None = None  # what reading through fetched
    pushed: TransferReport | None = None  # what --push sent
    checked: list[str] = field(default_factory=list)  # run --check: "<verdict>: <unit> ..." per unit recomputed
    notes: list[str] = field(default_factory=list)  # what the settings mean for the results (an oracle in use)

    @property
    def ok(self) -> bool:
        return not self.failures and not self.skipped

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "dry": self.dry, "stages": [s.as_dict() for s in self.stages],
                "failures": [{"unit": a, "cause": c} for a, c in self.failures],
                "skipped": [{"unit": a, "cause": c} for a, c in self.skipped],
                "manifests_changed": self.manifests_changed, "log": self.log, "remote": self.remote,
                "pulled": self.pulled.as_dict() if self.pulled else None,
                "pushed": self.pushed.as_dict() if self.pushed else None, "checked": self.checked, "notes": self.notes}


def dry_summaries(plan: Plan) -> list[StageSummary]:
    """What a run of ``plan`` would do, per stage (a BLOCKED unit runs after its upstream)."""
    out = []
    for name in plan.order:
        units = plan.units[name]
        s = StageSummary(name, partitions=len(units), remote=plan.taken.get(name, 0))
        s.note = "" if units else "no partitions selected (--viewpoint selects part of a scan)"
        for u in units:
            s.cached += u.state is State.FRESH
            s.failed += u.state is State.ERROR
            s.ran += u.state not in (State.FRESH, State.ERROR)
        out.append(s)
    return out


class _Known(Mapping[str, Outputs]):
    """address -> outputs of every unit the run has so far: those planned FRESH (read from the plan
    when asked), then those its tasks computed or found."""

    def __init__(self, plan: Plan) -> None:
        self.plan, self.got = plan, {}

    def __setitem__(self, address: str, outputs: Outputs) -> None:
        self.got[address] = outputs

    def __getitem__(self, address: str) -> Outputs:
        got = self.got.get(address)
        if got is not None:
            return got
        stage, _, pid = address.partition("@")
        u = self.plan.unit(stage, pid)
        if u is None or u.state is not State.FRESH or u.outputs is None:
            raise KeyError(address)
        return u.outputs

    def __iter__(self) -> Iterator[str]:
        yield from self.got
        yield from (u.address for u in self.plan.all() if u.state is State.FRESH and u.address not in self.got)

    def __len__(self) -> int:
        return sum(1 for _ in self)


@dataclass
class _StageRun:
    stage: Stage
    summary: StageSummary
    units: tuple[Unit, ...]
    progress: Progress
    t0: float
    entries: dict[str, dict[str, Any]] = field(default_factory=dict)


class Tally:
    """One run's bookkeeping: each stage's counts, progress and manifest entries, filled from the
    results of tasks, whichever stage's task computed a unit; each unit to compute is counted once."""

    def __init__(self, engine: Engine, plan: Plan, manifests: ManifestCache, report: RunReport,
                 log: RunLog | None, out: TextIO, progress: bool, keep_going: bool) -> None:
        self.engine, self.plan, self.manifests, self.report, self.log = engine, plan, manifests, report, log
        self.out, self.progress, self.keep_going = out, progress, keep_going
        self.known = _Known(plan)  # what the run has: planned FRESH, then computed or found
        self.why: dict[str, str] = {}  # address -> why its outputs are not there (failed, was skipped)
        self.counted: set[str] = set()
        self.runs: dict[str, _StageRun] = {}
        self.open_: list[str] = []  # stages whose manifests are not written yet, in order
        self.computed: list[dict[str, Any]] = []  # the records of the units this run computed
        self.publishes_remotely = False  # the workers' records are on the remote: written here too

    @property
    def stopped(self) -> bool:
        """A unit failed and the run does not keep going: nothing more is run."""
        return bool(self.report.failures) and not self.keep_going

    def open(self, step: Open) -> None:
        """A stage begins: its summary, its log line, and the counts of what planning settled."""
        name, units = step.stage, self.plan.units[step.stage]
        summary = StageSummary(name, partitions=len(units), remote=self.plan.taken.get(name, 0))
        self.report.stages.append(summary)
        if not units:
            summary.note = "no partitions selected (--viewpoint selects part of a scan)"
            return
        stage = self.engine.pipeline.stage(name)
        if self.log is not None:
            states = Counter(u.state for u in units)
            self.log.write(f"{name} v{stage.version}: {len(units)} units ("
                           + ", ".join(f"{n} {k}" for k, n in sorted(states.items()))
                           + f"), params {self.engine.params_digests[name][:19]}..."
                           + (" (computed in its consumers' tasks)" if step.chained else ""))
        label = f"{name}*" if step.chained else name
        sr = _StageRun(stage, summary, units, Progress(label, len(units), self.out, enabled=self.progress,
                                                       live=not step.chained), time.monotonic())
        self.runs[name] = sr
        self.open_.append(name)
        for u in units:
            if u.state is State.FRESH:
                summary.cached += 1
            elif u.state is State.BLOCKED:
                summary.skipped += 1
                self.report.skipped.append((u.address, u.cause))
            elif u.state is State.ERROR:
                summary.failed += 1
                self._failure(u.address, u.cause)
        sr.progress.update(Tick.CACHED, summary.cached)
        sr.progress.update(Tick.FAILED, summary.failed + summary.skipped)

    def fold(self, r: Result) -> bool:
        """Count one chain's results (its head ``r`` and the units it computed first); True when one
        of the units it is counted for failed."""
        failed = False
        for res in (*r.chained, r):
            self._learn(res)
            unit = self.plan.unit(res.stage, res.partition.id)
            if unit is None or not unit.computes or res.address in self.counted:
                continue  # a unit its task only read, or one counted already
            self.counted.add(res.address)
            if res is not r and res.stage != r.stage:
                note = f"computed in the tasks of {r.stage} (same worker, no stage barrier)"
                self.runs[res.stage].summary.note = note
            failed |= self._count(res)
        return failed

    def _learn(self, res: Result) -> None:
        if res.status.done:
            self.known[res.address] = res.outputs
        elif res.address not in self.known:
            self.why[res.address] = "failed" if res.status is Status.FAILED else "was skipped"

    def _count(self, res: Result) -> bool:
        sr = self.runs[res.stage]
        s = sr.summary
        sr.progress.update(res.status.tick)
        if res.status is Status.FAILED:
            s.failed += 1
            self._failure(res.address, res.error, res.traceback)
            return True
        if res.status is Status.SKIPPED:
            if self.keep_going:  # without it the run stops at the failure: its dependents are not reached
                s.skipped += 1
                self.report.skipped.append((res.address, res.error))
            return False
        assert res.record is not None
        s.ran += res.status is Status.OK
        s.cached += res.status is Status.CACHED
        s.remote += res.via_remote
        if res.status is Status.OK:
            self.computed.append(res.record)
        if self.publishes_remotely:  # computed or found by a worker: on the remote
            self.engine.records.write(res.record)
        sr.entries[res.partition.id] = entry_from_record(res.record)
        return False

    def _failure(self, address: str, cause: str, tb: str = "") -> None:
        self.report.failures.append((address, cause))
        if self.log is not None:
            self.log.failure(address, cause, tb)

    def settle(self, name: str) -> None:
        """Finish a stage: write its manifests (what did run is recorded, also after a failure)."""
        if name not in self.open_:
            return
        sr = self.runs[name]
        self.open_.remove(name)
        sr.progress.close()
        s = sr.summary
        self._rerecord(sr)
        self.report.manifests_changed += write_manifests(self.engine, sr.stage, sr.units, sr.entries, self.manifests,
                                                         self.report.failures)
        if self.log is not None:
            self.log.write(f"{name}: ran {s.ran}, cached {s.cached}, failed {s.failed}, skipped {s.skipped} "
                           f"in {time.monotonic() - sr.t0:.1f} s")

    def _rerecord(self, sr: _StageRun) -> None:
        """Fresh units whose records name older code that the manifests vouch for (the current code
        made the same key with the same outputs: :func:`vln3d.pipeline.code.vouched`) are recorded
        again with the current code's digest, so a no-op run leaves the manifests as they are."""
        current = None
        for u in sr.units:
            if u.state is not State.FRESH or u.entry is None or u.partition.id in sr.entries:
                continue
            current = current or sr.stage.code_digest  # parsed from the code: never the cache's word
            if u.entry.get("code") == current or not vouched(u.entry, self.manifests.entry(u.stage, u.partition),
                                                             current):
                continue
            rec = self.engine.records.read(u.key or "")
            if rec is not None:
                self.engine.records.write({**rec, "code": current})
                sr.entries[u.partition.id] = entry_from_record({**rec, "code": current})

    def settle_all(self) -> None:
        for name in list(self.open_):
            self.settle(name)


def _valid_ids(engine: Engine, stage: Stage, scan: str) -> set[str]:
    if scan == ALL_SCANS:
        return {Partition().id}
    if stage.per == "scan":
        return {scan}
    return {Partition(scan, v).id for v in engine.universe.get(scan, ())}


def write_manifests(engine: Engine, stage: Stage, units: tuple[Unit, ...],
                    entries: dict[str, dict[str, Any]], cache: ManifestCache,
                    failures: list[tuple[str, str]] | None = None) -> list[str]:
    """Merge this run's entries into the stage's manifests (and this store's full locks), one scan
    at a time under a lock on the stage's manifest folder, re-reading what is on disk: a concurrent
    run on other viewpoints may have written it since this one planned. A manifest the machine
    cannot write (a full disk, a read-only folder) is a failure in ``failures`` naming it (its
    records are kept: the next run writes it), not the end of the run; without ``failures`` the
    OSError is raised."""
    changed = []
    for scan, group in sorted(group_by_scan(list(units)).items()):
        path = manifest_path(engine.manifests_root, stage.name, scan)
        try:
            with folder_lock(path.parent):
                cache.forget(stage.name, scan)
                if _merge_manifest(engine, stage, scan, group, entries, cache.get(stage.name, scan) or {}):
                    changed.append(str(Path(path)))
                cache.forget(stage.name, scan)
        except OSError as e:
            line = describe_os_error(e, str(path))
            if failures is None or line is None:
                raise
            failures.append((f"{stage.name}@{scan} (manifest)", f"{line}; its {len(group)} units' records are "
                             "kept: the next run writes the manifest"))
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
        if e is None:
            continue
        full_parts[u.partition.id] = e  # complete: from the run record (this store's truth)
        new, was = (e if full else portable_entry(e, port)), parts.get(u.partition.id)
        computed = u.partition.id in entries and u.state is not State.FRESH
        if computed or was is None or (was != new and not same_run(was, new)):
            parts[u.partition.id] = new  # a unit found, not made, keeps its entry's code line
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
