"""Batching across partitions (issue 19, item 5): a batchable stage's units of several viewpoints
in one call, in one worker (a bundle); keys, records and failures per unit as without it."""

from collections import Counter

import pytest

from conftest import read_log
from vln3d.pipeline import run
from vln3d.pipeline.read import unit_record

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)

REF = "engine_stages:BATCH_PIPELINE"


def calls(log) -> list[str]:
    return [line.split()[1] for line in read_log(log) if line.startswith("bsq-batch ")]


@pytest.mark.parametrize("jobs", [1, 2])
def test_units_of_several_viewpoints_go_through_one_call(make_engine, test_log, tmp_path, jobs):
    eng = make_engine(ref=REF)
    rep = run(eng, jobs=jobs, progress=False)
    assert rep.ok, rep.failures
    sizes = sorted(len(c.split(",")) for c in calls(test_log))
    assert sizes == [2, 3, 3], sizes  # 8 viewpoints in calls of up to 3
    assert not [ln for ln in read_log(test_log) if ln.startswith("bsq ")]  # never one at a time
    _, rec = unit_record(eng, "bsq@s0/v1")
    assert rec["timing"].get("batch", 1) > 1
    alone = make_engine({"bsq": {"units": 1}}, ref=REF, store=str(tmp_path / "alone"),
                        manifests=str(tmp_path / "ma"))
    assert run(alone, progress=False).ok
    for pid in ("s0/v0", "s1/v3"):  # batching is a way of computing: the same keys and bytes
        a, b = unit_record(eng, f"bsq@{pid}")[1], unit_record(alone, f"bsq@{pid}")[1]
        assert a["key"] == b["key"] and a["outputs"] == b["outputs"]
    test_log.unlink()
    assert run(make_engine(ref=REF), jobs=jobs, progress=False).ok and read_log(test_log) == []


def test_one_bad_unit_in_a_batch_fails_alone(make_engine, test_log):
    rep = run(make_engine({"bsq": {"fail": ["s0/v2"]}}, ref=REF), keep_going=True, progress=False)
    assert [a for a, _ in rep.failures] == ["bsq@s0/v2"]
    assert sorted(a for a, _ in rep.skipped) == ["total@s0"]
    done = Counter(line.split()[0] for line in read_log(test_log))
    assert done["bsq"] == 3  # the failed call's units, computed one by one: two of them succeed
    assert {s.stage: s.ran for s in rep.stages}["bsq"] == 7
