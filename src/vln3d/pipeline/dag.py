"""The pipeline: stages, the DAG derived from their inputs, and the dataset of partitions."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.machinery
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import ModuleType
from typing import Any

from vln3d.errors import DagError
from vln3d.pipeline.stage import GRANULARITY, TRANSIENT_KINDS, Stage


@dataclass(frozen=True)
class Partitions:
    """What a dataset lists: scan -> viewpoints, and the entries it had to reject
    as (scan, raw id, reason) — reported as failures, never silently dropped."""

    scans: Mapping[str, Sequence[str]]
    problems: Sequence[tuple[str, str, str]] = ()


@dataclass(frozen=True)
class Dataset:
    """Where partitions come from: ``fn(p, data_root) -> {scan: [viewpoint, ...]}`` or a
    :class:`Partitions`. ``prepare(p, data_root, store_root) -> data_root``, when given, runs
    first (e.g. builds a synthetic dataset once, cached in the store). Its ``params`` dataclass
    is the config section ``dataset``.
    """

    fn: Callable[[Any, Path], Mapping[str, Sequence[str]] | Partitions]
    params: type
    prepare: Callable[[Any, Path | None, Path], Path] | None = None
    # Where ``prepare`` would find the data root without building anything, or None when it
    # would have to build it: read-only commands (status, inspect...) use this, never prepare.
    locate: Callable[[Any, Path | None, Path], Path | None] | None = None


@dataclass(frozen=True)
class Pipeline:
    """A validated DAG of stages over one dataset."""

    stages: tuple[Stage, ...]
    dataset: Dataset
    ref: str = field(default="", compare=False)
    # Plan-time checks of values several stages share: fn({stage: params}) -> problems (messages
    # naming the keys); the engine refuses a config with any, before anything runs.
    checks: tuple[Callable[[Mapping[str, Any]], list[str]], ...] = field(default=(), compare=False)
    # Values one stage's params take from another's, so a config states them once: dotted key
    # ("pretrain.encoder.grid") -> fn({stage: params built so far}) -> value. The engine fills a
    # derived key a config leaves out; one the config sets is kept (and ``checks`` judge it).
    derived: Mapping[str, Callable[[Mapping[str, Any]], Any]] = field(default_factory=dict, compare=False)
    # Checks only a run needs, made before anything runs (``pipeline run``, not ``status``): the
    # machine can do what the params ask (a device there): fn({stage: params}) -> problems
    run_checks: tuple[Callable[[Mapping[str, Any]], list[str]], ...] = field(default=(), compare=False)
    # What a run's summary must say of its settings (an oracle in place of a learned model):
    # fn({stage: params}, dataset params, data root or None) -> lines, printed after every run.
    notes: tuple[Callable[[Mapping[str, Any], Any, Any], list[str]], ...] = field(default=(), compare=False)
    # Pictures and exports (``inspect --png`` / ``--ply``) by stage, added to those a stage declares:
    # a pipeline's own, so adding one never changes a stage's code digest
    views: Mapping[str, Mapping[str, Callable[..., None]]] = field(default_factory=dict, compare=False)
    # Stages of other pipelines, and which (``--pipeline`` value): named when one is asked for here
    elsewhere: Mapping[str, str] = field(default_factory=dict, compare=False)
    # Checks of a unit's input files, by stage: fn(sources, partition) raises DataError naming the
    # file and what is wrong. The worker calls them before the stage function, so bad input fails
    # its unit when it is read; they only ever refuse, never change an output, so they are not
    # part of a stage's code digest (a check added does not make every cached unit stale).
    input_checks: Mapping[str, tuple[Callable[[Mapping[str, Mapping[str, Any]], Any], None], ...]] = field(
        default_factory=dict, compare=False)
    # The code roots of its stages that declare none (Stage.code_roots): the packages that compute
    # what they return, so the engine names no package of the project it runs.
    code_roots: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        stages = tuple(dataclasses.replace(s, code_roots=self.code_roots) if self.code_roots and not s.code_roots
                       else s for s in self.stages)
        stages = tuple(dataclasses.replace(s, views={**self.views[s.name], **s.views}) if s.name in self.views
                       else s for s in stages)
        object.__setattr__(self, "stages", stages)
        validate(self.stages)

    @cached_property
    def by_name(self) -> dict[str, Stage]:
        return {s.name: s for s in self.stages}

    def stage(self, name: str) -> Stage:
        try:
            return self.by_name[name]
        except KeyError:
            there = self.elsewhere.get(name)
            if there:
                raise DagError(f"stage {name!r} is not in this pipeline: it is a stage of --pipeline {there} "
                               f"(this one's: {', '.join(self.by_name)})") from None
            raise DagError(f"unknown stage {name!r}; stages: {', '.join(self.by_name)}") from None

    @cached_property
    def order(self) -> tuple[Stage, ...]:
        return topological(self.stages)

    def describe(self) -> list[dict[str, Any]]:
        """The stages in order, each with its version, granularity, inputs, sources and outputs
        (``pipeline dag``)."""
        return [{"stage": s.name, "version": s.version, "per": s.per, "doc": s.doc,
                 "inputs": {k: v.ref for k, v in s.inputs.items()}, "sources": sorted(s.sources),
                 "outputs": {k: v.describe() for k, v in s.outputs.items()}}
                for s in self.order]

    def upstream(self, name: str) -> list[str]:
        return sorted({inp.stage for inp in self.stage(name).inputs.values()})

    def ancestors(self, names: Iterable[str]) -> set[str]:
        """The named stages and everything they need, transitively."""
        todo, seen = list(names), set()
        while todo:
            n = todo.pop()
            if n in seen:
                continue
            seen.add(n)
            todo.extend(self.upstream(n))
        return seen

    def descendants(self, names: Iterable[str]) -> set[str]:
        out = set(names)
        for s in self.order:
            if any(inp.stage in out for inp in s.inputs.values()):
                out.add(s.name)
        return out


def validate(stages: Sequence[Stage]) -> None:
    """Unknown inputs, duplicate names, spec mismatches and cycles are DagErrors."""
    names: dict[str, Stage] = {}
    for s in stages:
        if s.name in names:
            raise DagError(f"two stages are named {s.name!r}")
        names[s.name] = s
    for s in stages:
        for arg, inp in s.inputs.items():
            producer = names.get(inp.stage)
            where = f"stage {s.name!r} input {arg!r} ({inp.ref})"
            if producer is None:
                raise DagError(f"{where}: no stage named {inp.stage!r}")
            if inp.output not in producer.outputs:
                raise DagError(
                    f"{where}: stage {inp.stage!r} has no output {inp.output!r} "
                    f"(it has {', '.join(producer.outputs)})"
                )
            declared = producer.outputs[inp.output]
            if inp.output in producer.transient:
                if relation(s, producer) != "same":
                    raise DagError(f"{where}: {inp.ref} is transient (handed on within one partition's task), so "
                                   f"only stages per {producer.per} may read it; {s.name!r} is per {s.per}")
                if declared.kind not in TRANSIENT_KINDS:
                    raise DagError(f"{where}: a transient output that a stage reads must be of kinds "
                                   f"{', '.join(TRANSIENT_KINDS)} (handed on in memory as it is); {inp.ref} is "
                                   f"{declared.kind}")
            if inp.spec is not None and inp.spec != declared:
                raise DagError(
                    f"{where}: expects {inp.spec.describe()}, but {inp.ref} is {declared.describe()}"
                )
    topological(stages)


def topological(stages: Sequence[Stage]) -> tuple[Stage, ...]:
    """Kahn's algorithm, stable in declaration order; a cycle is named in the error."""
    deps = {s.name: {i.stage for i in s.inputs.values()} for s in stages}
    done: list[Stage] = []
    placed: set[str] = set()
    pending = list(stages)
    while pending:
        ready = [s for s in pending if deps[s.name] <= placed]
        if not ready:
            raise DagError("the stages form a cycle: " + " -> ".join(sorted(s.name for s in pending)))
        for s in ready:
            done.append(s)
            placed.add(s.name)
        pending = [s for s in pending if s.name not in placed]
    return tuple(done)


def relation(consumer: Stage, producer: Stage) -> str:
    """'same', 'coarser' (producer is coarser: one value) or 'finer' (a mapping of values)."""
    c, p = GRANULARITY[consumer.per], GRANULARITY[producer.per]
    return "same" if c == p else ("coarser" if p < c else "finer")


def load_pipeline(ref: str, base: Path | None = None) -> Pipeline:
    """Load ``module:attr`` from an installed module (or one on an explicit PYTHONPATH), or
    ``path/to/file.py:attr`` (resolved against ``base``, the config's folder): a Pipeline, or a
    function annotated ``-> Pipeline`` (only that is called). A config naming a pipeline names
    code, as a dvc.yaml ``cmd`` does; never code found only because it sits in the working folder."""
    if ":" not in ref:
        raise DagError(f"pipeline reference {ref!r} must be written 'module:attribute' (or 'file.py:attribute')")
    mod_name, attr = ref.rsplit(":", 1)
    if mod_name.endswith(".py"):
        path = (Path(base or ".") / mod_name).resolve()
        module, ref = _module_from_file(path, ref), f"{path}:{attr}"
    else:
        _refuse_working_folder(mod_name, ref)
        try:
            module = importlib.import_module(mod_name)
        except ImportError as e:
            raise DagError(f"cannot load pipeline {ref!r}: {e}") from None
    if not hasattr(module, attr):
        raise DagError(f"cannot load pipeline {ref!r}: module {module.__name__!r} has no attribute {attr!r}")
    obj = getattr(module, attr)
    if isinstance(obj, Pipeline):
        return dataclasses.replace(obj, ref=ref)
    returns = getattr(obj, "__annotations__", {}).get("return") if inspect.isfunction(obj) else None
    if returns is not Pipeline and getattr(returns, "__name__", returns) != "Pipeline":
        what = f"{type(obj).__name__} {getattr(obj, '__qualname__', '')}".strip()
        raise DagError(f"{ref!r} names {what}, not a Pipeline nor a function annotated `-> Pipeline` "
                       "(nothing was called)")
    pipe = obj()
    if not isinstance(pipe, Pipeline):
        raise DagError(f"{ref!r} is not a Pipeline (got {type(pipe).__name__})")
    return dataclasses.replace(pipe, ref=ref)


def _refuse_working_folder(mod_name: str, ref: str) -> None:
    """A DagError when ``mod_name`` would be imported from the working folder only because the
    interpreter put it on sys.path (``python -m``, ``python -c``), before anything of it runs."""
    top = mod_name.split(".", 1)[0]
    if top in sys.modules:
        return
    cwd = os.path.realpath(os.getcwd())
    explicit = {os.path.realpath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p}
    implicit = {p for p in sys.path if p in ("", ".") or (os.path.realpath(p) == cwd and cwd not in explicit)}
    spec = importlib.machinery.PathFinder.find_spec(top, [p for p in sys.path if p not in implicit])
    if spec is None and importlib.machinery.PathFinder.find_spec(top, [cwd]) is not None:
        raise DagError(f"pipeline {ref!r}: {top!r} is found only in the working folder {cwd}, which is not "
                       "an installed package: install it, put its folder on PYTHONPATH, or name the file "
                       f"('path/{top}.py:attr', resolved against the config's folder)")


def _module_from_file(path: Path, ref: str) -> ModuleType:
    """The module of a pipeline file a config names (loaded once per process, under a name of its path)."""
    if not path.is_file():
        raise DagError(f"pipeline {ref!r}: no file {path}")
    name = "vln3d_pipeline_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise DagError(f"pipeline {ref!r}: {path} is not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        del sys.modules[name]
        raise DagError(f"pipeline {ref!r}: importing {path} failed ({type(e).__name__}: {e})") from None
    return module
