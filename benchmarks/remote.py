"""The remote cache (issue 20) on the demo: push / pull rates against the tools' own bulk copies, and
a read-through no-op run against recomputing, all in one run on this machine.

1. Store A runs the demo from nothing (``pipeline run``: the recompute baseline, timed).
2. Push and pull of the demo's ``encode`` features and their run records (F_sem and the records,
   through :func:`vln3d.pipeline.sync.push_records`, and ``pipeline pull --stage encode`` into an
   empty store): to a folder remote against ``cp -r`` of the same files, and to a local S3 server
   (moto's, in a subprocess) against boto3's own bulk transfer (s3transfer's TransferManager, the
   engine of ``aws s3 cp --recursive``) of the same files with as many threads. Medians of
   ``--repeats``, each push to an empty remote and each pull into an empty store.
3. The whole store pushed to each remote, then ``pipeline run --remote`` in a new empty store
   (a machine that never ran the demo): time to a FRESH status, against step 1; the run must
   compute nothing and write manifests byte-identical to A's (the issue's "done when").

    python benchmarks/remote.py [--repeats 5] [--work /tmp/vln3d-remote-bench]
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from concurrent.futures import wait
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "helpers"))

from s3_server import ENV, available, s3_server  # noqa: E402
from vln3d.config import RemoteOptions, load_config  # noqa: E402
from vln3d.pipeline import Engine  # noqa: E402
from vln3d.pipeline.sync import pull, push, push_records  # noqa: E402
from vln3d.pipeline.through import published_refs  # noqa: E402
from vln3d.store.remote_cache import object_rel, record_rel  # noqa: E402


def cli(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "vln3d", *args, "--quiet"], cwd=REPO, check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def engine(store: Path, manifests: Path, url: str = "") -> Engine:
    cfg = load_config(None)
    cfg = type(cfg)(cfg.run, cfg.sections, cfg.source, RemoteOptions(url=url))
    return Engine.from_config(cfg, store=str(store), manifests=str(manifests))


def encode_files(a: Engine) -> tuple[list[dict], list[tuple[Path, str]], int]:
    """encode's run records, and (local path, remote-relative path) of its objects and records."""
    recs = [r for r in a.records.iter_records() if r["stage"] == "encode"]
    files = [(a.objects.path(d, e), object_rel(d, e)) for r in recs for d, e in published_refs(r)]
    files += [(a.records.path(r["key"]), record_rel(r["key"])) for r in recs]
    return recs, files, sum(p.stat().st_size for p, _ in files)


def med(xs: list[float]) -> float:
    return statistics.median(xs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--work", type=Path, default=Path("/tmp/vln3d-remote-bench"))
    args = ap.parse_args()
    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    a_store, a_man = work / "A", work / "mA"
    recompute = cli("run", "--store", str(a_store), "--manifests", str(a_man))
    print(f"recompute the demo (pipeline run, empty store): {recompute:.1f} s")
    a = engine(a_store, a_man)
    recs, files, nbytes = encode_files(a)
    print(f"encode: {len(recs)} units, {len(files)} files, {nbytes / 1e6:.2f} MB")
    rows = []

    def rate(seconds: float) -> float:
        return nbytes / 1e6 / seconds

    # -- folder remote against cp -r
    ours_push, ours_pull, cp = [], [], []
    for i in range(args.repeats):
        remote = work / f"dir-remote-{i}"
        t0 = time.perf_counter()
        rep = push_records(engine(a_store, a_man, str(remote)), recs, progress=False)
        ours_push.append(time.perf_counter() - t0)
        assert rep.ok and rep.sent == len(files) - len(recs), rep.line()
        b = engine(work / f"dir-B-{i}", work / f"mdir-B-{i}", str(remote))
        b.root  # noqa: B018  (its synthetic dataset built first: not part of the pull)
        t0 = time.perf_counter()
        got = pull(b, ["encode"], progress=False)
        ours_pull.append(time.perf_counter() - t0)
        assert got.ok, got.transfer.line()
        staged = work / f"cp-src-{i}"
        for p, rel in files:  # the same files, laid out as on the remote, then copied by cp -r
            (staged / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(p, staged / rel)
        t0 = time.perf_counter()
        subprocess.run(["cp", "-r", str(staged), str(work / f"cp-dst-{i}")], check=True)
        cp.append(time.perf_counter() - t0)
    rows.append(("folder", "push (encode)", med(ours_push), "cp -r", med(cp)))
    rows.append(("folder", "pull --stage encode", med(ours_pull), "cp -r", med(cp)))

    # -- S3 server against boto3's TransferManager
    why = available()
    if why:
        print(f"S3: skipped ({why})")
    else:
        os.environ.update(ENV)
        with s3_server("bench") as endpoint:
            os.environ["AWS_ENDPOINT_URL"] = endpoint
            import boto3
            from boto3.s3.transfer import TransferConfig, create_transfer_manager

            client = boto3.client("s3", endpoint_url=endpoint)
            jobs = RemoteOptions().jobs
            s3_push, s3_pull, tm_up, tm_down = [], [], [], []
            for i in range(args.repeats):
                url = f"s3://bench/ours-{i}"
                t0 = time.perf_counter()
                rep = push_records(engine(a_store, a_man, url), recs, progress=False)
                s3_push.append(time.perf_counter() - t0)
                assert rep.ok, rep.line()
                b = engine(work / f"s3-B-{i}", work / f"ms3-B-{i}", url)
                b.root  # noqa: B018
                t0 = time.perf_counter()
                got = pull(b, ["encode"], progress=False)
                s3_pull.append(time.perf_counter() - t0)
                assert got.ok, got.transfer.line()
                cfg = TransferConfig(max_concurrency=jobs)
                t0 = time.perf_counter()
                with create_transfer_manager(client, cfg) as tm:
                    wait([tm.upload(str(p), "bench", f"tm-{i}/{rel}") for p, rel in files])
                tm_up.append(time.perf_counter() - t0)
                down = work / f"tm-down-{i}"
                for _, rel in files:
                    (down / rel).parent.mkdir(parents=True, exist_ok=True)
                t0 = time.perf_counter()
                with create_transfer_manager(client, cfg) as tm:
                    wait([tm.download("bench", f"tm-{i}/{rel}", str(down / rel)) for _, rel in files])
                tm_down.append(time.perf_counter() - t0)
            rows.append(("S3 (moto)", "push (encode)", med(s3_push), "boto3 TransferManager upload", med(tm_up)))
            rows.append(("S3 (moto)", "pull --stage encode", med(s3_pull), "boto3 TransferManager download",
                         med(tm_down)))
            noop_s3 = readthrough(work, a, "s3://bench/whole", "s3")
    print(f"\n{'remote':<10} {'ours':<22} {'s':>7} {'MB/s':>7}   {'baseline':<32} {'s':>7} {'MB/s':>7}  ours/baseline")
    for where, what, ours, base_name, base in rows:
        print(f"{where:<10} {what:<22} {ours:>7.3f} {rate(ours):>7.2f}   {base_name:<32} {base:>7.3f} "
              f"{rate(base):>7.2f}  {ours / base:.2f}x the time")
    noop_dir = readthrough(work, a, str(work / "dir-whole"), "folder")
    print(f"\nread-through no-op (a new store, `pipeline run --remote`, to FRESH) against recomputing "
          f"({recompute:.1f} s):")
    for where, t in [("folder", noop_dir), *([("S3 (moto)", noop_s3)] if not why else [])]:
        print(f"  {where:<10} {t:7.1f} s   {recompute / t:.1f}x faster than recomputing")
    return 0


def readthrough(work: Path, a: Engine, url: str, name: str) -> float:
    """Push the whole store to ``url``, then time `pipeline run --remote` in a new store; check it
    computed nothing, is FRESH, and wrote A's manifests byte for byte."""
    rep = push(engine(a.store_root, a.manifests_root, url), progress=False)
    assert rep.ok and not rep.not_fresh, rep.transfer.line()
    store, man = work / f"readthrough-{name}", work / f"m-readthrough-{name}"
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "vln3d", "run", "--json", "--quiet", "--store", str(store),
                          "--manifests", str(man), "--remote", url], cwd=REPO, check=True, capture_output=True,
                         text=True).stdout
    t = time.perf_counter() - t0
    stages = json.loads(out)["stages"]
    assert all(s["ran"] == 0 and s["remote"] == s["partitions"] for s in stages), stages
    subprocess.run([sys.executable, "-m", "vln3d", "status", "--strict", "--store", str(store), "--manifests",
                    str(man)], cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    cmp = filecmp.dircmp(a.manifests_root, man)
    assert not _differs(cmp), f"manifests differ: {name}"
    print(f"{name}: the new store computed nothing, is FRESH, and its manifests are byte-identical to A's")
    return t


def _differs(cmp: filecmp.dircmp) -> list[str]:
    out = list(cmp.left_only) + list(cmp.right_only) + list(cmp.diff_files)
    _, mismatch, errors = filecmp.cmpfiles(cmp.left, cmp.right, cmp.common_files, shallow=False)
    out += mismatch + errors
    for sub in cmp.subdirs.values():
        out += _differs(sub)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
