"""The encoder's and the region-query head's configurations: plain frozen dataclasses, no torch,
so that a stage's params (and every command that only reads them) load without the compute."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal


@dataclass(frozen=True)
class EncoderConfig:
    in_channels: int = 150
    widths: tuple[int, ...] = (32, 64, 128, 256, 512)
    out_channels: int = 2048  # the paper's F_sem width
    grid: tuple[int, int, int] = (128, 128, 32)
    out_xy: int = 4
    # F_sem "fold" (configs/study-fold.yaml, docs/encoder.md): the output of encoder stage
    # ``fold_stage``, projected to ``fold_channels`` and folded space-to-depth into the 4 x 4
    # tokens, fills the last channels of F_sem (the deep projection the first ones); -1: off,
    # the paper's F_sem. Keyed only when set, so the paper's configs keep their keys.
    fold_stage: int = field(default=-1, metadata={"key": "non_default"})
    fold_channels: int = field(default=0, metadata={"key": "non_default"})

    def record(self) -> dict[str, Any]:
        """The fields a stage writes out (``encode`` rebuilds the encoder from them): the fold
        fields only when set, so a paper F_sem's record is what it was before they existed."""
        out = dataclasses.asdict(self)
        for name in ("fold_stage", "fold_channels"):
            if out[name] == getattr(EncoderConfig, name):
                del out[name]
        return out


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
