"""The engine's shape (issue 28): plan, then schedule, then execute, then tally.

- a planned unit is never changed after planning: frozen, and a run (chains, bundles, transient
  recompute steps, a failure with --keep-going) leaves every unit of its plan as it was planned;
- the schedule is a pure function of the plan;
- the modules import downwards (the plan knows no schedule, the schedule no executor or worker,
  the store no engine);
- ``run()`` is a composition of at most 50 lines, and no function of the engine or the store is
  over 60.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
from pathlib import Path

import pytest
from test_layering import _imports

from vln3d.pipeline import run
from vln3d.pipeline.plan import Plan, Planner
from vln3d.pipeline.schedule import Open, Run, Settle, chained_stages, schedule

SRC = Path(__file__).resolve().parents[2] / "src" / "vln3d"

# module -> the engine modules it must never import (the arrows that hold plan/schedule/execute/tally apart)
NEVER = {
    "plan": {"schedule", "runner", "tally", "worker", "bundle", "executors", "ray_executor"},
    "schedule": {"runner", "tally", "worker", "bundle", "executors", "ray_executor"},
    "unit": {"plan", "schedule", "runner", "tally", "worker", "executors"},
    "tally": {"runner", "executors", "ray_executor", "bundle"},
    "worker": {"plan", "runner", "tally", "executors", "ray_executor"},
    "executors": {"plan", "runner", "tally"},
    "ray_executor": {"plan", "runner", "tally"},
}


def test_the_engine_modules_import_downwards() -> None:
    bad = []
    for mod, never in NEVER.items():
        for line, name in _imports(SRC / "pipeline" / f"{mod}.py"):
            if name.startswith("vln3d.pipeline.") and name.split(".")[2] in never:
                bad.append(f"pipeline/{mod}.py:{line} imports {name}")
    for path in sorted((SRC / "store").glob("*.py")):
        bad += [f"store/{path.name}:{line} imports {name}" for line, name in _imports(path)
                if name.startswith("vln3d.pipeline")]
    # the local stores know no remote (no cycle objects <-> remote_cache): a remote is composed behind them
    for mod in ("objects", "records"):
        bad += [f"store/{mod}.py:{line} imports {name}" for line, name in _imports(SRC / "store" / f"{mod}.py")
                if name.split(".")[-1] in ("remote", "remote_cache", "tiered", "transfer")]
    assert not bad, "\n".join(bad)


def _functions(folder: str) -> list[tuple[str, str, int]]:
    out = []
    for path in sorted((SRC / folder).glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                out.append((f"{folder}/{path.name}", node.name, (node.end_lineno or node.lineno) - node.lineno + 1))
    return out


def test_run_is_a_composition_and_no_engine_function_is_long() -> None:
    fns = _functions("pipeline") + _functions("store")
    long = [f"{f}: {name}() is {n} lines" for f, name, n in fns if n > 60]
    assert not long, "\n".join(long)
    tree = ast.parse((SRC / "pipeline" / "runner.py").read_text())
    (fn,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "run"]
    assert (fn.end_lineno or fn.lineno) - fn.lineno + 1 <= 50


def _planned(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Plan, Plan]]:
    """Every plan a run makes, with a deep copy taken as planning returned it."""
    seen: list[tuple[Plan, Plan]] = []
    real = Planner.plan

    def spy(self: Planner, *a: object, **kw: object) -> Plan:
        plan = real(self, *a, **kw)
        seen.append((plan, copy.deepcopy(plan)))
        return plan

    monkeypatch.setattr(Planner, "plan", spy)
    return seen


def _assert_unchanged(seen: list[tuple[Plan, Plan]]) -> None:
    assert seen
    for plan, before in seen:
        for u, was in zip(plan.all(), before.all(), strict=True):
            assert u == was, f"{u.address} changed after planning"


@pytest.mark.parametrize("ref, jobs", [("engine_stages:PIPELINE", 1), ("engine_stages:TRANSIENT_PIPELINE", 1),
                                       ("engine_stages:TRANSIENT_PIPELINE", 2), ("engine_stages:BATCH_PIPELINE", 1)])
def test_a_run_never_changes_a_planned_unit(make_engine, monkeypatch, ref, jobs) -> None:
    seen = _planned(monkeypatch)
    eng = make_engine(ref=ref)
    assert run(eng, jobs=jobs, progress=False).ok
    # gen's new bytes: everything downstream is planned pending (its key known only as it runs)
    assert run(make_engine({"gen": {"seed": 5}}, ref=ref), jobs=jobs, progress=False).ok
    _assert_unchanged(seen)


def test_a_failed_run_never_changes_a_planned_unit(make_engine, monkeypatch) -> None:
    seen = _planned(monkeypatch)
    eng = make_engine({"gen": {"fail": ["s0/v1"]}})
    rep = run(eng, keep_going=True, progress=False)
    assert not rep.ok and rep.skipped  # the failure's dependents are skipped, nothing planned is touched
    _assert_unchanged(seen)


def test_a_unit_is_frozen(make_engine) -> None:
    eng = make_engine()
    with Planner(eng) as planner:
        plan = planner.plan(["total"])
    u = next(plan.all())
    with pytest.raises(dataclasses.FrozenInstanceError):
        u.key = "sha256:0"  # type: ignore[misc]


def test_the_schedule_is_a_pure_function_of_the_plan(make_engine) -> None:
    eng = make_engine(ref="engine_stages:TRANSIENT_PIPELINE")
    with Planner(eng) as planner:
        plan = planner.plan([s.name for s in eng.pipeline.stages])
    before = copy.deepcopy(plan)
    chain = chained_stages(eng.pipeline, set(plan.order))
    steps = schedule(plan, eng.pipeline, chain)
    assert steps == schedule(plan, eng.pipeline, chain)
    assert list(plan.all()) == list(before.all())
    # every unit to compute is in exactly one task's steps as a unit it computes, every stage settles once
    owned = [u.address for s in steps if isinstance(s, Run) for t in s.tasks for u in t.units()
             if u.stage in chain or u is t.head]
    assert sorted(owned) == sorted(u.address for u in plan.all() if u.computes)
    assert sorted(s.stage for s in steps if isinstance(s, Settle)) == sorted(plan.order)
    assert [s.stage for s in steps if isinstance(s, Open)] == list(plan.order)


def test_one_digest_helper_writes_and_reads_sha256_names() -> None:
    """The engine, the store and the CLI write and read ``sha256:<hex>`` through vln3d.digests only."""
    from vln3d import digests

    bad = []
    for folder in ("pipeline", "store", "cli"):
        for path in sorted((SRC / folder).glob("*.py")):
            text = path.read_text()
            bad += [f"{folder}/{path.name}: {pat}" for pat in ('"sha256:" +', 'removeprefix("sha256:")', '[7:]')
                    if pat in text]
    assert not bad, "\n".join(bad)
    d = digests.name("ab" * 32)
    assert digests.is_digest(d) and digests.hex_of(d) == "ab" * 32 and digests.short(d) == "sha256:" + "ab" * 6 + "..."
    assert not digests.is_digest("machine-dependent") and digests.short("machine-dependent") == "machine-dependent"


def test_one_way_to_add_a_cli_command() -> None:
    """Every command comes from a CLI module's add_parsers, with its handler; build_parser is short."""
    from vln3d.cli import COMMAND_MODULES
    from vln3d.cli.args import build_parser

    tree = ast.parse((SRC / "cli" / "args.py").read_text())
    (fn,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "build_parser"]
    assert (fn.end_lineno or fn.lineno) - fn.lineno + 1 < 40
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert len(sub.choices) >= 15 and all(callable(p.get_default("handler")) for p in sub.choices.values())
    assert all(hasattr(m, "add_parsers") for m in COMMAND_MODULES)


def test_the_engine_knows_no_command_section() -> None:
    """`ablate` is the CLI's and the experiments' word: the engine refuses it unless told to leave it."""
    from vln3d.config import Config, RunOptions
    from vln3d.errors import ConfigError
    from vln3d.pipeline import Engine

    for path in (SRC / "pipeline").glob("*.py"):
        assert "ablate" not in path.read_text().replace("ablate, the studies", ""), path.name
    cfg = Config(RunOptions(), {"ablate": {"settings": ["3d"]}}, "t")
    with pytest.raises(ConfigError, match="unknown section 'ablate'"):
        Engine.from_config(cfg)
    Engine.from_config(cfg, ignore={"ablate"})


def test_the_edit_loop_holds_the_engine_safety_tests() -> None:
    """`make test-fast` selects by marker; the engine's own fast tests (transient outputs, bundles,
    the remote, the store invariants) carry it."""
    funcs = Path(__file__).resolve().parents[1] / "func"
    for name in ("test_engine_run", "test_transient", "test_bundles", "test_remote", "test_store_invariants"):
        assert "pytestmark = pytest.mark.fast" in (funcs / f"{name}.py").read_text(), name
    make = (Path(__file__).resolve().parents[2] / "Makefile").read_text()
    assert '-m "fast and not slow"' in make.split("test-fast:")[1].split("\n\n")[0]
