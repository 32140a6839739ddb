"""Planning: the cache key and state of every (stage, partition), without running anything.

For each unit, input digests come from upstream units that are available (fresh or just
computed); the key follows; the unit is FRESH when the store has a run record for that key.
Otherwise its cause is found by comparing with the manifest's last successful entry.
"""

from __future__ import annotations

import dataclasses
import gc
from collections import defaultdict
from collections.abc import Collection
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vln3d.errors import SourceError
from vln3d.pipeline.dag import relation
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.keys import cache_key, keyed_params, tree_digest
from vln3d.pipeline.stage import Partition, SourceContext, Stage
from vln3d.pipeline.states import State
from vln3d.pipeline.unit import Outputs, Unit, address
from vln3d.store.codecs import missing_objects, unstored
from vln3d.store.manifests import ALL_SCANS, MACHINE, entry_from_record, manifest_path, read_manifest
from vln3d.store.sources import SourceHashCache

if TYPE_CHECKING:
    from vln3d.pipeline.through import ReadThrough

__all__ = ["ManifestCache", "Planner", "Unit", "group_by_scan", "plan_units", "planned_record"]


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


class Planner:
    """Computes units stage by stage; ``available`` holds outputs of units usable downstream."""

    def __init__(self, engine: Engine, manifests: ManifestCache | None = None, *,
                 chain: Collection[str] = (), through: ReadThrough | None = None) -> None:
        self.engine = engine
        self.through = through  # a remote cache read through: units found there are taken, not computed
        self.manifests = manifests or ManifestCache(engine.manifests_root)
        self.available: dict[tuple[str, str], Outputs] = {}
        self._sources: SourceHashCache | None = None
        # Stages whose units that must be computed are deferred: computed in the task of their
        # consumer of the same partition (a chain), not on their own; (stage, pid) -> unit.
        self.chain = set(chain)
        self.deferred: dict[tuple[str, str], Unit] = {}
        self.fresh: dict[tuple[str, str], Unit] = {}  # planned FRESH units (recomputed for a transient value)
        self.unstored: dict[tuple[str, str], tuple[str, ...]] = {}  # FRESH units' outputs not published
        # (stage, pid) -> the inputs it reads from unpublished outputs: (arg, stage, pid, output)
        self.needs: dict[tuple[str, str], list[tuple[str, str, str, str]]] = {}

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

    def plan_stage(self, stage: Stage, force: bool = False) -> list[Unit]:
        pd = self.engine.params_digests[stage.name]
        # Planning allocates many small long-lived dicts and no cycles; the cyclic collector
        # would rescan all of them again and again (quadratic in partitions), so pause it.
        enabled = gc.isenabled()
        gc.disable()
        try:
            links = self._links(stage)
            parts = self.engine.partitions(stage)
            units = [self._plan_unit(stage, part, pd, force, links) for part in parts]
            if self.through is not None and not force:
                taken = self.through.find(units)
                for i, u in enumerate(units):
                    if u.address in taken:  # its record is readable now: planned again, FRESH
                        self.deferred.pop((stage.name, u.partition.id), None)
                        self.needs.pop((stage.name, u.partition.id), None)
                        units[i] = self._plan_unit(stage, parts[i], pd, force, links)
            return units
        finally:
            gc.freeze()  # what planning keeps is long-lived: spare later collections rescanning it
            if enabled:
                gc.enable()

    def _links(self, stage: Stage) -> list[tuple[str, Stage, str, str]]:
        """(argument, producer, output, relation) of each input, resolved once per stage."""
        pipe = self.engine.pipeline
        return [(arg, pipe.by_name[inp.stage], inp.output, relation(stage, pipe.by_name[inp.stage]))
                for arg, inp in stage.inputs.items()]

    def _plan_unit(self, stage: Stage, part: Partition, pd: str, force: bool,
                   links: list[tuple[str, Stage, str, str]]) -> Unit:
        unit = Unit(stage.name, part, State.MISSING, params=self.engine.params[stage.name], params_digest=pd,
                    transient=self.engine.transient_outputs(stage))
        needs: list[tuple[str, str, str, str]] = []
        for arg, producer, output, rel in links:
            if rel == "finer":
                metas = {}
                for child in self.engine.children(part, producer):
                    got = self.available.get((producer.name, child.id))
                    if got is None:
                        return self._blocked(unit, address(producer.name, child))
                    metas[child.id] = got[output]
                unit.inputs[arg] = metas
                unit.input_digests[arg] = tree_digest({k: m["digest"] for k, m in metas.items()})
                continue
            up = part if rel == "same" else _coarsen(part, producer.per)
            got = self.available.get((producer.name, up.id))
            if got is None:
                dep = self.deferred.get((producer.name, up.id)) if rel == "same" else None
                if dep is None:
                    return self._blocked(unit, address(producer.name, up))
                _chain(unit, dep)  # computed first in this unit's task; its digest gives our key there
                unit.pending[arg] = (producer.name, output)
                continue
            unit.inputs[arg] = got[output]
            unit.input_digests[arg] = got[output]["digest"]
            if output in self.unstored.get((producer.name, up.id), ()):
                needs.append((arg, producer.name, up.id, output))
        if needs:
            self.needs[(stage.name, part.id)] = needs
        if stage.sources:
            try:
                self._resolve_sources(stage, part, unit)
            except SourceError as e:
                unit.state, unit.cause = State.ERROR, f"{unit.address}: {e}"
                return unit
        if unit.pending:
            return self._defer(stage, unit, force)
        unit.key = cache_key(stage.name, stage.version, part.id, pd, unit.input_digests,
                             unit.source_digests)
        entry = self.manifests.entry(stage.name, part)
        if not force:  # the run record is the truth; the manifest only explains a change
            rec = self.engine.records.read(unit.key)
            if rec is None and self.through is not None:
                rec = self.through.record(unit.key)
            if rec is not None:
                gone = missing_objects(self.engine.objects, rec)
                if not gone and set(unstored(rec)) - set(unit.transient):
                    unit.state = State.MISSING
                    unit.cause = (f"outputs not kept ({', '.join(unstored(rec))}: transient); "
                                  "a run with them kept recomputes and stores them")
                elif gone:
                    unit.state = State.MISSING
                    unit.cause = (f"objects of its run record are gone from the store ({', '.join(gone)}): deleted, "
                                  "set aside by `pipeline verify`, or left on a remote cache by `pipeline pull` "
                                  "(give it: --remote); a run recomputes it")
                else:
                    unit.state, unit.outputs, unit.entry = State.FRESH, rec["outputs"], entry_from_record(rec)
                    self.available[(stage.name, part.id)] = rec["outputs"]
                    self.fresh[(stage.name, part.id)] = unit
                    if unstored(rec):
                        self.unstored[(stage.name, part.id)] = unstored(rec)
                    return unit
        unit.force = force
        if unit.state is not State.MISSING or not unit.cause:
            unit.state, unit.cause = self._cause(stage, unit, entry, force)
        for arg, pstage, pid, output in needs:  # unpublished inputs: recomputed in its task first
            _chain(unit, self.fetchable(pstage, pid))
            unit.pending[arg] = (pstage, output)
        return self._defer(stage, unit, force)

    def _defer(self, stage: Stage, unit: Unit, force: bool) -> Unit:
        """A unit to compute: deferred into a consumer's task when its stage chains, else a task."""
        if unit.pending and unit.key is None:
            has_entry = self.manifests.entry(stage.name, unit.partition) is not None
            unit.state = State.STALE if has_entry else State.MISSING
            unit.cause = "inputs: computed first in the same task (" + ", ".join(u.address for u in unit.upstream) + ")"
            unit.force = force
        if stage.name in self.chain:
            self.deferred[(stage.name, unit.partition.id)] = unit
        return unit

    def computed(self, unit: Unit, key: str, outputs: Outputs, unpublished: tuple[str, ...]) -> None:
        """A unit a task computed (or found): its outputs available downstream; when some were not
        published, it is kept as a FRESH unit that a consumer's task can recompute. Results come
        upstream first, so the outputs its pending inputs came from are available already."""
        where = (unit.stage, unit.partition.id)
        self.available[where] = outputs
        self.deferred.pop(where, None)
        if not unpublished:
            return
        done = dataclasses.replace(unit, key=key, state=State.FRESH, upstream=[], pending={}, inputs=dict(unit.inputs),
                                   input_digests=dict(unit.input_digests))
        needs = []
        for arg, (pstage, output) in unit.pending.items():
            meta = self.available[(pstage, unit.partition.id)][output]
            done.inputs[arg], done.input_digests[arg] = meta, meta["digest"]
            if output in self.unstored.get((pstage, unit.partition.id), ()):
                needs.append((arg, pstage, unit.partition.id, output))
        self.fresh[where], self.unstored[where], self.needs[where] = done, unpublished, needs

    def replan(self, unit: Unit) -> Unit:
        """A deferred unit as a task of its own (its chain was lost with its worker): its pending
        inputs taken from what is available now; BLOCKED when one is not."""
        stage = self.engine.pipeline.stage(unit.stage)
        u = dataclasses.replace(unit, upstream=[], pending={}, inputs=dict(unit.inputs),
                                input_digests=dict(unit.input_digests))
        for arg, (pstage, output) in unit.pending.items():
            where = (pstage, unit.partition.id)
            got = self.available.get(where)
            if got is None:
                return self._blocked(u, address(pstage, unit.partition))
            u.inputs[arg], u.input_digests[arg] = got[output], got[output]["digest"]
            if output in self.unstored.get(where, ()):
                _chain(u, self.fetchable(*where))
                u.pending[arg] = (pstage, output)
        u.key = cache_key(stage.name, stage.version, u.partition.id, u.params_digest, u.input_digests,
                          u.source_digests)
        return u

    def fetchable(self, stage: str, pid: str) -> Unit:
        """A FRESH unit as a step of a task that needs its unpublished outputs: the worker finds its
        record and recomputes the values (and, first, those of its own unpublished inputs)."""
        planned = self.fresh[(stage, pid)]
        unit = dataclasses.replace(planned, upstream=[], pending={}, inputs=dict(planned.inputs),
                                   input_digests=dict(planned.input_digests))
        for arg, pstage, ppid, output in self.needs.get((stage, pid), ()):
            _chain(unit, self.fetchable(pstage, ppid))
            unit.pending[arg] = (pstage, output)
        return unit

    def _blocked(self, unit: Unit, upstream: str) -> Unit:
        unit.state, unit.blocked_by, unit.cause = State.BLOCKED, upstream, f"inputs: {upstream} is not available"
        return unit

    def _resolve_sources(self, stage: Stage, part: Partition, unit: Unit) -> None:
        if self._sources is None:
            self._sources = self.engine.source_cache()
        ctx = SourceContext(self.engine.root, self.engine.dataset_params)
        params = self.engine.params[stage.name]
        for name, src in stage.sources.items():
            files = src.resolve(part, params, ctx)
            unit.sources[name] = {f: str(path) for f, path in files.items()}
            if files:  # a source with no files (an option not in use) is not part of the key
                digests = {}
                for f, path in sorted(files.items()):
                    digests[f], unit.source_stats[str(path)] = self._sources.digest_and_stat(Path(path))
                unit.source_digests[name] = tree_digest(digests)

    def _cause(self, stage: Stage, unit: Unit, entry: dict[str, Any] | None, force: bool) -> tuple[str, str]:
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
            return State.MISSING, "not in this store"
        return State.STALE, "; ".join(causes)

    def _changed_params(self, stage: Stage, unit: Unit, entry: dict[str, Any]) -> list[str]:
        doc = self.manifests.get(stage.name, manifest_scan(unit.partition)) or {}
        old = doc.get("params", {}).get(entry.get("params"))
        if old is None:
            return ["(previous values unknown)"]
        new = keyed_params(self.engine.params[stage.name], stage.name)
        return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k)) or ["(same values)"]


def plan_units(engine: Engine, stage_name: str) -> list[Unit]:
    """The planned units of one stage for the current config and store (planning what it needs)."""
    need = engine.pipeline.ancestors([stage_name])
    planner = Planner(engine)
    units: list[Unit] = []
    try:
        for stage in engine.pipeline.order:
            if stage.name in need:
                units = planner.plan_stage(stage)
    finally:
        planner.close()
    return units


def planned_record(engine: Engine, stage_name: str, part: Partition) -> dict[str, Any] | None:
    """The run record of ``stage@part`` for the current config and store, found by planning the
    stage and what it needs (a manifest whose key reads machine-dependent cannot name it)."""
    unit = next((u for u in plan_units(engine, stage_name) if u.partition.id == part.id), None)
    if unit is None or unit.state is not State.FRESH or unit.key is None:
        return None
    return engine.records.read(unit.key)


def _chain(unit: Unit, dep: Unit) -> None:
    """Put ``dep`` (and what its own task computes first) before ``unit`` in ``unit``'s task."""
    have = {u.address for u in unit.upstream}
    for u in (*dep.upstream, dep):
        if u.address not in have:
            unit.upstream.append(u)
            have.add(u.address)


def _coarsen(part: Partition, per: str) -> Partition:
    return Partition(part.scan) if per == "scan" else Partition()


def group_by_scan(units: list[Unit]) -> dict[str, list[Unit]]:
    out: dict[str, list[Unit]] = defaultdict(list)
    for u in units:
        out[manifest_scan(u.partition)].append(u)
    return out
