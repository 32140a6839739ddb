"""The one shape of a unit of work through the engine: planned, scheduled, computed."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vln3d.pipeline.stage import Partition
from vln3d.pipeline.states import State
from vln3d.store.sources import Stat

Outputs = dict[str, dict[str, Any]]


def address(stage: str, partition: Partition) -> str:
    """``stage@scan/viewpoint`` (``stage@scan``, ``stage@*``): how every message names a unit."""
    return f"{stage}@{partition.id}"


@dataclass
class Unit:
    """One stage@partition from planning to the worker: its key (None when an upstream is
    unavailable), state and cause, and everything a worker needs to compute it (picklable: it
    travels to pool and Ray workers as it is)."""

    stage: str
    partition: Partition
    state: State
    cause: str = ""
    key: str | None = None
    inputs: dict[str, Any] = field(default_factory=dict)  # arg -> meta | {pid: meta}
    input_digests: dict[str, str] = field(default_factory=dict)
    sources: dict[str, dict[str, str]] = field(default_factory=dict)  # name -> {file: path}
    source_digests: dict[str, str] = field(default_factory=dict)
    source_stats: dict[str, Stat] = field(default_factory=dict)  # path -> the file status that was hashed
    outputs: Outputs | None = None
    entry: dict[str, Any] | None = None  # manifest entry when FRESH
    force: bool = False  # recompute although a record may exist (--force)
    blocked_by: str = ""  # BLOCKED: the upstream unit that is not available
    params: Any = None  # the stage's typed Params
    params_digest: str = ""
    # Its task (a chain): units computed first in the same worker, in order; and the arguments
    # whose value and digest come from one of them, arg -> (stage, output) of the same partition.
    # A unit with pending inputs gets its key in the worker, once they are computed.
    upstream: list[Unit] = field(default_factory=list)
    pending: dict[str, tuple[str, str]] = field(default_factory=dict)
    transient: tuple[str, ...] = ()  # outputs recorded (digests) but not published
    # Other tasks run side by side with this one in the same worker (a bundle), so a batchable
    # stage's units of several partitions are computed in one call (Stage.batch).
    siblings: list[Unit] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.state = State(self.state)  # a member, whatever spelled it: the engine compares members

    @property
    def address(self) -> str:
        return address(self.stage, self.partition)
