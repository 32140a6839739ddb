"""The 3DSR navigator (the paper's section 3.3): an LSTM with cross-modal attention over F_sem.

    h0, c0, g0   = tanh(linear(f_L*))
    v_t          = psi(Attn(g_t, K=V=F_sem_t), g_t)
    h_t+1, c_t+1 = LSTMCell([v_t; angle(a_t-1)], (h_t, c_t))
    Q^L          = psi(Attn(h_t+1, K=V=f_L), h_t+1)
    g_t+1        = psi(Attn(Q^L, K=V=F_sem_t), Q^L)
    logit_k      = g_t+1^T W angle(candidate k)        (+ a learned STOP vector in place of an angle)

psi(a, q) = LayerNorm(q + MLP_GELU([a; q])) (two layers with dropout, a residual: the paper's psi
plus a LayerNorm and dropout, docs/paper.md). F_sem_t is the 16 x 2048 feature of the
agent's viewpoint, projected to the hidden size; ``visual="none"`` (the no-vision ablation) feeds
zeros instead. A critic V(h_t+1) serves A2C.

Token positions (``positions``, on by default, off in configs/paper.yaml; our addition, the paper does not say how its
attention sees where a token is): F_sem's 4 x 4 cells lie in world axes around the viewpoint,
while candidates are given relative to the agent's heading, so a bag of 16 tokens cannot tell the
agent which way the bed is. Each token gets an embedding of its cell centre's direction relative
to the current heading and its distance (:func:`token_positions`), added to the projected feature.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from vln3d.data.geometry import ANGLE_DIM
from vln3d.devices import to_device
from vln3d.nav.configs import NavigatorConfig


def token_positions(headings: np.ndarray, tokens: int, extent_m: float) -> np.ndarray:
    """(B,) agent headings (radians, clockwise from world +y, as the simulator) -> (B, tokens, 3)
    float32 [sin, cos] of each F_sem cell centre's heading relative to the agent, and its distance
    / ``extent_m``. Tokens are the row-major (x, y) cells of a square grid over +-``extent_m``."""
    n = math.isqrt(tokens)
    if n * n != tokens:
        raise ValueError(f"{tokens} visual tokens do not form a square grid")
    centres = -extent_m + (2 * extent_m / n) * (np.arange(n) + 0.5)
    dx, dy = np.repeat(centres, n), np.tile(centres, n)  # token t = ix * n + iy
    rel = np.arctan2(dx, dy)[None, :] - np.asarray(headings, np.float64)[:, None]
    dist = np.broadcast_to(np.hypot(dx, dy) / extent_m, rel.shape)
    return np.stack([np.sin(rel), np.cos(rel), dist], axis=-1).astype(np.float32)


class Psi(nn.Module):
    """psi(a, q) = q + MLP([a; q]): two GELU layers with a residual."""

    def __init__(self, dim: int, dropout: float) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(dim, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, a: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.norm(q + self.mlp(torch.cat([a, q], dim=-1)))


class CrossAttn(nn.Module):
    """One query vector attending to a token set (multi-head), followed by psi. The keys and
    values of a token set that stays fixed over an episode (the instruction) are projected once
    with :meth:`keys` and passed back in at every step."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"hidden {dim} must be a multiple of heads {heads}")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.drop = nn.Dropout(dropout)
        self.psi = Psi(dim, dropout)

    def keys(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, dim) -> keys and values (B, heads, T, dim / heads)."""
        b, t, d = tokens.shape
        k, v = self.kv(tokens).view(b, t, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return k, v

    def forward(self, q: torch.Tensor, kv: torch.Tensor | tuple[torch.Tensor, torch.Tensor],
                pad: torch.Tensor | None = None) -> torch.Tensor:
        """``q`` (B, dim); ``kv`` tokens (B, T, dim) or their :meth:`keys`; ``pad`` (B, T) True = ignore."""
        k, v = self.keys(kv) if isinstance(kv, torch.Tensor) else kv
        b, d = q.shape
        qh = self.q(q).view(b, self.heads, 1, d // self.heads)
        att = (qh @ k.transpose(-1, -2)) / (d // self.heads) ** 0.5  # (B, H, 1, T)
        if pad is not None:
            att = att.masked_fill(pad[:, None, None, :], float("-inf"))
        a = (self.drop(torch.softmax(att, -1)) @ v).reshape(b, d)
        return self.psi(self.out(a), q)


class Navigator(nn.Module):
    """One decision step at a time; the state is (h, c, g)."""

    def __init__(self, cfg: NavigatorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.hidden
        self.text_proj = nn.Sequential(nn.Linear(cfg.text_dim, d), nn.LayerNorm(d))
        self.vis_proj = nn.Sequential(nn.Linear(cfg.visual_dim, d), nn.LayerNorm(d))
        self.init = nn.Linear(cfg.text_dim, 3 * d)
        self.see = CrossAttn(d, cfg.heads, cfg.dropout)
        self.read = CrossAttn(d, cfg.heads, cfg.dropout)
        self.look = CrossAttn(d, cfg.heads, cfg.dropout)
        self.lstm = nn.LSTMCell(d + ANGLE_DIM, d)
        self.bilinear = nn.Linear(d, ANGLE_DIM, bias=False)
        self.stop = nn.Parameter(torch.randn(ANGLE_DIM) * 0.1)
        c = cfg.critic_hidden or d // 2
        self.critic = nn.Sequential(nn.Linear(d, c), nn.GELU(), nn.Linear(c, 1))
        self.drop = nn.Dropout(cfg.dropout)
        # built last, so that the other weights initialise as without it
        pos_dim = 3 if cfg.tokens == "grid" else ANGLE_DIM
        self.vis_pos = nn.Sequential(nn.Linear(pos_dim, d), nn.GELU(), nn.Linear(d, d)) if cfg.positions else None

    def positions(self, headings: np.ndarray, tokens: int, device: torch.device | None = None) -> torch.Tensor | None:
        """The ``vis_pos`` this branch needs for agents facing ``headings`` (None without
        positions), on ``device`` (the CPU when None)."""
        if self.vis_pos is None:
            return None
        dev = device or torch.device("cpu")
        if self.cfg.tokens == "grid":
            return to_device(token_positions(headings, tokens, self.cfg.extent_m), dev)
        from vln3d.models.views import VIEW_COUNT, view_angle_features

        if tokens != VIEW_COUNT:
            raise ValueError(f"the RGB branch expects {VIEW_COUNT} view features per viewpoint, got {tokens}")
        return to_device(view_angle_features(headings), dev)

    def start(self, sentence: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(h0, c0, g0) from f_L* (B, text_dim)."""
        h, c, g = torch.tanh(self.init(sentence)).chunk(3, dim=-1)
        return h, c, g

    def text_keys(self, text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f_L (B, T, text_dim) -> the reading attention's keys and values, once per episode."""
        return self.read.keys(self.text_proj(text))

    def step(self, state: tuple[torch.Tensor, ...], text_kv: tuple[torch.Tensor, torch.Tensor],
             text_pad: torch.Tensor, visual: torch.Tensor | None, prev_angle: torch.Tensor, cand_angles: torch.Tensor,
             cand_mask: torch.Tensor, vis_pos: torch.Tensor | None = None
             ) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
        """One step: the instruction's :meth:`text_keys` with its padding mask (B, T), visual
        (B, 16, visual_dim) or None (no vision: zeros), prev_angle (B, 128), cand_angles
        (B, K, 128) with cand_mask (B, K) True for real candidates, vis_pos (B, 16, 3) the
        :func:`token_positions` (required with visual input when the model has ``positions``).
        Returns (new state, logits (B, K + 1) with STOP last, value (B,))."""
        h, c, g = state
        vis = self.tokens(visual, vis_pos, h)
        v = self.see(g, vis)
        h, c = self.lstm(torch.cat([self.drop(v), prev_angle], dim=-1), (h, c))
        q_l = self.read(h, text_kv, text_pad)
        g = self.look(q_l, vis)
        return (h, c, g), self.act(g, cand_angles, cand_mask), self.critic(h)[:, 0]

    def tokens(self, visual: torch.Tensor | None, vis_pos: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        """The visual tokens the attentions read: projected, plus their positions; zeros without
        vision (``like`` gives the batch size)."""
        if visual is None:  # no vision: zeros in place of F_sem, and no positions
            visual = like.new_zeros(like.shape[0], 16 if self.cfg.tokens == "grid" else 36, self.cfg.visual_dim)
        elif self.vis_pos is not None and vis_pos is None:
            raise ValueError("this navigator has token positions: pass vis_pos (token_positions)")
        vis = self.vis_proj(visual)
        if self.vis_pos is not None and vis_pos is not None:
            vis = vis + self.vis_pos(vis_pos)
        return vis

    def act(self, g: torch.Tensor, cand_angles: torch.Tensor, cand_mask: torch.Tensor,
            frozen: bool = False) -> torch.Tensor:
        """Action logits (B, K + 1), STOP last: g's bilinear product with each candidate's angle
        feature. ``frozen``: the head's weights pass no gradient (a student scored by the teacher's head)."""
        weight, stop = self.bilinear.weight, self.stop
        if frozen:
            weight, stop = weight.detach(), stop.detach()
        w = nn.functional.linear(self.drop(g), weight)  # (B, 128)
        logits = torch.einsum("bd,bkd->bk", w, cand_angles).masked_fill(~cand_mask, float("-inf"))
        return torch.cat([logits, (w * stop).sum(-1, keepdim=True)], dim=1)
