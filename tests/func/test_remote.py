"""A remote cache (issue 20) in a folder: push / pull / read-through between two stores that stand
in for two machines, resumption, damage on the remote, credentials, concurrency; fsspec's memory
filesystem for the other schemes. The S3 server tests are in test_remote_s3.py."""

from __future__ import annotations

import json
import threading
from collections import Counter
from pathlib import Path

import pytest

from conftest import new_engine, read_log, same_manifests
from vln3d.cli import main
from vln3d.errors import ConfigError
from vln3d.pipeline import Engine, run, status
from vln3d.pipeline.sync import pull, push
from vln3d.store import transfer
from vln3d.store.maintenance import verify
from vln3d.store.objects import digest_file
from vln3d.store.remote import DirectoryBackend, check_url, redact

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)

REF = "engine_stages:PIPELINE"


engine = new_engine  # engine(tmp_path, "A", remote_url, sections=...)


def remote_objects(root: Path) -> dict[str, Path]:
    return {p.name: p for p in (root / "objects").rglob("*") if p.is_file()}


@pytest.fixture
def pushed(tmp_path: Path, test_log: Path) -> tuple[Engine, Path]:
    """Store A computed everything and pushed it to a folder remote."""
    remote = tmp_path / "remote"
    a = engine(tmp_path, "A", str(remote))
    assert run(a, progress=False).ok
    rep = push(a, progress=False)
    assert rep.ok and rep.transfer.sent == 19 and rep.transfer.records_sent == 19 and rep.units == 19
    test_log.unlink()
    return a, remote


def test_an_empty_store_reading_through_computes_nothing_and_writes_the_same_manifests(tmp_path, pushed, test_log):
    a, remote = pushed
    b = engine(tmp_path, "B", str(remote))
    rep = run(b, progress=False)
    assert rep.ok, rep.failures
    assert read_log(test_log) == []  # nothing computed
    assert all(s.remote == s.partitions == s.cached and s.ran == 0 for s in rep.stages)
    assert rep.pulled is not None and rep.pulled.sent == 19 and rep.pulled.records_sent == 19
    same_manifests(a, b)
    # B's store is whole: fresh without the remote, every object hashed
    alone = engine(tmp_path, "B")
    assert {r.state for r in status(alone)} == {"FRESH"}
    assert {d for d, _ in alone.objects.iter_objects()} == {d for d, _ in a.objects.iter_objects()}


def test_push_again_sends_nothing_and_run_push_sends_what_it_computed(tmp_path, pushed, test_log):
    a, remote = pushed
    again = push(a, progress=False).transfer
    assert (again.sent, again.there, again.records_sent, again.records_there) == (0, 19, 0, 19)
    c = engine(tmp_path, "C", str(remote), sections={"total": {"scale": 5.0}})
    rep = run(c, push=True, progress=False)
    assert rep.ok and Counter(line.split()[0] for line in read_log(test_log)) == {"total": 2, "summary": 1}
    assert rep.pushed is not None and rep.pushed.sent == 3 and rep.pushed.records_sent == 3
    assert {s.stage: s.remote for s in rep.stages} == {"gen": 8, "square": 8, "total": 0, "summary": 0}


def test_pull_of_one_stage_fetches_its_objects_and_only_the_records_of_what_it_needs(tmp_path, pushed, test_log):
    a, remote = pushed
    b = engine(tmp_path, "B", str(remote))
    rep = pull(b, ["total"], progress=False)
    assert rep.ok and rep.transfer.sent == 2  # total's two sums, not gen's or square's arrays
    assert rep.transfer.records_sent == 18  # total's and the records of what it was made from
    total_digests = {rec["outputs"]["sum"]["digest"] for rec in a.records.iter_records() if rec["stage"] == "total"}
    assert {d for d, _ in b.objects.iter_objects()} == total_digests
    # with the remote, what stayed there is reachable: FRESH; summary is only on the remote
    rows = {r.stage: r for r in status(b, remote=True)}
    assert rows["gen"].state == rows["total"].state == "FRESH" and rows["summary"].remote == 1
    assert rows["summary"].causes and "pipeline pull" in next(iter(rows["summary"].causes))
    checked = verify(b.store_root, None, b.remote)  # what stayed on the remote is not "missing"
    assert checked.ok and checked.on_remote == 16 and not verify(b.store_root).ok
    # a consumer computed here reads total's objects (here) and nothing else
    fresh = engine(tmp_path, "B", str(remote), sections={"summary": {"digits": 3}})
    assert run(fresh, progress=False).ok
    assert Counter(line.split()[0] for line in read_log(test_log)) == {"summary": 1}


def test_a_pulled_stage_is_fresh_and_readable_without_the_remote(tmp_path, pushed, test_log, capsys):
    """issue 30: after `pull --stage S` a store without --remote says S is FRESH, its manifests
    name S's units (export and FeatureStore read them), and a run of S (or of a stage after it)
    computes nothing that S's records already stand for."""
    a, remote = pushed
    flags = ["--pipeline", "engine_stages:PIPELINE", "--data-root", str(tmp_path / "data"), "--store",
             str(tmp_path / "store-B"), "--manifests", str(tmp_path / "m-B")]
    assert main(["pull", *flags, "--remote", str(remote), "--stage", "total"]) == 0
    assert "wrote 2 manifests" in capsys.readouterr().out
    alone = engine(tmp_path, "B")  # no remote now
    rows = {r.stage: r for r in status(alone)}
    assert rows["total"].state == "FRESH" and rows["gen"].state == rows["square"].state == "MISSING"
    assert "left on a remote cache by `pipeline pull`" in next(iter(rows["gen"].causes))
    manifest = tmp_path / "m-B" / "total" / "s0.lock.json"
    assert manifest.read_bytes() == (a.manifests_root / "total" / "s0.lock.json").read_bytes()
    test_log.unlink(missing_ok=True)
    rep = run(alone, stages=["total"], progress=False)  # what total read stayed on the remote: not recomputed
    assert rep.ok and read_log(test_log) == [] and {s.stage: s.ran for s in rep.stages}["total"] == 0
    rep = run(alone, stages=["summary"], progress=False)  # a consumer reads total's objects, here
    assert rep.ok and read_log(test_log) == ["summary *"]
    # total forced: it reads square's objects, which read gen's: both are made first, here
    test_log.unlink()
    assert run(alone, stages=["total"], force=True, progress=False).ok
    assert Counter(line.split()[0] for line in read_log(test_log)) == {"gen": 8, "square": 8, "total": 2}
    test_log.unlink()
    assert run(alone, progress=False).ok and read_log(test_log) == []
    assert {r.state for r in status(alone)} == {"FRESH"}


@pytest.mark.parametrize("few", [256, 0], ids=["asked-one-by-one", "listed"])
def test_an_interrupted_push_resumes_without_resending(tmp_path, test_log, monkeypatch, few):
    monkeypatch.setattr(transfer, "FEW", few)  # small pushes ask per name; large ones list the remote
    remote = tmp_path / "remote"
    a = engine(tmp_path, "A", str(remote))
    assert run(a, progress=False).ok
    real, calls = DirectoryBackend.upload, []

    def flaky(self, src, rel, expect=""):
        calls.append(rel)
        if rel.startswith("objects/") and len([c for c in calls if c.startswith("objects/")]) > 7:
            raise OSError(5, "connection reset")
        return real(self, src, rel, expect)

    monkeypatch.setattr(DirectoryBackend, "upload", flaky)
    rep = push(a, progress=False).transfer
    assert not rep.ok and rep.sent == 7 and len(rep.failed) > 12
    sent_records = len(list((remote / "runs").rglob("*.json")))
    assert sent_records < 19  # a record goes only after all its objects
    for path in (remote / "runs").rglob("*.json"):  # and each record there has its objects there
        rec = json.loads(path.read_text())
        for meta in rec["outputs"].values():
            hexd = meta["digest"].removeprefix("sha256:")
            assert (remote / "objects" / hexd[:2]).is_dir()
    assert not [p for p in remote.rglob("*") if p.name.endswith(".part")]  # no partial upload left behind
    monkeypatch.setattr(DirectoryBackend, "upload", real)
    again = engine(tmp_path, "A", str(remote))
    rep = push(again, progress=False).transfer
    assert rep.ok and rep.sent == 12 and rep.there == 7 and rep.records_sent == 19 - sent_records


def test_an_interrupted_pull_resumes_and_nothing_partial_becomes_visible(tmp_path, pushed, monkeypatch):
    _, remote = pushed
    real = DirectoryBackend.download
    n = []

    def flaky(self, rel, dest):
        n.append(rel)
        if len(n) > 5:
            Path(dest).write_bytes(b"partial")  # what a dropped connection leaves
            raise OSError(104, "connection reset by peer")
        return real(self, rel, dest)

    monkeypatch.setattr(DirectoryBackend, "download", flaky)
    b = engine(tmp_path, "B", str(remote))
    rep = pull(b, progress=False).transfer
    assert not rep.ok and rep.sent == 5
    assert len(list(b.objects.iter_objects())) == 5 and not list(b.objects.tmp.iterdir())
    for digest, path in b.objects.iter_objects():
        assert digest_file(path) == digest
    monkeypatch.setattr(DirectoryBackend, "download", real)
    rep = pull(engine(tmp_path, "B", str(remote)), progress=False).transfer
    assert rep.ok and rep.sent == 14 and rep.there == 5


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_a_corrupt_object_on_the_remote_is_refused_and_its_unit_recomputed(tmp_path, pushed, test_log, damage):
    a, remote = pushed
    rec = next(r for r in a.records.iter_records() if r["partition"] == "s0/v1" and r["stage"] == "square")
    digest = rec["outputs"]["y"]["digest"]
    path = next(p for p in (remote / "objects").rglob(digest.removeprefix("sha256:")[2:] + ".*"))
    path.chmod(0o644)
    data = path.read_bytes()
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]) if damage == "flip" else data[: len(data) // 2])
    b = engine(tmp_path, "B", str(remote))
    rep = pull(b, ["square"], progress=False).transfer
    assert not rep.ok and any("corrupt or truncated" in f and digest in f for f in rep.failed)
    assert not b.objects.has(digest, "npy") and not b.records.exists(rec["key"])
    assert not list(b.objects.tmp.iterdir())
    run_rep = run(engine(tmp_path, "B", str(remote)), progress=False)  # reads through, recomputes only that unit
    assert run_rep.ok, run_rep.failures
    assert read_log(test_log) == ["square s0/v1"]
    assert digest_file(b.objects.path(digest, "npy")) == digest


def test_a_record_on_the_remote_that_is_not_its_keys_is_not_used(tmp_path, pushed, test_log):
    a, remote = pushed
    rec = next(r for r in a.records.iter_records() if r["partition"] == "s1/v2" and r["stage"] == "gen")
    path = remote / "runs" / rec["key"][7:9] / f"{rec['key'][7:]}.json"
    path.chmod(0o644)
    forged = dict(rec, params_digest="sha256:" + "0" * 64)
    path.write_text(json.dumps(forged))
    b = engine(tmp_path, "B", str(remote))
    rep = run(b, progress=False)
    assert rep.ok and read_log(test_log) == ["gen s1/v2"]  # computed, not taken
    assert rep.pulled is not None and any("not gen@s1/v2's" in f for f in rep.pulled.failed)


def test_transient_outputs_are_never_sent(tmp_path, test_log):
    ref = "engine_stages:TRANSIENT_PIPELINE"
    remote = tmp_path / "remote"
    a = engine(tmp_path, "A", str(remote), ref=ref)
    assert run(a, progress=False).ok and push(a, progress=False).ok
    squares = {r["outputs"]["y"]["digest"][9:] for r in a.records.iter_records() if r["stage"] == "square"}
    assert not {n.split(".")[0] for n in remote_objects(remote)} & squares
    test_log.unlink()
    b = engine(tmp_path, "B", str(remote), ref=ref)
    assert run(b, progress=False).ok and read_log(test_log) == []
    same_manifests(a, b)


def test_two_machines_pushing_the_same_units_at_once_is_safe(tmp_path, test_log):
    remote = tmp_path / "remote"
    stores = [engine(tmp_path, n, str(remote)) for n in ("A", "B")]
    for e in stores:
        assert run(e, progress=False).ok
    reports = []
    threads = [threading.Thread(target=lambda e=e: reports.append(push(e, progress=False))) for e in stores]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(r.ok for r in reports)
    for name, p in remote_objects(remote).items():
        assert digest_file(p) == "sha256:" + p.parent.name + name.split(".")[0]
    test_log.unlink()
    c = engine(tmp_path, "C", str(remote))
    assert run(c, progress=False).ok and read_log(test_log) == []


@pytest.mark.parametrize("url", ["s3://AKIAXXX:s3cr3t@bucket/prefix", "https://user:s3cr3t@example.org/cache",
                                 "s3://bucket/prefix?secret_key=s3cr3t", "gs://bucket/x?token=s3cr3t"])
def test_a_url_with_credentials_is_refused_and_redacted(url, tmp_path, capsys):
    with pytest.raises(ConfigError) as e:
        check_url(url)
    assert "s3cr3t" not in str(e.value) and "***" in str(e.value) and "environment" in str(e.value)
    assert "s3cr3t" not in redact(url)
    code = main(["run", "--pipeline", REF, "--store", str(tmp_path / "s"), "--manifests", str(tmp_path / "m"),
                 "--remote", url])
    out = capsys.readouterr()
    assert code == 2 and "s3cr3t" not in out.err + out.out and "credentials in a URL are refused" in out.err


def test_the_cli_push_pull_run_and_status(tmp_path, capsys, test_log):
    remote = str(tmp_path / "remote")

    def cli(name: str, *args: str) -> tuple[int, str]:
        code = main([args[0], "--pipeline", REF, "--store", str(tmp_path / f"store-{name}"),
                     "--manifests", str(tmp_path / f"m-{name}"), *args[1:]])
        out = capsys.readouterr()
        return code, out.out + out.err

    assert cli("A", "run", "--remote", remote, "--push")[0] == 0
    code, out = cli("A", "push", "--remote", remote, "--json")
    rep = json.loads(out)
    assert code == 0 and rep["sent"] == 0 and rep["there"] == 19 and rep["records_there"] == 19
    code, out = cli("B", "status", "--remote", remote)
    assert code == 0 and "remote" in out.splitlines()[0] and "19 run records" in out
    test_log.unlink()
    code, out = cli("B", "run", "--remote", remote)
    assert code == 0 and "19 of 19 units came from it" in out and read_log(test_log) == []
    code, out = cli("C", "pull", "--stage", "total", "--remote", remote)
    assert code == 0 and "2 objects fetched" in out and "\nOK\n" in out and "pull objects: 100%|" in out  # progress
    code, out = cli("D", "pull", "--remote", str(tmp_path / "no-such-remote"))
    assert code == 2 and "no-such-remote holds nothing (no objects, no run records): check the URL" in out
    code, out = cli("C", "push")
    assert code == 2 and "error: pipeline push needs a remote: --remote URL, or remote.url in the config" in out
    code, out = cli("C", "run", "--push")
    assert code == 2 and "--push needs a remote" in out


def test_an_fsspec_filesystem_works_as_a_remote(tmp_path, test_log):
    pytest.importorskip("fsspec")
    url = "memory://vln3d-test-remote/cache"
    a = engine(tmp_path, "A", url)
    assert run(a, progress=False).ok and push(a, progress=False).transfer.sent == 19
    test_log.unlink()
    b = engine(tmp_path, "B", url)
    rep = run(b, progress=False)
    assert rep.ok and read_log(test_log) == [] and sum(s.remote for s in rep.stages) == 19
    same_manifests(a, b)


def test_a_damaged_local_object_is_never_sent(tmp_path, test_log):
    remote = tmp_path / "remote"
    a = engine(tmp_path, "A", str(remote))
    assert run(a, progress=False).ok
    rec = next(r for r in a.records.iter_records() if r["stage"] == "gen" and r["partition"] == "s0/v3")
    path = a.objects.path(rec["outputs"]["x"]["digest"], "npy")
    path.chmod(0o644)
    data = path.read_bytes()
    path.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    rep = push(a, progress=False).transfer
    assert not rep.ok and any("is damaged" in f and "not sent" in f for f in rep.failed)
    assert not (remote / "runs" / rec["key"][7:9] / f"{rec['key'][7:]}.json").exists()  # nor its record
    assert path.name not in remote_objects(remote)


def test_ray_workers_that_find_a_unit_on_the_remote_have_the_driver_record_it(tmp_path, test_log, monkeypatch):
    """A key known only inside a worker's chain (its input recomputed with new params, same bytes)
    is taken from the remote by the worker: the driver must record it as it does what workers compute."""
    pytest.importorskip("ray")
    from conftest import HELPERS

    monkeypatch.setenv("PYTHONPATH", str(HELPERS))
    monkeypatch.setenv("VLN3D_SCRATCH", str(tmp_path / "worker-disks"))
    remote = str(tmp_path / "remote")
    assert run(engine(tmp_path, "A", remote), executor="ray", jobs=2, progress=False).ok
    test_log.unlink()
    # gen.label changes gen's key, never its bytes: square's key (computed in the worker) is on the remote
    b = engine(tmp_path, "B", remote, sections={"gen": {"label": "relabelled"}})
    rep = run(b, executor="ray", jobs=2, progress=False)
    assert rep.ok, rep.failures
    assert Counter(line.split()[0] for line in read_log(test_log)) == {"gen": 8}
    assert {s.stage: (s.ran, s.cached) for s in rep.stages}["square"] == (0, 8)
    assert {r.state for r in status(engine(tmp_path, "B", remote, sections={"gen": {"label": "relabelled"}}))} \
        == {"FRESH"}
