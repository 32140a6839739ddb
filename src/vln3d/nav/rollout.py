"""Rollouts of the navigator in the graph environment: teacher forcing (IL), sampling (A2C) and
greedy decoding (evaluation).

Rewards follow Recurrent-VLN-BERT: at STOP, +2 + 2 nDTW on success (< 3 m) and -2 otherwise; per
move, +1 / -1 as the graph distance to the goal falls / rises (0 if unchanged), plus the change
in nDTW, minus 2 (1 - d) when an agent that was within d <= 1 m of the goal moves away from it.
A2C: discounted returns bootstrapped by the critic for agents cut off by the step limit (its value
at their last decision, or with ``bootstrap: after_move`` as VLN-BERT does, its value at the
viewpoint the final move reached), advantage = return - value, loss = policy gradient + 0.5 value
error - entropy bonus, averaged over the steps taken.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np
import torch
from torch import nn

from vln3d.data.geometry import ANGLE_DIM, angle_feature
from vln3d.data.r2r import Episode
from vln3d.devices import to_device
from vln3d.nav.configs import RLParams
from vln3d.nav.env import NavEnv
from vln3d.nav.fusion import Fused, distill_terms
from vln3d.nav.language import LastLayer, token_mask
from vln3d.nav.metrics import SUCCESS_M, dtw

Feedback = Literal["teacher", "sample", "argmax"]


class Instructions:
    """instr_id -> cached frozen-layer states (T, d) and token count, over per-scan arrays: a
    padded (N, width, d) array per scan, or ragged rows holding each instruction's own tokens
    (``encode_instructions``' ragged layout, ``width`` its ``max_tokens``); both give the same
    batches and the same training, bit for bit (a padded row's tail is masked wherever it is read)."""

    def __init__(self, states: Mapping[str, np.ndarray], lengths: Mapping[str, np.ndarray],
                 index: Mapping[str, Mapping], width: int = 0) -> None:
        self.states, self.lengths, self.width = states, lengths, width
        self.where = {iid: (scan, i) for scan, idx in index.items() for i, iid in enumerate(idx["instr_ids"])}

    def batch(self, instr_ids: Sequence[str], device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, d) float32 states (T: the batch's longest instruction) and (B,) token counts, on
        ``device`` (the CPU when None)."""
        rows, lens = [], []
        for iid in instr_ids:
            try:
                scan, i = self.where[iid]
            except KeyError:
                raise KeyError(f"instr_id {iid} has no encoded instruction (run encode_instructions)") from None
            rows.append(np.asarray(self.states[scan][i], dtype=np.float32))
            lens.append(int(self.lengths[scan][i]))
        n = np.array(lens, dtype=np.int64)
        t = max(1, int(n.max()))
        width = max(self.width, *(len(r) for r in rows))
        if all(len(r) == width for r in rows):
            full = np.stack(rows)
        else:  # ragged rows, laid out as padded ones (the same strides: the same float sums in torch)
            full = np.zeros((len(rows), width, rows[0].shape[-1]), np.float32)
            for r, row in enumerate(rows):
                full[r, : len(row)] = row
        dev = device or torch.device("cpu")
        return to_device(full[:, :t], dev), to_device(n, dev)


VisualFn = Callable[[str, str], np.ndarray]  # (scan, viewpoint) -> (tokens, visual_dim)
Visual = Mapping[str, VisualFn]  # branch ("3d", "rgb") -> its features; {} = no vision


Text = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # (f_L, f_L*, padding mask)


def encode_text(lang: LastLayer, instructions: Instructions, instr_ids: Sequence[str]) -> Text:
    """The fine-tuned last layer over a batch's cached states: (f_L, f_L*, padding mask), on the
    language layer's device."""
    states, lengths = instructions.batch(instr_ids, device_of(lang))
    text, sentence = lang(states, lengths)
    return text, sentence, token_mask(lengths, text.shape[1])


def device_of(module: nn.Module) -> torch.device:
    """Where a module's parameters are (its inputs are moved there)."""
    return next(module.parameters()).device


def rollout(model: Fused, lang: LastLayer, env: NavEnv, items: Sequence[tuple[Episode, int]],
            instructions: Instructions, visual: Visual, feedback: Feedback,
            rl: RLParams | None = None, rng: torch.Generator | None = None, text: Text | None = None,
            distill: tuple[str, str] | None = None, teacher_text: Text | None = None) -> dict[str, torch.Tensor | list]:
    """Run one batch; returns ``il`` (teacher cross-entropy), ``rl`` (A2C loss, when ``rl`` is
    given and ``feedback`` is "sample"), ``distill`` (when ``distill`` = (teacher, student)
    branches: :func:`~vln3d.nav.fusion.distill_terms` per decision, teacher forcing),
    ``submission`` and ``steps`` (decisions taken). ``text``: the batch's :func:`encode_text`,
    when two rollouts of one batch share it; ``teacher_text``: the distillation teacher's own
    reading of the instruction (its language layer), when it is not the student's.

    Runs where the model is. Per step the environment's decision costs one device-to-host copy
    for the whole batch (the argmax, or the probabilities sampled on the host with ``rng``);
    teacher forcing costs none. Everything else the step needs goes host -> device."""
    dev = device_of(model)
    names = model.acting if distill is None else tuple(dict.fromkeys((*model.acting, *distill)))
    mix = None if distill is None else distill[:1]  # a shared navigator's core follows the teacher alone
    for k in names:
        if k not in visual and model.branches[k].vis_pos is not None:
            raise ValueError(f"the {k} branch sees F_sem / views with positions, but no {k} features were given")
    agents = env.reset(items)
    b = len(agents)
    text = text if text is not None else encode_text(lang, instructions, [a.instr_id for a in agents])
    reads = {k: teacher_text if teacher_text is not None and distill is not None and k == distill[0] else text
             for k in names}
    pad = text[2]
    text_kv = model.text_keys({k: t[0] for k, t in reads.items()}, names)
    state = model.start({k: t[1] for k, t in reads.items()}, names)
    prev = torch.zeros(b, ANGLE_DIM, device=dev)
    il_terms, logps, ents, values, rewards, alive, dist_terms = [], [], [], [], [], [], []
    last_dist = np.array([a.graph.distance(a.viewpoint, a.goal) for a in agents])
    last_ndtw = np.array([_ndtw(a) for a in agents])
    for _ in range(env.max_steps):
        live = np.array([not a.done for a in agents])
        if not live.any():
            break
        cands, k, ang, cmask, obs = _observe(model, env, names, visual, dev)
        state, logits, value, each = model.step(state, text_kv, pad, obs, prev, to_device(ang, dev),
                                                to_device(cmask, dev), mix)
        teacher = np.array([env.teacher(i, cands[i]) if live[i] else 0 for i in range(b)])
        teacher_m = np.where(teacher == np.array([len(c) for c in cands]), k, teacher)  # STOP is column k
        rows = to_device(np.flatnonzero(live), dev)  # the live agents (an index: no device sync)
        if distill is not None:
            dist_terms.append(distill_terms(each[distill[1]], each[distill[0]], rows))
        if logits is not None:
            il_terms.append(nn.functional.cross_entropy(logits[rows], to_device(teacher_m[live], dev),
                                                        reduction="sum"))
        if feedback == "teacher":
            chosen = teacher_m
        elif feedback == "argmax":
            chosen = logits.argmax(1).cpu().numpy()  # sync: per step (the batch's decision)
        else:  # sampled on the host with the CPU generator: the same draws on any device
            probs = torch.softmax(logits.detach(), 1).cpu()  # sync: per step (the batch's decision)
            chosen = torch.multinomial(probs, 1, generator=rng)[:, 0].numpy()
        if rl is not None and feedback == "sample":
            logp = torch.log_softmax(logits, 1)
            logps.append(logp.gather(1, to_device(chosen[:, None], dev))[:, 0])
            ents.append(-(logp.exp() * logp.masked_fill(torch.isinf(logp), 0)).sum(1))
            values.append(value)
        env_actions = [len(cands[i]) if chosen[i] == k else int(chosen[i]) for i in range(b)]
        stopped = [live[i] and env_actions[i] == len(cands[i]) for i in range(b)]
        prev = to_device(np.where(np.array(stopped)[:, None] | (chosen[:, None] == k), 0.0,
                                  ang[np.arange(b), np.minimum(chosen, k - 1)]).astype(np.float32), dev)
        env.step([env_actions[i] if live[i] else 0 for i in range(b)], cands)
        dist = np.array([a.graph.distance(a.viewpoint, a.goal) for a in agents])
        ndtw = np.array([_ndtw(a) for a in agents])
        r = np.zeros(b)
        for i in range(b):
            if not live[i]:
                continue
            if stopped[i]:
                r[i] = 2.0 + 2.0 * ndtw[i] if dist[i] < SUCCESS_M else -2.0
            else:
                delta = last_dist[i] - dist[i]
                r[i] = (1.0 if delta > 0 else -1.0 if delta < 0 else 0.0) + ndtw[i] - last_ndtw[i]
                if last_dist[i] <= 1.0 and dist[i] > last_dist[i]:
                    r[i] -= (1.0 - last_dist[i]) * 2.0
        rewards.append(r)
        alive.append(live)
        last_dist, last_ndtw = dist, ndtw
    n_steps = max(1, int(sum(m.sum() for m in alive)))
    out: dict[str, torch.Tensor | list] = {"il": torch.stack(il_terms).sum() / n_steps if il_terms
                                           else torch.zeros((), device=dev), "submission": env.submission(),
                                           "steps": n_steps}
    if dist_terms:
        out["distill"] = torch.stack(dist_terms).sum() / n_steps
    if rl is not None and feedback == "sample" and logps:
        last = values[-1]
        if rl.bootstrap == "after_move" and not all(a.stopped for a in agents):
            with torch.no_grad():  # the critic where the final move led (VLN-BERT's last_h_)
                _, _, ang, cmask, obs = _observe(model, env, names, visual, dev)
                last = model.step(state, text_kv, pad, obs, prev, to_device(ang, dev), to_device(cmask, dev),
                                  mix)[2]
        out["rl"] = _a2c(logps, ents, values, rewards, alive, agents, rl, n_steps, last)
    return out


def _observe(model: Fused, env: NavEnv, names: Sequence[str], visual: Visual, dev: torch.device
             ) -> tuple[list, int, np.ndarray, np.ndarray, dict[str, tuple[torch.Tensor, torch.Tensor | None]]]:
    """What every agent sees where it stands: its candidates, their angle features and mask (on
    the host), and each branch's visual tokens with their positions (on ``dev``)."""
    agents = env.agents
    cands = [env.candidates(i) for i in range(len(agents))]
    k = max(1, max(len(c) for c in cands))
    ang = np.zeros((len(agents), k, ANGLE_DIM), np.float32)
    cmask = np.zeros((len(agents), k), bool)
    for i, cs in enumerate(cands):
        if cs:
            ang[i, : len(cs)] = angle_feature([c.rel_heading for c in cs], [c.rel_elevation for c in cs])
            cmask[i, : len(cs)] = True
    headings = np.array([a.heading for a in agents])
    obs = {}
    for name in names:
        if name in visual:
            vis = np.stack([np.asarray(visual[name](a.episode.scan, a.viewpoint), np.float32) for a in agents])
            obs[name] = (to_device(vis, dev), model.branches[name].positions(headings, vis.shape[1], dev))
    return cands, k, ang, cmask, obs


def _a2c(logps, ents, values, rewards, alive, agents, rl: RLParams, n_steps: int,
         last: torch.Tensor) -> torch.Tensor:
    # agents that chose STOP end with return 0; those cut off by the step limit are bootstrapped
    # with ``last``, the critic's value at their last decision or after their final move
    dev = last.device
    boot = last.detach().float().cpu().numpy()  # sync: per rollout (after its steps)
    ret = np.array([0.0 if a.stopped else float(boot[i]) for i, a in enumerate(agents)])
    loss = torch.zeros((), device=dev)
    for t in reversed(range(len(rewards))):
        ret = rewards[t] + rl.discount * ret * alive[t]
        mask = to_device(alive[t].astype(np.float32), dev)
        r_t = to_device(ret.astype(np.float32), dev)
        adv = r_t - values[t].detach()
        loss = loss + (-logps[t] * adv * mask).sum() + rl.value * (((r_t - values[t]) ** 2) * mask).sum() \
            - rl.entropy * (ents[t] * mask).sum()
    return loss / n_steps


def _ndtw(agent) -> float:
    dedup = [v for i, v in enumerate(agent.path) if i == 0 or v != agent.path[i - 1]]
    return math.exp(-dtw(agent.graph, dedup, agent.episode.path) / (len(agent.episode.path) * SUCCESS_M))
