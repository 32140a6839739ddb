"""The navigator's training loop (IL + A2C) and its evaluation on R2R splits.

Each iteration draws a batch of (episode, instruction) pairs with rng([seed, iteration]), runs a
teacher-forced rollout (IL loss, weight ``il_weight``) and, when ``rl`` is on, a sampled rollout
(A2C), then one AdamW step with gradient clipping. With ``distill_iterations``, that many
iterations come first in which only a student branch learns, to mimic a teacher branch on
teacher-forced rollouts (cross-modal distillation; the instruction encoder is held fixed).
Checkpoints (weights, optimizer, iteration, curve) go to the work folder atomically, so a killed
run resumes where it stopped.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vln3d.checkpoint import load_checkpoint, save_checkpoint
from vln3d.data.r2r import Episode
from vln3d.devices import autocast
from vln3d.distributed import global_sum, is_main, shard, share_weighted, wrap
from vln3d.nav.configs import Schedule
from vln3d.nav.env import NavEnv
from vln3d.nav.fusion import Fused
from vln3d.nav.language import LastLayer
from vln3d.nav.metrics import evaluate as score
from vln3d.nav.metrics import parse_submission
from vln3d.nav.rollout import Instructions, RLParams, Visual, device_of, encode_text, rollout
from vln3d.progress import Progress


class Agent(nn.Module):
    """Language last layer + navigator: everything that is trained."""

    def __init__(self, lang: LastLayer, nav: Fused) -> None:
        super().__init__()
        self.lang, self.nav = lang, nav


def pairs(episodes: Sequence[Episode]) -> list[tuple[Episode, int]]:
    return [(e, k) for e in episodes for k in range(len(e.instructions))]


def run_split(agent: Agent, env: NavEnv, items: Sequence[tuple[Episode, int]], instructions: Instructions,
              visual: Visual, batch_size: int = 64, precision: str = "fp32") -> list[dict]:
    """Greedy trajectories (submission format) for ``items``, on the agent's device."""
    agent.eval()
    out: list[dict] = []
    with torch.no_grad(), autocast(device_of(agent), precision):
        for i in range(0, len(items), batch_size):
            out += rollout(agent.nav, agent.lang, env, items[i:i + batch_size], instructions, visual,
                           "argmax")["submission"]
    agent.train()
    return out


def evaluate_splits(agent: Agent, env: NavEnv, splits: dict[str, Sequence[Episode]], instructions: Instructions,
                    visual: Visual, limit: int = 0, precision: str = "fp32"
                    ) -> tuple[dict[str, dict], dict[str, list]]:
    """(metrics per split, trajectories per split); ``limit`` > 0 scores the first pairs only."""
    metrics, trajs = {}, {}
    for name, eps in splits.items():
        items = pairs(eps)
        if limit:
            items = items[:limit]
        sub = run_split(agent, env, items, instructions, visual, precision=precision)
        m, _ = score(parse_submission(sub, name), eps, env.graph_of, allow_missing=bool(limit))
        metrics[name] = {k: round(v, 4) for k, v in m.items()}
        trajs[name] = sub
    return metrics, trajs


def _iteration_loss(agent: Agent, env: NavEnv, batch: list, instructions: Instructions, visual: Visual,
                    s: Schedule, rl: RLParams, seed: int, it: int, distill: tuple[str, str] | None,
                    point: dict[str, Any], teacher_lang: LastLayer | None = None) -> torch.Tensor:
    """One iteration's loss on this rank's share of the batch (distillation, or IL + A2C)."""
    ids = [f"{e.path_id}_{k}" for e, k in batch]
    if it < s.distill_iterations:
        agent.nav.branches[distill[0]].eval()  # the teacher's outputs without dropout
        with torch.no_grad():
            text = encode_text(agent.lang, instructions, ids)
            teacher_text = None if teacher_lang is None else encode_text(teacher_lang.eval(), instructions, ids)
        out = rollout(agent.nav, agent.lang, env, batch, instructions, visual, "teacher", text=text, distill=distill,
                      teacher_text=teacher_text)
        return _global(out["distill"], out["steps"], point, "distill")
    agent.train()
    text = encode_text(agent.lang, instructions, ids)
    il = rollout(agent.nav, agent.lang, env, batch, instructions, visual, "teacher", text=text)
    if s.il_norm == "episode":  # the sum over decisions, per episode: rollout's mean times its decisions
        loss = s.il_weight * _global(il["il"] * il["steps"] / len(batch), len(batch), point, "il")
    else:
        loss = s.il_weight * _global(il["il"], il["steps"], point, "il")
    if s.rl:
        gen = torch.Generator().manual_seed(seed * 7919 + it)
        sampled = rollout(agent.nav, agent.lang, env, batch, instructions, visual, "sample", rl, gen, text)
        loss = loss + _global(sampled["rl"], sampled["steps"], point, "rl")
        wins = sum(a.stopped and a.graph.distance(a.viewpoint, a.goal) < 3.0 for a in env.agents)
        point["sampled_sr"] = round(global_sum(wins) / global_sum(len(env.agents)), 4)
    return loss


def _global(loss: torch.Tensor, steps: int, point: dict[str, Any], name: str) -> torch.Tensor:
    """A rank's mean loss over its ``steps`` decisions, weighted so that the ranks' averaged
    gradient is the gradient of the mean over all ranks' decisions; its global value goes to
    ``point[name]``. In one process: the loss itself."""
    loss, value = share_weighted(loss, steps)
    point[name] = round(value, 4)
    return loss


def train(agent: Agent, env: NavEnv, train_items: Sequence[tuple[Episode, int]], instructions: Instructions,
          visual: Visual, s: Schedule, rl: RLParams, seed: int, workdir: Path,
          on_eval: Callable[[int], dict[str, Any]] | None = None,
          log: Callable[[int, dict[str, float]], None] | None = None,
          distill: tuple[str, str] | None = None, teacher_lang: LastLayer | None = None,
          precision: str = "fp32") -> list[dict[str, Any]]:
    """Train for ``s.distill_iterations`` (``distill`` = (teacher, student) branches; the
    teacher reads the instruction with ``teacher_lang`` when it has a language layer of its own)
    and then ``s.iterations``, resuming from ``workdir``; returns the curve. Runs on the agent's
    device; ``precision`` bf16 runs each iteration's forward under autocast."""
    if s.distill_iterations and distill is None:
        raise ValueError("schedule.distill_iterations > 0 needs a teacher and a student branch (visual: rgb or "
                         "f_sem+rgb, init_weights from a trained 3D run)")
    total = s.distill_iterations + s.iterations
    opt = torch.optim.AdamW(agent.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    workdir.mkdir(parents=True, exist_ok=True)
    state = load_checkpoint(workdir, agent, opt, "agent.safetensors")
    start, curve = (state["iteration"], state["curve"]) if state else (0, [])
    main = is_main()
    progress = Progress("navigator", total, enabled=main, unit="iter")
    if start:
        progress.update("cached", start)
    agent.train()
    device = device_of(agent)
    run = wrap(agent)  # DistributedDataParallel in a process group (vln3d.distributed)
    for it in range(start, total):
        torch.manual_seed(seed * 1_000_003 + it)
        rng = np.random.default_rng([seed, it])
        batch = shard([train_items[i] for i in rng.choice(len(train_items), size=min(s.batch_size, len(train_items)),
                                                          replace=False)])
        point: dict[str, Any] = {"iteration": it + 1}

        with autocast(device, precision):
            loss = run(functools.partial(_iteration_loss, agent, env, batch, instructions, visual, s, rl, seed, it,
                                         distill, point, teacher_lang))
        if not torch.isfinite(loss):
            raise FloatingPointError(f"navigator loss is {float(loss)} at iteration {it + 1}: lower the learning rate")
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(agent.parameters(), s.clip)
        opt.step()
        if main and on_eval is not None and s.eval_every and ((it + 1) % s.eval_every == 0 or it + 1 == total):
            agent.eval()
            point.update(on_eval(it + 1))
            agent.train()
        curve.append(point)
        if main and log is not None:
            log(it + 1, {k: v for k, v in point.items() if isinstance(v, float)})
        progress.track(point)
        progress.update("ok")
        if main and ((it + 1) % s.checkpoint_every == 0 or it + 1 == total):
            save_checkpoint(workdir, agent, opt, "agent.safetensors", {"iteration": it + 1, "curve": curve})
    progress.close()
    return curve
