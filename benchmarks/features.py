"""Feature-store random reads of single viewpoints (the navigator's access pattern).

Same data three ways, same run: our FeatureStore (per-scan float16 memmap from the store, bytes
verified once per scan), h5py with one dataset per "<scan>_<viewpoint>" key (the field's format,
as VLN-HAMT / VLN-DUET read it), and a raw ``np.memmap`` of the same per-scan files (the floor).
Each read copies one viewpoint's (16, 2048) float16 tokens out (what a training loop does before
making a tensor); the "view only" rows return the memmap slice without touching its bytes
(h5py has no such mode). Warm page cache; medians.

    python benchmarks/features.py [--scans 10] [--viewpoints 100] [--reads 20000] [--repeats 5]
    python benchmarks/features.py --tiny      # seconds: the same code paths (tests/func/test_benchmarks.py)
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from vln3d.cli.export import export_hdf5
from vln3d.pipeline import Array, Json
from vln3d.pipeline.read import FeatureStore
from vln3d.store.codecs import save_output
from vln3d.store.objects import ObjectStore


def build(root: Path, scans: int, vps: int) -> tuple[FeatureStore, list[tuple[str, str]], dict[str, np.ndarray]]:
    objects = ObjectStore(root / "store")
    rng = np.random.default_rng(0)
    keys, raw, records = [], {}, {}
    for s in range(scans):
        scan = f"scan{s:02d}"
        ids = [f"{rng.bytes(16).hex()}" for _ in range(vps)]
        feats = rng.standard_normal((vps, 16, 2048)).astype(np.float16)
        meta = save_output(objects, Array(np.float16, ndim=3), feats, {})
        index = save_output(objects, Json(), {"viewpoints": ids}, {})
        records[scan] = {"outputs": {"features": meta, "index": index}}
        raw[scan] = np.load(objects.path(meta["digest"], "npy"), mmap_mode="r")
        keys += [(scan, v) for v in ids]
    # through the public constructor of records (a run's manifests name records; here there is no run)
    return FeatureStore.from_records(objects, records), keys, raw


def timed(fn, reads: list, repeats: int) -> float:
    fn(reads[:100])  # warm
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(reads)
        out.append((time.perf_counter() - t0) / len(reads))
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--scans", type=int, default=10)
    ap.add_argument("--viewpoints", type=int, default=100)
    ap.add_argument("--reads", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tiny", action="store_true", help="2 scans x 10 viewpoints, 500 reads, 1 repeat: seconds")
    args = ap.parse_args()
    if args.tiny:
        args.scans, args.viewpoints, args.reads, args.repeats = 2, 10, 500, 1
    import h5py

    with tempfile.TemporaryDirectory() as tmp:
        fs, keys, raw = build(Path(tmp), args.scans, args.viewpoints)
        export_hdf5(fs, Path(tmp) / "f.h5")
        rng = np.random.default_rng(1)
        reads = [keys[i] for i in rng.integers(0, len(keys), args.reads)]
        row = {scan: {vp: i for i, (s, vp) in enumerate(k for k in keys if k[0] == scan)} for scan in raw}
        with h5py.File(Path(tmp) / "f.h5", "r") as h5:
            rows = {
                "raw np.memmap (floor)": timed(lambda r: [np.array(raw[s][row[s][v]]) for s, v in r], reads,
                                               args.repeats),
                "FeatureStore (ours)": timed(lambda r: [np.array(fs.get(s, v)) for s, v in r], reads, args.repeats),
                "h5py, one dataset per key": timed(lambda r: [h5[f"{s}_{v}"][()] for s, v in r], reads, args.repeats),
                "raw np.memmap, view only": timed(lambda r: [raw[s][row[s][v]] for s, v in r], reads, args.repeats),
                "FeatureStore, view only": timed(lambda r: [fs.get(s, v) for s, v in r], reads, args.repeats),
            }
    ours = rows["FeatureStore (ours)"]
    print(f"{args.scans} scans x {args.viewpoints} viewpoints, (16, 2048) float16 each; {args.reads} random reads, "
          f"medians of {args.repeats}")
    print("| reader | ms / read | vs ours |")
    print("|---|---|---|")
    for name, t in rows.items():
        print(f"| {name} | {1e3 * t:.4f} | {t / ours:.2f}x |")


if __name__ == "__main__":
    main()
