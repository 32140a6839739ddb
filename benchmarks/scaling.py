"""How the per-viewpoint stages scale: project + voxelize + encode over 1, 2 and 4 synthetic
scans, with the local executor (1 and 2 workers) and Ray (2 workers), and the store they write.

The scans are generated once (``--work``), upstream stages (cameras, segment, a 1-step pretrain
for the encoder's weights) run once; then each configuration recomputes exactly
project, voxelize and encode (``force``) on the same store. Baseline, same run: the local
executor with 1 worker. Also measured: project + voxelize per viewpoint at two resolutions (the
cost grows with the pixels), from which the time and disk for all 10,800 Matterport3D
viewpoints at 1280 x 1024 are projected.

    python benchmarks/scaling.py [--scans 1 2 4] [--repeats 3] [--no-ray]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from vln3d.config import Config, RunOptions
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import unit_record

STAGES = ("project", "voxelize", "encode")
MATTERPORT_VIEWPOINTS = 10_800
REAL_PIXELS = 1280 * 1024
SECTIONS = {"pretrain": {"steps": 1, "eval_every": 1, "checkpoint_every": 1, "batch_size": 2,
                         "queries_per_viewpoint": 8}}


def dataset(work: Path, scans: int, width: int, height: int) -> Path:
    out = work / f"synth-{scans}x{width}x{height}"
    if not (out / "connectivity").is_dir():
        generate(out, SynthParams(scans=scans, width=width, height=height, episodes_per_scan=2), progress=False)
    return out


def engine(data: Path, store: Path, scans: list[str], jobs: int = 1) -> Engine:
    cfg = Config(RunOptions(pipeline="vln3d.stages:default_pipeline", jobs=jobs), SECTIONS, "scaling")
    return Engine.from_config(cfg, store=str(store), manifests=str(store / "manifests"), data_root=str(data),
                              scans=scans)


def unit_times(eng: Engine, scans: list[str]) -> dict[str, list[float]]:
    """Compute seconds per unit of each stage, and bytes written per unit, from the run records."""
    out: dict[str, list[float]] = {s: [] for s in STAGES}
    size: dict[str, list[float]] = {s: [] for s in STAGES}
    for scan in scans:
        vps = [v for v in eng.universe[scan]]
        for stage in STAGES:
            parts = [f"{scan}/{v}" for v in vps] if stage != "encode" else [scan]
            for p in parts:
                _, rec = unit_record(eng, f"{stage}@{p}")
                out[stage].append(rec["timing"]["seconds"])
                size[stage].append(sum(m.get("bytes", 0) for m in rec["outputs"].values()))
    return {"seconds": out, "bytes": size}


def measure(data: Path, store: Path, scans: list[str], executor: str, jobs: int, repeats: int) -> dict:
    """Median wall time of ``repeats`` forced runs, after one untimed warm-up run (imports, JIT)."""
    walls = []
    for i in range(repeats + 1):
        eng = engine(data, store, scans, jobs)
        t0 = time.perf_counter()
        rep = run(eng, stages=list(STAGES), force=True, jobs=jobs, executor=executor, progress=False)
        if i:
            walls.append(time.perf_counter() - t0)
        assert rep.ok, rep.failures
    vps = sum(len(eng.universe[s]) for s in scans)
    return {"wall_s": statistics.median(walls), "viewpoints": vps, **unit_times(eng, scans)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--scans", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--resolution", default="320x256")
    ap.add_argument("--calibrate", default="640x512", help="a second resolution for the pixel scaling")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "vln3d-scaling")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    w, h = (int(v) for v in args.resolution.split("x"))
    data = dataset(args.work, max(args.scans), w, h)
    store = args.work / f"store-{w}x{h}"
    all_scans = sorted(p.name for p in (data / "v1" / "scans").iterdir())
    run(engine(data, store, all_scans), stages=list(STAGES), progress=False)  # upstream once (+ pretrain weights)
    configs = [("local", 1), ("local", 2)] + ([] if args.no_ray else [("ray", 2)])
    rows = []
    for k in args.scans:
        scans = all_scans[:k]
        for executor, jobs in configs:
            m = measure(data, store, scans, executor, jobs, args.repeats)
            rows.append((k, executor, jobs, m))
            print(f"  {k} scan(s), {executor} x{jobs}: {m['wall_s']:.2f} s", file=sys.stderr)
    print(f"project + voxelize + encode, {args.resolution}, median of {args.repeats} (wall, force-recomputed)\n")
    print("| scans | viewpoints | executor | workers | wall (s) | per viewpoint (ms) | speed-up vs local x1 |")
    print("|---|---|---|---|---|---|---|")
    base = {k: m["wall_s"] for k, e, j, m in rows if (e, j) == ("local", 1)}
    for k, e, j, m in rows:
        print(f"| {k} | {m['viewpoints']} | {e} | {j} | {m['wall_s']:.2f} | {1000 * m['wall_s'] / m['viewpoints']:.1f} "
              f"| {base[k] / m['wall_s']:.2f}x |")
    k, _, _, m = next(r for r in reversed(rows) if r[1:3] == ("local", 1))  # the most scans, 1 worker
    n = m["viewpoints"]
    per_unit = {s: statistics.median(v) for s, v in m["seconds"].items()}
    per_vp_bytes = {s: sum(v) / n for s, v in m["bytes"].items()}
    print(f"\nper unit, {k} scans (compute only, median s): " +
          ", ".join(f"{s} {per_unit[s]:.3f}" for s in STAGES) + " (encode: per scan)")
    print("store per viewpoint (MB): " + ", ".join(f"{s} {per_vp_bytes[s] / 1e6:.3f}" for s in STAGES))
    # pixel scaling of project + voxelize, measured at a second resolution (one scan)
    cw, ch = (int(v) for v in args.calibrate.split("x"))
    cdata = dataset(args.work, 1, cw, ch)
    cstore = args.work / f"store-{cw}x{ch}"
    cscan = sorted(p.name for p in (cdata / "v1" / "scans").iterdir())
    run(engine(cdata, cstore, cscan), stages=list(STAGES), progress=False)
    cm = measure(cdata, cstore, cscan, "local", 1, args.repeats)
    lo = {s: statistics.median(m["seconds"][s]) for s in ("project", "voxelize")}
    hi = {s: statistics.median(cm["seconds"][s]) for s in ("project", "voxelize")}
    lo_b = {s: statistics.median(m["bytes"][s]) for s in ("project", "voxelize")}
    hi_b = {s: statistics.median(cm["bytes"][s]) for s in ("project", "voxelize")}
    px_lo, px_hi = w * h, cw * ch

    def at_real(a: float, b: float) -> float:  # linear in pixels through the two measurements
        return a + (b - a) * (REAL_PIXELS - px_lo) / (px_hi - px_lo)

    t_real = sum(at_real(lo[s], hi[s]) for s in lo) + per_unit["encode"] * len(all_scans[:k]) / n
    # the cloud grows with the pixels (7 bytes a point); the grid with the scene, not the pixels
    b_real = {"project": at_real(lo_b["project"], hi_b["project"]), "voxelize": max(lo_b["voxelize"], hi_b["voxelize"])}
    print(f"\nproject + voxelize per viewpoint (compute, median s): {args.resolution} "
          f"{lo['project']:.3f} + {lo['voxelize']:.3f}; {args.calibrate} {hi['project']:.3f} + {hi['voxelize']:.3f}")
    print(f"at 1280 x 1024 (linear in pixels): {t_real:.2f} s per viewpoint with encode; "
          f"project cloud {b_real['project'] / 1e6:.0f} MB, grid {b_real['voxelize'] / 1e6:.3f} MB per viewpoint "
          "(the grid's size as measured: it depends on the scene, not the resolution)")
    for workers in (1, 16, 64, 256):
        print(f"  all {MATTERPORT_VIEWPOINTS:,} viewpoints on {workers} workers: "
              f"{MATTERPORT_VIEWPOINTS * t_real / workers / 3600:.2f} h")
    disk = MATTERPORT_VIEWPOINTS * (b_real["project"] + b_real["voxelize"] + per_vp_bytes["encode"])
    print(f"  store: {disk / 1e12:.2f} TB with the project clouds, "
          f"{MATTERPORT_VIEWPOINTS * (b_real['voxelize'] + per_vp_bytes['encode']) / 1e9:.1f} GB without them")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
