"""The runner: caching, early cutoff, invalidation causes, failures, selection, manifests."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from conftest import read_log
from vln3d.pipeline import run, status
from vln3d.pipeline.describe import unit_detail
from vln3d.store.maintenance import verify
from vln3d.store.manifests import iter_manifests, read_manifest, write_manifest

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)


def computed(log) -> Counter:
    return Counter(line.split()[0] for line in read_log(log))


def states(engine) -> dict[str, str]:
    return {f"{r.stage}:{r.scan}": r.state for r in status(engine)}


def test_second_run_computes_nothing(make_engine, test_log):
    eng = make_engine()
    rep = run(eng, progress=False)
    assert rep.ok
    assert computed(test_log) == {"gen": 8, "square": 8, "total": 2, "summary": 1}
    assert [(s.stage, s.ran) for s in rep.stages] == [("gen", 8), ("square", 8), ("total", 2), ("summary", 1)]
    test_log.unlink()
    rep = run(make_engine(), progress=False)
    assert rep.ok and read_log(test_log) == []
    assert all(s.cached == s.partitions for s in rep.stages)
    assert set(states(eng).values()) == {"FRESH"}


def test_results_are_correct(make_engine):
    eng = make_engine()
    run(eng, progress=False)
    detail = unit_detail(eng, "summary@*")
    doc = detail["outputs"]["doc"]["content"]
    from engine_stages import GenParams, gen
    from vln3d.pipeline import Partition

    expect = sum(float(np.sum(gen(GenParams(), Partition("s0", f"v{j}"))["x"] ** 2)) for j in range(4))
    assert doc["s0"] == pytest.approx(round(expect, 6), rel=1e-6)


def test_changing_a_downstream_param_reruns_only_that_stage(make_engine, test_log):
    run(make_engine(), progress=False)
    test_log.unlink()
    eng = make_engine({"total": {"scale": 2.0}})
    rows = {r.stage: r for r in status(eng)}
    assert rows["total"].state == "STALE" and "params: scale" in next(iter(rows["total"].causes))
    assert rows["gen"].state == "FRESH" and rows["square"].state == "FRESH"
    assert rows["summary"].state == "STALE"
    run(eng, progress=False)
    assert computed(test_log) == {"total": 2, "summary": 1}


def test_early_cutoff_when_upstream_reproduces_identical_bytes(make_engine, test_log):
    run(make_engine(), progress=False)
    test_log.unlink()
    eng = make_engine({"gen": {"label": "changed"}})
    rows = {r.stage: r for r in status(eng)}
    assert rows["gen"].state == "STALE"
    run(eng, progress=False)
    assert computed(test_log) == {"gen": 8}  # identical bytes: square/total/summary not rerun


def test_unkeyed_param_changes_nothing(make_engine, test_log):
    run(make_engine(), progress=False)
    test_log.unlink()
    run(make_engine({"gen": {"note": "recorded only"}}), progress=False)
    assert read_log(test_log) == []


def test_upstream_change_propagates_with_input_causes(make_engine, test_log):
    run(make_engine(), progress=False)
    test_log.unlink()
    eng = make_engine({"gen": {"seed": 5}})
    rows = {r.stage: r for r in status(eng)}
    assert "params: seed" in next(iter(rows["gen"].causes))
    assert "inputs: gen@" in next(iter(rows["square"].causes))
    run(eng, progress=False)
    assert computed(test_log) == {"gen": 8, "square": 8, "total": 2, "summary": 1}
    test_log.unlink()
    rows = {r.stage: r for r in status(make_engine())}  # back to seed 0: the store still has it
    assert {r.state for r in rows.values()} == {"FRESH"}
    rep = run(make_engine(), progress=False)
    assert read_log(test_log) == []  # nothing recomputed...
    assert len(rep.manifests_changed) == 7  # ...and the manifests point at seed 0 again


def test_version_bump_is_a_cause(make_engine, monkeypatch):
    import dataclasses

    import engine_stages

    run(make_engine(), progress=False)
    bumped = dataclasses.replace(engine_stages.CHAIN[1], version="2")
    monkeypatch.setattr(engine_stages, "PIPELINE", dataclasses.replace(
        engine_stages.PIPELINE, stages=(engine_stages.CHAIN[0], bumped, *engine_stages.CHAIN[2:])))
    rows = {r.stage: r for r in status(make_engine())}
    assert next(iter(rows["square"].causes)) == "version 1 -> 2"


def test_code_drift_is_reported(make_engine, tmp_path, monkeypatch):
    import importlib
    import sys

    src = (tmp_path / "drift_stages.py")
    helper = __import__("engine_stages").__file__
    src.write_text(Path(helper).read_text())
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("drift_stages")
    eng = make_engine(ref="drift_stages:PIPELINE")
    run(eng, progress=False)
    assert set(states(eng).values()) == {"FRESH"}
    def edited(text: str) -> list:
        src.write_text(src.read_text() + text)
        del sys.modules["drift_stages"]
        importlib.invalidate_caches()
        return status(make_engine(ref="drift_stages:PIPELINE"))

    # a comment or a docstring edit is not a code change: still FRESH, the manifests unchanged
    rows = edited('\n# an edit\n')
    assert all(r.state == "FRESH" for r in rows)
    text = src.read_text().replace('"""Seeded random numbers per viewpoint."""', '"""Seeded numbers, reworded."""')
    src.write_text(text)
    rows = edited("")
    assert all(r.state == "FRESH" for r in rows)
    rows = edited("\nTUNED = 2\n")  # code that runs: drift in every stage of the module
    assert all(r.state == "STALE" and "code:" in next(iter(r.causes)) for r in rows)
    assert mod  # the old module object stays valid


def _set_code(eng, stage: str, digest: str) -> None:
    """Make the store's records of ``stage`` look made by other code (as a store of older code is)."""
    for rec in list(eng.records.iter_records()):
        if rec["stage"] == stage:
            eng.records.write({**rec, "code": digest})


def test_a_no_op_run_on_a_store_of_older_code_leaves_the_manifests(make_engine, test_log):
    """The rule for old code digests (no table): a record of other code is current when the
    manifests vouch for it (the current code made the same key with the same outputs); a no-op run
    records it again with the current digest, so the committed manifests are never rewritten."""
    eng = make_engine()
    assert run(eng, progress=False).ok
    before = {p: p.read_bytes() for p in sorted(eng.manifests_root.rglob("*.json"))}
    old = "sha256:" + "1" * 64
    _set_code(eng, "square", old)  # an older store: same keys and bytes, another code digest
    assert set(states(make_engine()).values()) == {"FRESH"}  # vouched: no drift reported
    test_log.unlink()
    rep = run(make_engine(), progress=False)
    assert rep.ok and read_log(test_log) == [] and rep.manifests_changed == []
    assert {p: p.read_bytes() for p in sorted(eng.manifests_root.rglob("*.json"))} == before
    assert {r["code"] for r in eng.records.iter_records() if r["stage"] == "square"} != {old}  # re-recorded
    # without the manifests' word (they were made by that other code too) the drift is reported
    _set_code(eng, "square", old)
    for path in (eng.manifests_root / "square").glob("*.json"):
        doc = read_manifest(path)
        write_manifest(path, {**doc, "partitions": {k: {**e, "code": old} for k, e in doc["partitions"].items()}})
    rows = {r.stage: r for r in status(make_engine())}
    assert rows["square"].state == "STALE" and "code:" in next(iter(rows["square"].causes))


def test_a_no_op_run_leaves_a_machine_dependent_entry_made_by_other_code(make_engine, test_log):
    """Nothing vouches for a machine-dependent output made by older code: status reports the drift,
    but a no-op run (which made nothing) keeps the committed entry's code line; the store's own
    lock records the truth, and the read API still finds the unit."""
    ref = "engine_stages:MACHINE_PIPELINE"
    eng = make_engine(ref=ref)
    assert run(eng, progress=False).ok
    before = {p: p.read_bytes() for p in sorted(eng.manifests_root.rglob("*.json"))}
    old = "sha256:" + "2" * 64
    _set_code(eng, "square", old)
    rows = {r.stage: r for r in status(make_engine(ref=ref))}
    assert rows["square"].state == "STALE" and "code:" in next(iter(rows["square"].causes))
    test_log.unlink()
    rep = run(make_engine(ref=ref), progress=False)
    assert rep.ok and read_log(test_log) == [] and rep.manifests_changed == []
    assert {p: p.read_bytes() for p in sorted(eng.manifests_root.rglob("*.json"))} == before
    assert unit_detail(make_engine(ref=ref), "square@s0/v0")["code"] == old  # the record says what made it
    assert verify(eng.store_root, eng.manifests_root).ok


def test_failures_keep_going_and_skip_only_dependents(make_engine, test_log):
    eng = make_engine({"gen": {"fail": ["s0/v1"]}})
    rep = run(eng, keep_going=True, progress=False)
    assert not rep.ok
    assert [a for a, _ in rep.failures] == ["gen@s0/v1"]
    assert "synthetic failure of s0/v1" in rep.failures[0][1]
    skipped = sorted(a for a, _ in rep.skipped)
    assert skipped == ["square@s0/v1", "summary@*", "total@s0"]
    assert computed(test_log) == {"gen": 8, "square": 7, "total": 1}
    rows = {f"{r.stage}:{r.scan}": r for r in status(eng)}
    assert rows["square:s1"].state == "FRESH" and rows["total:s1"].state == "FRESH"
    assert rows["square:s0"].missing == 1 and rows["square:s0"].fresh == 3
    failed = list((eng.store_root / "failed").rglob("*.json"))
    assert len(failed) == 1 and "synthetic failure" in failed[0].read_text()
    test_log.unlink()
    rep = run(make_engine(), progress=False)  # the fix changes gen's params: gen reruns, and
    assert rep.ok  # early cutoff leaves only the failed unit's dependents to compute
    assert computed(test_log) == {"gen": 8, "square": 1, "total": 1, "summary": 1}


def test_without_keep_going_the_first_failure_stops(make_engine, test_log):
    rep = run(make_engine({"gen": {"fail": ["s0/v0"]}}), progress=False)
    assert not rep.ok and len(rep.failures) == 1
    assert computed(test_log) == {"gen": 1}
    assert [s.stage for s in rep.stages] == ["gen"]


def test_output_type_mismatch_is_a_clear_failure(make_engine):
    rep = run(make_engine({"square": {"wrong_dtype": True}}), keep_going=True, progress=False)
    assert len(rep.failures) == 8
    assert "square@s0/v0: output 'y' has dtype float64, declared float32" in rep.failures[0][1]


def test_stage_selection_force_and_dry(make_engine, test_log):
    eng = make_engine()
    rep = run(eng, stages=["square"], progress=False)
    assert [s.stage for s in rep.stages] == ["gen", "square"]
    dry = run(make_engine(), dry=True, progress=False)
    assert [(s.stage, s.cached, s.ran) for s in dry.stages] == [
        ("gen", 8, 0), ("square", 8, 0), ("total", 0, 2), ("summary", 0, 1)]
    assert computed(test_log) == {"gen": 8, "square": 8}
    test_log.unlink()
    run(make_engine(), stages=["square"], force=True, progress=False)
    assert computed(test_log) == {"square": 8}


def test_scan_and_viewpoint_selection(make_engine, test_log):
    run(make_engine(scans=["s1"]), progress=False)
    assert computed(test_log) == {"gen": 4, "square": 4, "total": 1, "summary": 1}
    assert all(line.split()[1].startswith("s1") or line.split()[1] == "*" for line in read_log(test_log))
    test_log.unlink()
    rep = run(make_engine(viewpoints=["v2"]), progress=False)
    assert computed(test_log) == {"gen": 1, "square": 1}  # s0/v2 only; s1/v2 was cached
    assert "no partitions selected" in rep.stages[2].note


def test_manifests_are_deterministic_and_portable(make_engine, tmp_path):
    eng = make_engine()
    run(eng, progress=False)
    files = {p: p.read_bytes() for _, _, p in iter_manifests(eng.manifests_root)}
    assert len(files) == 2 + 2 + 2 + 1
    for data in files.values():
        text = data.decode()
        assert str(tmp_path) not in text and "host" not in text and "started" not in text
    rep = run(make_engine(), progress=False)
    assert rep.manifests_changed == []
    assert {p: p.read_bytes() for p in files} == files
    # a second store from scratch gives byte-identical manifests
    other = make_engine(store=str(tmp_path / "store2"), manifests=str(tmp_path / "m2"))
    run(other, progress=False)
    for p, data in files.items():
        assert (tmp_path / "m2" / p.relative_to(eng.manifests_root)).read_bytes() == data


def test_process_pool_gives_the_same_results(make_engine, tmp_path):
    a = make_engine()
    run(a, progress=False)
    b = make_engine(store=str(tmp_path / "s2"), manifests=str(tmp_path / "m2"))
    rep = run(b, jobs=2, progress=False)
    assert rep.ok
    for _, _, p in iter_manifests(a.manifests_root):
        assert (tmp_path / "m2" / p.relative_to(a.manifests_root)).read_bytes() == p.read_bytes()


def test_sources_are_keyed_by_content(make_engine, tmp_path, test_log):
    data = tmp_path / "data"
    for s in ("s0", "s1"):
        (data / s).mkdir(parents=True)
        for v in range(4):
            (data / s / f"v{v}.txt").write_text(f"{s}-{v}")
    ref = "engine_stages:SOURCE_PIPELINE"
    run(make_engine(ref=ref), progress=False)
    assert len(read_log(test_log)) == 8
    test_log.unlink()
    f = data / "s0" / "v1.txt"
    f.write_text("s0-1")  # same bytes, new mtime: re-hashed, not recomputed
    run(make_engine(ref=ref), progress=False)
    assert read_log(test_log) == []
    f.write_text("different")
    rows = status(make_engine(ref=ref))
    assert rows[0].stale == 1 and next(iter(rows[0].causes)) == "sources: text"
    run(make_engine(ref=ref), progress=False)
    assert read_log(test_log) == ["read_text s0/v1"]
    f.unlink()
    rep = run(make_engine(ref=ref), keep_going=True, progress=False)
    assert rep.failures[0][0] == "read_text@s0/v1"
    assert "missing input file" in rep.failures[0][1] and "v1.txt" in rep.failures[0][1]


SELF_EDITING = '''
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine_stages import DataParams, partitions
from vln3d.pipeline import Array, Dataset, Pipeline, Stage


@dataclass(frozen=True)
class P:
    pass


def edit(p: P, partition) -> dict:
    """Changes its own source while it runs (as an engineer editing a file during a long run)."""
    f = Path(__file__)
    f.write_text(f.read_text() + "# edited while running\\n")
    return {"x": np.zeros(1, np.float32)}


PIPELINE = Pipeline((Stage("edit", edit, version="1", per="viewpoint", params=P,
                           outputs={"x": Array(np.float32, ndim=1)}),), Dataset(partitions, DataParams))
'''


def test_the_recorded_code_is_the_code_that_ran(tmp_path, monkeypatch):
    """The code digest is read before the stage runs, so an edit during a run shows up as drift
    instead of being recorded as the code that produced the artifact."""
    import hashlib

    from vln3d.config import Config, RunOptions
    from vln3d.pipeline import Engine, load_pipeline
    from vln3d.pipeline.read import unit_record

    mod = tmp_path / "selfedit_stages.py"
    mod.write_text(SELF_EDITING)
    monkeypatch.syspath_prepend(str(tmp_path))
    ref = "selfedit_stages:PIPELINE"
    eng = Engine.from_config(Config(RunOptions(pipeline=ref), {}, "t"), pipeline=load_pipeline(ref),
                             store=str(tmp_path / "s"), manifests=str(tmp_path / "m"), data_root=str(tmp_path / "d"))
    assert run(eng, progress=False).ok
    _, rec = unit_record(eng, "edit@s0/v0")
    from vln3d.pipeline.code import stripped

    assert rec["code"] == "sha256:" + hashlib.sha256(b"selfedit_stages\x01" + stripped(SELF_EDITING)).hexdigest()
    assert mod.read_text() != SELF_EDITING


def test_run_takes_its_run_options_from_the_config(tmp_path, test_log):
    """keep_going / jobs not passed to run() come from the config's run section (resolved once)."""
    from vln3d.config import Config, RunOptions
    from vln3d.pipeline import Engine, load_pipeline

    ref = "engine_stages:PIPELINE"
    cfg = Config(RunOptions(pipeline=ref, keep_going=True, jobs=2), {"gen": {"fail": ["s0/v1"]}}, "t")
    eng = Engine.from_config(cfg, pipeline=load_pipeline(ref), store=str(tmp_path / "s"),
                             manifests=str(tmp_path / "m"), data_root=str(tmp_path / "d"))
    rep = run(eng, progress=False)
    assert [u for u, _ in rep.failures] == ["gen@s0/v1"]
    assert len([ln for ln in read_log(test_log) if ln.startswith("gen ")]) == 8  # kept going past the failure
    assert "jobs 2" in Path(rep.log).read_text()
    stopped = run(eng, keep_going=False, force=True, progress=False)  # an explicit argument wins
    # the first failure stops it: no stage after the chain of gen -> square (one task per viewpoint) runs
    assert stopped.failures and not any(s.stage in ("total", "summary") for s in stopped.stages)
