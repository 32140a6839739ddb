"""Learned segmentation throughput: images/s through ``segment``'s transformers path (issue 19,
item 5), per batch size, on CPU here (or ``--device cuda`` on a GPU machine: benchmarks/gpu_check.sh).

Tiny randomly initialised models (SegFormer and UperNet + Swin, 150 ADE20K classes, saved to a
temporary folder and loaded through ``vln3d.models.segmenters.hf_segmenter``, the code the stage
runs, model loaded once as in a warm worker) label ``--views`` random RGB images of
``--resolution``. Baseline, same run: batch size 1. Medians of ``--repeats``. A tiny model's
images/s measures the path's overhead (preprocessing, upsampling, argmax, copies) more than a
real network; the real Swin/UperNet's cost on a GPU is stated in benchmarks/full_resolution.py.

    python benchmarks/segment.py [--device cpu] [--resolution 640x512] [--views 36] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "helpers"))

from tiny_models import tiny_segmenter


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--resolution", default="640x512")
    ap.add_argument("--views", type=int, default=36, help="images per measurement (36: two viewpoints)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 6, 18])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from vln3d.models.segmenters import HfSegmenter

    w, h = (int(v) for v in args.resolution.split("x"))
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(args.views)]
    print(f"segment (transformers path), {args.views} random {w} x {h} RGB images, device {args.device}, "
          f"median of {args.repeats}\n")
    print("| model | batch size | images/s | vs batch 1 |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("segformer", "upernet"):
            path = tiny_segmenter(Path(tmp) / kind, kind)
            rates = {}
            for b in args.batches:
                seg = HfSegmenter(path, args.device, b)
                seg(images[:b])  # warm-up (allocations, kernels)
                times = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    labels = seg(images)
                    times.append(time.perf_counter() - t0)
                assert labels.shape == (args.views, h, w) and labels.dtype == np.uint8
                rates[b] = args.views / statistics.median(times)
                base = rates[args.batches[0]]
                print(f"| tiny {kind} | {b} | {rates[b]:.1f} | {rates[b] / base:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
