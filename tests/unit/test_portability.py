"""Portable manifests: machine-dependent values flow down the DAG and read "machine-dependent";
the store's full locks keep every digest; planning, status and inspect still find the runs."""

from __future__ import annotations

import json
from pathlib import Path

from vln3d.pipeline import run
from vln3d.pipeline.portability import Portability, portability, portable_entry
from vln3d.pipeline.read import unit_record
from vln3d.pipeline.status import status
from vln3d.store.manifests import MACHINE, full_locks_root

REF = "engine_stages:MACHINE_PIPELINE"


def _manifest(root: Path, stage: str, scan: str) -> dict:
    return json.loads((root / stage / f"{scan}.lock.json").read_text())


def test_portability_flows_down_the_dag(make_engine) -> None:
    eng = make_engine(ref=REF)
    port = eng.portability
    assert port["gen"] == Portability(True, True, {})
    assert port["square"] == Portability(False, True, {"x": True})  # its key is portable, its bytes are not
    assert port["total"] == Portability(False, False, {"y": False})  # portable code, machine-dependent inputs
    assert port["summary"].outputs is False and port["summary"].key is False
    same = portability(list(eng.pipeline.order), {n: p for n, p in eng.params.items()})
    assert same == port


def test_portable_entry_masks_only_machine_values_and_is_idempotent() -> None:
    entry = {"key": "sha256:k", "version": "1", "code": "sha256:c", "params": "sha256:p", "sources": {},
             "inputs": {"a": "sha256:a", "b": "sha256:b"},
             "outputs": {"x": {"kind": "array", "digest": "sha256:x", "dtype": "<f4", "shape": [3], "bytes": 140},
                         "m": {"kind": "json", "digest": "sha256:m", "bytes": 17},
                         "r": {"kind": "ragged", "values": "sha256:v", "offsets": "sha256:o", "bytes": 9}}}
    port = Portability(False, False, {"a": True, "b": False})
    got = portable_entry(entry, port)
    assert got["key"] == MACHINE and got["inputs"] == {"a": "sha256:a", "b": MACHINE}
    assert got["outputs"]["x"] == {"kind": "array", "digest": MACHINE, "dtype": "<f4", "shape": [3], "bytes": 140}
    assert got["outputs"]["m"] == {"kind": "json", "digest": MACHINE, "bytes": MACHINE}
    assert got["outputs"]["r"]["values"] == MACHINE and got["outputs"]["r"]["offsets"] == MACHINE
    assert (got["version"], got["code"], got["params"]) == ("1", "sha256:c", "sha256:p")
    assert portable_entry(got, port) == got
    assert portable_entry(entry, Portability(True, True, {"a": True, "b": True})) == entry


def test_manifests_say_machine_dependent_and_the_store_keeps_the_digests(make_engine, tmp_path: Path) -> None:
    eng = make_engine(ref=REF)
    assert run(eng, progress=False).ok
    gen = _manifest(eng.manifests_root, "gen", "s0")["partitions"]["s0/v0"]
    sq = _manifest(eng.manifests_root, "square", "s0")["partitions"]["s0/v0"]
    tot = _manifest(eng.manifests_root, "total", "s0")["partitions"]["s0"]
    assert gen["outputs"]["x"]["digest"].startswith("sha256:") and gen["key"].startswith("sha256:")
    assert sq["key"].startswith("sha256:") and sq["outputs"]["y"]["digest"] == MACHINE
    assert sq["outputs"]["y"]["shape"] == [8] and sq["outputs"]["y"]["dtype"] == "<f4"
    assert tot["key"] == MACHINE and tot["inputs"]["y"] == MACHINE
    full = json.loads((full_locks_root(eng.store_root, eng.manifests_root) / "total" / "s0.lock.json").read_text())
    rec = eng.records.read(full["partitions"]["s0"]["key"])
    assert rec is not None and rec["outputs"]["sum"]["digest"].startswith("sha256:")
    # everything is fresh; inspect finds the record behind a machine-dependent key
    assert all(r.state == "FRESH" for r in status(eng))
    _, got = unit_record(eng, "summary@*")
    assert got["key"] == json.loads((full_locks_root(eng.store_root, eng.manifests_root) / "summary"
                                     / "_all.lock.json").read_text())["partitions"]["*"]["key"]
    # verify finds every unit's record, through the store's full locks where keys are machine-dependent
    from vln3d.store.maintenance import verify

    assert verify(eng.store_root, eng.manifests_root).absent_records == []
    other = verify(tmp_path / "empty-store", eng.manifests_root)
    assert len(other.absent_records) == 8 + 8 + 2 + 1  # gen, square (2 scans x 4), total (2), summary
    # a second run computes nothing and rewrites nothing
    again = run(make_engine(ref=REF), progress=False)
    assert again.ok and not again.manifests_changed
    assert sum(s.ran for s in again.stages) == 0


def test_a_fresh_store_with_committed_portable_manifests_recomputes_and_matches(make_engine, tmp_path: Path) -> None:
    first = make_engine(ref=REF)
    assert run(first, progress=False).ok
    before = {p: p.read_bytes() for p in sorted(first.manifests_root.rglob("*.json"))}
    other = make_engine(ref=REF, store=str(tmp_path / "other-store"))  # same manifests, a new store
    assert run(other, stages=["square"], progress=False).ok
    rows = {r.stage: r for r in status(other) if r.scan == "s0"}
    # total's inputs are fresh here; its manifest's "machine-dependent" input is not a change
    assert rows["total"].state == "MISSING" and dict(rows["total"].causes) == {"not in this store": 1}
    rep = run(other, progress=False)
    assert rep.ok and not rep.manifests_changed
    assert {p: p.read_bytes() for p in sorted(first.manifests_root.rglob("*.json"))} == before


def test_full_detail_writes_every_digest(make_engine, tmp_path: Path) -> None:
    from vln3d.config import RunOptions

    eng = make_engine(ref=REF)
    eng.run_options = RunOptions(pipeline=REF, manifest_detail="full")
    assert run(eng, progress=False).ok
    tot = _manifest(eng.manifests_root, "total", "s0")["partitions"]["s0"]
    assert tot["key"].startswith("sha256:") and tot["outputs"]["sum"]["digest"].startswith("sha256:")


def test_masks_matches_a_run_through_its_portable_view() -> None:
    from vln3d.store.manifests import masks

    full = {"key": "sha256:k", "inputs": {"a": "sha256:a"}, "outputs": {"x": {"digest": "sha256:x", "shape": [2]}}}
    port = Portability(False, False, {"a": False})
    assert masks(portable_entry(full, port), full)
    assert not masks(portable_entry(full, port), {**full, "outputs": {"x": {"digest": "sha256:x", "shape": [3]}}})
    assert not masks({**portable_entry(full, port), "version": "2"}, full)
