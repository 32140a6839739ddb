"""``pipeline push`` / ``pipeline pull``: a store's fresh units to and from its remote cache.

Both plan the selected stages and what they need, as ``pipeline run`` would, so they move
exactly the units of the current config. ``push --stage S`` sends the objects and run records
of S's fresh units and of everything S was made from (another machine can then plan S's
consumers without computing anything); ``pull --stage S`` fetches S's objects and records, and
only the records of what S was made from (``pull --stage encode`` brings F_sem, not the point
clouds or label maps: those stay on the remote, reachable, and count as there). Objects move
first and are hashed on the way in; a record follows only when every object it names made it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from vln3d.errors import Vln3dError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.plan import Planner
from vln3d.pipeline.schedule import Task
from vln3d.pipeline.states import Direction, State
from vln3d.pipeline.through import ReadThrough
from vln3d.pipeline.unit import Unit
from vln3d.store.codecs import object_refs, published_refs
from vln3d.store.lease import run_lease
from vln3d.store.remote_cache import RemoteCache
from vln3d.store.remote_lease import remote_lease
from vln3d.store.transfer import Ref, TransferReport, transfer, transfer_records


@dataclass
class SyncReport:
    """A push or pull: the transfer's counts, and the units that could not take part (not fresh)."""

    transfer: TransferReport
    units: int = 0
    not_fresh: list[str] = field(default_factory=list)
    manifests_changed: list[str] = field(default_factory=list)  # pull: the manifests it wrote

    @property
    def ok(self) -> bool:
        return self.transfer.ok

    def as_dict(self) -> dict[str, Any]:
        return {**self.transfer.as_dict(), "units": self.units, "not_fresh": self.not_fresh,
                "manifests_changed": self.manifests_changed}


def need_remote(engine: Engine, command: str) -> RemoteCache:
    if engine.remote is None:
        raise Vln3dError(f"{command} needs a remote: --remote URL, or remote.url in the config "
                         "(a folder, s3://bucket/prefix; docs/remote.md)")
    return engine.remote


def _plan(engine: Engine, stages: Sequence[str], through: ReadThrough | None) -> tuple[set[str], dict[str, list[Unit]]]:
    pipe = engine.pipeline
    targets = list(stages) or [s.name for s in pipe.stages]
    for t in targets:
        pipe.stage(t)
    with Planner(engine, through=through) as planner:
        plan = planner.plan(targets, lazy=True)
    return set(targets), {name: list(plan.units[name]) for name in plan.order}


def _record(engine: Engine, u: Unit, through: ReadThrough | None = None) -> dict[str, Any] | None:
    rec = engine.records.read(u.key or "")
    return rec if rec is not None or through is None else through.record(u.key or "")


def push(engine: Engine, stages: Sequence[str] = (), *, progress: bool = True,
         stream: TextIO | None = None) -> SyncReport:
    """Send the fresh units of ``stages`` (default: all) and of what they need to the remote."""
    need_remote(engine, "pipeline push")
    _, planned = _plan(engine, stages, None)
    recs, not_fresh = [], []
    for units in planned.values():
        for u in units:
            rec = _record(engine, u) if u.state is State.FRESH else None
            if rec is not None:
                recs.append(rec)
            else:
                not_fresh.append(f"{u.address}: {u.cause or u.state}")
    return SyncReport(push_records(engine, recs, progress=progress, stream=stream), len(recs), not_fresh)


def push_records(engine: Engine, recs: Iterable[dict[str, Any]], *, progress: bool = True,
                 stream: TextIO | None = None) -> TransferReport:
    """Send these run records' objects (those that are here), then the records whose objects all made it."""
    remote = need_remote(engine, "pushing")
    recs = list(recs)
    local = {r for rec in recs for r in published_refs(rec) if engine.objects.has(*r)}
    with remote_lease(remote, "push", against="gc"):  # `pipeline gc --remote` waits for it
        rep, bad = transfer(engine.objects, remote, local, progress=progress, stream=stream)
        ready = [rec["key"] for rec in recs
                 if all((r in local and r not in bad) or remote.holds(*r) for r in published_refs(rec))]
        for rec in recs:
            if rec["key"] not in ready:
                rep.failed.append(f"{rec['stage']}@{rec['partition']}: its run record was not sent (some of its "
                                  "objects are neither here nor on the remote)")
        transfer_records(engine.records, remote, ready, rep)
    return rep


def pull(engine: Engine, stages: Sequence[str] = (), *, progress: bool = True,
         stream: TextIO | None = None) -> SyncReport:
    """Fetch the units of ``stages`` (default: all) from the remote, and the records of what they need
    (under the store's run lease: `pipeline gc` waits, as for a run, while objects come before records)."""
    remote = need_remote(engine, "pipeline pull")
    if remote.counts() == (0, 0, 0):  # a mistyped URL, or nothing pushed yet: say so, not "0 fetched"
        raise Vln3dError(f"remote {remote.where} holds nothing (no objects, no run records): check the URL, "
                         "or push to it first")
    with run_lease(engine.store_root):
        return _pull(engine, stages, progress, stream)


def _pull(engine: Engine, stages: Sequence[str], progress: bool, stream: TextIO | None) -> SyncReport:
    remote = need_remote(engine, "pipeline pull")
    through = ReadThrough(engine, pull_objects=False)
    targets, planned = _plan(engine, stages, through)
    rep = TransferReport(Direction.PULL, remote.where)
    rep.failed += through.report.failed
    want: list[dict[str, Any]] = []
    ancestors: list[dict[str, Any]] = []
    not_fresh = []
    for name, units in planned.items():
        for u in units:
            rec = _record(engine, u, through) if u.state is State.FRESH else None
            if rec is None:
                not_fresh.append(f"{u.address}: {u.cause or u.state}")
            else:
                (want if name in targets else ancestors).append(rec)
    refs = {r for rec in want for r in published_refs(rec)}
    objs, bad = transfer(remote, engine.objects, refs, progress=progress, stream=stream)
    rep.add(objs)
    ready = {rec["key"]: rec for rec in ancestors}
    for rec in want:
        if set(published_refs(rec)) & bad:
            rep.failed.append(f"{rec['stage']}@{rec['partition']}: not pulled (an object of it did not come)")
        else:
            ready[rec["key"]] = rec

    transfer_records(remote, engine.records, ready, rep, records=ready)  # checked when read: written as read
    report = SyncReport(rep, len(want) + len(ancestors), not_fresh)
    report.manifests_changed = _write_manifests(engine, targets)
    return report


def _write_manifests(engine: Engine, stages: set[str]) -> list[str]:
    """The manifests of the pulled stages, from the records now here (planned lazily: what was
    left on the remote gives its consumers' keys), so `status`, `export` and FeatureStore read
    the pulled units as a run's."""
    from vln3d.pipeline.tally import write_manifests

    with Planner(engine) as planner:
        plan = planner.plan(sorted(stages), lazy=True)
    changed = []
    for name in plan.order:
        if name in stages:
            fresh = tuple(u for u in plan.units[name] if u.state is State.FRESH)
            if fresh:
                changed += write_manifests(engine, engine.pipeline.stage(name), fresh, {}, planner.manifests)
    return changed


def input_refs(tasks: Iterable[Task]) -> set[Ref]:
    """The objects the ``tasks`` read from the store (their chains' inputs too; not the outputs an
    earlier step of the same chain holds in memory or recomputes)."""
    out: set[Ref] = set()
    for t in tasks:
        for chain in t.chains():
            steps = {u.address: u for u in chain.steps}
            for u in chain.steps:
                for arg, meta in u.inputs.items():
                    link = u.links.get(arg)
                    src = steps.get(link.sources()[0]) if link is not None and not link.finer else None
                    if src is not None and link is not None and link.output in src.unkept():
                        continue
                    for m in ([meta] if "kind" in meta else meta.values()):
                        out.update(object_refs(m))
    return out


def on_remote(engine: Engine, u: Unit, through: ReadThrough | None = None) -> bool:
    """Whether the remote holds ``u``'s current key: its record and every object it published."""
    remote = engine.remote
    if remote is None or not u.key or not remote.has_record(u.key):
        return False
    rec = _record(engine, u, through)
    return rec is not None and all(remote.holds(*r) for r in published_refs(rec))
