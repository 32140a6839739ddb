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
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "helpers"))

from s3_server import ENV, available, s3_server  # noqa: E402
from vln3d.config import RemoteOptions, load_config  # noqa: E402
from vln3d.pipeline import Engine  # noqa: E402
from vln3d.pipeline.sync import pull, push, push_records  # noqa: E402
from vln3d.store.codecs import published_refs  # noqa: E402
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


def size(files: list[tuple[Path, str]]) -> int:
    return sum(p.stat().st_size for p, _ in files)


def file_sets(a: Engine) -> dict[str, tuple[list[dict], list[dict], list[tuple[Path, str]], list[tuple[Path, str]]]]:
    """name -> (records pushed first, untimed; records pushed; files push moves; files pull moves),
    files as (local path, path on the remote)."""
    recs = list(a.records.iter_records())
    encode = [r for r in recs if r["stage"] == "encode"]
    needs = [r for r in recs if r["stage"] in a.pipeline.ancestors(["encode"])]  # encode's and what it was made from

    def objects(rs: list[dict]) -> list[tuple[Path, str]]:
        refs = sorted({r for rec in rs for r in published_refs(rec)})
        return [(a.objects.path(d, e), object_rel(d, e)) for d, e in refs]

    def records(rs: list[dict]) -> list[tuple[Path, str]]:
        return [(a.records.path(r["key"]), record_rel(r["key"])) for r in rs]

    return {"encode": ([r for r in recs if r["stage"] != "encode"], encode, objects(encode) + records(encode),
                       objects(encode) + records(needs)),
            "whole store": ([], recs, objects(recs) + records(recs), objects(recs) + records(recs))}


def done(futures: list) -> None:
    for f in futures:  # s3transfer's futures: result() raises what the transfer raised
        f.result()


def med(xs: list[float]) -> float:
    return statistics.median(xs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--work", type=Path, default=Path("/tmp/vln3d-remote-bench"))
    ap.add_argument("--reuse", action="store_true", help="keep --work's store A (computed by an earlier run of this "
                    "script): no recompute baseline, for trying the rest")
    args = ap.parse_args()
    work = args.work
    a_store, a_man = work / "A", work / "mA"
    if args.reuse and a_store.is_dir():
        for p in work.iterdir():
            if p not in (a_store, a_man):
                shutil.rmtree(p)
        recompute = float("nan")
    else:
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        recompute = cli("run", "--store", str(a_store), "--manifests", str(a_man))
    print(f"recompute the demo (pipeline run, empty store): {recompute:.1f} s")
    a = engine(a_store, a_man)
    template = work / "template"  # an empty store with the demo's dataset built and its files hashed
    t0 = time.perf_counter()
    cli("status", "--store", str(template), "--manifests", str(work / "m-template"))
    subprocess.run([sys.executable, "-m", "vln3d", "run", "--dry", "--quiet", "--store", str(template), "--manifests",
                    str(work / "m-template")], cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    dataset_s = time.perf_counter() - t0
    print(f"a new store: the demo's dataset built and its files hashed in {dataset_s:.1f} s")
    sets = file_sets(a)
    for name, (setup, recs, push_files, pull_files) in sets.items():
        print(f"{name}: push {len(recs)} units ({len(push_files)} files, {size(push_files) / 1e6:.2f} MB), pull "
              f"{len(pull_files)} files ({size(pull_files) / 1e6:.2f} MB; the records of what it was made from too), "
              f"{len(setup)} records on the remote first")
    rows: list[tuple[str, str, str, list[float], list[float], str, list[float], int]] = []
    n = 0
    synced: dict[str, list[float]] = {}

    def fresh_store() -> Path:
        nonlocal n
        n += 1
        shutil.copytree(template, work / f"B-{n}")
        return work / f"B-{n}"

    for kind in ("folder", "S3 (moto)"):
        if kind.startswith("S3"):
            why = available()
            if why:
                print(f"S3: skipped ({why})")
                continue
            os.environ.update(ENV)
            server = s3_server("bench")
            os.environ["AWS_ENDPOINT_URL"] = server.__enter__()
        for name, (setup, recs, push_files, pull_files) in sets.items():
            times: dict[str, list[float]] = {k: [] for k in ("push", "push_t", "pull", "pull_t", "base_up",
                                                              "base_down")}
            for _ in range(args.repeats):
                n += 1
                url = str(work / f"remote-{n}") if kind == "folder" else f"s3://bench/r{n}"
                eng = engine(a_store, a_man, url)
                getattr(eng.remote.backend, "client", None)  # its S3 client made before the clock starts
                if setup:  # what encode was made from, there already (records and objects): not timed
                    assert push_records(engine(a_store, a_man, url), setup, progress=False).ok
                t0 = time.perf_counter()
                rep = push(eng, progress=False).transfer if name == "whole store" else push_records(
                    eng, recs, progress=False)
                times["push"].append(time.perf_counter() - t0)
                times["push_t"].append(rep.seconds)
                assert rep.ok and rep.sent + rep.records_sent == len(push_files), rep.line()
                b = engine(fresh_store(), work / f"m-B-{n}", url)
                getattr(b.remote.backend, "client", None)
                t0 = time.perf_counter()
                got = pull(b, [] if name == "whole store" else ["encode"], progress=False)
                times["pull"].append(time.perf_counter() - t0)
                times["pull_t"].append(got.transfer.seconds)
                assert got.ok and got.transfer.sent + got.transfer.records_sent == len(pull_files), got.transfer.line()
                up = baseline(kind, push_files, work / f"base-{n}", n)[0]
                down = baseline(kind, pull_files, work / f"base-{n}-pull", n)[1]
                times["base_up"].append(up)
                times["base_down"].append(down)
            base = "cp -r" if kind == "folder" else "boto3 TransferManager"
            if kind == "folder":
                synced[name] = SYNCED[-args.repeats:]
            rows.append((kind, name, "push", times["push"], times["push_t"], f"{base} (upload)", times["base_up"],
                         size(push_files)))
            rows.append((kind, name, "pull", times["pull"], times["pull_t"], f"{base} (download)", times["base_down"],
                         size(pull_files)))
        if kind.startswith("S3"):
            noop_s3 = readthrough(work, a, "s3://bench/whole", "s3", fresh_store())
            server.__exit__(None, None, None)
        else:
            noop_dir = readthrough(work, a, str(work / "dir-whole"), "folder", fresh_store())
    print(f"\nmedians of {args.repeats}; 'command' = the whole push / pull (planning the stages included), "
          "'transfer' = its objects and records moving")
    print(f"{'remote':<10} {'what':<12} {'op':<5} {'command s':>9} {'transfer s':>10} {'MB/s':>7}   "
          f"{'baseline':<30} {'s':>7} {'MB/s':>7}  transfer / baseline  command / baseline")
    for kind, name, op, cmd, tr, base_name, base, nbytes in rows:
        print(f"{kind:<10} {name:<12} {op:<5} {med(cmd):>9.3f} {med(tr):>10.3f} {nbytes / 1e6 / med(tr):>7.1f}   "
              f"{base_name:<30} {med(base):>7.3f} {nbytes / 1e6 / med(base):>7.1f}  {med(tr) / med(base):>8.2f}x"
              f"           {med(cmd) / med(base):>8.2f}x")
    for name, ts in synced.items():
        pulled = next(r for r in rows if r[0] == "folder" and r[1] == name and r[2] == "pull")
        print(f"folder pull of {name}: against `cp -r` then `sync -f` (a durable copy, as the store's objects and "
              f"records are fsynced): {med(ts):.3f} s, transfer / baseline {med(pulled[4]) / med(ts):.2f}x")
    print(f"\nread-through no-op: `pipeline run --remote` in a new store (dataset already built: {dataset_s:.1f} s "
          f"more on a machine that has to build it), to FRESH, against recomputing the demo ({recompute:.1f} s):")
    for kind, t in [("folder", noop_dir), *([("S3 (moto)", noop_s3)] if "noop_s3" in locals() else [])]:
        print(f"  {kind:<10} {t:7.2f} s   {recompute / t:.0f}x less time than recomputing "
              f"({recompute / (t + dataset_s):.1f}x with the dataset build)")
    return 0


SYNCED: list[float] = []  # cp -r then `sync -f` of the folder pull baselines, in order


def baseline(kind: str, files: list[tuple[Path, str]], where: Path, n: int) -> tuple[float, float]:
    """The tools' own bulk copy of the same files: up to a remote and back down (seconds each)."""
    staged = where / "src"
    for p, rel in files:  # laid out as on the remote
        (staged / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(p, staged / rel)
    if kind == "folder":
        t0 = time.perf_counter()
        subprocess.run(["cp", "-r", str(staged), str(where / "remote")], check=True)
        up = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run(["cp", "-r", str(where / "remote"), str(where / "down")], check=True)
        down = time.perf_counter() - t0
        t0 = time.perf_counter()  # the same copy made durable, as a store's objects and records are
        subprocess.run(["cp", "-r", str(where / "remote"), str(where / "down-synced")], check=True)
        subprocess.run(["sync", "-f", str(where / "down-synced")], check=True)
        SYNCED.append(time.perf_counter() - t0)
        return up, down
    import boto3
    from boto3.s3.transfer import TransferConfig, create_transfer_manager

    client = boto3.client("s3")
    cfg = TransferConfig(max_concurrency=RemoteOptions().jobs)
    t0 = time.perf_counter()
    with create_transfer_manager(client, cfg) as tm:
        done([tm.upload(str(staged / rel), "bench", f"tm-{n}/{rel}") for _, rel in files])
    up = time.perf_counter() - t0
    for _, rel in files:
        (where / "down" / rel).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with create_transfer_manager(client, cfg) as tm:
        done([tm.download("bench", f"tm-{n}/{rel}", str(where / "down" / rel)) for _, rel in files])
    return up, time.perf_counter() - t0


def readthrough(work: Path, a: Engine, url: str, name: str, store: Path) -> float:
    """Push the whole store to ``url``, then time `pipeline run --remote` in a new store; check it
    computed nothing, is FRESH, and wrote A's manifests byte for byte."""
    rep = push(engine(a.store_root, a.manifests_root, url), progress=False)
    assert rep.ok and not rep.not_fresh, rep.transfer.line()
    man = work / f"m-readthrough-{name}"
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
