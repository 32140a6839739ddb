"""One synthetic scan at Matterport3D's full 1280 x 1024, end to end up to encode: what a viewpoint
costs in compute and in stored bytes, and the projection to all 10,800 viewpoints (issue 19, items
1 and 6).

The scan is generated once (``--work``). Two fresh stores run cameras -> segment (the mesh
oracle) -> project -> voxelize -> sample_queries -> pretrain (one step, for the encoder's weights)
-> encode with one worker:

* **as shipped**: project's point clouds and segment's Foxglove log transient (recorded with their
  digests, handed on inside the worker task, not stored);
* **kept** (``--keep project --keep segment``): everything stored, what every run did before
  issue 19 — the named baseline, measured in the same run.

Prints per stage the compute per unit (median over the units, from the run records) and the bytes
stored per viewpoint, the store's size per viewpoint (``objects/`` on disk, pretrain's shared
weights left out), and the projection to 10,800 viewpoints on 1, 16 and 64 workers. Segmentation
by a learned model is GPU work that this machine cannot measure: its cost is an assumption, stated
with its source (``--seg-fps``).

    python benchmarks/full_resolution.py [--resolution 1280x1024] [--rooms 3] [--seg-fps 12.1]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from vln3d.config import Config, RunOptions
from vln3d.data.synthetic.params import SynthParams
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import unit_record

STAGES = ("cameras", "segment", "project", "voxelize", "sample_queries", "pretrain", "encode")
PER_VIEWPOINT = ("cameras", "segment", "project", "voxelize", "sample_queries")
MATTERPORT_VIEWPOINTS = 10_800
SECTIONS = {"pretrain": {"steps": 1, "eval_every": 1, "checkpoint_every": 1, "batch_size": 2,
                         "queries_per_viewpoint": 8}}
# mmsegmentation's model zoo (configs/swin/README.md): UperNet + Swin-B, ADE20K, 512 x 512 crops,
# 12.10 images/s (their tools/benchmark.py on their benchmark GPU); the paper's segmenter is Swin/UperNet.
SEG_FPS_512 = 12.10


def dataset(work: Path, width: int, height: int, rooms: int) -> Path:
    from vln3d.data.synthetic.generate import generate

    out = work / f"synth-1x{width}x{height}-{rooms}rooms"
    if not (out / "connectivity").is_dir():
        t0 = time.perf_counter()
        params = SynthParams(scans=1, width=width, height=height, episodes_per_scan=2, rooms_min=rooms, rooms_max=rooms)
        generate(out, params, progress=False)
        print(f"  generated {out} in {time.perf_counter() - t0:.0f} s")
    return out


def one_run(data: Path, store: Path, keep: tuple[str, ...]) -> dict:
    cfg = Config(RunOptions(pipeline="vln3d.stages:default_pipeline", keep=keep), SECTIONS, "full-resolution")
    eng = Engine.from_config(cfg, store=str(store), manifests=str(store / "manifests"), data_root=str(data))
    t0 = time.perf_counter()
    rep = run(eng, stages=list(STAGES), progress=False)
    wall = time.perf_counter() - t0
    assert rep.ok, rep.failures
    (scan, vps), = eng.universe.items()
    seconds: dict[str, list[float]] = {}
    stored: dict[str, float] = {}
    for stage in STAGES:
        parts = [f"{scan}/{v}" for v in vps] if stage in PER_VIEWPOINT else [scan if stage == "encode" else "*"]
        for p in parts:
            rec = unit_record(eng, f"{stage}@{p}")[1]
            seconds.setdefault(stage, []).append(rec["timing"]["seconds"])
            kept = [m for name, m in rec["outputs"].items() if name not in rec.get("transient", ())]
            stored[stage] = stored.get(stage, 0) + sum(m.get("bytes", 0) for m in kept)
    weights = unit_record(eng, "pretrain@*")[1]["outputs"]["weights"]["bytes"]
    disk = sum(p.stat().st_size for p in (store / "objects").rglob("*") if p.is_file()) - weights
    n = len(vps)
    return {"viewpoints": n, "wall_s": wall, "unit_s": {s: statistics.median(v) for s, v in seconds.items()},
            "sum_s": {s: sum(v) for s, v in seconds.items()},
            "stored_per_vp": {s: b / n for s, b in stored.items() if s != "pretrain"},
            "disk_per_vp": disk / n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--resolution", default="1280x1024")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "vln3d-full-resolution")
    ap.add_argument("--rooms", type=int, default=3, help="rooms of the synthetic house (fewer: fewer viewpoints)")
    ap.add_argument("--seg-fps", type=float, default=SEG_FPS_512,
                    help="learned segmenter's images/s at 512 x 512 on one GPU (default: mmsegmentation's figure)")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.resolution.split("x"))
    data = dataset(args.work, w, h, args.rooms)
    runs = {}
    for name, keep in (("kept (baseline)", ("project", "segment")), ("as shipped", ())):
        store = args.work / ("store-" + ("kept" if keep else "shipped"))
        shutil.rmtree(store, ignore_errors=True)
        runs[name] = one_run(data, store, keep)
        print(f"  {name}: {runs[name]['wall_s']:.0f} s")
    base, now = runs["kept (baseline)"], runs["as shipped"]
    n = now["viewpoints"]
    print(f"\none synthetic scan, {n} viewpoints at {w} x {h}, one worker\n")
    print("| stage | compute per unit (median s) | stored per viewpoint, kept (MB) | stored per viewpoint, "
          "as shipped (MB) |")
    print("|---|---|---|---|")
    for s in STAGES:
        if s == "pretrain":
            continue
        unit = now["unit_s"][s] if s != "encode" else now["unit_s"][s] / n
        print(f"| {s}{' (per viewpoint: per scan / ' + str(n) + ')' if s == 'encode' else ''} | {unit:.3f} | "
              f"{base['stored_per_vp'][s] / 1e6:.3f} | {now['stored_per_vp'][s] / 1e6:.3f} |")
    tb, tn = sum(base["stored_per_vp"].values()), sum(now["stored_per_vp"].values())
    print(f"| **total up to encode** | | **{tb / 1e6:.2f}** | **{tn / 1e6:.3f}** |")
    print(f"\nobjects/ on disk per viewpoint (pretrain's weights left out): kept {base['disk_per_vp'] / 1e6:.2f} MB, "
          f"as shipped {now['disk_per_vp'] / 1e6:.3f} MB ({base['disk_per_vp'] / now['disk_per_vp']:.0f}x less)")
    compute = sum(now["sum_s"][s] for s in STAGES if s not in ("segment", "pretrain")) / n
    oracle = now["sum_s"]["segment"] / n
    engine = (now["wall_s"] - sum(now["sum_s"].values())) / n
    seg_gpu = 18 * (w * h) / (512 * 512) / args.seg_fps  # linear in pixels: an assumption
    print(f"\nper viewpoint, measured: cameras + project + voxelize + sample_queries + encode {compute:.2f} s of CPU, "
          f"the engine's own work {engine:.2f} s, the mesh oracle (synthetic data only) {oracle:.2f} s; "
          f"wall {now['wall_s'] / n:.2f} s a viewpoint as shipped, {base['wall_s'] / n:.2f} s kept")
    print(f"assumed: a learned segmenter (UperNet + Swin-B) at {args.seg_fps} images/s at 512 x 512 on one GPU "
          f"(mmsegmentation's model zoo), linear in pixels: {seg_gpu:.1f} GPU-s a viewpoint (18 images of {w} x {h})")
    cpu = compute + engine
    print(f"\nall {MATTERPORT_VIEWPOINTS:,} viewpoints: {MATTERPORT_VIEWPOINTS * cpu / 3600:.1f} CPU-hours "
          f"+ {MATTERPORT_VIEWPOINTS * seg_gpu / 3600:.1f} GPU-hours of segmentation; store "
          f"{MATTERPORT_VIEWPOINTS * tn / 1e9:.2f} GB as shipped, {MATTERPORT_VIEWPOINTS * tb / 1e12:.2f} TB kept")
    print("| workers (CPU; segmentation on one GPU each) | CPU stages, wall | segmentation, wall | store |")
    print("|---|---|---|---|")
    for k in (1, 16, 64):
        hours = MATTERPORT_VIEWPOINTS / k / 3600
        print(f"| {k} | {cpu * hours:.2f} h | {seg_gpu * hours:.2f} h | {MATTERPORT_VIEWPOINTS * tn / 1e9:.2f} GB |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
