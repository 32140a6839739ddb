"""Planning: the cache key and state of every (stage, partition), without running anything.

One pass over the selected stages in topological order makes a :class:`Plan` (data). A unit's
input digests come from upstream units that are FRESH; the key follows; the unit is FRESH when
the store has a run record for that key, else its cause is found by comparing with the
manifest's last successful entry. A unit that reads what a unit to compute produces is pending:
it has no key yet (the worker or the driver computes it once that input exists: early cutoff).
Nothing calls back into the planner afterwards.
"""

from __future__ import annotations

import dataclasses
import gc
from collections import defaultdict
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vln3d import digests
from vln3d.errors import SourceError
from vln3d.pipeline.dag import relation
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.keys import cache_key, keyed_params, tree_digest
from vln3d.pipeline.stage import Partition, SourceContext, Stage
from vln3d.pipeline.states import State
from vln3d.pipeline.unit import Link, Outputs, Unit, address
from vln3d.store.codecs import missing_objects, unstored
from vln3d.store.maintenance import quarantine_dir
from vln3d.store.manifests import ALL_SCANS, MACHINE, entry_from_record, manifest_path, read_manifest
from vln3d.store.sources import SourceHashCache

if TYPE_CHECKING:
    from vln3d.pipeline.through import ReadThrough

__all__ = ["ManifestCache", "Plan", "Planner", "Unit", "group_by_scan", "plan_units", "planned_record"]


def manifest_scan(p: Partition) -> str:
    return p.scan if p.scan is not None else ALL_SCANS


class ManifestCache:
    """Manifests read once per (stage, scan) during a run or status query."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._docs: dict[tuple[str, str], dict[str, Any] | None] = {}

    def get(self, stage: str, scan: str) -> dict[str, Any] | None:
        k = (stage, scan)
        if k not in self._docs:
            self._docs[k] = read_manifest(manifest_path(self.root, stage, scan))
        return self._docs[k]

    def entry(self, stage: str, p: Partition) -> dict[str, Any] | None:
        doc = self.get(stage, manifest_scan(p))
        return None if doc is None else doc.get("partitions", {}).get(p.id)

    def forget(self, stage: str, scan: str) -> None:
        self._docs.pop((stage, scan), None)


@dataclass(frozen=True)
class Plan:
    """Every planned unit of a run, a status query or a transfer: data, read (never changed) by
    the schedule, the tally and the commands. ``taken``: per stage, the units read through from
    the remote while planning."""

    order: tuple[str, ...]  # the planned stages, in topological order
    units: Mapping[str, tuple[Unit, ...]]
    taken: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        index = {(u.stage, u.partition.id): u for us in self.units.values() for u in us}
        object.__setattr__(self, "_index", index)

    def unit(self, stage: str, pid: str) -> Unit | None:
        """The planned unit ``stage@pid`` (None when it is not planned)."""
        return self._index.get((stage, pid))  # type: ignore[attr-defined]

    def all(self) -> Iterator[Unit]:
        for name in self.order:
            yield from self.units[name]


@dataclass
class _Draft:
    """What planning has settled so far: the outputs of FRESH units, the units to compute."""

    available: dict[tuple[str, str], Outputs] = field(default_factory=dict)
    computing: set[tuple[str, str]] = field(default_factory=set)
    # units whose record is here but not their objects (a stage planned lazily): their recorded
    # outputs give their consumers' keys; one a consumer to compute must read is ``wanted``
    elsewhere: dict[tuple[str, str], Outputs] = field(default_factory=dict)
    wanted: set[tuple[str, str]] = field(default_factory=set)

    def add(self, u: Unit, lazy: bool = False) -> None:
        if u.state is State.FRESH:
            assert u.outputs is not None
            self.available[(u.stage, u.partition.id)] = u.outputs
        elif lazy and u.recorded is not None:
            self.elsewhere[(u.stage, u.partition.id)] = u.recorded
        elif u.computes:
            self.computing.add((u.stage, u.partition.id))

    def want(self, keys: list[tuple[str, str]]) -> None:
        """Those units are to be computed after all: a consumer to compute reads them."""
        for k in keys:
            self.elsewhere.pop(k, None)
            self.wanted.add(k)
            self.computing.add(k)


def _wanted_closure(units: Mapping[str, tuple[Unit, ...]], wanted: set[tuple[str, str]]) -> set[tuple[str, str]]:
    """``wanted`` and, transitively, the units they read that are only recorded here (a unit that
    is computed needs its inputs' objects, so those are made first)."""
    index = {(u.stage, u.partition.id): u for us in units.values() for u in us}
    out, todo = set(wanted), list(wanted)
    while todo:
        u = index.get(todo.pop())
        for link in u.links.values() if u is not None else ():
            for pid in link.partitions:
                p = index.get((link.stage, pid))
                if p is not None and p.recorded is not None and (link.stage, pid) not in out:
                    out.add((link.stage, pid))
                    todo.append((link.stage, pid))
    return out


class Planner:
    """Plans the units of the selected stages and what they need, in one pass, running nothing."""

    def __init__(self, engine: Engine, manifests: ManifestCache | None = None, *,
                 through: ReadThrough | None = None) -> None:
        self.engine = engine
        self.through = through  # a remote cache read through: units found there are taken, not computed
        self.manifests = manifests or ManifestCache(engine.manifests_root)
        self._sources: SourceHashCache | None = None

    def close(self) -> None:
        """Save the source-digest cache and let the collector see what planning froze."""
        if self._sources is not None:
            self._sources.close()
            self._sources = None
        gc.unfreeze()

    def __enter__(self) -> Planner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def plan(self, stages: Collection[str], force: Collection[str] = (), lazy: bool | None = None) -> Plan:
        """The plan of ``stages`` and every stage they need; ``force``: stages recomputed although
        fresh. A unit whose input is computed in this run is pending: no key yet.

        A unit whose record is here but whose objects are not (``pipeline pull --stage`` leaves
        what it does not fetch on the remote) is MISSING; in a *lazy* stage its recorded outputs
        still give its consumers' keys, so a consumer whose own record is here is FRESH, and the
        unit is computed only if a consumer that is computed reads it (else it is ``parked``).
        ``lazy``: None (a run) makes the stages only needed lazy, not ``stages`` themselves (what
        the user asked for is made here); True (status, the read side) makes every stage lazy."""
        pipe = self.engine.pipeline
        needed = pipe.ancestors(list(stages))
        lazy_stages = set(needed) if lazy else set(needed) - set(stages)
        draft, units = _Draft(), {}
        # Planning allocates many small long-lived dicts and no cycles; the cyclic collector
        # would rescan all of them again and again (quadratic in partitions), so pause it.
        enabled = gc.isenabled()
        gc.disable()
        try:
            for stage in pipe.order:
                if stage.name in needed:
                    units[stage.name] = tuple(self._plan_stage(stage, stage.name in force, draft,
                                                               stage.name in lazy_stages))
            wanted = _wanted_closure(units, draft.wanted)
            for name in lazy_stages & set(units):
                units[name] = tuple(dataclasses.replace(u, parked=True) if u.recorded is not None
                                    and (u.stage, u.partition.id) not in wanted else u for u in units[name])
        finally:
            gc.freeze()  # what planning keeps is long-lived: spare later collections rescanning it
            if enabled:
                gc.enable()
        taken = dict(self.through.taken) if self.through is not None else {}
        return Plan(tuple(units), units, taken)

    def _plan_stage(self, stage: Stage, force: bool, draft: _Draft, lazy: bool = False) -> list[Unit]:
        pd = self.engine.params_digests[stage.name]
        links = self._links(stage)
        parts = self.engine.partitions(stage)
        units = [self._plan_unit(stage, part, pd, force, links, draft, lazy) for part in parts]
        if self.through is not None and not force:
            taken = self.through.find(units)
            units = [self._plan_unit(stage, part, pd, force, links, draft, lazy) if u.address in taken else u
                     for u, part in zip(units, parts, strict=True)]  # its record is readable now: FRESH
        for u in units:
            draft.add(u, lazy)
        return units

    def _links(self, stage: Stage) -> list[tuple[str, Stage, str, str]]:
        """(argument, producer, output, relation) of each input, resolved once per stage."""
        pipe = self.engine.pipeline
        return [(arg, pipe.by_name[inp.stage], inp.output, relation(stage, pipe.by_name[inp.stage]))
                for arg, inp in stage.inputs.items()]

    def _plan_unit(self, stage: Stage, part: Partition, pd: str, force: bool,
                   links: list[tuple[str, Stage, str, str]], draft: _Draft, lazy: bool = False) -> Unit:
        # the fields are gathered first and the unit made once (a no-op plan makes one per unit)
        f: dict[str, Any] = {"stage": stage.name, "partition": part, "state": State.MISSING,
                             "params": self.engine.params[stage.name], "params_digest": pd,
                             "transient": self.engine.transient_outputs(stage), "force": force}
        linked, inputs, digests, waits, via = {}, {}, {}, "", []
        for arg, producer, output, rel in links:
            kids = self.engine.children(part, producer) if rel == "finer" else \
                [part if rel == "same" else _coarsen(part, producer.per)]
            link = linked[arg] = Link(producer.name, output, tuple(c.id for c in kids), rel == "finer")
            got = {}
            for pid in link.partitions:
                out = draft.available.get((producer.name, pid))
                if out is None and (producer.name, pid) in draft.elsewhere:
                    out = draft.elsewhere[(producer.name, pid)]
                    via.append((producer.name, pid))
                if out is not None:
                    got[pid] = out[output]
                elif (producer.name, pid) in draft.computing:
                    waits = waits or f"{producer.name}@{pid}"
                else:
                    upstream = f"{producer.name}@{pid}"
                    return Unit(**{**f, "state": State.BLOCKED, "blocked_by": upstream, "waits_on": waits,
                                   "cause": f"inputs: {upstream} is not available"})
            if len(got) == len(link.partitions):
                inputs[arg] = got if link.finer else got[link.partitions[0]]
                digests[arg] = tree_digest({k: m["digest"] for k, m in got.items()}) if link.finer \
                    else got[link.partitions[0]]["digest"]
        f.update(links=linked, inputs=inputs, input_digests=digests, waits_on=waits)
        if stage.sources:
            try:
                f.update(self._sources_of(stage, part))
            except SourceError as e:
                return Unit(**{**f, "state": State.ERROR, "cause": f"{address(stage.name, part)}: {e}"})
        entry = self.manifests.entry(stage.name, part)
        if len(inputs) < len(linked):  # pending: its key is known once what it reads is computed, in this run
            return Unit(**{**f, "state": State.STALE if entry is not None else State.MISSING,
                           "cause": f"inputs: {waits} is computed first in this run"})
        f["key"] = cache_key(stage.name, stage.version, part.id, pd, digests, f.get("source_digests", {}))
        found = None if force else self._from_record(f["key"], f["transient"], entry)
        elsewhere = found is not None and "recorded" in found and lazy  # itself only recorded here
        if via and not elsewhere and (found is None or found.get("state") is not State.FRESH):
            draft.want(via)  # it is computed, so it reads those objects: they are made first
            return self._plan_unit(stage, part, pd, force, links, draft, lazy)
        if found is not None:
            return Unit(**{**f, **found})
        unit = Unit(**f)
        state, cause = self._cause(stage, unit, entry, force)
        return dataclasses.replace(unit, state=state, cause=cause)

    def _from_record(self, key: str, transient: tuple[str, ...], entry: dict[str, Any] | None
                     ) -> dict[str, Any] | None:
        """The fields of a unit FRESH from its run record (here, or read through from the remote);
        MISSING with a cause when the record is there but its outputs are not; None without one."""
        rec = self.engine.records.read(key)
        if rec is None and self.through is not None:
            rec = self.through.record(key)
        if rec is None:
            return None
        gone = missing_objects(self.engine.objects, rec)
        if not gone and set(unstored(rec)) - set(transient):
            return {"cause": f"outputs not kept ({', '.join(unstored(rec))}: transient); "
                             "a run with them kept recomputes and stores them"}
        if gone:
            return {"cause": (f"objects of its run record are gone from the store ({', '.join(gone)}): deleted, "
                              "set aside by `pipeline verify`, or left on a remote cache by `pipeline pull` "
                              "(give it: --remote); a run recomputes it when it needs them"),
                    "recorded": rec["outputs"]}
        return {"state": State.FRESH, "outputs": rec["outputs"], "entry": entry_from_record(rec),
                "unpublished": unstored(rec)}

    def _sources_of(self, stage: Stage, part: Partition) -> dict[str, Any]:
        """A unit's sources resolved: their files, digests and the file status hashed (its fields)."""
        if self._sources is None:
            self._sources = self.engine.source_cache()
        ctx = SourceContext(self.engine.root, self.engine.dataset_params)
        params = self.engine.params[stage.name]
        sources, digests, stats = {}, {}, {}
        for name, src in stage.sources.items():
            files = src.resolve(part, params, ctx)
            sources[name] = {f: str(path) for f, path in files.items()}
            if files:  # a source with no files (an option not in use) is not part of the key
                each = {}
                for f, path in sorted(files.items()):
                    each[f], stats[str(path)] = self._sources.digest_and_stat(Path(path))
                digests[name] = tree_digest(each)
        return {"sources": sources, "source_digests": digests, "source_stats": stats}

    def _cause(self, stage: Stage, unit: Unit, entry: dict[str, Any] | None, force: bool) -> tuple[State, str]:
        if force:
            return State.STALE, "forced"
        if entry is None:
            return State.MISSING, "never run"
        causes = []
        if entry.get("version") != stage.version:
            causes.append(f"version {entry.get('version')} -> {stage.version}")
        if entry.get("params") != self.engine.params_digests[stage.name]:
            causes.append("params: " + ", ".join(self._changed_params(stage, unit, entry)))
        old_inputs = entry.get("inputs", {})
        changed = sorted(k for k in set(unit.input_digests) | set(old_inputs)
                         if old_inputs.get(k) != MACHINE and unit.input_digests.get(k) != old_inputs.get(k))
        if changed:
            causes.append("inputs: " + ", ".join(changed))
        changed = sorted(k for k in set(unit.source_digests) | set(entry.get("sources", {}))
                         if unit.source_digests.get(k) != entry.get("sources", {}).get(k))
        if changed:
            causes.append("sources: " + ", ".join(changed))
        if not causes:
            return State.MISSING, self._set_aside(unit.key) or "not in this store"
        return State.STALE, "; ".join(causes)

    def _set_aside(self, key: str | None) -> str:
        """Why `pipeline verify` set this key's record aside ("" when it did not): status says so."""
        if not key:
            return ""
        why = quarantine_dir(self.engine.store_root) / "runs" / f"{digests.hex_of(key)}.why"
        try:
            text = why.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError):
            return ""
        return f"set aside by `pipeline verify` ({text[:160]}): the next run recomputes it"

    def _changed_params(self, stage: Stage, unit: Unit, entry: dict[str, Any]) -> list[str]:
        doc = self.manifests.get(stage.name, manifest_scan(unit.partition)) or {}
        old = doc.get("params", {}).get(entry.get("params"))
        if old is None:
            return ["(previous values unknown)"]
        new = keyed_params(self.engine.params[stage.name], stage.name)
        return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k)) or ["(same values)"]


def plan_units(engine: Engine, stage_name: str) -> list[Unit]:
    """The planned units of one stage for the current config and store (planning what it needs)."""
    with Planner(engine) as planner:
        return list(planner.plan([stage_name], lazy=True).units[stage_name])


def planned_record(engine: Engine, stage_name: str, part: Partition) -> dict[str, Any] | None:
    """The run record of ``stage@part`` for the current config and store, found by planning the
    stage and what it needs (a manifest whose key reads machine-dependent cannot name it)."""
    unit = next((u for u in plan_units(engine, stage_name) if u.partition.id == part.id), None)
    if unit is None or unit.state is not State.FRESH or unit.key is None:
        return None
    return engine.records.read(unit.key)


def _coarsen(part: Partition, per: str) -> Partition:
    return Partition(part.scan) if per == "scan" else Partition()


def group_by_scan(units: list[Unit]) -> dict[str, list[Unit]]:
    out: dict[str, list[Unit]] = defaultdict(list)
    for u in units:
        out[manifest_scan(u.partition)].append(u)
    return out
