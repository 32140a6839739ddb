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
from vln3d.cpuinfo import cpu_environment
from vln3d.errors import StageError, describe_os_error
from vln3d.pipeline.dag import Pipeline
from vln3d.pipeline.keys import KEY_SCHEMA, to_canonical
from vln3d.pipeline.stage import Partition, Stage
from vln3d.pipeline.unit import Unit, address
from vln3d.store.codecs import load_artifact, missing_objects, save_output
from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore
from vln3d.store.sources import check_unchanged


@dataclass
class Result:
    """What came of one task: ok (computed), cached (someone else had it) or failed."""

    stage: str
    partition: Partition
    key: str
    status: str
    outputs: dict[str, dict[str, Any]] = field(default_factory=dict)
    record: dict[str, Any] | None = None
    error: str = ""
    seconds: float = 0.0
    traceback: str = ""

    @property
    def address(self) -> str:
        return address(self.stage, self.partition)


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


def execute(pipeline: Pipeline, store_root: Path, task: Unit) -> Result:
    """Compute ``task`` unless its record already exists; never raises for stage failures."""
    objects, records = ObjectStore(store_root), RecordStore(store_root)
    stage = pipeline.stage(task.stage)
    t0 = time.perf_counter()
    with records.lock(task.key):
        if not task.force:
            rec = records.read(task.key)
            if rec is not None and not missing_objects(objects, rec):  # another run made it meanwhile
                return Result(task.stage, task.partition, task.key, "cached", rec["outputs"], rec)
        try:
            record = _compute(stage, objects, task, Path(store_root))
            records.write(record)
            records.clear_failure(task.key)
            if stage.resumable:
                _finish_workdir(Path(store_root), task.key, unit_log_name(task.address, task.key))
        except Exception as e:  # a stage failure is data: recorded, reported, never fatal here
            env = describe_os_error(e, f"the store {store_root}") if isinstance(e, OSError) else None
            msg = env or f"{type(e).__name__}: {e}"
            tb = traceback.format_exc()
            with contextlib.suppress(OSError):  # the note is informational (and a full disk refuses it)
                records.write_failure(task.key, {
                    "stage": task.stage, "partition": task.partition.id, "key": task.key,
                    "error": msg, "traceback": tb,
                })
            return Result(task.stage, task.partition, task.key, "failed", error=msg,
                          seconds=time.perf_counter() - t0, traceback=tb)
    return Result(task.stage, task.partition, task.key, "ok", record["outputs"], record,
                  seconds=time.perf_counter() - t0)


def work_dir(store_root: Path, key: str) -> Path:
    """The resumable scratch folder of one key (kept across kills until the record commits)."""
    return store_root / "work" / key.removeprefix("sha256:")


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


def _compute(stage: Stage, objects: ObjectStore, task: Unit, store_root: Path) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"p": task.params}
    if stage.resumable:
        kwargs["workdir"] = work_dir(store_root, task.key)
        kwargs["workdir"].mkdir(parents=True, exist_ok=True)
    for arg, meta in task.inputs.items():
        if "kind" in meta:
            kwargs[arg] = load_artifact(objects, meta)
        else:
            kwargs[arg] = LazyInputs(objects, meta)
    for arg, members in stage.groups.items():
        values = {m: kwargs.pop(m) for m in members}
        finer = all(isinstance(v, LazyInputs) for v in values.values())
        kwargs[arg] = GroupedInputs(values) if finer else values
    for name, files in task.sources.items():
        kwargs[name] = {f: Path(path) for f, path in files.items()}
    if stage.wants_partition:
        kwargs["partition"] = task.partition
    code = stage.code_digest  # the source that runs, read before it runs (not after an edit mid-run)
    started = time.time()
    t0 = time.perf_counter()
    out = stage.fn(**kwargs)
    seconds = time.perf_counter() - t0
    check_unchanged(task.source_stats)  # what the stage read is what the key names
    _validate(stage, task, out)
    # what an MCAP log carries of its unit: no code digest, so artifact bytes move only with data
    provenance = {
        "stage": stage.name, "version": stage.version, "partition": task.partition.id,
        "params_digest": task.params_digest,
        "inputs": ",".join(f"{k}={v}" for k, v in sorted(task.input_digests.items())),
    }
    metas = {name: save_output(objects, spec, out[name], provenance) for name, spec in stage.outputs.items()}
    return {
        "key": task.key, "key_schema": KEY_SCHEMA, "stage": stage.name, "version": stage.version,
        "partition": task.partition.id,
        "params": to_canonical(dataclasses.asdict(task.params), stage.name),
        "params_digest": task.params_digest, "inputs": task.input_digests,
        "sources": task.source_digests, "outputs": metas, "code": code,
        "env": _environment(),
        "timing": {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
                   "seconds": round(seconds, 6)},
    }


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
