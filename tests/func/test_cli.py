"""The `pipeline` command in-process: output, --json, exit codes, errors."""

from __future__ import annotations

import json
import os

import pytest

from vln3d.cli import main

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)


@pytest.fixture
def cli(tmp_path, capsys):
    base = ["--pipeline", "engine_stages:PIPELINE", "--store", str(tmp_path / "store"),
            "--manifests", str(tmp_path / "manifests")]

    def call(*args: str) -> tuple[int, str, str]:
        cmd, *rest = args
        code = main([cmd, *base, *rest])
        out = capsys.readouterr()
        return code, out.out, out.err

    return call


def test_run_status_inspect_dag(cli):
    code, out, err = cli("status", "--strict")
    assert code == 1 and "MISSING" in out
    code, out, err = cli("run")
    assert code == 0, err
    assert "OK." in out and "pipeline inspect" in out
    assert "8/8" in err  # progress lines
    code, out, _ = cli("status", "--strict", "--json")
    assert code == 0
    rows = json.loads(out)["stages"]
    assert {r["state"] for r in rows} == {"FRESH"} and len(rows) == 7
    code, out, _ = cli("run", "--json")
    rep = json.loads(out)
    assert rep["ok"] and rep["stages"][0]["cached"] == 8
    code, out, _ = cli("dag", "--json")
    assert [d["stage"] for d in json.loads(out)] == ["gen", "square", "total", "summary"]
    code, out, _ = cli("dag")
    assert "square v1 [viewpoint]  x<-gen.x" in out
    code, out, _ = cli("inspect", "--json")
    over = {r["stage"]: r for r in json.loads(out)}
    assert over["gen"]["partitions"] == 8 and over["gen"]["outputs"]["x"]["example_shape"] == [8]
    code, out, _ = cli("inspect", "square@s1/v2", "--json")
    detail = json.loads(out)
    assert detail["outputs"]["y"]["shape"] == [8] and detail["outputs"]["y"]["min"] >= 0
    assert detail["params"] == {"offset": 0.0, "wrong_dtype": False} and detail["code_current"]
    code, out, _ = cli("inspect", detail["outputs"]["y"]["digest"], "--json")
    assert json.loads(out)["shape"] == [8]
    code, out, _ = cli("inspect", detail["key"], "--json")
    assert json.loads(out)["record"]["partition"] == "s1/v2"


def test_errors_are_one_line_with_exit_2(cli, tmp_path):
    code, _, err = cli("inspect", "square@s9/v9")
    assert code == 2 and "square@s9/v9" in err and "not in the manifests" in err
    code, _, err = cli("run", "--stage", "nope")
    assert code == 2 and "unknown stage 'nope'" in err
    code, _, err = cli("run", "--scan", "zz")
    assert code == 2 and "unknown scan" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("gen:\n  n: many\n")
    code, _, err = cli("run", "--config", str(bad))
    assert code == 2 and "bad.yaml: gen.n: expected an integer" in err


def test_failed_units_exit_1_and_are_listed(cli, tmp_path):
    cfg = tmp_path / "fail.yaml"
    cfg.write_text("gen:\n  fail: [s1/v3]\n")
    code, out, _ = cli("run", "--config", str(cfg), "--keep-going")
    assert code == 1
    assert "FAILED  gen@s1/v3: ValueError: synthetic failure of s1/v3" in out
    assert "SKIPPED square@s1/v3" in out


def test_verify_and_gc(cli, tmp_path):
    cli("run")
    code, out, _ = cli("verify")
    assert code == 0 and "OK" in out
    from vln3d.store import ObjectStore

    store = ObjectStore(tmp_path / "store")
    orphan = store.put_bytes(b"left behind by a crash", "bin")
    code, out, _ = cli("gc", "--dry")
    assert "would remove 1 objects" in out and store.find(orphan)
    code, out, _ = cli("gc")
    assert "removed 1 objects" in out and store.find(orphan) is None
    code, out, _ = cli("inspect", "gen@s0/v0", "--json")
    meta = json.loads(out)["outputs"]["x"]
    path = store.path(meta["digest"], "npy")
    os.chmod(path, 0o644)
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    code, _, err = cli("inspect", "gen@s0/v0")
    assert code == 2 and "is corrupt" in err  # a read fails loudly, before and without verify
    code, out, _ = cli("run", "--stage", "square", "--force", "--keep-going")
    assert code == 1 and "FAILED  square@s0/v0: CorruptObjectError" in out
    assert out.count("FAILED") == 1  # the other 7 readers were fine
    code, out, _ = cli("verify")
    assert code == 1 and f"CORRUPT {meta['digest']}" in out and "moved to" in out
    code, out, _ = cli("status", "--detail")
    assert "MISSING  gen@s0/v0: objects of its run record are gone" in out
    code, out, _ = cli("run")  # a plain run: no --force
    assert code == 0, out
    code, out, _ = cli("verify")
    assert code == 0, out  # recomputing republished the bytes and repaired the object
