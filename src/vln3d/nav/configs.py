"""The navigator's configurations: the model, the training schedule and A2C's constants. Plain
frozen dataclasses, no torch, so that the stages' params (and every command that only reads
them) load without the compute."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class NavigatorConfig:
    hidden: int = 256  # the paper: 1024 (configs/paper.yaml)
    heads: int = 8
    visual_dim: int = 2048
    text_dim: int = 384  # the language model's width (MiniLM 384, bert-base 768)
    dropout: float = 0.1
    positions: bool = True  # egocentric token positions (module docstring); off for the no-vision ablation
    extent_m: float = 8.0  # half-width of the area F_sem covers (the voxel grid's +-8 m)
    # "grid": F_sem's cells (positions: direction + distance); "views": the 36 RGB views
    # (positions: their angle features relative to the heading), the paper's RGB branch
    tokens: Literal["grid", "views"] = "grid"
    # the RGB branch's 36 views each with its heading/elevation angle feature relative to the
    # agent (EnvDrop's 128-d feature, embedded and added to the projected view), whatever
    # ``positions`` says of F_sem's tokens; false: the views as an unordered set. Before it
    # existed the views' angles followed ``positions``: keyed only where it differs from it, so
    # every config whose behaviour it leaves alone keeps its keys
    view_angles: bool = field(default=True, metadata={"key": ("unless_equal", "positions")})
    # the critic's hidden layer; 0: hidden // 2 (the earlier default); the paper: the hidden size
    # ("1024 for all hidden layers", §4.1)
    critic_hidden: int = field(default=0, metadata={"key": "non_default"})


@dataclass(frozen=True)
class Schedule:
    iterations: int = 40  # a CPU demo; configs/r2r-blind.yaml and configs/paper.yaml train for real
    batch_size: int = 32
    lr: float = 1e-4  # the paper: 4e-5 on augmented data, 1e-5 on R2R train (configs)
    weight_decay: float = 0.01
    il_weight: float = 0.2
    # How the IL cross-entropy is normalised: "decision" = its mean over the batch's teacher
    # decisions; "episode" = summed over each episode's decisions, divided by the episodes in the
    # batch (Recurrent VLN-BERT's ``ml_loss / batch_size``, the balance the paper follows, §3.3):
    # with ~6 decisions per R2R episode, IL weighs ~6x more against RL at the same il_weight.
    il_norm: Literal["decision", "episode"] = field(default="decision", metadata={"key": "non_default"})
    rl: bool = True
    clip: float = 2.0
    checkpoint_every: int = 50
    eval_every: int = 20
    eval_limit: int = 0  # instructions per split scored at intermediate evaluations (0 = all)
    distill_iterations: int = 0  # first, the student branch mimics the teacher (RGB*: rgb mimics 3d)


@dataclass(frozen=True)
class RLParams:
    discount: float = 0.9
    entropy: float = 0.01
    value: float = 0.5
    # the critic's value that bootstraps an agent cut off by the step limit: at its last decision,
    # or at the viewpoint its final move reached (Recurrent VLN-BERT, which the paper follows, §3.3)
    bootstrap: Literal["last_decision", "after_move"] = field(default="last_decision",
                                                            metadata={"key": "non_default"})
