"""The one shape of a unit of work through the engine: planned once, then never changed.

A :class:`Unit` is frozen: the planner makes it, the schedule puts it into tasks, and whoever
learns more (an input computed earlier in the run, its key) makes a new unit with
:meth:`Unit.resolved`, never edits the planned one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from vln3d.pipeline.keys import cache_key, tree_digest
from vln3d.pipeline.stage import Partition
from vln3d.pipeline.states import State
from vln3d.store.sources import Stat

Outputs = dict[str, dict[str, Any]]


def address(stage: str, partition: Partition) -> str:
    """``stage@scan/viewpoint`` (``stage@scan``, ``stage@*``): how every message names a unit."""
    return f"{stage}@{partition.id}"


@dataclass(frozen=True)
class Link:
    """Where one input of a unit comes from: ``output`` of ``stage`` at ``partitions`` (one, or
    every finer partition the unit reads: then the input is ``{pid: meta}``)."""

    stage: str
    output: str
    partitions: tuple[str, ...]
    finer: bool = False

    def sources(self) -> list[str]:
        """The producing units' addresses."""
        return [f"{self.stage}@{pid}" for pid in self.partitions]


@dataclass(frozen=True)
class Unit:
    """One stage@partition from planning to the worker: its key (None while an input is computed
    earlier in the same run), state and cause, and everything a worker needs to compute it
    (picklable: it travels to pool and Ray workers as it is).

    ``links`` says where every input comes from; an input whose value is known is in ``inputs``
    (and its digest in ``input_digests``); the others are :attr:`pending`: produced by a unit
    computed in this run, filled in (and the key computed) once it is."""

    stage: str
    partition: Partition
    state: State
    cause: str = ""
    key: str | None = None
    links: dict[str, Link] = field(default_factory=dict)  # arg -> where it comes from
    inputs: dict[str, Any] = field(default_factory=dict)  # arg -> meta | {pid: meta}
    input_digests: dict[str, str] = field(default_factory=dict)
    sources: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> {file: path}
    source_digests: dict[str, str] = field(default_factory=dict)
    source_stats: dict[str, Stat] = field(default_factory=dict)  # path -> the file status that was hashed
    outputs: Outputs | None = None  # FRESH: its record's outputs
    entry: dict[str, Any] | None = None  # manifest entry when FRESH
    unpublished: tuple[str, ...] = ()  # FRESH: the outputs its record names but the store does not hold
    force: bool = False  # recompute although a record may exist (--force)
    blocked_by: str = ""  # BLOCKED: the upstream unit that is not available (and why, when known)
    waits_on: str = ""  # pending: the first upstream unit computed earlier in this run
    params: Any = None  # the stage's typed Params
    params_digest: str = ""
    transient: tuple[str, ...] = ()  # outputs recorded (digests) but not published
    # MISSING with its record here but its objects not (left on a remote by `pipeline pull --stage`):
    # the record's outputs, from which its consumers' keys are known
    recorded: Outputs | None = None
    parked: bool = False  # ... and nothing this run computes reads them: not computed

    def __post_init__(self) -> None:  # a member, whatever spelled it: the engine compares members
        if type(self.state) is not State:
            object.__setattr__(self, "state", State(self.state))

    @property
    def address(self) -> str:
        return address(self.stage, self.partition)

    @property
    def pending(self) -> tuple[str, ...]:
        """The arguments whose value is not known yet (computed earlier in this run)."""
        return tuple(arg for arg in self.links if arg not in self.inputs)

    @property
    def computes(self) -> bool:
        """Whether the run computes it (or finds it made meanwhile): not FRESH, not BLOCKED or ERROR."""
        return self.state in (State.MISSING, State.STALE) and not self.parked

    def unkept(self) -> tuple[str, ...]:
        """The outputs a consumer cannot read from the store: those a FRESH record left unpublished,
        or those a unit to compute will not publish (transient)."""
        return self.unpublished if self.state is State.FRESH else self.transient

    def resolved(self, values: dict[str, Any], version: str) -> Unit:
        """A copy with more inputs known (arg -> meta, or {pid: meta} for a finer link) and, once
        none is pending, its key (``version``: its stage's)."""
        inputs, digests = {**self.inputs, **values}, dict(self.input_digests)
        for arg, meta in values.items():
            digests[arg] = tree_digest({k: m["digest"] for k, m in meta.items()}) if self.links[arg].finer \
                else meta["digest"]
        ready = all(arg in inputs for arg in self.links)
        key = cache_key(self.stage, version, self.partition.id, self.params_digest, digests,
                        self.source_digests) if ready else None
        return dataclasses.replace(self, inputs=inputs, input_digests=digests, key=key)

    def blocked(self, upstream: str) -> Unit:
        """A copy that cannot run: ``upstream`` (an address and why) is not there."""
        return dataclasses.replace(self, blocked_by=upstream)
