"""train_navigator: the 3DSR navigator trained with IL + A2C, then evaluated on R2R splits (per="all").

Inputs: every scan's ``encode_instructions`` outputs and, for ``visual: f_sem``, the ``encode``
feature store (read per step by (scan, viewpoint), memory-mapped). ``visual: none`` is the
no-vision ablation (zeros in place of F_sem). Outputs: ``weights`` (safetensors: the fine-tuned
language layer + navigator), ``metrics`` (NE/SR/OSR/SPL/TL/nDTW/SDTW per evaluation split, the
training curve) and ``trajectories`` (per split, the official submission format). Resumable:
checkpoints go to the unit's work folder; TensorBoard logs to ``workdir/logs``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from vln3d.errors import SourceError
from vln3d.nav.model import NavigatorConfig
from vln3d.nav.rollout import RLParams
from vln3d.nav.training import Schedule
from vln3d.pipeline import Blob, Json, Partition, Source, SourceContext, Stage

LANGUAGE_INPUTS = ("states", "lengths", "index", "episodes", "graph", "last_layer", "language")


@dataclass(frozen=True)
class Params:
    seed: int = 0
    visual: Literal["f_sem", "none"] = "f_sem"  # none = the no-vision ablation
    train_split: str = "train"
    eval_splits: tuple[str, ...] = ("val_seen", "val_unseen")
    max_steps: int = 15  # actions per episode in training
    eval_max_steps: int = 15  # the paper also evaluates with 30
    sentence: Literal["cls", "mean"] = "cls"  # f_L*: the [CLS] token or the mean of the tokens
    model: NavigatorConfig = field(default_factory=NavigatorConfig)
    schedule: Schedule = field(default_factory=Schedule)
    rl: RLParams = field(default_factory=RLParams)
    # start from these weights (e.g. stage 1 of the paper's schedule, written by
    # `pipeline export navigator`); the file's content is keyed as the source "init", its path
    # is not (moving the file retrains nothing, another file retrains)
    init_weights: str = field(default="", metadata={"key": False})
    threads: int = field(default=1, metadata={"key": False})


def _init_file(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
    if not p.init_weights:
        return {}
    path = Path(p.init_weights)
    if not path.is_file():
        raise SourceError(f"train_navigator.init_weights {p.init_weights!r} is not a file: give a safetensors file "
                          "written by `pipeline export navigator --out FILE`")
    return {"init.safetensors": path}


def train_navigator(states: Mapping, lengths: Mapping, index: Mapping, episodes: Mapping, graph: Mapping,
                    last_layer: Mapping, language: Mapping, init: Mapping, p: Params, workdir: Path,
                    features: Mapping | None = None, feature_index: Mapping | None = None) -> dict[str, object]:
    """Train on ``train_split``, evaluate greedy decoding on ``eval_splits``."""
    from vln3d.models.pretraining import torch_threads

    with torch_threads(p.threads):
        return _train(states, lengths, index, episodes, graph, last_layer, language, init, p, workdir, features,
                      feature_index)


def _train(states, lengths, index, episodes, graph, last_layer, language, init, p: Params, workdir: Path,
           features, feature_index) -> dict[str, object]:
    import torch
    from safetensors.torch import save
    from torch.utils.tensorboard import SummaryWriter

    from vln3d.data.connectivity import parse_graph
    from vln3d.data.r2r import parse_episodes
    from vln3d.nav.env import NavEnv
    from vln3d.nav.language import LastLayer
    from vln3d.nav.model import Navigator
    from vln3d.nav.rollout import Instructions
    from vln3d.nav.training import Agent, evaluate_splits, pairs, train

    torch.manual_seed(p.seed)
    scans = sorted(states)
    graphs = {s: parse_graph(graph[s], s, f"encode_instructions@{s}.graph") for s in scans}
    split_eps: dict[str, list] = {}
    for split in (p.train_split, *p.eval_splits):
        split_eps[split] = [e for s in scans for e in parse_episodes(episodes[s].get(split, []), f"{s}:{split}")]
    if not split_eps[p.train_split]:
        raise ValueError(f"train_split {p.train_split!r} has no episodes in the encoded scans")
    empty = [s for s in p.eval_splits if not split_eps[s]]  # e.g. val_unseen of a one-scan demo
    if len(empty) == len(p.eval_splits):
        raise ValueError(f"eval_splits {list(p.eval_splits)} have no episodes in the encoded scans")
    visual = _visual(p, features, feature_index)
    if p.model.text_dim != int(language[scans[0]]["config"]["hidden_size"]):
        raise ValueError(f"model.text_dim {p.model.text_dim} != the language model's hidden_size "
                         f"{language[scans[0]]['config']['hidden_size']}")
    lang = LastLayer.saved(language[scans[0]]["config"], Path(last_layer[scans[0]]), p.sentence)
    # no vision, no token positions: the ablation's model is the navigator without its visual input
    agent = Agent(lang, Navigator(p.model if p.visual == "f_sem" else replace(p.model, positions=False)))
    if init:
        from safetensors.torch import load_file

        try:
            agent.load_state_dict(load_file(str(init["init.safetensors"])))
        except RuntimeError as e:
            raise ValueError(f"train_navigator.init_weights {p.init_weights}: does not fit this model ({e})") from None
    instructions = Instructions(states, lengths, index)
    env = NavEnv(graphs.__getitem__, p.max_steps)
    eval_env = NavEnv(graphs.__getitem__, p.eval_max_steps)
    evals = {s: split_eps[s] for s in p.eval_splits if split_eps[s]}

    def on_eval(it: int) -> dict[str, object]:
        m, _ = evaluate_splits(agent, eval_env, evals, instructions, visual, p.schedule.eval_limit)
        return {f"{s}_{k}": v[k] for s, v in m.items() for k in ("sr", "spl", "ne")}

    writer = SummaryWriter(str(workdir / "logs" / "tensorboard"))
    try:
        curve = train(agent, env, pairs(split_eps[p.train_split]), instructions, visual, p.schedule, p.rl, p.seed,
                      workdir, on_eval, log=lambda it, d: [writer.add_scalar(k, v, it) for k, v in d.items()])
    finally:
        writer.close()
    final, trajs = evaluate_splits(agent, eval_env, evals, instructions, visual)
    metrics = {"final": final, "curve": curve, "train_instructions": len(pairs(split_eps[p.train_split])),
               "visual": p.visual, "empty_splits": empty}
    return {"weights": save(agent.state_dict()), "metrics": metrics, "trajectories": trajs}


def _visual(p: Params, features: Mapping | None, feature_index: Mapping | None):
    if p.visual == "none":
        return None
    if features is None or feature_index is None:
        raise ValueError("visual: f_sem needs the encode stage's features; this pipeline has none (use visual: none)")
    rows = {s: {vp: i for i, vp in enumerate(feature_index[s]["viewpoints"])} for s in feature_index}

    def get(scan: str, vp: str) -> np.ndarray:
        try:
            return features[scan][rows[scan][vp]]
        except KeyError:
            raise KeyError(f"no F_sem for {scan}/{vp} in the feature store") from None

    return get


def _png(outputs: dict, params: Params, path: Path) -> None:
    from vln3d.viz.curves import navigator_png

    navigator_png(outputs["metrics"], path)


_COMMON = dict(version="2",  # 2: F_sem tokens with egocentric positions
               per="all", params=Params, resumable=True, views={"png": _png},
               sources={"init": Source(_init_file, "initial weights (init_weights)")},
               outputs={"weights": Blob("safetensors"), "metrics": Json(), "trajectories": Json()},
               code=("vln3d.nav.env", "vln3d.nav.model", "vln3d.nav.rollout", "vln3d.nav.training",
                     "vln3d.nav.language", "vln3d.nav.metrics"))
LANGUAGE = {k: f"encode_instructions.{k}" for k in LANGUAGE_INPUTS}
STAGE = Stage("train_navigator", train_navigator,
              inputs={**LANGUAGE, "features": "encode.features", "feature_index": "encode.index"}, **_COMMON)
BLIND_STAGE = Stage("train_navigator", train_navigator, inputs=LANGUAGE, **_COMMON)
