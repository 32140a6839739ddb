"""Scheduling: a pure function from a :class:`~vln3d.pipeline.plan.Plan` to frozen tasks, in steps.

- **Chains.** A stage that a selected stage of the same partitions consumes is chained: its units
  to compute go into that consumer's tasks, so one worker runs a viewpoint's
  ``cameras -> segment -> project -> voxelize -> sample_queries`` back to back, keys computed in
  the worker as each input appears, with no barrier between the stages.
- **Recompute steps.** A task that reads an output its producer did not publish (a transient
  stage) recomputes that producer first, in the same worker, from its record (and, before it,
  the producers of its own unpublished inputs).
- **Bundles.** Tasks whose chains hold a unit of a batchable stage (``Stage.batch``) go to a worker
  together, as many as one batch call takes (:mod:`vln3d.pipeline.bundle`).
- **Settling.** The steps say when each stage's units are all done (its manifests are written):
  a chained stage settles before a stage that reads it other than one to one, or once no later
  stage can take its units into a task; its units no task took are then tasks of their own.

:func:`resolve` fills in, just before a task is sent, the inputs that earlier tasks computed
(a new task: the planned one is never changed).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from vln3d.pipeline.dag import Pipeline, relation
from vln3d.pipeline.plan import Plan
from vln3d.pipeline.stage import Stage
from vln3d.pipeline.unit import Outputs, Unit


@dataclass(frozen=True)
class Task:
    """What one worker call computes: ``steps``, units of one partition in order (the last, the
    head, is the unit the task is for), and ``siblings``, other chains run side by side with it
    (a bundle)."""

    steps: tuple[Unit, ...]
    siblings: tuple[Task, ...] = ()

    @property
    def head(self) -> Unit:
        return self.steps[-1]

    @property
    def address(self) -> str:
        return self.head.address

    def chains(self) -> tuple[Task, ...]:
        """This chain and its siblings', each as a task of its own."""
        return (dataclasses.replace(self, siblings=()), *self.siblings)

    def units(self) -> Iterator[Unit]:
        """Every unit the task holds, chain by chain, in order."""
        for chain in self.chains():
            yield from chain.steps


@dataclass(frozen=True)
class Open:
    """A stage begins: its planned counts are taken (``chained``: its units are computed in the
    tasks of its consumers)."""

    stage: str
    chained: bool


@dataclass(frozen=True)
class Run:
    """Tasks to run side by side (one stage's, or a chained stage's units no consumer took)."""

    tasks: tuple[Task, ...]


@dataclass(frozen=True)
class Settle:
    """Every unit of a stage is done: its manifests can be written."""

    stage: str


Step = Open | Run | Settle


def chained_stages(pipe: Pipeline, selected: set[str]) -> set[str]:
    """The selected stages that a selected stage of the same partitions consumes: their units are
    computed in that consumer's tasks (one worker runs a viewpoint's chain, no stage barrier)."""
    return {inp.stage for s in pipe.order if s.name in selected for inp in s.inputs.values()
            if relation(s, pipe.by_name[inp.stage]) == "same"}


def schedule(plan: Plan, pipe: Pipeline, chain: set[str]) -> tuple[Step, ...]:
    """The steps of a run of ``plan``: for each stage in order, the chained stages it reads other
    than one to one settled first, then its tasks, then the stages no later stage can absorb."""
    steps: list[Step] = []
    taken: set[str] = set()  # units to compute that a task holds as a chained step
    open_: list[str] = []
    order = [pipe.by_name[name] for name in plan.order]
    for i, stage in enumerate(order):
        for x in list(open_):
            if any(inp.stage == x and relation(stage, pipe.by_name[x]) != "same" for inp in stage.inputs.values()):
                steps += _settle(plan, pipe, x, taken, open_)
        steps.append(Open(stage.name, stage.name in chain))
        if not plan.units[stage.name]:
            continue
        open_.append(stage.name)
        if stage.name not in chain:
            steps.append(Run(bundles(pipe, _tasks(plan, stage.name, chain, taken))))
            steps += _settle(plan, pipe, stage.name, chain, taken, open_)
        later = order[i + 1:]
        for x in reversed(list(open_)):
            if not _absorbable(pipe, x, later, open_):
                steps += _settle(plan, pipe, x, chain, taken, open_)
    return tuple(steps)


def _tasks(plan: Plan, name: str, chain: set[str], taken: set[str]) -> list[Task]:
    """The tasks of a stage's units to compute that no task holds yet; each takes in the units of
    chained stages it reads one to one that no earlier task holds."""
    tasks = [task_of(plan, u, lambda p: p.stage in chain and p.address not in taken)
             for u in plan.units[name] if u.computes and u.address not in taken]
    taken.update(u.address for t in tasks for u in t.steps if u.computes)
    return tasks


def _settle(plan: Plan, pipe: Pipeline, name: str, chain: set[str], taken: set[str],
            open_: list[str]) -> list[Step]:
    """Settle a stage: its units to compute that no task took, as tasks, then its manifests."""
    open_.remove(name)
    left = _tasks(plan, name, chain, taken)
    return [Run(bundles(pipe, left)), Settle(name)] if left else [Settle(name)]


def _reads_one_to_one(pipe: Pipeline, consumer: Stage, producer: str) -> bool:
    return any(inp.stage == producer and relation(consumer, pipe.by_name[producer]) == "same"
               for inp in consumer.inputs.values())


def _absorbable(pipe: Pipeline, x: str, later: Sequence[Stage], open_: Sequence[str]) -> bool:
    """Whether a later stage's tasks can still take in ``x``'s units: it reads ``x`` one to one,
    or reads a chained stage whose units carry ``x``'s in their own chains."""
    return (any(_reads_one_to_one(pipe, s, x) for s in later)
            or any(y != x and _reads_one_to_one(pipe, pipe.by_name[y], x) and _absorbable(pipe, y, later, open_)
                   for y in open_))


def task_of(plan: Plan, head: Unit, chained: Callable[[Unit], bool]) -> Task:
    """The task of ``head``: before it, the units it reads one to one that ``chained`` says it
    computes itself (each with what it needs first), and the producers of any unpublished input."""
    steps: dict[str, Unit] = {}

    def visit(u: Unit) -> None:
        for link in u.links.values():
            p = None if link.finer else plan.unit(link.stage, link.partitions[0])
            if p is None or p.address in steps:
                continue
            same = p.partition == u.partition and p.computes and chained(p)
            if same or link.output in p.unkept():
                visit(p)
                steps[p.address] = p
    visit(head)
    return Task((*steps.values(), head))


def alone(plan: Plan, unit: Unit) -> Task:
    """``unit`` as a task of its own: its inputs from earlier tasks (recomputing only what they did
    not publish)."""
    return task_of(plan, unit, lambda _: False)


def bundles(pipe: Pipeline, tasks: Sequence[Task]) -> tuple[Task, ...]:
    """Tasks whose chains hold a unit of a batchable stage (``Stage.batch``), so many to a worker
    task as one batch call takes (the first of each bundle carries the rest as ``siblings``); the
    others as they are."""
    out: list[list[Task]] = []
    filling: dict[int, list[Task]] = {}
    for t in tasks:
        k = max(pipe.stage(u.stage).units_per_call(u.params) for u in t.steps)
        group = filling.get(k)
        if k > 1 and group is not None and len(group) < k:
            group.append(t)
            continue
        out.append([t])
        if k > 1:
            filling[k] = out[-1]
    return tuple(dataclasses.replace(g[0], siblings=tuple(g[1:])) for g in out)


def resolve(task: Task, pipe: Pipeline, known: Mapping[str, Outputs], why: Mapping[str, str]) -> Task:
    """``task`` with the inputs that earlier tasks computed filled in (``known``: address -> outputs;
    ``why``: address -> why it is not there) and the keys that follow; a unit that reads one that
    is not there is marked blocked (its worker reports it skipped)."""
    chains = []
    for chain in task.chains():
        inside = {u.address for u in chain.steps}
        chains.append(Task(tuple(_resolve_unit(u, pipe, known, why, inside) for u in chain.steps)))
    return dataclasses.replace(chains[0], siblings=tuple(chains[1:]))


def _resolve_unit(u: Unit, pipe: Pipeline, known: Mapping[str, Outputs], why: Mapping[str, str],
                  inside: set[str]) -> Unit:
    values: dict[str, Any] = {}
    for arg in u.pending:
        link = u.links[arg]
        srcs = link.sources()
        if any(s in inside for s in srcs):
            continue  # computed earlier in this task: the worker fills it in
        gone = next((s for s in srcs if s not in known), None)
        if gone is not None:
            return u.blocked(f"{gone} {why.get(gone, 'is not available')}")
        metas = {pid: known[s][link.output] for pid, s in zip(link.partitions, srcs, strict=True)}
        values[arg] = metas if link.finer else metas[link.partitions[0]]
    return u.resolved(values, pipe.stage(u.stage).version) if values else u
