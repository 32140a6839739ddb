"""Reading through a remote cache: a unit whose key's run record the remote holds is taken from it
instead of computed.

The planner knows a unit's key before it runs it. When this store has no record of that key and
the remote has one, the record is checked — it must be the record of that key: its stage,
partition and the key recomputed from its version, params, inputs and sources — and the unit is
taken when every object it published is here or on the remote. ``pull_objects`` (``pipeline run
--remote``) then fetches those objects, each hashed before it enters the store, and writes the
record last; otherwise (``pipeline pull``, ``status --remote``) the records are only held in
memory here, for the caller to write or to show.

With ``remote.check`` (``run --remote --check FRACTION``) the records taken are held in memory
while the run is planned; :meth:`ReadThrough.check` then recomputes that share of them
(:mod:`vln3d.pipeline.recheck`) before any is written. A record whose outputs are not what its
unit computes (or that cannot be checked) is not used: the run is planned again without it, and
computes that unit and what follows from it here.
"""

from __future__ import annotations

import dataclasses
import secrets
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, TextIO

from vln3d.errors import Vln3dError
from vln3d.log import get
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.keys import key_problem
from vln3d.pipeline.states import Direction, State
from vln3d.pipeline.unit import Unit
from vln3d.store.codecs import published_refs
from vln3d.store.remote_cache import RemoteCache
from vln3d.store.transfer import TransferReport, transfer

if TYPE_CHECKING:
    from vln3d.pipeline.plan import Plan

LOG = get("remote")


def record_problem(rec: dict[str, Any], unit: Unit) -> str:
    """Why a record read from a remote is not the record of ``unit``'s key ("" when it is)."""
    key, why = key_problem(rec)
    if why:
        return why
    if rec["stage"] != unit.stage or rec["partition"] != unit.partition.id:
        return f"it is the record of {rec['stage']}@{rec['partition']}"
    if key != unit.key:
        return f"its content makes the key {key}, not the one it is filed under"
    return ""


class ReadThrough:
    """The planner's hook: finds units on the remote, takes them (see the module docstring)."""

    def __init__(self, engine: Engine, *, pull_objects: bool, progress: bool = False,
                 stream: TextIO | None = None) -> None:
        assert engine.remote is not None
        self.engine, self.remote = engine, engine.remote
        self.pull_objects, self.progress, self.stream = pull_objects, progress, stream
        self.known: dict[str, dict[str, Any]] = {}  # key -> record taken (held in memory without pull_objects)
        self.taken: Counter[str] = Counter()  # stage -> units taken from the remote
        self.report = TransferReport(Direction.PULL, self.remote.where)
        self.share = engine.remote_options.check if pull_objects else 0.0  # recomputed before trusted
        self.unchecked: set[str] = set()  # keys taken, their records not yet written (checking)
        self.rejected: set[str] = set()  # keys whose remote record failed its check: computed here
        self.checked: list[str] = []  # one line per unit checked

    def record(self, key: str) -> dict[str, Any] | None:
        return self.known.get(key)

    def find(self, units: list[Unit]) -> set[str]:
        """The addresses of ``units`` (planned, not FRESH) taken from the remote."""
        remote: RemoteCache = self.remote
        wanted = [u for u in units if u.key and u.state in (State.MISSING, State.STALE) and not u.force
                  and u.key not in self.known and u.key not in self.rejected and remote.has_record(u.key)]
        if not wanted:
            return set()
        with ThreadPoolExecutor(max_workers=remote.jobs) as pool:
            recs = list(pool.map(self._read, wanted))
        found: dict[str, tuple[Unit, dict[str, Any]]] = {}
        for u, rec in zip(wanted, recs, strict=True):
            if rec is None:
                continue
            refs = published_refs(rec)
            if all(self.engine.objects.reachable(d, e) for d, e in refs):
                found[u.address] = (u, rec)
        if self.pull_objects and found:
            refs = {r for _, rec in found.values() for r in published_refs(rec)}
            rep, bad = transfer(remote, self.engine.objects, refs, progress=self.progress, stream=self.stream)
            self.report.add(rep)
            found = {a: (u, rec) for a, (u, rec) in found.items() if not set(published_refs(rec)) & bad}
        for u, rec in found.values():
            if self.pull_objects and self.share:
                self.unchecked.add(rec["key"])  # written once checked (or not drawn): ReadThrough.check
            elif self.pull_objects:
                self.engine.records.write(rec)  # last: after every object it names is here
                self.report.records_sent += 1
            self.known[rec["key"]] = rec
            self.taken[u.stage] += 1
            LOG.debug("took %s from %s (record %s)", u.address, remote.where, rec["key"])
        if found:
            LOG.info("%d units of %s found on %s", len(found), units[0].stage, remote.where)
        return set(found)

    def check(self, plan: Plan, replan: Callable[[], Plan], seed: int | None = None) -> Plan:
        """Recompute ``remote.check`` of the units ``plan`` took from the remote and compare; write
        the records of those that pass (and of those not drawn), and plan again without those that
        fail. Returns the plan to run."""
        from vln3d.pipeline.recheck import Verdict, recheck, sample

        seed = secrets.randbelow(2**31) if seed is None else seed
        seen: set[str] = set()
        while True:  # a plan made again may take other units from the remote: they are checked too
            drawn = [u for u in plan.all() if u.key in self.unchecked and u.key not in seen]
            seen.update(u.key or "" for u in drawn)
            failed = False
            for u in sample(drawn, self.share, seed) if drawn else ():
                c = recheck(self.engine, plan, u, self.known[u.key or ""], self.known)
                self.checked.append(f"{c.verdict.value}: {c.line()}")
                LOG.info("check %s: %s", c.verdict.value, c.line())
                if c.verdict is not Verdict.MATCH:
                    failed = True
                    self.rejected.add(u.key or "")
                    self.known.pop(u.key or "", None)
                    self.report.failed.append(f"remote {self.remote.where}: the run record of {c.line()}; not "
                                              "used, computed here (`pipeline verify --remote` checks the remote)")
            if not failed:
                break
            plan = replan()
        for u in plan.all():
            if u.key in self.unchecked and u.key in self.known and u.state is State.FRESH:
                self.engine.records.write(self.known[u.key])  # checked, or not drawn: trusted now
                self.report.records_sent += 1
        self.unchecked.clear()
        self.taken = Counter(u.stage for u in plan.all() if u.key in self.known and u.state is State.FRESH)
        return dataclasses.replace(plan, taken=dict(self.taken))

    def _read(self, u: Unit) -> dict[str, Any] | None:
        try:
            rec = self.remote.read_record(u.key or "")
        except Vln3dError as e:
            self.report.failed.append(str(e))
            return None
        if rec is None:
            return None
        why = record_problem(rec, u)
        if why:
            self.report.failed.append(f"remote {self.remote.where}: the run record filed under {u.key} is not "
                                      f"{u.address}'s: {why}; not used (`pipeline push` or `verify --remote "
                                      "--repair` from a store that has it replaces it)")
            return None
        return rec
