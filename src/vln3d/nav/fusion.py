"""Branches of the navigator acting as one policy (the paper's section 3.4).

A branch is a :class:`~vln3d.nav.model.Navigator` over one visual input: ``3d`` (F_sem, 16 grid
tokens) or ``rgb`` (the 36 view features with their angle features). Two ways to fuse them
(``train_navigator.fusion``):

- ``logits`` (:class:`Fused`): each branch is a whole navigator with its own LSTM and attention,
  sharing the instruction encoder; the policy's action logits (and critic value) are the average
  over the acting branches.
- ``attention`` (:class:`Shared`, the paper's): one navigator applies the same attention
  operations to each branch's features and averages their results.

Cross-modal distillation (RGB*) trains a student branch to mimic a teacher branch on the same
inputs (:func:`distill_terms`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from vln3d.nav.model import Navigator, NavigatorConfig

BRANCHES = ("3d", "rgb")


class Fused(nn.Module):
    """``branches``: name -> config; ``acting``: the branches whose outputs are averaged."""

    def __init__(self, branches: Mapping[str, NavigatorConfig], acting: Sequence[str]) -> None:
        super().__init__()
        unknown = [b for b in branches if b not in BRANCHES]
        if unknown or not branches:
            raise ValueError(f"navigator branches {list(branches)}: each must be one of {BRANCHES}")
        if not acting or any(a not in branches for a in acting):
            raise ValueError(f"acting branches {list(acting)} must be some of {list(branches)}")
        self.branches = nn.ModuleDict({k: Navigator(c) for k, c in branches.items()})
        self.acting = tuple(acting)

    def start(self, sentence: Mapping[str, torch.Tensor], names: Sequence[str]) -> dict[str, tuple[torch.Tensor, ...]]:
        """Each branch's (h0, c0, g0) from its reading of f_L* (``sentence[branch]``)."""
        return {k: self.branches[k].start(sentence[k]) for k in names}

    def text_keys(self, text: Mapping[str, torch.Tensor], names: Sequence[str]
                  ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Each branch's instruction keys from its reading of f_L (``text[branch]``)."""
        return {k: self.branches[k].text_keys(text[k]) for k in names}

    def step(self, states: dict, text_kv: dict, text_pad: torch.Tensor,
             obs: Mapping[str, tuple[torch.Tensor | None, torch.Tensor | None]], prev_angle: torch.Tensor,
             cand_angles: torch.Tensor, cand_mask: torch.Tensor, mix: Sequence[str] | None = None
             ) -> tuple[dict, torch.Tensor | None, torch.Tensor | None, dict[str, tuple[torch.Tensor, torch.Tensor]]]:
        """Every branch in ``states`` steps; returns (states, the acting branches' mean logits and
        value, or None when not all acting branches ran, per-branch (logits, g)). ``mix`` is
        :class:`Shared`'s (each branch here runs on its own)."""
        new, each, values = {}, {}, {}
        for k, st in states.items():
            vis, pos = obs.get(k, (None, None))
            new[k], logits, values[k] = self.branches[k].step(st, text_kv[k], text_pad, vis, prev_angle, cand_angles,
                                                             cand_mask, pos)
            each[k] = (logits, new[k][2])
        if not all(a in states for a in self.acting):
            return new, None, None, each
        logits = torch.stack([each[a][0] for a in self.acting]).mean(0)
        value = torch.stack([values[a] for a in self.acting]).mean(0)
        return new, logits, value, each


class Shared(Fused):
    """The paper's fusion (§3.4): one navigator that "simultaneously performs the same attention
    operations" on the 3D and the RGB features and averages the results.

    One LSTM, one reading of the instruction, one action head and critic (the first acting
    branch's: ``3d`` for f_sem+rgb); each branch contributes its visual modules only (projection,
    positions, the ``see`` and ``look`` attentions). Per step, v_t is the mean of the branches'
    ``see`` outputs and g_t+1 the mean of their ``look`` outputs. The parameters keep the
    two-navigator names (``branches.3d.*``, ``branches.rgb.*``), so a 3D export initialises it as
    it does :class:`Fused`; the core parts of the other branches are unused. ``mix`` (in
    :meth:`step`) names the branches averaged into the core; distillation drives the core with
    the teacher alone and scores each branch's own ``look`` output through the core's head.
    """

    @property
    def core(self) -> str:
        return self.acting[0]

    def start(self, sentence: Mapping[str, torch.Tensor], names: Sequence[str]) -> dict[str, tuple[torch.Tensor, ...]]:
        return {self.core: self.branches[self.core].start(sentence[self.core])}

    def text_keys(self, text: Mapping[str, torch.Tensor], names: Sequence[str]
                  ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        return {self.core: self.branches[self.core].text_keys(text[self.core])}

    def step(self, states: dict, text_kv: dict, text_pad: torch.Tensor,
             obs: Mapping[str, tuple[torch.Tensor | None, torch.Tensor | None]], prev_angle: torch.Tensor,
             cand_angles: torch.Tensor, cand_mask: torch.Tensor, mix: Sequence[str] | None = None
             ) -> tuple[dict, torch.Tensor | None, torch.Tensor | None, dict[str, tuple[torch.Tensor, torch.Tensor]]]:
        """One step of the shared navigator; ``mix`` (default: the acting branches) names the
        branches averaged into v_t and g_t+1. Branches outside ``mix`` (a distillation's student)
        read the same query but pass no gradient into the core: their (logits, g) in the last
        value are scored with the core's head, frozen."""
        core = self.branches[self.core]
        mix = tuple(mix or self.acting)
        missing = [b for b in mix if b not in obs or obs[b][0] is None]
        if missing:
            raise ValueError(f"the shared navigator needs visual features for every branch it mixes: {missing}")
        h, c, g = states[self.core]
        vis = {b: self.branches[b].tokens(obs[b][0], obs[b][1], h) for b in obs if obs[b][0] is not None}
        v = torch.stack([self.branches[b].see(g, vis[b]) for b in mix]).mean(0)
        h, c = core.lstm(torch.cat([core.drop(v), prev_angle], dim=-1), (h, c))
        q_l = core.read(h, text_kv[self.core], text_pad)
        looks = {b: self.branches[b].look(q_l if b in mix else q_l.detach(), vis[b]) for b in vis}
        g = torch.stack([looks[b] for b in mix]).mean(0)
        each = {b: (core.act(looks[b], cand_angles, cand_mask, frozen=b not in mix), looks[b]) for b in looks}
        return {self.core: (h, c, g)}, core.act(g, cand_angles, cand_mask), core.critic(h)[:, 0], each


def distill_terms(student: tuple[torch.Tensor, torch.Tensor], teacher: tuple[torch.Tensor, torch.Tensor],
                  live: torch.Tensor) -> torch.Tensor:
    """Summed over the live agents (``live``: their row indices): KL(teacher's action
    distribution || the student's) + the mean squared difference of their attended states g (the
    teacher's outputs are targets, no gradient)."""
    s_logits, s_g = student
    t_logits, t_g = teacher[0].detach(), teacher[1].detach()
    t_logp = torch.log_softmax(t_logits[live], 1)
    s_logp = torch.log_softmax(s_logits[live], 1)
    valid = torch.isfinite(t_logp)
    kl = (t_logp.exp() * (t_logp - s_logp)).masked_fill(~valid, 0.0).sum()
    return kl + ((s_g[live] - t_g[live]) ** 2).mean(1).sum()


def single(cfg: NavigatorConfig) -> Fused:
    """A one-branch policy (3D, or the no-vision ablation)."""
    return Fused({"3d": cfg}, ("3d",))
