"""Check what a run record claims by running its unit again (Nix's ``--check``).

A record's key is a function of what the unit read, so a record filed under the right key can
still claim the wrong outputs (another viewpoint's voxels, an edited metrics file): nothing but
the unit itself says what its outputs are. :func:`recheck` recomputes one planned unit in this
process, from the inputs its plan names, in a scratch folder (a resumable stage starts from
nothing, not from a checkpoint), publishes nothing and compares:

- a **portable** stage (the same bytes on every x86-64 CPU): byte for byte;
- a machine-dependent one recorded with this machine's code paths (the same CPU features,
  kernels, threads and libraries): byte for byte too, a run is deterministic on one machine;
- one recorded elsewhere: arrays within :data:`ARRAY_RTOL` of each other, JSON numbers within
  the smoke run's tolerances (:data:`TOLERANCE`, by name), other bytes not compared (UNCHECKED).

``pipeline verify --recompute`` and ``pipeline run --remote --check`` sample units with
:func:`sample` and call :func:`recheck` on each.
"""

from __future__ import annotations

import enum
import math
import random
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vln3d.errors import ConfigError
from vln3d.log import get
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.plan import Plan, Planner
from vln3d.pipeline.schedule import alone
from vln3d.pipeline.states import State
from vln3d.pipeline.unit import Unit
from vln3d.pipeline.worker import TaskRun, _environment, _provenance
from vln3d.progress import Progress, Tick
from vln3d.store.codecs import load_artifact, save_output
from vln3d.store.maintenance import quarantine_record
from vln3d.store.objects import DigestOnlyStore

# what names the machine a unit ran on: the CPU, the code paths its libraries chose, their versions
# (compared where both runs name them: which libraries a process had loaded varies)
MACHINE_KEYS = ("cpu", "cpu_flags", "cpu_count", "isa_numpy", "isa_torch", "isa_numba", "numpy", "torch", "cuda")
# across machines: absolute tolerances of the navigation and pretraining metrics, by name (those
# of tests/smoke/metrics.json); any other number within RELATIVE of the recorded one
TOLERANCE = {"acc": 0.03, "bacc": 0.03, "loss": 0.02, "sr": 0.17, "spl": 0.17, "osr": 0.17, "ndtw": 0.15,
             "ne": 1.0, "tl": 1.5}
RELATIVE = 0.05
LOG = get("recheck")
ARRAY_RTOL = 0.05  # |recomputed - recorded| / |recorded| of a float array (its L2 norms)


class Verdict(enum.Enum):
    MATCH = "match"  # the record's outputs are what its unit computes
    DIFFERS = "differs"  # they are not: the record is wrong (forged, swapped, damaged)
    UNCHECKED = "unchecked"  # it could not be decided here (the recompute failed; bytes of another machine)


@dataclass(frozen=True)
class Check:
    """What recomputing one unit said of its record."""

    address: str
    key: str
    verdict: Verdict
    how: str  # byte for byte, within tolerance, or why it is unchecked / what differs

    def line(self) -> str:
        return f"{self.address} (record {self.key}): {self.how}"


def parse_amount(text: str, flag: str) -> float | int:
    """``FRACTION`` (with a point: 0.1, 1.0) or ``N`` (a whole number of units)."""
    try:
        value: float | int = float(text) if any(c in text for c in ".eE") else int(text)
    except ValueError:
        value = -1
    if (isinstance(value, float) and not 0.0 < value <= 1.0) or (isinstance(value, int) and value < 1):
        raise ConfigError(f"{flag} {text!r}: give a share of the units (0.1, 1.0) or a number of them (5)")
    return value


def sample(units: Sequence[Unit], amount: float | int, seed: int, always: Sequence[str] = ()) -> list[Unit]:
    """``amount`` of ``units`` (a share, at least one, or a number), drawn with ``seed``; the
    addresses in ``always`` (suspects) are taken whatever the draw."""
    n = min(len(units), math.ceil(amount * len(units)) if isinstance(amount, float) else amount)
    chosen = {u.address for u in random.Random(seed).sample(list(units), n)} | set(always)
    return [u for u in units if u.address in chosen]


def recheck_store(engine: Engine, amount: float | int, stages: Sequence[str] = (), seed: int = 0,
                  suspects: Sequence[str] = (), stream: Any = None) -> list[Check]:
    """``pipeline verify --recompute``: recompute a sample of the store's units that the config
    plans FRESH (of ``stages``, all by default; the addresses in ``suspects`` always) and set
    aside every record whose outputs differ (:func:`~vln3d.store.maintenance.quarantine_record`),
    so the next run recomputes its unit."""
    for name in stages:
        engine.pipeline.stage(name)
    with Planner(engine) as planner:
        plan = planner.plan(list(stages) or [s.name for s in engine.pipeline.stages])
    fresh = [u for u in plan.all() if u.state is State.FRESH and (not stages or u.stage in stages)]
    chosen = sample(fresh, amount, seed, [a for a in suspects if any(u.address == a for u in fresh)])
    bar = Progress("recompute", len(chosen), stream)
    checks = []
    for u in chosen:
        rec = engine.records.read(u.key or "")
        if rec is None:  # set aside by an earlier check of this verify
            continue
        c = recheck(engine, plan, u, rec)
        LOG.info("recompute %s: %s", c.verdict.value, c.line())
        if c.verdict is Verdict.DIFFERS:
            quarantine_record(engine.store_root, u.key or "", c.how)
        bar.update(Tick.FAILED if c.verdict is Verdict.DIFFERS else Tick.DONE)
        checks.append(c)
    bar.close()
    return checks


def recheck(engine: Engine, plan: Plan, unit: Unit, record: Mapping[str, Any],
            known: Mapping[str, Mapping[str, Any]] | None = None) -> Check:
    """Recompute ``unit`` (planned FRESH, with ``record`` its run record) and compare its outputs
    with the record's. ``known``: key -> record of units not (yet) in the store (taken from a
    remote, unchecked), whose outputs a transient input is recomputed from."""
    stage = engine.pipeline.stage(unit.stage)
    task = alone(plan, unit)
    known = known or {}
    with tempfile.TemporaryDirectory(prefix="vln3d-check-") as tmp:
        run = TaskRun(engine.pipeline, engine.store_root, engine.remote_options if engine.remote else None,
                      work_root=Path(tmp))
        try:
            for u in task.steps[:-1]:
                run.adopt(u, known.get(u.key or ""))
            out = run.compute(unit)
        except Exception as e:  # a stage failure: the record is not judged by it
            return Check(unit.address, unit.key or "", Verdict.UNCHECKED,
                         f"recomputing it failed ({type(e).__name__}: {e}); not checked")
        provenance = _provenance(stage, unit)
        same_machine = _same_machine(record.get("env", {}), _environment())
        portable = engine.portability[stage.name].outputs
        problems, loose = [], []
        for name, spec in stage.outputs.items():
            recorded = record["outputs"].get(name)
            got = save_output(DigestOnlyStore(), spec, out[name], provenance)
            if recorded is None:
                problems.append(f"output {name!r} is not in the record")
            elif recorded.get("digest") == got["digest"]:
                continue
            elif portable or same_machine:
                why = "a portable stage" if portable else "recorded with this machine's code paths"
                problems.append(f"output {name!r}: recorded {recorded.get('digest')}, recomputed {got['digest']} "
                                f"({why}: the bytes must match)")
            else:
                verdict = _within_tolerance(engine, spec.kind, recorded, out[name])
                (problems if verdict.startswith("differs") else loose).append(f"output {name!r} {verdict}")
    if problems:
        return Check(unit.address, unit.key or "", Verdict.DIFFERS, "; ".join(problems))
    if any("not compared" in line for line in loose):
        return Check(unit.address, unit.key or "", Verdict.UNCHECKED, "; ".join(loose))
    how = "the same bytes" if not loose else "within tolerance (recorded on another machine): " + "; ".join(loose)
    return Check(unit.address, unit.key or "", Verdict.MATCH, how)


def _same_machine(recorded: Mapping[str, Any], here: Mapping[str, Any]) -> bool:
    both = [k for k in MACHINE_KEYS if k in recorded and k in here]
    return "cpu" in both and all(recorded[k] == here[k] for k in both)


def _within_tolerance(engine: Engine, kind: str, recorded: Mapping[str, Any], value: Any) -> str:
    """"within tolerance", "differs: ..." or "not compared (...)" for a machine-dependent output."""
    if kind not in ("array", "json"):
        return f"not compared (a {kind} of another machine's bytes)"
    try:
        before = load_artifact(engine.objects, recorded)
    except Exception as e:
        return f"differs: the recorded object cannot be read ({type(e).__name__}: {e})"
    if kind == "array":
        a, b = np.asarray(value), np.asarray(before)
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"differs: recorded {b.dtype}{list(b.shape)}, recomputed {a.dtype}{list(a.shape)}"
        if a.dtype.kind not in "fc":
            return "within tolerance" if np.array_equal(a, b) else "differs: integer values differ"
        a64, b64 = a.astype(np.float64), b.astype(np.float64)
        rel = float(np.linalg.norm(a64 - b64) / max(float(np.linalg.norm(b64)), 1e-12))
        return "within tolerance" if rel <= ARRAY_RTOL else f"differs: relative L2 difference {rel:.3g} > {ARRAY_RTOL}"
    bad = _json_diff(before, value, "")
    return "within tolerance" if not bad else f"differs: {bad}"


def _json_diff(a: Any, b: Any, path: str) -> str:
    """The first place two JSON values differ beyond tolerance ("" when none)."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        if set(a) != set(b):
            return f"{path or '/'}: keys {sorted(set(a) ^ set(b))[:5]} on one side only"
        return next((d for k in sorted(a) if (d := _json_diff(a[k], b[k], f"{path}/{k}"))), "")
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} items recorded, {len(b)} recomputed"
        return next((d for i, (x, y) in enumerate(zip(a, b, strict=True)) if (d := _json_diff(x, y, f"{path}/{i}"))),
                    "")
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        name = path.rsplit("/", 1)[-1]
        tol = TOLERANCE.get(name, RELATIVE * max(abs(a), abs(b)))
        return "" if abs(a - b) <= tol or (math.isnan(a) and math.isnan(b)) else \
            f"{path}: recorded {a}, recomputed {b} (tolerance {tol:.3g})"
    return "" if a == b else f"{path}: recorded {a!r}, recomputed {b!r}"
