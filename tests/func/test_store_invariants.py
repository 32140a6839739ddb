"""The store's invariants against gc, lost or corrupt objects, edited manifests and concurrent runs.

Each test reproduces one way main at 343cb74 lost or silently corrupted results (issue 16)."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cli_runs import cli_env, committed, pipeline_cmd, write_config
from conftest import read_log
from vln3d.errors import StoreError
from vln3d.pipeline import run, status
from vln3d.store import RecordStore
from vln3d.store.codecs import load_artifact, object_refs
from vln3d.store.lease import run_lease
from vln3d.store.maintenance import gc, verify
from vln3d.store.manifests import manifest_path

pytestmark = pytest.mark.fast  # in the edit loop (make test-fast)


def _computed(log: Path, stage: str) -> list[str]:
    return sorted(line.split()[1] for line in read_log(log) if line.startswith(stage + " "))


def _record(engine, stage: str, pid: str) -> dict:
    (rec,) = [r for r in engine.records.iter_records() if r["stage"] == stage and r["partition"] == pid]
    return rec


def _state(engine, stage: str, pid: str) -> tuple[str, str]:
    for row in status(engine, [stage]):
        for u in row.units:
            if u["unit"] == f"{stage}@{pid}":
                return u["state"], u["cause"]
    raise AssertionError(f"no unit {stage}@{pid}")


# -- gc and runs -----------------------------------------------------------------------------------

@pytest.mark.slow
def test_gc_refuses_while_a_run_is_in_progress_and_waits_for_it_with_wait(tmp_path):
    log = tmp_path / "computed.log"
    cfg = write_config(tmp_path, sleep_s=0.3, viewpoints=4)
    env = cli_env(log)
    proc = subprocess.Popen(pipeline_cmd(cfg, tmp_path, "run", "--quiet"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not committed(tmp_path / "store", "gen"):  # objects are being published now
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    busy = subprocess.run(pipeline_cmd(cfg, tmp_path, "gc"), env=env, capture_output=True, text=True)
    assert busy.returncode == 2
    assert "pipeline run` is using the store" in busy.stderr and "--wait" in busy.stderr
    assert "Traceback" not in busy.stderr
    waited = subprocess.run(pipeline_cmd(cfg, tmp_path, "gc", "--wait"), env=env, capture_output=True, text=True)
    assert waited.returncode == 0, waited.stderr
    assert proc.wait(timeout=120) == 0, proc.stderr.read()
    assert "removed 0 objects" in waited.stdout  # it ran after the run: everything is referenced
    strict = subprocess.run(pipeline_cmd(cfg, tmp_path, "status", "--strict"), env=env, capture_output=True)
    assert strict.returncode == 0
    assert subprocess.run(pipeline_cmd(cfg, tmp_path, "verify"), env=env, capture_output=True).returncode == 0


def test_gc_takes_the_store_exclusively(tmp_path):
    with run_lease(tmp_path), pytest.raises(StoreError, match="is using the store"):
        gc(tmp_path)
    done = threading.Event()
    lease = run_lease(tmp_path)
    lease.__enter__()
    t = threading.Thread(target=lambda: (gc(tmp_path, wait=True), done.set()))
    t.start()
    time.sleep(0.3)
    assert not done.is_set()  # waiting for the run
    lease.__exit__(None, None, None)
    t.join(10)
    assert done.is_set()


def test_gc_never_removes_a_lock_that_is_held(tmp_path):
    records = RecordStore(tmp_path)
    held, free = "sha256:" + "ab" * 32, "sha256:" + "cd" * 32
    with records.lock(free):
        pass
    old = time.time() - 7200
    with records.lock(held):
        for key in (held, free):
            hexd = key[7:]
            os.utime(records.locks / hexd[:2] / f"{hexd}.lock", (old, old))
        rep = gc(tmp_path)
        assert (records.locks / "ab" / f"{held[7:]}.lock").exists()
    assert not (records.locks / "cd" / f"{free[7:]}.lock").exists()
    assert rep.tmp_removed == 1


# -- a record whose objects are gone ---------------------------------------------------------------

def test_a_record_whose_objects_are_missing_is_missing_and_recomputed(make_engine, test_log):
    engine = make_engine()
    assert run(engine, progress=False).ok
    rec = _record(engine, "gen", "s0/v1")
    ((digest, ext),) = object_refs(rec["outputs"]["x"])
    engine.objects.path(digest, ext).unlink()  # e.g. removed by hand, or by an old gc during a run
    state, cause = _state(engine, "gen", "s0/v1")
    assert state == "MISSING" and "gone from the store" in cause
    assert _state(engine, "gen", "s0/v0")[0] == "FRESH"
    test_log.unlink()
    assert run(engine, progress=False).ok
    assert _computed(test_log, "gen") == ["s0/v1"]  # only that unit; same bytes, so nothing downstream
    assert _computed(test_log, "square") == []
    assert engine.objects.path(digest, ext).exists()
    assert all(r.state == "FRESH" for r in status(engine))


def test_an_object_verify_found_corrupt_is_recomputed_by_the_next_plain_run(make_engine, test_log):
    engine = make_engine()
    assert run(engine, progress=False).ok
    rec = _record(engine, "square", "s1/v2")
    ((digest, ext),) = object_refs(rec["outputs"]["y"])
    path = engine.objects.path(digest, ext)
    os.chmod(path, 0o644)
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    rep = verify(engine.store_root, engine.manifests_root)
    assert not rep.ok and digest in rep.corrupt[0] and "next run recomputes" in rep.corrupt[0]
    assert _state(engine, "square", "s1/v2")[0] == "MISSING"  # not FRESH any more
    test_log.unlink()
    assert run(engine, progress=False).ok  # a plain run, no --force
    assert _computed(test_log, "square") == ["s1/v2"] and _computed(test_log, "gen") == []
    assert verify(engine.store_root, engine.manifests_root).ok
    y = load_artifact(engine.objects, _record(engine, "square", "s1/v2")["outputs"]["y"])
    x = load_artifact(engine.objects, _record(engine, "gen", "s1/v2")["outputs"]["x"])
    np.testing.assert_array_equal(y, np.asarray(x) ** 2)


# -- the run record is the truth -------------------------------------------------------------------

def _swap(path: Path, a: str, b: str, field: str | None) -> None:
    doc = json.loads(path.read_text())
    parts = doc["partitions"]
    if field is None:
        parts[a], parts[b] = parts[b], parts[a]
    else:
        parts[a][field], parts[b][field] = parts[b][field], parts[a][field]
    path.write_text(json.dumps(doc, indent=2, sort_keys=True))


@pytest.mark.parametrize("field", ["outputs", None])
def test_swapped_manifest_entries_are_never_consumed_and_verify_names_them(make_engine, test_log, field):
    engine = make_engine()
    assert run(engine, progress=False).ok
    path = manifest_path(engine.manifests_root, "gen", "s0")
    _swap(path, "s0/v0", "s0/v1", field)
    rep = verify(engine.store_root, engine.manifests_root)
    assert not rep.ok and len(rep.disagree) == 2 and "s0/v0" in " ".join(rep.disagree)
    # downstream recomputes from what the run records say gen made, never from the manifest
    engine2 = make_engine({"square": {"offset": 1.0}})
    test_log.unlink()
    assert run(engine2, progress=False).ok
    assert _computed(test_log, "gen") == []
    for vp in ("s0/v0", "s0/v1"):
        x = load_artifact(engine2.objects, _record(engine2, "gen", vp)["outputs"]["x"])
        recs = [r for r in engine2.records.iter_records()
                if r["stage"] == "square" and r["partition"] == vp and r["params"]["offset"] == 1.0]
        np.testing.assert_array_equal(load_artifact(engine2.objects, recs[0]["outputs"]["y"]), np.asarray(x) ** 2 + 1)
    # the run rewrote the manifest from the records
    assert verify(engine2.store_root, engine2.manifests_root).ok


@pytest.mark.slow
def test_concurrent_runs_on_different_viewpoints_keep_both_manifest_updates(tmp_path):
    cfg = write_config(tmp_path, sleep_s=1.5, viewpoints=2)
    env = cli_env(tmp_path / "computed.log")
    procs = [subprocess.Popen(pipeline_cmd(cfg, tmp_path, "run", "--quiet", "--stage", "square", "--viewpoint", vp),
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for vp in ("v0", "v1")]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, out + err
    for stage in ("gen", "square"):
        doc = json.loads(manifest_path(tmp_path / "manifests", stage, "s0").read_text())
        assert sorted(doc["partitions"]) == ["s0/v0", "s0/v1"], f"{stage}: an update was lost"
    assert subprocess.run(pipeline_cmd(cfg, tmp_path, "verify"), env=env, capture_output=True).returncode == 0



# -- sources edited behind the cache's back --------------------------------------------------------

SOURCES = "engine_stages:SOURCE_PIPELINE"


def _texts(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    for s in ("s0", "s1"):
        (data / s).mkdir(parents=True, exist_ok=True)
        for v in range(4):
            (data / s / f"v{v}.txt").write_text(f"{s}-{v}")
    return data


def test_a_same_size_edit_with_the_mtime_restored_is_seen(make_engine, tmp_path, test_log):
    data = _texts(tmp_path)
    assert run(make_engine(ref=SOURCES), progress=False).ok
    f = data / "s0" / "v1.txt"
    st = f.stat()
    f.write_text("S0-1")  # same size, in place (same inode)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (f.stat().st_ino, f.stat().st_size, f.stat().st_mtime_ns) == (st.st_ino, st.st_size, st.st_mtime_ns)
    assert _state(make_engine(ref=SOURCES), "read_text", "s0/v1") == ("STALE", "sources: text")
    test_log.unlink()
    engine = make_engine(ref=SOURCES)
    assert run(engine, progress=False).ok
    assert _computed(test_log, "read_text") == ["s0/v1"]
    rec = [r for r in engine.records.iter_records() if r["partition"] == "s0/v1"]
    assert any(bytes(load_artifact(engine.objects, r["outputs"]["data"])) == b"S0-1" for r in rec)


def test_a_source_swapped_while_the_unit_runs_fails_it_and_keeps_nothing(make_engine, tmp_path, test_log):
    data = _texts(tmp_path)
    f = data / "s0" / "v0.txt"
    clean = f.stat()
    engine = make_engine({"read_text": {"sleep_s": 0.4}}, ref=SOURCES, scans=["s0"])
    box: dict = {}
    t = threading.Thread(target=lambda: box.update(rep=run(engine, keep_going=True, progress=False)))
    t.start()
    deadline = time.monotonic() + 30
    while "read_text s0/v0" not in read_log(test_log):  # hashed for the key, now sleeping before it reads
        assert time.monotonic() < deadline
        time.sleep(0.01)
    swapped = f.with_name("swap.tmp")
    swapped.write_text("XX-0")
    os.replace(swapped, f)  # swapped in (a new inode) ...
    while "read_text s0/v1" not in read_log(test_log):  # ... the stage read it ...
        assert time.monotonic() < deadline
        time.sleep(0.01)
    f.write_text("s0-0")  # ... and reverted, with the old mtime
    os.utime(f, ns=(clean.st_atime_ns, clean.st_mtime_ns))
    t.join(60)
    rep = box["rep"]
    assert [u for u, _ in rep.failures] == ["read_text@s0/v0"]
    assert "changed while being read" in rep.failures[0][1] and "v0.txt" in rep.failures[0][1]
    kept = [bytes(load_artifact(engine.objects, r["outputs"]["data"])) for r in engine.records.iter_records()]
    assert b"XX-0" not in kept  # no record names the clean bytes' key with the swapped bytes' outputs
    test_log.unlink()
    assert run(make_engine(ref=SOURCES, scans=["s0"]), progress=False).ok  # a rerun computes it from what is there


def test_a_corrupt_source_digest_cache_is_rebuilt(make_engine, tmp_path, test_log, capsys):
    _texts(tmp_path)
    assert run(make_engine(ref=SOURCES), progress=False).ok
    db = tmp_path / "store" / "cache" / "sources.sqlite"
    for p in db.parent.glob("sources.sqlite*"):
        p.unlink()
    db.write_bytes(b"this is not a database" * 100)
    test_log.unlink()
    assert all(r.state == "FRESH" for r in status(make_engine(ref=SOURCES)))
    assert "was unreadable" in capsys.readouterr().err
    assert run(make_engine(ref=SOURCES), progress=False).ok
    assert read_log(test_log) == []  # re-hashed, same content: nothing recomputed
    assert (db.parent / "sources.sqlite.corrupt").exists()


def _unshare(script: str) -> subprocess.CompletedProcess | None:
    """``script`` as root of a new user and mount namespace, or None where the machine has none."""
    try:
        return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True)
    except FileNotFoundError:  # no util-linux
        return None


def test_status_on_a_read_only_store(make_engine, tmp_path):
    """A read-only store (another user's, a mounted snapshot) answers status and verify."""
    _texts(tmp_path)
    cfg = tmp_path / "ro.yaml"
    cfg.write_text(f"run:\n  pipeline: {SOURCES}\n  data_root: {tmp_path / 'data'}\n")
    env = cli_env(tmp_path / "log")
    base = pipeline_cmd(cfg, tmp_path, "status", "--strict")
    assert subprocess.run(pipeline_cmd(cfg, tmp_path, "run", "--quiet"), env=env).returncode == 0
    (tmp_path / "store" / "cache" / "sources.sqlite").unlink()
    store = tmp_path / "store"
    probe = _unshare(f"mount --bind -o ro {store} {store}")
    if probe is None or probe.returncode != 0:
        pytest.skip(f"needs unshare and user namespaces to mount the store read-only: {probe and probe.stderr.strip()}")

    def read_only(cmd: list[str]) -> subprocess.CompletedProcess:
        inner = f"mount --bind -o ro {store} {store} && exec {' '.join(map(str, cmd))}"
        return subprocess.run(["unshare", "-rm", "sh", "-c", inner], env=env, capture_output=True, text=True)

    st = read_only(base)
    assert st.returncode == 0, st.stdout + st.stderr
    assert "Traceback" not in st.stderr and "cannot write the source-digest cache" in st.stderr
    assert "FRESH" in st.stdout
    ver = read_only(pipeline_cmd(cfg, tmp_path, "verify"))
    assert ver.returncode == 0 and "Traceback" not in ver.stderr, ver.stdout + ver.stderr
    ran = read_only(pipeline_cmd(cfg, tmp_path, "run", "--quiet"))
    assert ran.returncode == 2 and "Traceback" not in ran.stderr, ran.stderr
    assert str(store) in ran.stderr and ran.stderr.count("\n") == 1, ran.stderr


# -- a full disk -----------------------------------------------------------------------------------

def _small_disk(tmp_path):
    """(a mount point for a small tmpfs, a config of 120 kB units); skipped where no user
    namespace can mount one."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    probe = _unshare(f"mount -t tmpfs -o size=600k tmpfs {mnt}")
    if probe is None or probe.returncode != 0:
        pytest.skip(f"needs unshare and user namespaces to mount a small tmpfs: {probe and probe.stderr.strip()}")
    cfg = tmp_path / "big.yaml"
    cfg.write_text("run:\n  pipeline: engine_stages:PIPELINE\ngen:\n  n: 30000\n")
    return mnt, cfg


def test_a_full_disk_fails_units_in_one_line_keeps_nothing_partial_and_resumes(tmp_path):
    """A 600 kB tmpfs (mounted in a user namespace) fills after a few units of 120 kB."""
    mnt, cfg = _small_disk(tmp_path)
    args = f"--config {cfg} --store {mnt}/store --manifests {mnt}/manifests"
    py = f"{os.sys.executable} -m vln3d"
    script = (f"mount -t tmpfs -o size=600k tmpfs {mnt} && cd {tmp_path} && "
              f"{{ {py} run --json --keep-going {args} > full.out 2> full.err; echo $? > full.rc; }} ; "
              f"{py} verify {args} > verify.out 2>&1; echo $? > verify.rc; "
              f"mount -o remount,size=20m {mnt} && "
              f"{py} run --quiet {args} > again.out 2>&1; echo $? > again.rc")
    log = tmp_path / "computed.log"
    subprocess.run(["unshare", "-rm", "sh", "-c", script], env=cli_env(log), check=True, timeout=300)
    out = (tmp_path / "full.out").read_text() + (tmp_path / "full.err").read_text()
    assert (tmp_path / "full.rc").read_text().strip() == "1"
    assert "Traceback" not in out and "No space left on device" in out and f"{mnt}/store" in out
    assert (tmp_path / "verify.rc").read_text().strip() == "0", (tmp_path / "verify.out").read_text()
    assert (tmp_path / "again.rc").read_text().strip() == "0", (tmp_path / "again.out").read_text()
    failures = json.loads((tmp_path / "full.out").read_text())["failures"]
    assert all("No space left on device" in f["cause"] for f in failures)
    failed_gen = sum(f["unit"].startswith("gen@") for f in failures)
    gen_runs = [line for line in read_log(log) if line.startswith("gen ")]
    assert 0 < failed_gen < 8 and len(set(gen_runs)) == 8
    assert len(gen_runs) == 8 + failed_gen, "a unit that finished before the disk filled was computed again"


def test_a_disk_that_fills_while_manifests_are_written_names_them_and_the_summary_still_prints(tmp_path):
    """Disks that fill at different moments (issue 29: when the manifests no longer fit, the run
    ended with one line naming no unit or path, and no table): each run names what failed, prints
    its table, exits 1; at some sizes it is the manifests."""
    mnt, cfg = _small_disk(tmp_path)
    manifests_named = 0
    for size in ("130k", "200k", "260k", "330k", "400k"):
        args = f"--config {cfg} --store {mnt}/store --manifests {mnt}/manifests --data-root {tmp_path}/data"
        script = (f"mount -t tmpfs -o size={size} tmpfs {mnt} && cd {tmp_path} && "
                  f"{{ {os.sys.executable} -m vln3d run --quiet --keep-going {args} > out 2> err; echo $? > rc; }}")
        subprocess.run(["unshare", "-rm", "sh", "-c", script], env=cli_env(tmp_path / "computed.log"), check=True,
                       timeout=300)
        out, err = (tmp_path / "out").read_text(), (tmp_path / "err").read_text()
        assert (tmp_path / "rc").read_text().strip() == "1" and "Traceback" not in out + err, (size, out, err)
        assert "stage " in out and " parts " in out and "No space left on device" in out, (size, out, err)
        if "(manifest): cannot write" in out:
            manifests_named += 1
            assert f"{mnt}/manifests/" in out and "the next run writes the manifest" in out
    assert manifests_named, "no disk size filled while the manifests were written"
