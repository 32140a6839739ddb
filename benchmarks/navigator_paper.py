"""train_navigator at configs/paper.yaml's sizes: iterations/s and peak memory, this code against
the code of a named baseline commit, in the same run.

Sizes (paper.yaml): hidden 1024, 8 heads, batch 256, 15 steps, IL + A2C, F_sem 2048 x 16 tokens
(random float16, read per step from a memmap as from the feature store), BERT-sized text (a
random bert-base encoder layer over random 80 x 768 float16 cached states with the real R2R
instructions' token counts), real R2R train episodes and graphs (../shared/data). Each case runs
in a fresh process (its peak RSS is its own): one warm-up iteration, then ``--iters`` timed
iterations; the median per-iteration time is reported. The baseline is the same script run
against ``git archive <baseline> src`` (default ac248c6, the code before issue 27), same
threads, same data. ``--device cuda`` measures this code alone on a GPU (benchmarks/gpu_check.sh).

    python benchmarks/navigator_paper.py [--threads 1 2] [--iters 2] [--baseline ac248c6] [--device cpu]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("VLN3D_TEST_DATA") or REPO.parent / "shared" / "data")
# paper.yaml's navigator; "tiny": the same code path in seconds (benchmarks/gpu_check.sh --dry)
SIZES = {"paper": {"hidden": 1024, "heads": 8, "text": 768, "text_heads": 12, "batch": 256},
         "tiny": {"hidden": 64, "heads": 2, "text": 64, "text_heads": 2, "batch": 8}}


def child(args: argparse.Namespace) -> None:
    """One measurement in this process (PYTHONPATH picks the code): prints a JSON line."""
    import resource

    import numpy as np
    import torch

    from vln3d.data.r2r import load_split
    from vln3d.nav import language
    from vln3d.nav.env import NavEnv
    from vln3d.nav.fusion import single
    from vln3d.nav.metrics import GraphCache
    from vln3d.nav.model import NavigatorConfig
    from vln3d.nav.rollout import Instructions, RLParams
    from vln3d.nav.training import Agent, Schedule, pairs, train

    torch.set_num_threads(args.threads[0])
    if args.tiny:
        args.train = min(args.train, 64)
    torch.manual_seed(0)
    device = torch.device(args.device)
    graphs = GraphCache(SHARED / "matterport" / "connectivity")
    eps = load_split(SHARED / "r2r", "train")[: args.train // 3 + 1]
    items = pairs(eps)[: args.train]
    from instructions import tokenizer  # bert-base-uncased's wordpiece vocabulary: the real token counts

    tok, _ = tokenizer([t for e in eps for t in e.instructions])
    lengths = np.array([min(80, len(tok(t)["input_ids"])) for e in eps for t in e.instructions], np.int16)
    tmp = Path(tempfile.mkdtemp())
    text = SIZES["tiny" if args.tiny else "paper"]["text"]
    states = np.lib.format.open_memmap(tmp / "s.npy", "w+", np.float16, (len(lengths), 80, text))
    states[:] = np.random.default_rng(0).standard_normal(states.shape).astype(np.float16)
    ids = [iid for e in eps for iid in e.instr_ids()]
    instructions = Instructions({"all": states}, {"all": lengths}, {"all": {"instr_ids": ids}})
    feats = np.lib.format.open_memmap(tmp / "f.npy", "w+", np.float16, (4096, 16, 2048))
    feats[:] = np.random.default_rng(1).standard_normal(feats.shape).astype(np.float16)
    slot: dict[tuple[str, str], int] = {}

    def visual(scan: str, vp: str) -> np.ndarray:
        return feats[slot.setdefault((scan, vp), len(slot) % len(feats))]

    from transformers import BertConfig
    from transformers.models.bert.modeling_bert import BertLayer

    z = SIZES["tiny" if args.tiny else "paper"]
    cfg = NavigatorConfig(hidden=z["hidden"], heads=z["heads"], visual_dim=2048, text_dim=z["text"], positions=False)
    bert = BertConfig(hidden_size=z["text"], num_attention_heads=z["text_heads"], intermediate_size=4 * z["text"])
    agent = Agent(language.LastLayer(BertLayer(bert), z["text"]), single(cfg))
    agent.to(device)
    env = NavEnv(graphs, 15)
    stamps = [time.perf_counter()]

    def log(it: int, point: dict) -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()
        stamps.append(time.perf_counter())

    s = Schedule(iterations=1 + args.iters, batch_size=z["batch"], rl=True, eval_every=0, checkpoint_every=10**9)
    extra = {} if args.precision[0] == "fp32" else {"precision": args.precision[0]}  # the baseline has no precision
    train(agent, env, items, instructions, {"3d": visual}, s, RLParams(), 0, tmp / "work", None, log, **extra)
    times = [b - a for a, b in itertools.pairwise(stamps)]
    out = {"s_per_iter": statistics.median(times[1:]), "times": times,
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if device.type == "cuda":
        out["peak_cuda_mib"] = torch.cuda.max_memory_allocated() / 2**20
    print("RESULT " + json.dumps(out))


def _baseline_src(commit: str) -> Path | None:
    """``src/`` of ``commit`` in a temporary folder, or None without git history."""
    dest = Path(tempfile.mkdtemp(prefix="vln3d-baseline-"))
    archive = dest / "src.tar"
    with open(archive, "wb") as f:
        done = subprocess.run(["git", "-C", str(REPO), "archive", commit, "src"], stdout=f, stderr=subprocess.PIPE)
    if done.returncode:
        print(f"no baseline: git archive {commit} failed ({done.stderr.decode().strip()})")
        return None
    with tarfile.open(archive) as t:
        t.extractall(dest, filter="data")
    return dest / "src"


def _measure(src: Path, threads: int, args: argparse.Namespace, device: str, precision: str = "fp32") -> dict:
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": str(threads)}
    cmd = [sys.executable, __file__, "--child", "--threads", str(threads), "--iters", str(args.iters), "--train",
           str(args.train), "--device", device, "--precision", precision, *(["--tiny"] if args.tiny else [])]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    line = next((ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"{src}: the measurement failed:\n{done.stderr[-3000:]}")
    return json.loads(line.removeprefix("RESULT "))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--iters", type=int, default=2, help="timed iterations per case (after one warm-up)")
    ap.add_argument("--train", type=int, default=1024, help="training instructions")
    ap.add_argument("--baseline", default="ac248c6", help="the commit whose code is the baseline ('' = none)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precision", nargs="+", default=["fp32"], choices=["fp32", "bf16"],
                    help="this code's cases (bf16: the forward under autocast); the baseline is fp32")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes: the same code path in seconds")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    if not (SHARED / "r2r").is_dir():
        raise SystemExit(f"needs the real R2R episodes and graphs at {SHARED} (the project's shared data)")
    ours = REPO / "src"
    base = _baseline_src(args.baseline) if args.baseline and args.device == "cpu" else None
    z = SIZES["tiny" if args.tiny else "paper"]
    print(f"train_navigator at {'tiny' if args.tiny else 'paper.yaml'}'s sizes (hidden {z['hidden']}, batch "
          f"{z['batch']}, 15 steps, IL + A2C, F_sem 16 x 2048, a {z['text']}-d BERT last layer), device "
          f"{args.device}, median of {args.iters} iterations after one warm-up")
    _model_costs(args.tiny)
    print("| code | precision | threads | s / iteration | episodes / s | peak RSS (MiB) | time vs baseline |")
    print("|---|---|---|---|---|---|---|")
    for threads in args.threads:
        rows = [(f"this code ({args.device})", p, _measure(ours, threads, args, args.device, p))
                for p in args.precision]
        if base is not None:
            rows.insert(0, (f"{args.baseline} (baseline, cpu)", "fp32", _measure(base, threads, args, "cpu")))
        ref = rows[0][2]["s_per_iter"]
        for name, precision, r in rows:
            s = r["s_per_iter"]
            extra = f", CUDA peak {r['peak_cuda_mib']:.0f}" if "peak_cuda_mib" in r else ""
            print(f"| {name} | {precision} | {threads} | {s:.2f} | {z['batch'] / s:.1f} | "
                  f"{r['peak_rss_mib']:.0f}{extra} | {s / ref:.2f}x |")
        sys.stdout.flush()


def _model_costs(tiny: bool) -> None:
    """The navigator at these sizes on the meta device: parameters, activations kept for backward
    and the matrix work of one iteration (vln3d.nav.costs): the timed one (its critic half the
    hidden size, as the baseline code builds it) and, at the paper's sizes, paper.yaml's own."""
    from vln3d.nav.configs import NavigatorConfig
    from vln3d.nav.costs import activation_bytes, iteration_flops, sized_agent

    z = SIZES["tiny" if tiny else "paper"]
    models = {"the timed navigator": NavigatorConfig(hidden=z["hidden"], heads=z["heads"], visual_dim=2048,
                                                     text_dim=z["text"], positions=False)}
    if not tiny:
        from vln3d.config import load_config
        from vln3d.pipeline import Engine

        paper = Engine.from_config(load_config(REPO / "configs" / "paper.yaml")).params["train_navigator"].model
        models["paper.yaml's (critic 1024)"] = paper
    for name, model in models.items():
        agent = sized_agent(model, "meta", z["text_heads"])
        params = sum(p.numel() for p in agent.parameters())
        act = activation_bytes(agent, batch=z["batch"])
        flops = iteration_flops(agent, batch=z["batch"])
        print(f"{name} on the meta device: {params:,} parameters; one iteration (every agent alive 15 steps, 12 "
              f"candidates) keeps {act / 1e9:.2f} GB for backward and does {flops / 1e12:.2f} TFLOP of matrix work")

if __name__ == "__main__":
    main()
