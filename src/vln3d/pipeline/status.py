"""``pipeline status``: FRESH / STALE(cause) / MISSING per stage and scan, with counts.

A unit is FRESH when the store holds the run record of its current key and the code that made
it is the stage's current source; STALE when the manifest's last run differs in params,
version, inputs, sources or code; MISSING when it never ran (or this store lacks it).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from vln3d.pipeline.code import vouched
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.plan import Planner, Unit, group_by_scan
from vln3d.pipeline.states import State

if TYPE_CHECKING:  # --remote only: a plain status loads no remote code
    from vln3d.pipeline.through import ReadThrough

CODE_DRIFT = "code: source changed since it ran, version not bumped (bump it, or run --force)"


@dataclass
class StatusRow:
    """One stage in one scan (``_all`` for per="all" stages)."""

    stage: str
    scan: str
    fresh: int = 0
    stale: int = 0
    missing: int = 0
    remote: int | None = None  # units of the current keys the remote cache holds (status --remote)
    causes: Counter = field(default_factory=Counter)
    units: list[dict[str, str]] = field(default_factory=list)

    def count(self, state: State) -> None:
        """One more unit in ``state`` (FRESH, STALE or MISSING: what unit_state gives)."""
        if state is State.FRESH:
            self.fresh += 1
        elif state is State.STALE:
            self.stale += 1
        else:
            self.missing += 1

    @property
    def state(self) -> State:
        if self.stale:
            return State.STALE
        return State.MISSING if self.missing else State.FRESH

    def as_dict(self, detail: bool = False) -> dict[str, Any]:
        d = {"stage": self.stage, "scan": self.scan, "state": self.state, "fresh": self.fresh,
             "stale": self.stale, "missing": self.missing, "causes": dict(self.causes)}
        if self.remote is not None:
            d["remote"] = self.remote
        if detail:
            d["units"] = self.units
        return d


def unit_state(engine: Engine, planner: Planner, u: Unit) -> tuple[str, str]:
    """The reported state of one planned unit (code drift and blocked inputs resolved)."""
    stage = engine.pipeline.stage(u.stage)
    if u.state is State.FRESH:
        if u.entry is not None and not engine.code.is_current(stage, u.entry.get("code")) and not vouched(
                u.entry, planner.manifests.entry(u.stage, u.partition), engine.code.of(stage)):
            return State.STALE, CODE_DRIFT
        return State.FRESH, ""
    if u.state is State.BLOCKED:
        has_entry = planner.manifests.entry(u.stage, u.partition) is not None
        return (State.STALE if has_entry else State.MISSING), f"inputs: {u.waits_on or u.blocked_by} is not fresh"
    if u.pending:  # an input of it is not fresh: the unit is as stale as its entry says
        return u.state, f"inputs: {u.waits_on} is not fresh"
    if u.state is State.ERROR:
        return State.MISSING, u.cause
    return u.state, u.cause


ON_REMOTE = "on the remote, not here: `pipeline pull` or `pipeline run --remote` takes it"


def status(engine: Engine, stages: Sequence[str] = (), remote: bool = False) -> list[StatusRow]:
    """Status rows for every stage (or the named ones), in topological order. ``remote``: also
    count what the remote cache holds (planned through it, so that what only it has is named)."""
    pipe = engine.pipeline
    for s in stages:
        pipe.stage(s)
    wanted = set(stages) or {s.name for s in pipe.stages}
    through = None
    if remote:
        from vln3d.pipeline.sync import need_remote
        from vln3d.pipeline.through import ReadThrough

        need_remote(engine, "pipeline status --remote")
        through = ReadThrough(engine, pull_objects=False)
    rows: list[StatusRow] = []
    with Planner(engine, through=through) as planner, engine.code.steady():
        plan = planner.plan(list(wanted), lazy=True)
        for name in plan.order:
            if name in wanted:
                rows += _rows(engine, planner, name, plan.units[name], through)
    return rows


def _rows(engine: Engine, planner: Planner, name: str, units: Sequence[Unit],
          through: ReadThrough | None) -> list[StatusRow]:
    """One stage's rows, a row per scan."""
    rows = []
    for scan, group in sorted(group_by_scan(list(units)).items()):
        row = StatusRow(name, scan, remote=0 if through is not None else None)
        for u in group:
            state, cause = unit_state(engine, planner, u)
            if through is not None:
                from vln3d.pipeline.sync import on_remote

                row.remote += on_remote(engine, u, through)
                if state is State.FRESH and not engine.records.exists(u.key or ""):
                    state, cause = State.MISSING, ON_REMOTE
            row.count(state)
            if cause:
                row.causes[cause] += 1
            row.units.append({"unit": u.address, "state": state, "cause": cause})
        rows.append(row)
    return rows
