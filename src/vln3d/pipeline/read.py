"""The read side of the store: a unit's run record and outputs by address, a stage's units as the
manifests name them, and the feature store built on them. Everything that reads results (the
CLI's inspect and export, ablate, the studies, notebooks, tests) goes through here::

    from vln3d.pipeline import Engine, outputs
    f_sem = outputs(engine, "encode@17DRP5sb8fy")["features"]   # (N, 16, 2048) float16 memmap
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.errors import Vln3dError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.plan import Planner, plan_units, planned_record
from vln3d.pipeline.schedule import alone
from vln3d.pipeline.stage import Partition
from vln3d.pipeline.states import State
from vln3d.pipeline.worker import TaskRun
from vln3d.store.codecs import load_artifact, unstored
from vln3d.store.manifests import (
    ALL_SCANS,
    MACHINE,
    entry_from_record,
    full_entry,
    iter_manifests,
    manifest_path,
    read_manifest,
    same_run,
)
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore


def parse_address(text: str) -> tuple[str, Partition]:
    """``stage@scan/viewpoint``, ``stage@scan`` or ``stage@*`` -> (stage, partition)."""
    if "@" not in text:
        raise Vln3dError(f"{text!r}: address one unit as stage@scan/viewpoint (or stage@scan, stage@*)")
    stage, pid = text.split("@", 1)
    if pid == "*":
        return stage, Partition()
    scan, _, vp = pid.partition("/")
    return stage, Partition(scan, vp or None)


def unit_record(engine: Engine, address: str) -> tuple[Any, dict[str, Any]]:
    """(stage, run record) of the unit's last successful run, from the manifests."""
    stage_name, part = parse_address(address)
    stage = engine.pipeline.stage(stage_name)
    scan = part.scan if part.scan is not None else ALL_SCANS
    doc = read_manifest(manifest_path(engine.manifests_root, stage.name, scan)) or {}
    entry = doc.get("partitions", {}).get(part.id)
    if entry is None:
        raise Vln3dError(f"{address}: not in the manifests under {engine.manifests_root} "
                         "(run it first, or check the address)")
    if entry["key"] == MACHINE:  # a portable manifest: the key depends on this machine's bytes
        full = full_entry(engine.store_root, engine.manifests_root, stage.name, scan, part.id, entry)
        rec = (engine.records.read(full["key"]) if full else None) or planned_record(engine, stage.name, part)
        if rec is None:
            raise Vln3dError(f"{address}: no fresh run in store {engine.store_root} for the current config "
                             "(its manifest key is machine-dependent: run it here first)")
        return stage, rec
    rec = engine.records.read(entry["key"])
    if rec is None:
        raise Vln3dError(f"{address}: run record {entry['key']} is not in store {engine.store_root}")
    return stage, rec


def outputs(engine: Engine, address: str) -> dict[str, Any]:
    """``{output name: value}`` of one unit (``stage@scan/viewpoint``, ``stage@scan``, ``stage@*``):
    arrays as read-only memmaps, JSON as data, blobs and MCAP as paths; hashed once per process.
    A transient output (recorded, not stored) is recomputed, checked against its recorded digest."""
    _, rec = unit_record(engine, address)
    return unit_values(engine, rec)


def unit_values(engine: Engine, rec: Mapping[str, Any]) -> dict[str, Any]:
    """The outputs of one run record: loaded from the store, or recomputed when not kept."""
    skip = unstored(rec)
    values = {name: load_artifact(engine.objects, meta) for name, meta in rec["outputs"].items() if name not in skip}
    if skip:
        values.update(_recompute(engine, rec, skip))
    return values


def _recompute(engine: Engine, rec: Mapping[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """Recompute a recorded unit's unpublished outputs (in this process, nothing written): planned
    for the current config, its inputs found (or recomputed the same way) in the store."""
    stage_name, pid = rec["stage"], rec["partition"]
    with Planner(engine) as planner:
        plan = planner.plan([stage_name], lazy=True)
    unit = plan.unit(stage_name, pid)
    if unit is None or unit.state is not State.FRESH or unit.key != rec["key"]:
        raise Vln3dError(f"{stage_name}@{pid}: its outputs {', '.join(names)} were not kept (a transient "
                         "stage) and the current config does not plan that run, so they cannot be recomputed: "
                         f"`pipeline run --stage {stage_name} --keep {stage_name}` with the config that made it")
    task = alone(plan, unit)  # its recorded producers first wherever they did not publish what it reads
    run = TaskRun(engine.pipeline, engine.store_root)
    for u in task.steps:
        run.adopt(u)
    return {name: run.value(task.address, name) for name in names}


def first_unit(engine: Engine, stage_name: str) -> str:
    """``stage@<first partition>`` of a stage's manifests (for ``inspect STAGE --png``)."""
    engine.pipeline.stage(stage_name)
    for stage, _scan, path in iter_manifests(engine.manifests_root):
        parts = (read_manifest(path) or {}).get("partitions", {}) if stage == stage_name else {}
        if parts:
            return f"{stage_name}@{sorted(parts)[0]}"
    raise Vln3dError(f"stage {stage_name!r} has no runs in the manifests under {engine.manifests_root}")


def manifest_records(store_root: Path, manifests_root: Path, stage_name: str
                     ) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """partition id -> run record of every unit of ``stage_name`` that the manifests under
    ``manifests_root`` name (the last run recorded there), each checked against its record in the
    store; and the problems: units whose record is missing or disagrees with the entry."""
    records_ = RecordStore(store_root)
    records: dict[str, dict[str, Any]] = {}
    problems: list[str] = []
    for stage, scan, path in iter_manifests(manifests_root):
        if stage != stage_name:
            continue
        for pid, entry in sorted((read_manifest(path) or {}).get("partitions", {}).items()):
            full = full_entry(Path(store_root), Path(manifests_root), stage, scan, pid, entry)
            rec = records_.read(full["key"]) if full is not None else None
            if rec is None:
                problems.append(f"{stage}@{pid}: its run record is not in store {store_root}")
            elif rec.get("partition") != pid or not same_run(entry, entry_from_record(rec)):
                problems.append(f"{stage}@{pid}: the manifest entry disagrees with its run record")
            else:
                records[pid] = rec
    return records, problems


def stage_records(engine: Engine, stage_name: str, hint: str) -> tuple[dict[str, dict[str, Any]], str]:
    """What an export writes: partition id -> run record of every unit of ``stage_name`` the
    manifests name (the last run recorded there), each checked against its record in the store,
    and a line saying which run that is. A missing record, an entry that disagrees with its record,
    or no entries at all is a Vln3dError saying what to run (``hint``: this command's flags)."""
    records, problems = manifest_records(engine.store_root, engine.manifests_root, stage_name)
    params = {rec["params_digest"] for rec in records.values()}
    run_it = f"`pipeline run --stage {stage_name}{hint}`"
    if problems:
        raise Vln3dError(f"the manifests under {engine.manifests_root} and store {engine.store_root} disagree on "
                         f"{len(problems)} units ({problems[0]}): {run_it} rewrites the manifests from the store's "
                         "records (computing what is missing), or pass the --store of that run")
    if not records:
        fresh = stage_name in engine.pipeline.by_name and all(
            u.state is State.FRESH for u in plan_units(engine, stage_name))
        why = ("this store has them for this config, so it computes nothing" if fresh else "it computes them")
        raise Vln3dError(f"no {stage_name} units in the manifests under {engine.manifests_root}: {run_it} ({why})")
    current = engine.params_digests.get(stage_name)
    which = f"the {len(records)} {stage_name} units in {engine.manifests_root} (params " + \
        ", ".join(sorted(p[:19] + "..." for p in params)) + ")"
    if stage_name in engine.pipeline.by_name and params != {current}:
        which += "; note: not this command's config of the stage (give its --config / --set to compare)"
    return records, which


class FeatureStore:
    """(scan, viewpoint) -> (16, 2048) float16 view, from the ``encode`` manifests of a store."""

    def __init__(self, store_root: Path, manifests_root: Path, stage: str = "encode") -> None:
        """The units of ``stage`` the manifests name, read through :func:`manifest_records` (a
        portable manifest's machine-dependent digests are found in this store's full lock)."""
        self.objects = ObjectStore(Path(store_root))
        records, _ = manifest_records(store_root, manifests_root, stage)
        self._entries: dict[str, Mapping[str, Any]] = {scan: rec["outputs"] for scan, rec in records.items()}
        self._open: dict[str, tuple[np.ndarray, dict[str, int]]] = {}

    @classmethod
    def from_records(cls, objects: ObjectStore, records: Mapping[str, Mapping[str, Any]]) -> FeatureStore:
        """The features of the given run records (scan -> record of a per-scan stage)."""
        self = cls.__new__(cls)
        self.objects, self._open = objects, {}
        self._entries = {scan: rec["outputs"] for scan, rec in records.items()}
        return self

    @property
    def scans(self) -> list[str]:
        return sorted(self._entries)

    def _scan(self, scan: str) -> tuple[np.ndarray, dict[str, int]]:
        got = self._open.get(scan)
        if got is None:
            outputs = self._entries.get(scan)
            if outputs is None:
                raise Vln3dError(f"no encoded features for scan {scan!r} (encoded: {', '.join(self.scans) or 'none'})")
            arr = load_artifact(self.objects, outputs["features"])
            index = load_artifact(self.objects, outputs["index"])
            got = (arr, {vp: i for i, vp in enumerate(index["viewpoints"])})
            self._open[scan] = got
        return got

    def get(self, scan: str, viewpoint: str) -> np.ndarray:
        """The viewpoint's F_sem tokens, a read-only (16, 2048) float16 memmap view."""
        arr, index = self._scan(scan)
        try:
            return arr[index[viewpoint]]
        except KeyError:
            raise Vln3dError(f"viewpoint {viewpoint!r} has no features in scan {scan}") from None

    def index(self, scan: str) -> dict[str, Any]:
        """The scan's ``index`` output (its viewpoints in row order, and what else the stage records)."""
        self._scan(scan)
        return load_artifact(self.objects, self._entries[scan]["index"])

    def viewpoints(self) -> Iterator[tuple[str, str]]:
        """Every (scan, viewpoint) with features, scan by scan."""
        for scan in self.scans:
            for vp in self._scan(scan)[1]:
                yield scan, vp
