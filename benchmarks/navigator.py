"""Navigator training throughput (episodes per second) and evaluation time per split, on CPU.

Real R2R episodes and graphs from ../shared/data, instructions encoded with the packaged MiniLM.
Same run, same data: the named baseline is the environment alone (teacher rollouts without a
model: graph lookups, candidates, rewards' distances), against IL-only training, IL + A2C
training without vision, IL + A2C with F_sem (random float16 features read per step from a
memmap, as from the feature store, with token positions), and the fused 3D + RGB navigator (36 x
2048 float32 view features per step, two branches). Then greedy evaluation of whole splits.
Medians of repeats.

    python benchmarks/navigator.py [--train 512] [--batch 64] [--iters 5] [--repeats 3] [--threads 1]

At paper.yaml's sizes (hidden 1024, batch 256, BERT-sized text), iterations/s and peak memory on
CPU threads against the code of a baseline commit: ``python benchmarks/navigator.py --paper
[--threads 1 2]`` (benchmarks/navigator_paper.py; about 30 minutes here).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from vln3d.data.r2r import load_split
from vln3d.nav import language
from vln3d.nav.env import NavEnv
from vln3d.nav.fusion import Fused
from vln3d.nav.metrics import GraphCache, evaluate, parse_submission
from vln3d.nav.model import NavigatorConfig
from vln3d.nav.rollout import Instructions, RLParams
from vln3d.nav.training import Agent, Schedule, pairs, run_split, train

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def encode(eps, tok, bert) -> Instructions:
    ids = [iid for e in eps for iid in e.instr_ids()]
    states, lengths = language.frozen_states(tok, bert, [t for e in eps for t in e.instructions], 80)
    return Instructions({"all": states}, {"all": lengths}, {"all": {"instr_ids": ids}})


def main() -> None:
    if "--paper" in sys.argv:  # paper.yaml's sizes, this code against a baseline commit's
        import navigator_paper

        sys.argv.remove("--paper")
        return navigator_paper.main()
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", type=int, default=512, help="training instructions")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--iters", type=int, default=5, help="iterations per timed repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    graphs = GraphCache(SHARED / "matterport" / "connectivity")
    tok, bert = language.load(language.model_dir(""))
    train_eps = load_split(SHARED / "r2r", "train")[: args.train // 3 + 1]
    items = pairs(train_eps)[: args.train]
    t0 = time.perf_counter()
    instr = encode(train_eps, tok, bert)
    enc_s = time.perf_counter() - t0
    print(f"encode_instructions (MiniLM frozen layers): {len(items) / enc_s:.1f} instructions/s")
    feats = np.lib.format.open_memmap(Path(tempfile.mkdtemp()) / "f.npy", "w+", np.float16, (4096, 16, 2048))
    feats[:] = np.random.default_rng(0).standard_normal(feats.shape).astype(np.float16)
    slot: dict[tuple[str, str], int] = {}

    def visual(scan: str, vp: str) -> np.ndarray:
        return feats[slot.setdefault((scan, vp), len(slot) % len(feats))]

    views = np.lib.format.open_memmap(Path(tempfile.mkdtemp()) / "v.npy", "w+", np.float32, (512, 36, 2048))
    views[:] = np.random.default_rng(1).standard_normal(views.shape).astype(np.float32)

    def rgb(scan: str, vp: str) -> np.ndarray:  # R2R's ResNet-152 view features: 36 x 2048 float32
        return views[slot.setdefault((scan, vp), len(slot) % len(feats)) % len(views)]

    def fresh(vis: dict) -> Agent:
        torch.manual_seed(0)
        cfg = NavigatorConfig(positions=bool(vis))
        branches = {"3d": cfg} if "rgb" not in vis else {"3d": cfg, "rgb": replace(cfg, tokens="views")}
        return Agent(language.LastLayer.of(bert), Fused(branches, tuple(branches)))

    env = NavEnv(graphs, 15)

    def env_only() -> None:
        rng = np.random.default_rng(0)
        for _ in range(args.iters):
            env.reset([items[i] for i in rng.choice(len(items), args.batch, replace=False)])
            while not all(a.done for a in env.agents):
                env.step([0 if a.done else env.teacher(i) for i, a in enumerate(env.agents)])

    def trainer(rl: bool, vis) -> callable:
        def go() -> None:
            s = Schedule(iterations=args.iters, batch_size=args.batch, rl=rl, eval_every=0,
                         checkpoint_every=10**9)
            train(fresh(vis), env, items, instr, vis, s, RLParams(), 0, Path(tempfile.mkdtemp()))
        return go

    cases = {"environment only (baseline)": env_only, "IL only, no vision": trainer(False, {}),
             "IL + A2C, no vision": trainer(True, {}), "IL + A2C, F_sem": trainer(True, {"3d": visual}),
             "IL + A2C, F_sem + RGB (two branches, fused)": trainer(True, {"3d": visual, "rgb": rgb})}
    rows = []
    for name, fn in cases.items():
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        eps_s = args.iters * args.batch / statistics.median(times)
        rows.append((name, eps_s))
    base = rows[0][1]
    print(f"\ntraining, batch {args.batch}, {args.threads} thread(s), "
          f"median of {args.repeats} x {args.iters} iterations")
    print("| case | episodes/s | time vs baseline |\n|---|---|---|")
    for name, eps_s in rows:
        print(f"| {name} | {eps_s:.1f} | {base / eps_s:.2f}x |")
    print("\nevaluation (greedy, batch 64, no vision, untrained model: every episode runs 15 steps)")
    print("| split | instructions | encode (s) | rollouts (s) | scoring (s) |\n|---|---|---|---|---|")
    agent = fresh({})
    eval_env = NavEnv(graphs, 15)
    for split in ("val_seen", "val_unseen"):
        eps = load_split(SHARED / "r2r", split)
        t = time.perf_counter()
        si = encode(eps, tok, bert)
        t_enc = time.perf_counter() - t
        t = time.perf_counter()
        sub = run_split(agent, eval_env, pairs(eps), si, {})
        t_roll = time.perf_counter() - t
        t = time.perf_counter()
        evaluate(parse_submission(sub, split), eps, graphs)
        t_score = time.perf_counter() - t
        print(f"| {split} | {len(sub)} | {t_enc:.1f} | {t_roll:.1f} | {t_score:.1f} |")


if __name__ == "__main__":
    main()
