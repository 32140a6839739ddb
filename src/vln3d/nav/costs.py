"""What the navigator costs at a size, without paying it: built on the ``meta`` device (shapes,
no memory), its parameters counted and the activations one training iteration keeps for
backward summed (benchmarks/navigator.py, tests/func/test_devices.py, docs/paper.md's cost table).
"""

from __future__ import annotations

import numpy as np
import torch

from vln3d.data.geometry import ANGLE_DIM
from vln3d.nav.configs import NavigatorConfig
from vln3d.nav.fusion import single
from vln3d.nav.language import LastLayer, token_mask
from vln3d.nav.training import Agent


def bert_layer(hidden: int = 768, heads: int = 12, intermediate: int = 3072, device: str = "cpu") -> LastLayer:
    """A BERT encoder layer of bert-base-uncased's shape (random weights: for costs, never for results)."""
    from transformers import AutoModel, BertConfig

    cfg = BertConfig(hidden_size=hidden, num_attention_heads=heads, intermediate_size=intermediate)
    with torch.device(device):  # as LastLayer.saved builds it (the model's attention implementation)
        return LastLayer.of(AutoModel.from_config(cfg))


def sized_agent(model: NavigatorConfig, device: str = "meta", text_heads: int = 12) -> Agent:
    """The one-branch 3D agent (language last layer + navigator) at ``model``'s sizes, on ``device``."""
    with torch.device(device):
        nav = single(model)
    return Agent(bert_layer(model.text_dim, text_heads, 4 * model.text_dim, device), nav)


def _iteration(agent: Agent, batch: int, steps: int, text_len: int, candidates: int, rollouts: int) -> torch.Tensor:
    """One training iteration's forward at these sizes, every agent alive throughout (the worst
    case): the instruction read once, then ``rollouts`` rollouts (IL, then A2C's sampled one) of
    ``steps`` decisions over ``candidates`` navigable neighbours. Returns a loss to backward."""
    dev = next(agent.parameters()).device
    cfg = agent.nav.branches["3d"].cfg
    nav = agent.nav
    lengths = torch.full((batch,), text_len, dtype=torch.long, device=dev)
    text, sentence = agent.lang(torch.zeros(batch, text_len, cfg.text_dim, device=dev), lengths)
    pad = token_mask(lengths, text_len)
    loss = torch.zeros((), device=dev)
    for _ in range(rollouts):
        kv = nav.text_keys({"3d": text}, ("3d",))
        state = nav.start({"3d": sentence}, ("3d",))
        prev = torch.zeros(batch, ANGLE_DIM, device=dev)
        for _ in range(steps):
            vis = torch.zeros(batch, 16, cfg.visual_dim, device=dev)
            pos = nav.branches["3d"].positions(np.zeros(batch), 16, dev)
            state, logits, value, _ = nav.step(state, kv, pad, {"3d": (vis, pos)}, prev,
                                               torch.zeros(batch, candidates, ANGLE_DIM, device=dev),
                                               torch.ones(batch, candidates, dtype=torch.bool, device=dev))
            logp = torch.log_softmax(logits, 1)
            loss = loss + (logp[:, 0] * value).sum()  # A2C's log-probability and value terms
    return loss


def activation_bytes(agent: Agent, batch: int = 256, steps: int = 15, text_len: int = 80, candidates: int = 12,
                     rollouts: int = 2) -> int:
    """Bytes of the tensors one training iteration (:func:`_iteration`) keeps for its backward,
    each saved tensor counted once. On the meta device no memory is used."""
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        seen.setdefault(id(t), t.numel() * t.element_size())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        _iteration(agent, batch, steps, text_len, candidates, rollouts)
    return int(sum(seen.values()))


def iteration_flops(agent: Agent, batch: int = 256, steps: int = 15, text_len: int = 80, candidates: int = 12,
                    rollouts: int = 2) -> int:
    """Floating-point operations of one training iteration (:func:`_iteration`), forward and
    backward, as torch's FlopCounterMode counts them (matrix products and attention; the
    elementwise work is not counted: a lower bound)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        _iteration(agent, batch, steps, text_len, candidates, rollouts).backward()
    return int(counter.get_total_flops())

