"""The remote cache on a real S3-compatible server (moto's standalone server, in a subprocess on a
free port) through a real boto3 client: push / pull / read-through, damage on the remote, and Ray
workers that share no store, only the bucket. Skipped with the reason when the extra is missing."""

from __future__ import annotations

import pytest

from conftest import HELPERS, new_engine, read_log, same_manifests
from s3_server import ENV, available, s3_server
from vln3d.config import RemoteOptions
from vln3d.errors import ConfigError
from vln3d.pipeline import run, status
from vln3d.pipeline.sync import pull, push
from vln3d.store.remote import open_backend

pytestmark = pytest.mark.skipif(bool(available()), reason=available() or "")
BUCKET = "vln3d-cache"


@pytest.fixture(scope="module")
def endpoint() -> str:
    with s3_server(BUCKET) as url:
        yield url


@pytest.fixture
def s3(endpoint: str, monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest) -> RemoteOptions:
    for k, v in ENV.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("AWS_ENDPOINT_URL", endpoint)  # as a user of an S3-compatible service sets it
    return RemoteOptions(url=f"s3://{BUCKET}/{request.node.name.replace('[', '-').rstrip(']')}")


engine = new_engine  # engine(tmp_path, "A", RemoteOptions(...))


def test_push_and_read_through_an_s3_bucket(tmp_path, s3, test_log):
    a = engine(tmp_path, "A", s3)
    assert run(a, progress=False).ok
    rep = push(a, progress=False).transfer
    assert rep.ok and rep.sent == 19 and rep.records_sent == 19
    assert push(engine(tmp_path, "A", s3), progress=False).transfer.there == 19  # listed, not re-sent
    test_log.unlink()
    b = engine(tmp_path, "B", s3)
    got = run(b, progress=False)
    assert got.ok and read_log(test_log) == [] and sum(s.remote for s in got.stages) == 19
    same_manifests(a, b)
    assert {r.state for r in status(engine(tmp_path, "B", None))} == {"FRESH"}
    for f in tmp_path.rglob("*"):  # the credentials are nowhere in the stores, records, manifests or logs
        if f.is_file() and f.suffix in ("", ".json", ".log", ".txt"):
            assert ENV["AWS_SECRET_ACCESS_KEY"].encode() not in f.read_bytes(), f


def _pushed_object(tmp_path, s3, stage: str, pid: str, output: str):
    """Store A computed and pushed; (its record of stage@pid, that output's digest, the backend, the
    object's path on it)."""
    a = engine(tmp_path, "A", s3)
    assert run(a, progress=False).ok and push(a, progress=False).ok
    rec = next(r for r in a.records.iter_records() if r["stage"] == stage and r["partition"] == pid)
    digest = rec["outputs"][output]["digest"]
    hexd = digest.removeprefix("sha256:")
    return rec, digest, open_backend(s3.url), f"objects/{hexd[:2]}/{hexd[2:]}.npy"


def test_pull_one_stage_and_a_corrupt_object_in_the_bucket(tmp_path, s3, test_log):
    rec, digest, backend, rel = _pushed_object(tmp_path, s3, "total", "s1", "sum")
    key = f"{backend.prefix}/{rel}"
    backend.client.put_object(Bucket=BUCKET, Key=key, Body=b"\x93NUMPY truncated")
    b = engine(tmp_path, "B", s3)
    rep = pull(b, ["total"], progress=False).transfer
    assert not rep.ok and rep.sent == 1 and any("corrupt or truncated" in f for f in rep.failed)
    assert not b.objects.has(digest, "npy") and not b.records.exists(rec["key"])
    assert not list(b.objects.tmp.iterdir())


def test_push_compares_s3_checksums_and_replaces_a_damaged_copy_of_the_same_size(tmp_path, s3, test_log):
    _, digest, backend, rel = _pushed_object(tmp_path, s3, "square", "s0/v2", "y")
    assert backend.checksum(rel) == digest  # S3 keeps the SHA-256 of what was put
    good = backend.read(rel)
    flipped = good[:-1] + bytes([good[-1] ^ 1])
    backend.client.put_object(Bucket=BUCKET, Key=f"{backend.prefix}/{rel}", Body=flipped, ChecksumAlgorithm="SHA256")
    again = push(engine(tmp_path, "A", s3), progress=False).transfer
    assert again.ok and again.repaired == 1 and again.sent == 1
    assert backend.read(rel) == good
    test_log.unlink()
    assert run(engine(tmp_path, "B", s3), progress=False).ok and read_log(test_log) == []


def test_a_forged_record_in_the_bucket_is_caught_by_check_and_repaired_by_push(tmp_path, s3, test_log):
    import json

    from vln3d.store.remote_cache import record_rel

    a = engine(tmp_path, "A", s3)
    assert run(a, progress=False).ok and push(a, progress=False).ok
    recs = {(r["stage"], r["partition"]): r for r in a.records.iter_records()}
    v0, v1 = recs[("gen", "s1/v0")], recs[("gen", "s1/v1")]
    backend = open_backend(s3.url)
    backend.client.put_object(Bucket=BUCKET, Key=f"{backend.prefix}/{record_rel(v0['key'])}",
                              Body=json.dumps(dict(v0, outputs=v1["outputs"])).encode())
    test_log.unlink()
    checked = run(engine(tmp_path, "B", RemoteOptions(url=s3.url, check=1.0)), progress=False)
    assert checked.ok and read_log(test_log)[-4:] == ["gen s1/v0", "square s1/v0", "total s1", "summary *"]
    assert any("gen@s1/v0" in f and "not used" in f for f in checked.pulled.failed)
    again = push(engine(tmp_path, "A", s3), progress=False).transfer
    assert again.ok and again.repaired == 1
    test_log.unlink()
    assert run(engine(tmp_path, "C", s3), progress=False).ok and read_log(test_log) == []


def test_missing_credentials_and_bucket_are_one_line_errors(tmp_path, s3, monkeypatch):
    b = engine(tmp_path, "B", RemoteOptions(url=f"s3://no-such-bucket-{tmp_path.name[-8:].lower()}/x"))
    with pytest.raises(Exception) as e:
        b.remote.counts()
    assert "NoSuchBucket" in str(e.value) and "create the bucket" in str(e.value) and "\n" not in str(e.value)
    monkeypatch.delenv("AWS_ACCESS_KEY_ID")
    monkeypatch.delenv("AWS_SECRET_ACCESS_KEY")
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "none"))
    c = engine(tmp_path, "C", s3)
    with pytest.raises(Exception) as e:
        c.remote.counts()
    assert "no S3 credentials found" in str(e.value) and "vln3d-test-secret" not in str(e.value)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError):
        engine(tmp_path, "D", RemoteOptions(url="s3://vln3d-test:vln3d-test-secret@bucket/x"))


def test_ray_workers_without_a_shared_store_give_the_manifests_of_a_local_run(tmp_path, s3, test_log, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("PYTHONPATH", str(HELPERS))  # Ray workers are fresh processes
    monkeypatch.setenv("VLN3D_SCRATCH", str(tmp_path / "worker-disks"))
    ref = "engine_stages:TRANSIENT_PIPELINE"
    local = engine(tmp_path, "local", None, ref)
    assert run(local, progress=False).ok
    test_log.unlink()
    ray = engine(tmp_path, "ray", s3, ref)
    rep = run(ray, executor="ray", jobs=2, progress=False)
    assert rep.ok, rep.failures
    assert sum(s.ran for s in rep.stages) == 26 and len(read_log(test_log)) == 26
    same_manifests(local, ray)
    assert not list(ray.objects.iter_objects())  # the driver's store holds records, not the bytes
    assert {r.state for r in status(engine(tmp_path, "ray", s3, ref))} == {"FRESH"}
    # the workers' outputs are in the bucket: a third store reads them through
    test_log.unlink()
    third = engine(tmp_path, "third", s3, ref)
    assert run(third, progress=False).ok and read_log(test_log) == []
    same_manifests(local, third)
