"""Execute one task: load inputs, call the stage function, validate, publish, commit the record.

This is the only place that runs stage code, whichever executor schedules it: the in-process
loop, a process pool, or a remote worker on a shared filesystem.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import platform
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import vln3d
from vln3d import digests
from vln3d.config import RemoteOptions
from vln3d.cpuinfo import cpu_environment
from vln3d.errors import StageError, StoreError, Vln3dError, describe_os_error
from vln3d.pipeline import attempts
from vln3d.pipeline.dag import Pipeline
from vln3d.pipeline.driver import DriverToken
from vln3d.pipeline.keys import KEY_SCHEMA, to_canonical
from vln3d.pipeline.schedule import Task
from vln3d.pipeline.stage import TRANSIENT_KINDS, Partition, Stage
from vln3d.pipeline.states import Status
from vln3d.pipeline.unit import Unit, address
from vln3d.runtime import recording
from vln3d.store.codecs import load_artifact, materialize, missing_objects, published_refs, save_output, unstored
from vln3d.store.objects import DigestOnlyStore, ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.remote_cache import RemoteCache
from vln3d.store.signing import team_key
from vln3d.store.sources import check_unchanged
from vln3d.store.tiered import TieredObjects
from vln3d.store.transfer import copy


@dataclass
class Result:
    """What came of one task: ok (computed), cached (someone else had it), failed or skipped."""

    stage: str
    partition: Partition
    key: str
    status: Status
    outputs: dict[str, dict[str, Any]] = field(default_factory=dict)
    record: dict[str, Any] | None = None
    error: str = ""
    seconds: float = 0.0
    traceback: str = ""
    chained: list[Result] = field(default_factory=list)  # the units its task computed first
    bundled: list[Result] = field(default_factory=list)  # its siblings' results (a bundle)
    via_remote: bool = False  # cached: its record was read through from the remote by the worker

    def __post_init__(self) -> None:
        self.status = Status(self.status)  # a member, whatever spelled it: the engine compares members

    @property
    def address(self) -> str:
        return address(self.stage, self.partition)

    def tree(self) -> Iterator[Result]:
        """Every result of its task: its chain's, then its own, then each sibling's chain and its own."""
        for r in (self, *self.bundled):
            yield from r.chained
            yield r


class LazyInputs(Mapping[str, Any]):
    """Finer-grained inputs of a coarser stage: partition id -> value, loaded on access."""

    def __init__(self, objects: ObjectStore, metas: dict[str, dict[str, Any]]) -> None:
        self._objects, self._metas, self._cache = objects, metas, {}

    def __getitem__(self, pid: str) -> Any:
        if pid not in self._cache:
            self._cache[pid] = load_artifact(self._objects, self._metas[pid])
        return self._cache[pid]

    def __iter__(self) -> Iterator[str]:
        return iter(self._metas)

    def __len__(self) -> int:
        return len(self._metas)


class GroupedInputs(Mapping[str, dict[str, Any]]):
    """A Group's members from a finer stage: partition id -> {output: value}, loaded on access."""

    def __init__(self, members: dict[str, LazyInputs]) -> None:
        self._members = members
        self._ids = next(iter(members.values()))

    def __getitem__(self, pid: str) -> dict[str, Any]:
        return {name: values[pid] for name, values in self._members.items()}

    def __iter__(self) -> Iterator[str]:
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)


def _environment() -> dict[str, str]:
    env = {"python": platform.python_version(), "platform": platform.platform(),
           "host": socket.gethostname(), "vln3d": vln3d.__version__}
    for mod in ("numpy", "torch", "open3d", "transformers", "mcap", "spconv"):  # spconv: loaded only to be used
        m = sys.modules.get(mod)
        if m is not None:
            env[mod] = str(getattr(m, "__version__", "?"))
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_initialized():  # the unit used a GPU
        env["cuda"] = f"{torch.version.cuda} {torch.cuda.get_device_name()}"
    env.update(cpu_environment())  # the CPU and the code paths (ISA) each library used
    return env


def execute(pipeline: Pipeline, store_root: Path, task: Task, remote: RemoteOptions | None = None,
            driver: DriverToken | None = None) -> Result:
    """Compute ``task``'s head unless its record already exists, after the units its task
    computes first (its other steps, a chain of the same partition: their results come back in
    ``Result.chained``); never raises for stage failures. A task with ``siblings`` is a bundle
    (:mod:`vln3d.pipeline.bundle`): their results come back in ``Result.bundled``. With a
    ``remote``, inputs missing from the store are fetched from it (hashed on the way in). With a
    ``driver`` (a Ray task), nothing is committed once the run that sent it is gone."""
    if task.siblings:
        from vln3d.pipeline.bundle import execute_bundle

        head, *rest = execute_bundle(pipeline, Path(store_root), list(task.chains()), remote, driver)
        head.bundled = rest
        return head
    return TaskRun(pipeline, Path(store_root), remote, driver=driver).run(task)


_REMOTES: dict[tuple[RemoteOptions, bytes | None], RemoteCache] = {}  # one client per remote and key per process


def remote_cache(options: RemoteOptions) -> RemoteCache:
    """This process's :class:`~vln3d.store.remote_cache.RemoteCache` of ``options`` (and of the
    team key now in the environment: a record is checked with the key of the moment)."""
    which = (options, team_key())
    if which not in _REMOTES:
        _REMOTES[which] = RemoteCache.at(options.url, options.endpoint_url, options.region, options.jobs,
                                         listed=False, require_signed=options.require_signed)
    return _REMOTES[which]


class TaskRun:
    """One worker task run: a chain of units of one partition, computed in order in this process.

    A unit's pending inputs are the outputs of earlier units of the task; its key is computed
    here, once they exist (a new unit: the task's is never changed). Values pass in memory; a
    transient output (never published) that a later unit needs but that was found already
    recorded is recomputed on demand.
    """

    def __init__(self, pipeline: Pipeline, store_root: Path, remote: RemoteOptions | None = None,
                 work_root: Path | None = None, driver: DriverToken | None = None) -> None:
        self.pipeline, self.store_root = pipeline, Path(store_root)
        self.driver = driver  # the run that sent this task (Ray): asked before each commit
        # where resumable stages keep their scratch: the store's work/ (resumed after a kill), or a
        # folder of the caller's (a check recomputes from scratch, never from a checkpoint)
        self.work_root = work_root
        self.read_through = remote is not None and remote.check == 0  # a checked run takes no unchecked record
        self.remote = remote_cache(remote) if remote is not None and remote.url else None
        self.objects = TieredObjects(store_root, self.remote) if self.remote is not None else ObjectStore(store_root)
        self.records = RecordStore(store_root)
        self.units: dict[str, Unit] = {}
        self.outputs: dict[str, dict[str, dict[str, Any]]] = {}  # address -> output metas
        self.unstored: dict[str, tuple[str, ...]] = {}  # address -> outputs not in the store
        self.values: dict[str, dict[str, Any]] = {}  # address -> outputs held in memory
        self.unavailable: dict[str, str] = {}  # address -> why its outputs are not there
        self.runtime: dict[str, dict[str, Any]] = {}  # address -> what its stage call noted (vln3d.runtime)

    def run(self, task: Task) -> Result:
        *chained, result = [self.step(u) for u in task.steps]
        result.chained = chained
        return result

    def step(self, u: Unit) -> Result:
        """Key (when it waited on this task), then compute or find one unit."""
        u, r = self.prepare(u)
        if r is None:
            with self.records.lock(u.key or ""):
                r = self.locked_execute(u)
        return self.settle(u, r)

    def prepare(self, u: Unit) -> tuple[Unit, Result | None]:
        """The unit with its pending inputs filled from earlier units of this task and its key; a
        skipped Result when one of them is not there."""
        values = {}
        for arg in u.pending if not u.blocked_by else ():
            src, output = u.links[arg].sources()[0], u.links[arg].output
            if src not in self.outputs:
                u = u.blocked(f"{src} {self.unavailable.get(src, 'is not part of this task')}")
                break
            values[arg] = self.outputs[src][output]
        if values and not u.blocked_by:
            u = u.resolved(values, self.pipeline.stage(u.stage).version)
        self.units[u.address] = u
        if u.blocked_by:
            return u, Result(u.stage, u.partition, u.key or "", Status.SKIPPED, error=f"inputs: {u.blocked_by}")
        return u, None

    def settle(self, u: Unit, r: Result) -> Result:
        """What later units of this task may use of one unit's result."""
        if r.status.done:
            assert r.record is not None
            self.outputs[u.address], self.unstored[u.address] = r.outputs, unstored(r.record)
        else:
            self.unavailable[u.address] = "failed" if r.status is Status.FAILED else "was skipped"
        return r

    def adopt(self, u: Unit, rec: Mapping[str, Any] | None = None) -> None:
        """Take a recorded unit as done in this task, without computing or locking anything (its
        unpublished values are recomputed only when :meth:`value` asks for them); its record from
        the store unless given."""
        rec = rec if rec is not None else self.records.read(u.key or "")
        if rec is None:
            raise StoreError(f"{u.address}: its run record {u.key} is not in store {self.store_root}")
        self.units[u.address], self.outputs[u.address], self.unstored[u.address] = u, rec["outputs"], unstored(rec)

    def value(self, src: str, output: str) -> Any:
        """An output of an earlier unit of this task: in memory, from the store, or recomputed."""
        held = self.values.get(src, {})
        if output in held:
            return held[output]
        meta = self.outputs[src][output]
        if output not in self.unstored[src]:
            return load_artifact(self.objects, meta)
        u = self.units[src]  # recorded, not published: recompute it (the same bytes, or an error)
        stage = self.pipeline.stage(u.stage)
        out = self._call(stage, u)
        _validate(stage, u, out)
        sink, provenance = DigestOnlyStore(), _provenance(stage, u)
        for name, spec in stage.outputs.items():
            got = save_output(sink, spec, out[name], provenance)["digest"]
            if name in self.unstored[src] and got != self.outputs[src][name]["digest"]:
                raise StageError(f"{src} recomputed (its output {name!r} is not kept) gives other bytes than its "
                                 f"run record says ({got} against {self.outputs[src][name]['digest']}): the stage is "
                                 f"not deterministic here; rerun it with --force --stage {u.stage}")
        self._hold(stage, src, out)
        if output not in self.values[src]:  # an MCAP log, a blob: read back as a file, so written to one
            return materialize(stage.outputs[output], out[output], provenance)
        return self.values[src][output]

    def _hold(self, stage: Stage, src: str, out: Mapping[str, Any]) -> None:
        """Keep a unit's array outputs in memory (read-only) for the units after it in this task."""
        held = {}
        for name, spec in stage.outputs.items():
            if spec.kind in TRANSIENT_KINDS:
                _freeze(out[name])
                held[name] = out[name]
        self.values[src] = held

    def cached(self, task: Unit) -> Result | None:
        """The unit's result when its record exists (another run made it meanwhile), under its lock."""
        if task.force:
            return None
        rec = self.records.read(task.key or "")
        via_remote = rec is None and self.remote is not None and self.read_through
        if via_remote:
            rec = self._from_remote(task)
        if (rec is not None and not missing_objects(self.objects, rec)
                and not set(unstored(rec)) - set(task.transient)):
            return Result(task.stage, task.partition, task.key or "", Status.CACHED, rec["outputs"], rec,
                          via_remote=via_remote)
        return None

    def _from_remote(self, task: Unit) -> dict[str, Any] | None:
        """Read through inside a task: a unit whose key was known only here (its input computed by an
        earlier unit of the task) is taken from the remote when it holds it — objects hashed on the
        way in, the record written last. None when it does not (or holds something else)."""
        from vln3d.pipeline.through import record_problem

        remote = self.remote
        assert remote is not None
        try:
            rec = remote.read_record(task.key or "")
            if rec is None or record_problem(rec, task):
                return None
            for digest, ext in published_refs(rec):
                if not self.objects.has(digest, ext):
                    copy(remote, self.objects, digest, ext)
        except (OSError, Vln3dError):
            return None  # computed here instead (the remote's copy is damaged or out of reach)
        self.records.write(rec)
        return rec

    def locked_execute(self, task: Unit) -> Result:
        """Find or compute one unit whose lock the caller holds."""
        t0 = time.perf_counter()
        found = self.cached(task)
        if found is not None:
            return found
        stage = self.pipeline.stage(task.stage)
        code = stage.code_digest  # the source that runs, read before it runs: not after an edit mid-run
        started = time.time()
        try:
            earlier = attempts.begin(self.workdir(task), started) if stage.resumable else []
            out = self._call(stage, task)
        except Exception as e:  # a stage failure is data: recorded, reported, never fatal here
            return self.failure(task, e, t0)
        return self.commit(stage, task, out, time.perf_counter() - t0, started, code, earlier=earlier)

    def commit(self, stage: Stage, task: Unit, out: Mapping[str, Any], seconds: float, started: float,
               code: str, batch: int = 1, earlier: list[dict[str, Any]] | None = None) -> Result:
        """Check and publish one unit's outputs, then write its record (the commit marker)."""
        t0 = time.perf_counter()
        try:
            check_unchanged(task.source_stats)  # what the stage read is what the key names
            _validate(stage, task, out)
            record = self._record(stage, task, out, seconds, started, code, batch, earlier or [])
            if self.driver is not None and not self.driver.alive(self.remote):
                raise StoreError(f"{task.address}: the run that sent this task is gone (its driver, pid "
                                 f"{self.driver.pid} on {self.driver.host}, stopped): not committed")
            self.records.write(record)
            self.records.clear_failure(task.key or "")
            if stage.resumable:
                _finish_workdir(self.store_root, task.key or "", unit_log_name(task.address, task.key or ""))
        except Exception as e:
            return self.failure(task, e, t0)
        return Result(task.stage, task.partition, task.key or "", Status.OK, record["outputs"], record,
                      seconds=seconds + time.perf_counter() - t0)

    def failure(self, task: Unit, e: Exception, t0: float) -> Result:
        """A failed unit: its error noted in the store and returned (tracebacks go to the run log)."""
        env = describe_os_error(e, f"the store {self.store_root}") if isinstance(e, OSError) else None
        msg = env or f"{type(e).__name__}: {e}"
        tb = traceback.format_exc()
        with contextlib.suppress(OSError):  # the note is informational (and a full disk refuses it)
            self.records.write_failure(task.key or "", {
                "stage": task.stage, "partition": task.partition.id, "key": task.key, "error": msg, "traceback": tb,
            })
        return Result(task.stage, task.partition, task.key or "", Status.FAILED, error=msg,
                      seconds=time.perf_counter() - t0, traceback=tb)

    def kwargs(self, stage: Stage, task: Unit) -> dict[str, Any]:
        """The arguments of the stage function for one unit: its inputs loaded (or handed on),
        sources as paths, params, and ``partition`` / ``workdir`` when it takes them."""
        kwargs: dict[str, Any] = {"p": task.params}
        if stage.resumable:
            kwargs["workdir"] = self.workdir(task)
            kwargs["workdir"].mkdir(parents=True, exist_ok=True)
        for arg, meta in task.inputs.items():
            link = task.links.get(arg)
            src = link.sources()[0] if link is not None and not link.finer else ""
            if src in self.units:  # an earlier unit of this task: in memory, from the store, or recomputed
                kwargs[arg] = self.value(src, link.output)
            elif "kind" in meta:
                kwargs[arg] = load_artifact(self.objects, meta)
            else:
                kwargs[arg] = LazyInputs(self.objects, meta)
        for arg, members in stage.groups.items():
            values = {m: kwargs.pop(m) for m in members}
            finer = all(isinstance(v, LazyInputs) for v in values.values())
            kwargs[arg] = GroupedInputs(values) if finer else values
        for name, files in task.sources.items():
            kwargs[name] = {f: Path(path) for f, path in files.items()}
        if stage.wants_partition:
            kwargs["partition"] = task.partition
        return kwargs

    def workdir(self, task: Unit) -> Path:
        """Where a resumable unit keeps its scratch (the store's ``work/``, or the caller's folder)."""
        return (work_dir(self.store_root, task.key or "") if self.work_root is None
                else self.work_root / digests.hex_of(task.key or ""))

    def compute(self, task: Unit) -> Mapping[str, Any]:
        """One unit's outputs, computed here and checked against its stage's declaration; nothing
        published, nothing recorded (``pipeline verify --recompute``, ``run --check``)."""
        stage = self.pipeline.stage(task.stage)
        out = self._call(stage, task)
        _validate(stage, task, out)
        return out

    def _call(self, stage: Stage, task: Unit) -> Mapping[str, Any]:
        """Call the stage function on one unit's arguments; what it notes of how it ran is kept for
        its record."""
        for check in self.pipeline.input_checks.get(stage.name, ()):
            check(task.sources, task.partition)  # bad input fails the unit here, naming the file
        with recording() as notes:
            out = stage.fn(**self.kwargs(stage, task))
        self.runtime[task.address] = notes
        return out

    def _record(self, stage: Stage, task: Unit, out: Mapping[str, Any], seconds: float, started: float,
                code: str, batch: int = 1, earlier: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """Publish the outputs (a transient one only named) and make the unit's run record; its
        ``timing`` counts the ``earlier`` attempts of a resumed unit (:mod:`vln3d.pipeline.attempts`)."""
        provenance = _provenance(stage, task)
        sink = DigestOnlyStore() if task.transient else None
        metas = {name: save_output(sink if name in task.transient and sink else self.objects, spec, out[name],
                                   provenance)
                 for name, spec in stage.outputs.items()}
        self._hold(stage, task.address, out)
        record = {
            "key": task.key, "key_schema": KEY_SCHEMA, "stage": stage.name, "version": stage.version,
            "partition": task.partition.id,
            "params": to_canonical(dataclasses.asdict(task.params), stage.name),
            "params_digest": task.params_digest, "inputs": task.input_digests,
            "sources": task.source_digests, "outputs": metas, "code": code,
            "env": _environment(),
            **({"runtime": notes} if (notes := self.runtime.pop(task.address, None)) else {}),
            "timing": {**attempts.timing(earlier or [], started, seconds), **({"batch": batch} if batch > 1 else {})},
        }
        if task.transient:
            record["transient"] = list(task.transient)  # recorded, not published: recomputed when needed
        return record


def _provenance(stage: Stage, task: Unit) -> dict[str, str]:
    """What an MCAP log carries of its unit: no code digest, so artifact bytes move only with data."""
    return {"stage": stage.name, "version": stage.version, "partition": task.partition.id,
            "params_digest": task.params_digest,
            "inputs": ",".join(f"{k}={v}" for k, v in sorted(task.input_digests.items()))}


def _freeze(value: Any) -> None:
    """Make a value handed to later units read-only (as one read back from the store is)."""
    for arr in (value.values, value.offsets) if hasattr(value, "offsets") else (value,):
        if hasattr(arr, "flags"):
            arr.flags.writeable = False


def work_dir(store_root: Path, key: str) -> Path:
    """The resumable scratch folder of one key (kept across kills until the record commits)."""
    return store_root / "work" / digests.hex_of(key)


def unit_log_name(address: str, key: str) -> str:
    """The folder of one unit's logs under ``<store>/logs/``: ``stage@partition-<12 hex of the key>``
    (``/`` -> ``_``, ``*`` -> ``all``), so TensorBoard lists runs by what they are."""
    return f"{address.replace('/', '_').replace('*', 'all')}-{key.removeprefix('sha256:')[:12]}"


def _finish_workdir(store_root: Path, key: str, name: str) -> None:
    """Keep ``workdir/logs`` as ``<store>/logs/<name>/`` (e.g. TensorBoard), drop the rest."""
    wd = work_dir(store_root, key)
    logs = wd / "logs"
    if logs.is_dir():
        dest = store_root / "logs" / name
        shutil.rmtree(dest, ignore_errors=True)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(logs, dest)
    shutil.rmtree(wd, ignore_errors=True)


def _validate(stage: Stage, task: Unit, out: Any) -> None:
    where = f"{task.address}"
    if not isinstance(out, Mapping):
        raise StageError(f"{where}: {stage.fn.__name__}() must return a dict of outputs, "
                         f"got {type(out).__name__}")
    missing = sorted(set(stage.outputs) - set(out))
    extra = sorted(set(out) - set(stage.outputs))
    if missing or extra:
        raise StageError(f"{where}: outputs do not match the declaration "
                         f"(missing {missing}, undeclared {extra})")
    for name, spec in stage.outputs.items():
        problem = spec.problem(out[name])
        if problem:
            raise StageError(f"{where}: output {name!r} {problem}")
