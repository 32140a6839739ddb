"""Transient outputs (issue 19): recorded with their digests, handed on inside one worker task,
never published; recomputed whenever a consumer that must run needs them (after gc, with
--viewpoint, in inspect), and stored only when kept."""

import dataclasses
from collections import Counter

import numpy as np
import pytest

from conftest import read_log
from vln3d.config import Config, RunOptions
from vln3d.errors import ConfigError, DagError
from vln3d.pipeline import Array, Dataset, Engine, Json, Pipeline, Stage, load_pipeline, run, status
from vln3d.pipeline.describe import unit_detail
from vln3d.pipeline.read import outputs, unit_record
from vln3d.store.maintenance import gc, verify

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)

REF = "engine_stages:TRANSIENT_PIPELINE"


def computed(log) -> Counter:
    return Counter(line.split()[0] for line in read_log(log))


def stored(eng) -> set[str]:
    return {d for d, _ in eng.objects.iter_objects()}


def square_digests(eng) -> set[str]:
    digests = set()
    for scan in ("s0", "s1"):
        for v in range(4):
            _, rec = unit_record(eng, f"square@{scan}/v{v}")
            assert rec["transient"] == ["y"]
            digests.add(rec["outputs"]["y"]["digest"])
    return digests


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_transient_output_is_recorded_handed_on_and_not_stored(make_engine, test_log, jobs):
    eng = make_engine(ref=REF)
    rep = run(eng, jobs=jobs, progress=False)
    assert rep.ok, rep.failures
    assert computed(test_log) == {"gen": 8, "square": 8, "half": 8, "total": 2}  # square once, not twice
    digests = square_digests(eng)
    assert len(digests) == 8 and not digests & stored(eng)  # digests recorded, bytes never published
    # the downstream value is the one a stored square would have given: z = x**2 / 2
    x = outputs(eng, "gen@s0/v1")["x"]
    assert np.allclose(outputs(eng, "half@s0/v1")["z"], np.asarray(x) ** 2 / 2)
    test_log.unlink()
    rep = run(make_engine(ref=REF), jobs=jobs, progress=False)
    assert rep.ok and read_log(test_log) == []  # a FRESH transient unit needs nothing recomputed
    assert {r.state for r in status(eng)} == {"FRESH"}


def test_its_digest_is_the_stored_one_so_keys_do_not_depend_on_keeping(make_engine, tmp_path):
    transient = make_engine(ref=REF)
    kept = make_engine(ref=REF, store=str(tmp_path / "kept"), manifests=str(tmp_path / "mk"))
    kept.keep = ("square",)
    assert run(transient, progress=False).ok and run(kept, progress=False).ok
    assert square_digests(transient) <= stored(kept)  # the same bytes, published in the kept store
    for addr in ("half@s0/v2", "total@s1"):
        assert unit_record(transient, addr)[1]["key"] == unit_record(kept, addr)[1]["key"]


def test_a_consumer_that_must_run_has_the_producer_recomputed(make_engine, test_log):
    run(make_engine(ref=REF), progress=False)
    test_log.unlink()
    eng = make_engine({"half": {"divisor": 4.0}}, ref=REF)
    before = {unit_record(eng, f"square@s0/v{v}")[1]["key"] for v in range(4)}
    rep = run(eng, progress=False)
    assert rep.ok, rep.failures
    # square recomputed for its value (not re-recorded), gen read from the store
    assert computed(test_log) == {"square": 8, "half": 8, "total": 2}
    assert {unit_record(eng, f"square@s0/v{v}")[1]["key"] for v in range(4)} == before
    x = outputs(eng, "gen@s1/v3")["x"]
    assert np.allclose(outputs(eng, "half@s1/v3")["z"], np.asarray(x) ** 2 / 4)
    summary = {s.stage: s for s in rep.stages}
    assert summary["square"].cached == 8 and summary["half"].ran == 8


def test_recomputed_after_gc_and_with_viewpoint(make_engine, test_log):
    run(make_engine(ref=REF), progress=False)
    rep = gc(make_engine(ref=REF).store_root)
    assert rep.removed == []  # nothing of square was ever stored, so nothing is left to collect
    test_log.unlink()
    eng = make_engine({"half": {"divisor": 8.0}}, ref=REF, scans=["s0"], viewpoints=["v1"])
    rep = run(eng, progress=False)
    assert rep.ok, rep.failures
    assert computed(test_log) == {"square": 1, "half": 1}  # only the selected viewpoint's chain
    test_log.unlink()
    eng = make_engine({"half": {"divisor": 8.0}}, ref=REF)
    assert run(eng, progress=False).ok
    assert computed(test_log) == {"square": 7, "half": 7, "total": 2}
    assert verify(eng.store_root, eng.manifests_root).ok  # unstored outputs are not "missing objects"


def test_keep_stores_them_and_a_kept_object_lost_is_recomputed(make_engine, test_log):
    run(make_engine(ref=REF), progress=False)
    test_log.unlink()
    eng = make_engine(ref=REF)
    eng.keep = ("square",)
    rows = {r.stage: r for r in status(eng)}
    assert rows["square"].missing == 4 and "not kept" in next(iter(rows["square"].causes))
    assert run(eng, progress=False).ok
    assert computed(test_log) == {"square": 8}  # stored now; half's keys are the same: early cutoff
    _, rec = unit_record(eng, "square@s0/v0")
    assert "transient" not in rec and eng.objects.has(rec["outputs"]["y"]["digest"], "npy")
    test_log.unlink()
    assert run(make_engine(ref=REF), progress=False).ok and read_log(test_log) == []  # kept ones stay FRESH
    eng.objects.path(rec["outputs"]["y"]["digest"], "npy").unlink()  # lost (or set aside by verify)
    assert run(make_engine({"half": {"divisor": 3.0}}, ref=REF), progress=False).ok
    # the seven kept ones are read from the store; the lost one is recomputed (and, not kept now, not stored)
    assert computed(test_log) == {"square": 1, "half": 8, "total": 2}


def test_inspect_recomputes_a_unit_that_was_not_kept(make_engine):
    eng = make_engine(ref=REF)
    run(eng, progress=False)
    before = stored(eng)
    detail = unit_detail(eng, "square@s1/v2")
    y = detail["outputs"]["y"]
    assert y["stored"] is False and y["shape"] == [8] and y["dtype"] == "float32"
    from vln3d.cli.render import unit_text

    assert "transient: not stored, recomputed to show" in unit_text(detail)
    assert "not stored" not in unit_text(unit_detail(eng, "gen@s1/v2"))
    x = outputs(eng, "gen@s1/v2")["x"]
    assert np.array_equal(outputs(eng, "square@s1/v2")["y"], np.asarray(x) ** 2)
    assert stored(eng) == before  # nothing written
    other = make_engine({"gen": {"seed": 5}}, ref=REF)  # a config that does not plan that run
    with pytest.raises(Exception, match="were not kept"):
        outputs(other, "square@s1/v2")


def test_a_failure_inside_a_chain_skips_only_its_dependents(make_engine, test_log):
    rep = run(make_engine({"half": {"fail": ["s0/v2"]}}, ref=REF), keep_going=True, progress=False)
    assert [a for a, _ in rep.failures] == ["half@s0/v2"]
    assert sorted(a for a, _ in rep.skipped) == ["total@s0"]
    assert computed(test_log) == {"gen": 8, "square": 8, "half": 8, "total": 1}
    rep = run(make_engine({"gen": {"fail": ["s1/v0"]}}, ref=REF), keep_going=True, progress=False)
    assert [a for a, _ in rep.failures] == ["gen@s1/v0"]
    assert sorted(a for a, _ in rep.skipped) == ["half@s1/v0", "square@s1/v0", "total@s1"]


def test_only_one_to_one_consumers_may_read_a_transient_stage(tmp_path):
    from engine_stages import CHAIN, DataParams, partitions

    with pytest.raises(DagError, match="transient"):
        Pipeline((CHAIN[0], dataclasses.replace(CHAIN[1], transient=True), *CHAIN[2:]),
                 Dataset(partitions, DataParams))
    doc = Stage("j", lambda p: {}, version="1", per="viewpoint", params=DataParams, transient=True,
                outputs={"doc": Json(), "x": Array(np.float32, ndim=1)})  # an unread JSON may be transient
    reader = Stage("r", lambda doc, p: {}, version="1", per="viewpoint", params=DataParams, inputs={"doc": "j.doc"},
                   outputs={"y": Array(np.float32, ndim=1)})
    with pytest.raises(DagError, match="kinds"):  # a read one is handed on as it is: arrays only
        Pipeline((doc, reader), Dataset(partitions, DataParams))
    with pytest.raises(DagError, match="does not declare"):
        Stage("a", lambda p: {}, version="1", per="viewpoint", params=DataParams, transient=("nope",),
              outputs={"x": Array(np.float32, ndim=1)})
    config = Config(RunOptions(pipeline=REF, keep=("gen",)), {}, "test")
    with pytest.raises(ConfigError, match="not a transient stage"):
        Engine.from_config(config, pipeline=load_pipeline(REF), store=str(tmp_path / "s"))


@pytest.mark.parametrize("ref", [REF, "engine_stages:PIPELINE"])
def test_chained_and_stage_by_stage_runs_record_the_same(make_engine, tmp_path, ref):
    """run.chain (a viewpoint's stages in one task) changes scheduling, never a key or a byte."""
    chained = make_engine(ref=ref)
    staged = make_engine(ref=ref, store=str(tmp_path / "staged"), manifests=str(tmp_path / "ms"))
    staged.run_options = dataclasses.replace(staged.run_options, chain=False)
    a, b = run(chained, progress=False), run(staged, progress=False)
    assert a.ok and b.ok
    assert [(s.stage, s.ran) for s in a.stages] == [(s.stage, s.ran) for s in b.stages]
    assert "computed in the tasks of" in a.stages[0].note and not b.stages[0].note
    for name in ("gen", "square", "total"):
        for pid in ("s0/v0", "s1/v3", "s0") if name != "total" else ("s0", "s1"):
            if name != "total" and "/" not in pid:
                continue
            ra, rb = unit_record(chained, f"{name}@{pid}")[1], unit_record(staged, f"{name}@{pid}")[1]
            assert ra["key"] == rb["key"] and ra["outputs"] == rb["outputs"]


def test_a_local_worker_dying_inside_a_chain_fails_each_unit_of_it(make_engine):
    rep = run(make_engine({"gen": {"crash": ["s0/v1"]}}), jobs=2, keep_going=True, progress=False)
    failures = dict(rep.failures)
    # the pool breaks: the task that died, or one in flight beside it, says so for each unit of its chain
    assert "the task of square@s0/v1" in failures["gen@s0/v1"] and "square@s0/v1" in failures and not rep.ok
    assert any(w in failures["gen@s0/v1"] for w in ("the worker process died", "the process pool broke"))
