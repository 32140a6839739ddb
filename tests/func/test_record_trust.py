"""A record is trusted for what it says, not for where it sits (issue 29): forged and swapped
records on a remote and in a store, caught by recomputing them (``run --remote --check``,
``verify --recompute``), named by ``verify``, and refused outright when a team key is required."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import new_engine, read_log
from vln3d.cli import main
from vln3d.config import RemoteOptions
from vln3d.errors import ConfigError
from vln3d.pipeline import Engine, run, status
from vln3d.pipeline.plan import plan_units
from vln3d.pipeline.recheck import parse_amount, sample
from vln3d.pipeline.sync import push
from vln3d.store.maintenance import quarantine_dir, verify
from vln3d.store.objects import digest_file
from vln3d.store.signing import TEAM_KEY_ENV

pytestmark = pytest.mark.fast


def _record_path(root: Path, key: str) -> Path:
    return root / "runs" / key[7:9] / f"{key[7:]}.json"


def _rec(engine: Engine, stage: str, pid: str) -> dict:
    return next(r for r in engine.records.iter_records() if r["stage"] == stage and r["partition"] == pid)


def _forge(root: Path, rec: dict, outputs: dict) -> None:
    """Rewrite the record of ``rec``'s key (in a store or a folder remote) to claim ``outputs``."""
    path = _record_path(root, rec["key"])
    path.chmod(0o644)
    path.write_text(json.dumps(dict(rec, outputs=outputs)))


@pytest.fixture
def pushed(tmp_path: Path, test_log: Path) -> tuple[Engine, Path]:
    remote = tmp_path / "remote"
    a = new_engine(tmp_path, "A", str(remote))
    assert run(a, progress=False).ok and push(a, progress=False).ok
    test_log.unlink()
    return a, remote


def _forged_on_remote(a: Engine, remote: Path) -> tuple[dict, dict]:
    """gen@s0/v0's record on the remote claims gen@s0/v1's (real) objects."""
    v0, v1 = _rec(a, "gen", "s0/v0"), _rec(a, "gen", "s0/v1")
    _forge(remote, v0, v1["outputs"])
    return v0, v1


def test_a_forged_remote_record_is_taken_without_check(tmp_path, pushed, test_log):
    # what the check is for: the key is right, so without it the forgery is used, and poisons what reads it
    a, remote = pushed
    v0, v1 = _forged_on_remote(a, remote)
    b = new_engine(tmp_path, "B", str(remote))
    assert run(b, progress=False).ok and read_log(test_log) == ["square s0/v0", "total s0", "summary *"]
    assert b.records.read(v0["key"])["outputs"] == v1["outputs"]
    assert _rec(b, "square", "s0/v0")["outputs"]["y"]["digest"] == _rec(a, "square", "s0/v1")["outputs"]["y"]["digest"]


def test_run_remote_check_catches_a_forged_record_and_computes_its_unit_here(tmp_path, pushed, test_log):
    a, remote = pushed
    v0, _v1 = _forged_on_remote(a, remote)
    b = new_engine(tmp_path, "B", RemoteOptions(url=str(remote), check=1.0))
    rep = run(b, progress=False)
    assert rep.ok, rep.failures
    log = read_log(test_log)  # each unit taken recomputed once by the check (16), then what it rejected
    assert len(log) == 20 and log[-4:] == ["gen s0/v0", "square s0/v0", "total s0", "summary *"]
    assert b.records.read(v0["key"])["outputs"] == v0["outputs"]  # the true outputs
    assert any("gen@s0/v0" in f and "recorded" in f and "not used" in f for f in rep.pulled.failed)
    assert sum(line.startswith("match") for line in rep.checked) == 15 and len(rep.checked) == 16
    assert next(line for line in rep.checked if not line.startswith("match")).startswith("differs: gen@s0/v0")
    # what reads gen@s0/v0 reads the true one (computed here: under --check no record is taken unchecked)
    assert _rec(b, "square", "s0/v0")["outputs"] == _rec(a, "square", "s0/v0")["outputs"]
    assert {r.state for r in status(new_engine(tmp_path, "B"))} == {"FRESH"}


def test_run_check_on_the_cli(tmp_path, pushed, test_log, capsys):
    a, remote = pushed
    _forged_on_remote(a, remote)
    store = tmp_path / "store-C"
    args = ["run", "--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
            str(store), "--manifests", str(tmp_path / "m-C"), "--remote", str(remote), "--quiet"]
    assert main([*args, "--check", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "checked 16 units taken from it by recomputing them: 15 as recorded, 1 not used" in out
    assert "gen@s0/v0" in out and read_log(test_log)[-4:] == ["gen s0/v0", "square s0/v0", "total s0", "summary *"]
    for bad in ("0", "1.5", "x", "3"):
        assert main([*args, "--check", bad]) == 2
        assert "--check" in capsys.readouterr().err


def test_verify_recompute_names_a_forged_record_sets_it_aside_and_the_next_run_recomputes_it(tmp_path, test_log,
                                                                                            capsys):
    a = new_engine(tmp_path, "A")
    assert run(a, progress=False).ok
    v0, v1 = _rec(a, "square", "s1/v0"), _rec(a, "square", "s1/v1")
    _forge(a.store_root, v0, v1["outputs"])
    # nothing but recomputing can tell
    assert {u.address: u.state for u in plan_units(a, "square")}["square@s1/v0"] == "FRESH"
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root)]
    assert main(["verify", *flags, "--recompute", "1.0", "--stage", "square", "--seed", "3"]) == 1
    out = capsys.readouterr().out
    assert "WRONG   square@s1/v0" in out and "a portable stage: the bytes must match" in out
    assert "recomputed 8 units (--seed 3): 7 as recorded, 1 wrong" in out
    assert (quarantine_dir(a.store_root) / "runs" / f"{v0['key'][7:]}.json").exists()
    assert {u.address: u.state for u in plan_units(a, "square")}["square@s1/v0"] == "MISSING"  # status agrees
    test_log.unlink()
    assert run(a, progress=False).ok and read_log(test_log) == ["square s1/v0"]
    assert main(["verify", *flags, "--recompute", "1.0"]) == 0


def test_verify_names_swapped_records_and_recompute_finds_them_after_a_run_rewrote_the_manifests(tmp_path,
                                                                                                  capsys):
    a = new_engine(tmp_path, "A")
    assert run(a, progress=False).ok
    v0, v1 = _rec(a, "gen", "s0/v2"), _rec(a, "gen", "s0/v3")
    _forge(a.store_root, v0, v1["outputs"])
    _forge(a.store_root, v1, v0["outputs"])
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root)]
    assert main(["verify", *flags]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS" in out and "entry 's0/v2' disagrees with its run record (outputs)" in out
    assert "entry 's0/v3' disagrees" in out and "FAILED" in out
    assert run(a, progress=False).ok  # rewrites the manifests from the records: only recomputing can tell now
    assert main(["verify", *flags]) == 0
    capsys.readouterr()
    assert main(["verify", *flags, "--recompute", "1.0", "--stage", "gen"]) == 1
    out = capsys.readouterr().out
    assert "WRONG   gen@s0/v2" in out and "WRONG   gen@s0/v3" in out and "6 as recorded, 2 wrong" in out
    assert run(a, progress=False).ok
    assert main(["verify", *flags, "--recompute", "1.0"]) == 0


def test_verify_names_two_units_claiming_one_object_as_suspect_and_recompute_settles_them(tmp_path, capsys):
    a = new_engine(tmp_path, "A")
    assert run(a, progress=False).ok
    v0, v1 = _rec(a, "gen", "s0/v2"), _rec(a, "gen", "s0/v3")
    _forge(a.store_root, v0, v1["outputs"])  # v2 claims v3's object
    rep = verify(a.store_root, a.manifests_root)
    assert not rep.ok and sorted(rep.suspect_units) == ["gen@s0/v2", "gen@s0/v3"]
    assert len(rep.suspect) == 1 and "copied, swapped or forged" in rep.suspect[0]
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root)]
    assert main(["verify", *flags]) == 1
    assert "SUSPECT gen@s0/v2, gen@s0/v3 claim the same objects for every output" in capsys.readouterr().out
    # one unit drawn: the suspects are recomputed whatever the draw; the forged one is set aside
    assert main(["verify", *flags, "--recompute", "1", "--stage", "gen", "--seed", "0"]) == 1
    out = capsys.readouterr().out
    assert "WRONG   gen@s0/v2" in out and "WRONG   gen@s0/v3" not in out
    assert run(a, progress=False).ok
    assert main(["verify", *flags]) == 0


def test_verify_names_a_manifest_entry_that_disagrees_and_a_json_output_that_does_not_parse(tmp_path, capsys):
    a = new_engine(tmp_path, "A")
    assert run(a, progress=False).ok
    rec = _rec(a, "summary", "*")
    digest = rec["outputs"]["doc"]["digest"]
    junk = b"not json at all"
    import hashlib

    fake = "sha256:" + hashlib.sha256(junk).hexdigest()
    path = a.objects.path(fake, "json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(junk)
    _forge(a.store_root, rec, {"doc": dict(rec["outputs"]["doc"], digest=fake, bytes=len(junk))})
    manifest = a.manifests_root / "summary" / "_all.lock.json"
    before = manifest.read_bytes()
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root)]
    assert main(["verify", *flags]) == 1
    out = capsys.readouterr().out
    assert "BAD     summary@*" in out and "is not JSON" in out and digest != fake
    assert "ABSENT  summary@*" in out  # its manifest entry now names a record set aside
    assert manifest.read_bytes() == before  # verify rewrites no manifest: the next run does
    assert (quarantine_dir(a.store_root) / "runs" / f"{rec['key'][7:]}.json").exists()  # kept, aside


def test_the_tolerance_of_a_machine_dependent_output_recorded_elsewhere(tmp_path, monkeypatch):
    from vln3d.pipeline import recheck as rc
    from vln3d.pipeline.plan import Planner

    a = new_engine(tmp_path, "A", ref="engine_stages:MACHINE_PIPELINE")
    assert run(a, progress=False).ok
    monkeypatch.setattr(rc, "_same_machine", lambda *_: False)  # as if recorded on another CPU
    with Planner(a) as planner:
        plan = planner.plan(["summary"])
    unit = plan.unit("summary", "*")
    rec = a.records.read(unit.key)
    assert rc.recheck(a, plan, unit, rec).verdict is rc.Verdict.MATCH
    doc = rc.load_artifact(a.objects, rec["outputs"]["doc"])
    for scale, verdict in ((1.01, rc.Verdict.MATCH), (1.5, rc.Verdict.DIFFERS)):
        forged = {k: v * scale for k, v in doc.items()}
        meta = rc.save_output(a.objects, a.pipeline.stage("summary").outputs["doc"], forged, {})
        c = rc.recheck(a, plan, unit, dict(rec, outputs={"doc": meta}))
        assert c.verdict is verdict, c.how
    assert "differs" in c.how and "tolerance" in c.how


def test_signed_records_for_a_team(tmp_path, test_log, monkeypatch):
    remote = tmp_path / "remote"
    monkeypatch.setenv(TEAM_KEY_ENV, "team-secret")
    a = new_engine(tmp_path, "A", str(remote))
    assert run(a, progress=False).ok and push(a, progress=False).ok
    v0 = _rec(a, "gen", "s0/v0")
    pushed = json.loads(_record_path(remote, v0["key"]).read_text())
    assert pushed["signature"]["alg"] == "hmac-sha256"
    assert "signature" not in v0 and "team-secret" not in _record_path(remote, v0["key"]).read_text()
    test_log.unlink()
    required = RemoteOptions(url=str(remote), require_signed=True)
    assert run(new_engine(tmp_path, "B", required), progress=False).ok and read_log(test_log) == []
    # a forged record (re-signed by no one), an unsigned one, one signed with another key: refused by name
    v1 = _rec(a, "gen", "s0/v1")
    _forge(remote, pushed, v1["outputs"])
    unsigned = _rec(a, "square", "s1/v1")
    _forge(remote, unsigned, unsigned["outputs"])
    rep = run(new_engine(tmp_path, "C", required), progress=False)
    assert rep.ok and sorted(read_log(test_log)) == ["gen s0/v0", "square s1/v1"]
    failed = " | ".join(rep.pulled.failed)
    assert "(gen@s0/v0) is refused: its signature does not match" in failed
    assert "(square@s1/v1) is refused: it is unsigned" in failed
    monkeypatch.setenv(TEAM_KEY_ENV, "another-key")
    test_log.unlink()
    rep = run(new_engine(tmp_path, "D", required), progress=False)
    assert rep.ok and len(read_log(test_log)) == 19  # nothing of theirs is taken
    monkeypatch.delenv(TEAM_KEY_ENV)
    with pytest.raises(ConfigError, match=r"require_signed.*VLN3D_TEAM_KEY is not set"):
        new_engine(tmp_path, "E", required).remote  # noqa: B018


def test_amounts_and_samples():
    assert parse_amount("0.25", "--x") == 0.25 and parse_amount("1.0", "--x") == 1.0 and parse_amount("5", "--x") == 5
    for bad in ("0", "0.0", "1.5", "-2", "nan", "inf", "x"):
        with pytest.raises(ConfigError, match="--x"):
            parse_amount(bad, "--x")

    class U:
        def __init__(self, a: str) -> None:
            self.address = a

    units = [U(f"s@{i}") for i in range(10)]
    assert len(sample(units, 0.25, 0)) == 3 and len(sample(units, 1.0, 0)) == 10 and len(sample(units, 20, 0)) == 10
    assert sample(units, 2, 7) == sample(units, 2, 7)
    assert "s@9" in {u.address for u in sample(units, 1, 0, always=["s@9"])}


def _flip(path: Path) -> None:
    path.chmod(0o644)
    data = path.read_bytes()
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))  # the same size: a size check sees nothing


def test_push_again_repairs_a_flipped_byte_and_a_forged_record_on_the_remote(tmp_path, pushed, test_log):
    a, remote = pushed
    rec = _rec(a, "square", "s0/v1")
    digest = rec["outputs"]["y"]["digest"]
    obj = remote / "objects" / digest[7:9] / f"{digest[9:]}.npy"
    _flip(obj)
    v0, _ = _forged_on_remote(a, remote)
    again = push(a, progress=False).transfer
    assert again.ok and again.repaired == 2 and again.sent == 1 and again.records_sent == 1
    assert digest_file(obj) == digest
    assert json.loads(_record_path(remote, v0["key"]).read_text())["outputs"] == v0["outputs"]
    assert push(a, progress=False).transfer.repaired == 0  # and it stays repaired
    b = new_engine(tmp_path, "B", str(remote))
    assert run(b, progress=False).ok and read_log(test_log) == []  # every consumer takes it now


def test_verify_remote_names_the_damage_and_repair_mends_what_the_store_holds(tmp_path, pushed, capsys):
    a, remote = pushed
    rec = _rec(a, "total", "s1")
    digest = rec["outputs"]["sum"]["digest"]
    _flip(remote / "objects" / digest[7:9] / f"{digest[9:]}.npy")
    _forged_on_remote(a, remote)
    stray = remote / "runs" / "00" / ("0" * 64 + ".json")
    stray.parent.mkdir(parents=True, exist_ok=True)
    stray.write_text("{not json")
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root), "--remote", str(remote)]
    assert main(["verify", *flags]) == 1
    out = capsys.readouterr().out
    assert f"DAMAGED objects/{digest[7:9]}/{digest[9:]}.npy: its bytes hash to something else" in out
    assert "BAD     runs/00/" in out and "it is not JSON" in out and "--repair" in out
    assert "SUSPECT gen@s0/v0, gen@s0/v1 claim the same objects" in out  # the forged one: its key is right
    assert main(["verify", *flags, "--repair"]) == 1  # the stray record is no one's: named, not mended
    out = capsys.readouterr().out
    assert f"REPAIRED objects/{digest[7:9]}/{digest[9:]}.npy: sent again from the local store" in out
    assert "(gen@s0/v0): differed from the local store's record of its key; that one sent" in out
    assert "NOT REPAIRED runs/00/" in out
    stray.unlink()
    assert main(["verify", *flags]) == 0
    assert "OK" in capsys.readouterr().out


def test_gc_remote_removes_what_no_record_names_and_old_partial_uploads_never_during_a_push(tmp_path, pushed,
                                                                                             capsys, monkeypatch):
    import os
    import time

    from vln3d.pipeline import remote_maintenance as rm
    from vln3d.store.lease import StoreBusyError
    from vln3d.store.remote_cache import RemoteCache
    from vln3d.store.remote_lease import remote_lease

    a, remote = pushed
    junk = remote / "objects" / "ab" / ("c" * 62 + ".npy")
    junk.parent.mkdir(exist_ok=True)
    junk.write_bytes(b"nobody names me")
    part = remote / "objects" / "ab" / ".x.part"
    part.write_bytes(b"half an upload")
    young = remote / "objects" / "cd" / ("e" * 62 + ".npy")
    young.parent.mkdir(exist_ok=True)
    young.write_bytes(b"just sent")
    old = time.time() - 2 * rm.GRACE_S
    for p in (junk, part):
        os.utime(p, (old, old))
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(a.store_root), "--manifests", str(a.manifests_root), "--remote", str(remote)]
    assert main(["gc", *flags]) == 2 and "--dry" in capsys.readouterr().err
    assert main(["gc", *flags, "--dry"]) == 0
    assert "would remove 1 objects" in capsys.readouterr().out and junk.exists()
    cache = RemoteCache.at(str(remote))
    with remote_lease(cache, "push", against="gc"), pytest.raises(StoreBusyError, match="a push holds it"):
        rm.gc_remote(cache, dry=False)
    assert junk.exists() and part.exists()
    assert main(["gc", *flags, "--yes"]) == 0
    out = capsys.readouterr().out
    assert "removed 1 objects no run record names" in out and "1 partial uploads" in out and "spared 1" in out
    assert not junk.exists() and not part.exists() and young.exists()
    assert not list((remote / "leases").iterdir())
    b = new_engine(tmp_path, "B", str(remote))
    assert run(b, progress=False).ok  # what the records name is all still there
    assert sum(s.remote for s in run(new_engine(tmp_path, "C", str(remote)), progress=False).stages) == 19
