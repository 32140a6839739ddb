"""Branches of the navigator acting as one policy (the paper's section 3.4).

A branch is a :class:`~vln3d.nav.model.Navigator` over one visual input: ``3d`` (F_sem, 16 grid
tokens) or ``rgb`` (the 36 view features with their angle features), each with its own LSTM and
attention, sharing the instruction encoder. The policy's action logits (and critic value) are
the average over the acting branches: fusion = the average of the two branches' outputs.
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

    def start(self, sentence: torch.Tensor, names: Sequence[str]) -> dict[str, tuple[torch.Tensor, ...]]:
        return {k: self.branches[k].start(sentence) for k in names}

    def text_keys(self, text: torch.Tensor, names: Sequence[str]) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        return {k: self.branches[k].text_keys(text) for k in names}

    def step(self, states: dict, text_kv: dict, text_pad: torch.Tensor,
             obs: Mapping[str, tuple[torch.Tensor | None, torch.Tensor | None]], prev_angle: torch.Tensor,
             cand_angles: torch.Tensor, cand_mask: torch.Tensor
             ) -> tuple[dict, torch.Tensor | None, torch.Tensor | None, dict[str, tuple[torch.Tensor, torch.Tensor]]]:
        """Every branch in ``states`` steps; returns (states, the acting branches' mean logits and
        value, or None when not all acting branches ran, per-branch (logits, g))."""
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


def distill_terms(student: tuple[torch.Tensor, torch.Tensor], teacher: tuple[torch.Tensor, torch.Tensor],
                  live: torch.Tensor) -> torch.Tensor:
    """Summed over live agents: KL(teacher's action distribution || the student's) + the mean
    squared difference of their attended states g (the teacher's outputs are targets, no gradient)."""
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
