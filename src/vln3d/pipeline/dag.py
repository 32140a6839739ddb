"""The pipeline: stages, the DAG derived from their inputs, and the dataset of partitions."""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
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
    # The code roots of its stages that declare none (Stage.code_roots): the packages that compute
    # what they return, so the engine names no package of the project it runs.
    code_roots: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        stages = tuple(dataclasses.replace(s, code_roots=self.code_roots) if self.code_roots and not s.code_roots
                       else s for s in self.stages)
        object.__setattr__(self, "stages", stages)
        validate(self.stages)

    @cached_property
    def by_name(self) -> dict[str, Stage]:
        return {s.name: s for s in self.stages}

    def stage(self, name: str) -> Stage:
        try:
            return self.by_name[name]
        except KeyError:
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


def load_pipeline(ref: str) -> Pipeline:
    """Import ``module:attr`` (a Pipeline or a zero-argument function returning one)."""
    if ":" not in ref:
        raise DagError(f"pipeline reference {ref!r} must be written 'module:attribute'")
    mod_name, attr = ref.split(":", 1)
    try:
        obj = getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as e:
        raise DagError(f"cannot load pipeline {ref!r}: {e}") from None
    pipe = obj() if callable(obj) and not isinstance(obj, Pipeline) else obj
    if not isinstance(pipe, Pipeline):
        raise DagError(f"{ref!r} is not a Pipeline (got {type(pipe).__name__})")
    return dataclasses.replace(pipe, ref=ref)
