"""Encoder throughput: our pure-PyTorch sparse convolutions against spconv (where it runs) and
against the same network built from dense ``conv3d``; same inputs, same run; peak memory of each.

Input: batch 4 of surface-like grids (walls, floors and box surfaces in the 128 x 128 x 32 grid,
about 51 k occupied cells each, 1-3 classes per cell). Two tables:

- forward + backward (training), torch's default threads: ours and dense; spconv too on CUDA
  (its CPU build has no backward);
- forward only (encode), one thread on CPU, the one CPU setting where spconv's CPU build is right:
  ours, spconv and dense.

    python benchmarks/encoder.py [--repeats 3] [--cells 51000] [--batch 4] [--device cpu|cuda] [--no-dense]
Each variant runs in its own process so that its peak memory is its own (RSS on CPU, allocated
CUDA memory on a GPU). Ratios are time / ours, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np


def surface_grid(rng: np.random.Generator, cells: int) -> dict[str, np.ndarray]:
    occ = np.zeros((128, 128, 32), dtype=np.int16)
    occ[:, :, 0] = 3 + 1  # floor (class id + 1)
    while np.count_nonzero(occ) < cells:
        kind = rng.integers(3)
        if kind == 0:  # a wall parallel to y
            x = rng.integers(128)
            occ[x, rng.integers(0, 64):rng.integers(64, 128), :20] = 1
        elif kind == 1:  # a wall parallel to x
            y = rng.integers(128)
            occ[rng.integers(0, 64):rng.integers(64, 128), y, :20] = 1
        else:  # the surface of a piece of furniture
            lo = rng.integers(0, 120, 3)
            lo[2] = 1
            hi = lo + rng.integers(3, 12, 3)
            box = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
            box[...] = rng.integers(5, 150)
            box[1:-1, 1:-1, 1:-1] = 0
    coords = np.argwhere(occ > 0)[:cells]
    k = len(coords)
    extra = rng.integers(0, 3, k)
    classes = [np.unique(np.r_[occ[tuple(c)] - 1, rng.integers(0, 150, e)]) for c, e in zip(coords, extra, strict=True)]
    offsets = np.r_[0, np.cumsum([len(c) for c in classes])].astype(np.int32)
    cls = np.concatenate(classes).astype(np.uint8)
    return {"coords": coords.astype(np.int16), "offsets": offsets, "classes": cls,
            "counts": rng.integers(1, 200, len(cls)).astype(np.uint32), "shape": np.array([128, 128, 32], np.int16)}


def dense_encoder(widths, out_channels, torch, nn):
    layers = [nn.Conv3d(150, widths[0], 1, bias=False), nn.BatchNorm3d(widths[0]), nn.ReLU(),
              nn.Conv3d(widths[0], widths[0], 3, padding=1, bias=False), nn.BatchNorm3d(widths[0]), nn.ReLU()]
    prev = widths[0]
    for w in widths:
        layers += [nn.Conv3d(prev, w, 2, stride=2, bias=False), nn.BatchNorm3d(w), nn.ReLU(),
                   nn.Conv3d(w, w, 3, padding=1, bias=False), nn.BatchNorm3d(w), nn.ReLU()]
        prev = w
    return nn.Sequential(*layers), nn.Conv2d(prev, out_channels, 1)


def child(variant: str, mode: str, threads: int, device: str, repeats: int, cells: int, batch: int) -> None:
    import torch
    from torch import nn

    from vln3d.models.encoder import EncoderConfig, SemanticEncoder
    from vln3d.models.voxels import sparse_batch

    if threads:
        torch.set_num_threads(threads)
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False  # float32 everywhere
    rng = np.random.default_rng(0)
    coords, feats = sparse_batch([surface_grid(rng, cells) for _ in range(batch)])
    cfg = EncoderConfig()
    c, f = torch.from_numpy(coords).to(device), torch.from_numpy(feats).to(device)
    if variant == "dense":
        body, head = (m.to(device) for m in dense_encoder(cfg.widths, cfg.out_channels, torch, nn))
        dense = torch.zeros((batch, 150, 128, 128, 32), device=device)
        dense[c[:, 0], :, c[:, 1], c[:, 2], c[:, 3]] = torch.log1p(f)

        def forward() -> torch.Tensor:
            return head(body(dense)[..., 0])
    else:
        enc = SemanticEncoder(cfg).to(device)
        enc.use_backend("torch" if variant == "sparse" else "spconv", "--variant", training=mode == "train")

        def forward() -> torch.Tensor:
            return enc(c, f, batch)

    def step() -> None:
        if mode == "train":
            forward().square().mean().backward()
        else:
            with torch.inference_mode():
                forward()
        if device == "cuda":
            torch.cuda.synchronize()

    step()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    if device == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MiB on Linux
    print(json.dumps({"variant": variant, "seconds": statistics.median(times), "peak_mib": peak,
                      "cells": len(coords), "threads": torch.get_num_threads()}))


def table(mode: str, threads: int, variants: list[str], args: argparse.Namespace) -> None:
    rows = []
    for variant in variants:
        out = subprocess.run([sys.executable, __file__, "--child", variant, "--mode", mode, "--threads", str(threads),
                              "--device", args.device, "--repeats", str(args.repeats), "--cells", str(args.cells),
                              "--batch", str(args.batch)], capture_output=True, text=True)
        if out.returncode != 0:
            raise SystemExit(f"encoder benchmark: {variant} ({mode}, {args.device}) failed:\n{out.stderr[-3000:]}")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    what = "forward+backward" if mode == "train" else "forward only"
    mem = "peak CUDA memory" if args.device == "cuda" else "peak RSS"
    print(f"\nencoder {what} on {args.device}, batch {args.batch}, {rows[0]['cells'] // args.batch} cells/sample, "
          f"{rows[0]['threads']} threads, medians of {args.repeats}")
    print(f"| variant | seconds / batch | viewpoints / s | {mem} (MiB) | time / ours |")
    print("|---|---|---|---|---|")
    names = {"sparse": "pure-PyTorch sparse (ours)", "spconv": f"spconv ({args.device})", "dense": "dense conv3d"}
    base = rows[0]["seconds"]
    for r in rows:
        print(f"| {names[r['variant']]} | {r['seconds']:.2f} | {args.batch / r['seconds']:.2f} | {r['peak_mib']:.0f} | "
              f"{r['seconds'] / base:.2f}x |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cells", type=int, default=51000)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--no-dense", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="train", help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.mode, args.threads, args.device, args.repeats, args.cells, args.batch)
        return
    import torch

    from vln3d.models.spconv_backend import available

    if args.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: no CUDA device on this machine")

    dense = [] if args.no_dense else ["dense"]
    spconv = ["spconv"] if available() else []
    if not spconv:
        print("spconv is not installed: its rows are left out")
    table("train", 0, ["sparse", *(spconv if args.device == "cuda" else []), *dense], args)
    table("forward", 1 if args.device == "cpu" else 0, ["sparse", *spconv, *dense], args)


if __name__ == "__main__":
    main()
