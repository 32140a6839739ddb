"""A toy navigation world for the navigator tests: a star graph and a tiny agent."""

from __future__ import annotations

import numpy as np
import torch

from vln3d.data.connectivity import NavGraph
from vln3d.nav import language
from vln3d.nav.fusion import single
from vln3d.nav.model import NavigatorConfig
from vln3d.nav.training import Agent

IDS = tuple(f"{i:032x}" for i in range(4))  # centre, north (0, 4), east (4, 0), west (-4, 0)


def star_graph(scan: str = "toy") -> NavGraph:
    """Viewpoint 0 at the origin, joined to three neighbours 4 m north, east and west."""
    pos = np.array([[0, 0, 0], [0, 4, 0], [4, 0, 0], [-4, 0, 0]], float)
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = pos
    adj = np.zeros((4, 4), bool)
    adj[0, 1:] = adj[1:, 0] = True
    return NavGraph(scan, IDS, poses, np.ones(4, bool), np.full(4, 1.5), adj, adj)


def tiny_agent(positions: bool = False, language_dropout: float = 0.1) -> Agent:
    """A 32-wide BERT last layer + a one-branch navigator over 8-d visual tokens, seeded."""
    from transformers import BertConfig, BertModel

    torch.manual_seed(0)
    bert = BertModel(BertConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                                hidden_dropout_prob=language_dropout,
                                attention_probs_dropout_prob=language_dropout))
    nav = single(NavigatorConfig(hidden=32, heads=2, visual_dim=8, text_dim=32, dropout=0.0, positions=positions))
    return Agent(language.LastLayer.of(bert), nav)
