"""How the per-viewpoint stages scale, and what the engine itself costs (issue 19, items 2 and 4).

cameras -> segment (the mesh oracle) -> project -> voxelize over synthetic scans at 640 x 512,
force-recomputed on one store after one untimed warm-up run, with

* the local executor, 1 and 2 workers, **stage by stage** (``run.chain: false``: a barrier after
  every stage, each stage's units scheduled on their own — the scheduler before issue 19; the
  named baseline, measured in the same run), and
* the same **chained** (the default: a viewpoint's four stages in one worker task, no barrier),
* Ray with 2 CPUs on this machine, chained.

Prints median wall times, speed-ups against local x1 (stage by stage and chained), the engine's
share beside the stage functions' own compute (from the run records: the wall time of a one-worker
run less the seconds the stage functions took), and first-time source hashing in MB/s against
``sha256sum`` of the same files.

    NUMBA_NUM_THREADS=1 python benchmarks/scaling.py [--scans 4] [--repeats 1] [--resolution 640x512] [--no-ray]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vln3d.config import Config, RunOptions
from vln3d.data.synthetic.params import SynthParams
from vln3d.pipeline import Engine, run
from vln3d.pipeline.plan import Planner
from vln3d.pipeline.read import unit_record

STAGES = ("cameras", "segment", "project", "voxelize")


def dataset(work: Path, scans: int, width: int, height: int) -> Path:
    from vln3d.data.synthetic.generate import generate

    out = work / f"synth-{scans}x{width}x{height}"
    if not (out / "connectivity").is_dir():
        generate(out, SynthParams(scans=scans, width=width, height=height, episodes_per_scan=2), progress=False)
    return out


def engine(data: Path, store: Path, scans: list[str], jobs: int = 1, chain: bool = True) -> Engine:
    cfg = Config(RunOptions(pipeline="vln3d.stages:default_pipeline", jobs=jobs, chain=chain), {}, "scaling")
    return Engine.from_config(cfg, store=str(store), manifests=str(store / "manifests"), data_root=str(data),
                              scans=scans)


def compute_seconds(eng: Engine) -> float:
    """The stage functions' own seconds over every unit of STAGES (from the run records)."""
    total = 0.0
    for scan, vps in eng.universe.items():
        for stage in STAGES:
            for v in vps:
                total += unit_record(eng, f"{stage}@{scan}/{v}")[1]["timing"]["seconds"]
    return total


def measure(data: Path, store: Path, scans: list[str], executor: str, jobs: int, chain: bool,
            repeats: int, warmup: int = 1) -> dict:
    """Median wall time of ``repeats`` forced runs after ``warmup`` untimed ones (imports, JIT)."""
    walls, computes = [], []
    for i in range(repeats + warmup):
        eng = engine(data, store, scans, jobs, chain)
        t0 = time.perf_counter()
        rep = run(eng, stages=list(STAGES), force=True, jobs=jobs, executor=executor, progress=False)
        wall = time.perf_counter() - t0
        assert rep.ok, rep.failures
        if i >= warmup:
            walls.append(wall)
            computes.append(compute_seconds(eng))
    vps = sum(len(eng.universe[s]) for s in scans)
    return {"wall_s": statistics.median(walls), "compute_s": statistics.median(computes), "viewpoints": vps}


def hashing(data: Path, store: Path, scans: list[str], repeats: int) -> dict:
    """First-time source hashing (an empty source cache) of STAGES' source files: MB/s of the
    planner against ``sha256sum`` of the same files, both from the page cache (read once first)."""
    eng = engine(data, store, scans)
    files: list[str] = []
    mine, theirs = [], []
    for _ in range(repeats):
        cache = store / "cache" / "sources.sqlite"
        for p in cache.parent.glob("sources.sqlite*"):
            p.unlink()
        eng = engine(data, store, scans)
        planner = Planner(eng)
        t0 = time.perf_counter()
        units = [u for s in eng.pipeline.order if s.name in STAGES for u in planner.plan_stage(s)]
        mine.append(time.perf_counter() - t0)
        planner.close()
        files = sorted({p for u in units for f in u.sources.values() for p in f.values()})
        t0 = time.perf_counter()
        for i in range(0, len(files), 500):
            subprocess.run(["sha256sum", *files[i:i + 500]], check=True, stdout=subprocess.DEVNULL)
        theirs.append(time.perf_counter() - t0)
    size = sum(os.path.getsize(f) for f in files)
    return {"files": len(files), "mb": size / 1e6, "planner_s": statistics.median(mine),
            "sha256sum_s": statistics.median(theirs)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per configuration (each takes minutes)")
    ap.add_argument("--resolution", default="640x512")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "vln3d-scaling")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--warmup", type=int, default=0, help="untimed runs before each configuration's timed ones")
    ap.add_argument("--only-chained", action="store_true", help="local x1 and x2 chained only (plus the baseline)")
    ap.add_argument("--configs", nargs="+", metavar="EXECUTOR:JOBS:chained|staged",
                    help="measure only these, e.g. local:1:staged local:2:chained")
    args = ap.parse_args(argv)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    w, h = (int(v) for v in args.resolution.split("x"))
    data = dataset(args.work, args.scans, w, h)
    store = args.work / f"store-{w}x{h}"
    shutil.rmtree(store, ignore_errors=True)
    scans = sorted(p.name for p in (data / "v1" / "scans").iterdir())[:args.scans]
    run(engine(data, store, scans), stages=list(STAGES), progress=False)  # sources hashed once: a warm store
    configs = [("local", 1, False), ("local", 1, True), ("local", 2, False), ("local", 2, True)]
    configs += [] if args.no_ray else [("ray", 2, True)]
    if args.only_chained:
        configs = [("local", 1, False), ("local", 1, True), ("local", 2, True)]
    if args.configs:
        configs = [(e, int(j), c == "chained") for e, j, c in (x.split(":") for x in args.configs)]
    rows = []
    for executor, jobs, chain in configs:
        m = measure(data, store, scans, executor, jobs, chain, args.repeats, args.warmup)
        rows.append((executor, jobs, chain, m))
        print(f"  {executor} x{jobs} {'chained' if chain else 'stage by stage'}: {m['wall_s']:.2f} s",
              file=sys.stderr)
    n = rows[0][3]["viewpoints"]
    base = {chain: m["wall_s"] for e, j, chain, m in rows if (e, j) == ("local", 1)}
    base = {False: base.get(False, float("nan")), True: base.get(True, float("nan"))}
    threads = os.environ.get("NUMBA_NUM_THREADS", f"default (a pool worker: {os.cpu_count()} cores / workers)")
    print(f"cameras -> segment -> project -> voxelize, {len(scans)} scans ({n} viewpoints) at {args.resolution}, "
          f"median of {args.repeats} forced runs (wall) after {args.warmup} untimed; numba threads {threads}\n")
    print("| executor | workers | scheduling | wall (s) | per viewpoint (ms) | vs local x1 stage by stage "
          "(baseline) | vs local x1 chained |")
    print("|---|---|---|---|---|---|---|")
    for e, j, chain, m in rows:
        print(f"| {e} | {j} | {'chained' if chain else 'stage by stage'} | {m['wall_s']:.2f} | "
              f"{1000 * m['wall_s'] / n:.0f} | {base[False] / m['wall_s']:.2f}x | {base[True] / m['wall_s']:.2f}x |")
    one = next((m for e, j, chain, m in rows if (e, j, chain) == ("local", 1, True)), rows[0][3])
    engine_s = one["wall_s"] - one["compute_s"]
    print(f"\nengine's share, local x1 chained: wall {one['wall_s']:.2f} s, stage functions {one['compute_s']:.2f} s, "
          f"the rest (planning, loading and saving artifacts, records, manifests) {engine_s:.2f} s = "
          f"{100 * engine_s / one['compute_s']:.1f} % of the stage compute ({1000 * engine_s / n:.0f} ms a viewpoint)")
    hs = hashing(data, store, scans, args.repeats)
    print(f"first-time source hashing: {hs['files']} files, {hs['mb']:.0f} MB: planning with an empty cache "
          f"{hs['planner_s']:.2f} s ({hs['mb'] / hs['planner_s']:.0f} MB/s, planning included) against sha256sum "
          f"{hs['sha256sum_s']:.2f} s ({hs['mb'] / hs['sha256sum_s']:.0f} MB/s): "
          f"{hs['sha256sum_s'] / hs['planner_s']:.2f}x sha256sum's speed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
