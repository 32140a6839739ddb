"""The encoder's and the region-query head's configurations: plain frozen dataclasses, no torch,
so that a stage's params (and every command that only reads them) load without the compute."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class EncoderConfig:
    in_channels: int = 150
    widths: tuple[int, ...] = (32, 64, 128, 256, 512)
    out_channels: int = 2048  # the paper's F_sem width
    grid: tuple[int, int, int] = (128, 128, 32)
    out_xy: int = 4



@dataclass(frozen=True)
class HeadConfig:
    kind: Literal["attention", "box"] = "attention"  # the paper's head | box pooling (vln3d.models.box_head)
    dim: int = 2048  # token width = F_sem channels
    heads: int = 64  # the paper config
    class_dim: int = 64
    hidden: int = 512
    fourier: int = 0  # frequencies per coordinate; 0 = raw coordinates
    num_classes: int = 150
    decode_xy: int = 16  # box head: map cells per side (16 = 1 m on the paper's grid)
    decode_z: int = 4  # box head: map cells in height (4 = 2 m)
    decode_width: int = 256  # box head: decoder channels
    pool: Literal["max", "noisy_or"] = "max"  # box head: how map cells inside the box combine
    skip_stage: int = -1  # box head: also read this encoder stage's output (-1: F_sem only); see box_head
