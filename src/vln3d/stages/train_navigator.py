"""train_navigator: the 3DSR navigator trained with IL + A2C, then evaluated on R2R splits (per="all").

Inputs: every scan's ``encode_instructions`` outputs and, for ``visual: f_sem``, the ``encode``
feature store (read per step by (scan, viewpoint), memory-mapped). ``visual: none`` is the
no-vision ablation (zeros in place of F_sem). ``rgb`` and ``f_sem+rgb`` add the RGB branch over
``rgb_features`` (:mod:`vln3d.nav.fusion`; the pipelines of :mod:`vln3d.stages` that have it);
``schedule.distill_iterations`` first distils the 3D branch of ``init_weights`` into the RGB
branch (the paper's RGB*), then trains the acting branches. Outputs: ``weights`` (safetensors: the fine-tuned
language layer + navigator), ``metrics`` (NE/SR/OSR/SPL/TL/nDTW/SDTW per evaluation split, the
training curve) and ``trajectories`` (per split, the official submission format). Resumable:
checkpoints go to the unit's work folder; TensorBoard logs to ``workdir/logs``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from vln3d.distributed import DistParams, is_main, launch
from vln3d.errors import SourceError
from vln3d.nav.configs import NavigatorConfig, RLParams, Schedule
from vln3d.pipeline import Blob, Json, Partition, Source, SourceContext, Stage

LANGUAGE_INPUTS = ("states", "lengths", "index", "episodes", "graph", "last_layer", "language")


@dataclass(frozen=True)
class Params:
    seed: int = 0
    # the acting branches: f_sem (3D), rgb, f_sem+rgb (their average); none = the no-vision ablation
    visual: Literal["f_sem", "rgb", "f_sem+rgb", "none"] = "f_sem"
    # how f_sem+rgb fuses (vln3d.nav.fusion): logits = two navigators, their action logits averaged;
    # attention = the paper's (§3.4): one navigator, the same attention operations on both, averaged
    fusion: Literal["logits", "attention"] = field(default="logits", metadata={"key": "non_default"})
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
    # distillation's teacher (schedule.distill_iterations > 0): a trained 3D navigator's export,
    # whose 3D branch the RGB branch first mimics, reading the instruction with the teacher's own
    # language layer (frozen); the student's language layer is init_weights' (or the language
    # model's when init_weights is empty). Empty: init_weights is the teacher too (and its
    # language layer the student's). Keyed by content as the source "teacher", like init_weights
    teacher_weights: str = field(default="", metadata={"key": False})
    threads: int = field(default=1, metadata={"key": False})
    # where it trains (vln3d.devices): auto = CUDA when available; not keyed (equal to float
    # tolerance); precision bf16 (autocast) and tf32 (CUDA matmuls) change results: keyed when set
    device: str = field(default="auto", metadata={"key": False})
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})
    # world_size > 1: that many data-parallel ranks on this machine (vln3d.distributed); keyed
    # when set (the float sums differ), absent from the key at its default
    distributed: DistParams = field(default_factory=DistParams, metadata={"key": "non_default"})


def _weights_file(key: str, name: str, what: str):
    """The source resolver of a weights file param (``init_weights``, ``teacher_weights``)."""

    def resolve(part: Partition, p: Params, ctx: SourceContext) -> dict[str, Path]:
        given = getattr(p, key)
        if not given:
            return {}
        if not Path(given).is_file():
            raise SourceError(f"train_navigator.{key} {given!r} is not a file: give {what} written by "
                              "`pipeline export navigator --out FILE`")
        return {name: Path(given)}

    return resolve


def train_navigator(states: Mapping, lengths: Mapping, index: Mapping, episodes: Mapping, graph: Mapping,
                    last_layer: Mapping, language: Mapping, init: Mapping, teacher: Mapping, p: Params, workdir: Path,
                    features: Mapping | None = None, feature_index: Mapping | None = None,
                    rgb: Mapping | None = None, rgb_index: Mapping | None = None) -> dict[str, object]:
    """Train on ``train_split``, evaluate greedy decoding on ``eval_splits``, on ``device``."""
    from vln3d.devices import matmul_precision, torch_threads

    with torch_threads(p.threads), matmul_precision(p.tf32):
        return launch(_train, p.distributed, workdir, states, lengths, index, episodes, graph, last_layer, language,
                      {**init, **teacher}, p, workdir, {"f_sem": (features, feature_index), "rgb": (rgb, rgb_index)},
                      device=p.device)


def _train(states, lengths, index, episodes, graph, last_layer, language, files, p: Params, workdir: Path,
           stores: dict) -> dict[str, object]:
    import torch
    from safetensors.torch import load_file, save
    from torch.utils.tensorboard import SummaryWriter

    from vln3d.data.connectivity import parse_graph
    from vln3d.data.r2r import parse_episodes
    from vln3d.devices import on_host, resolve_device
    from vln3d.nav.env import NavEnv
    from vln3d.nav.language import LastLayer
    from vln3d.nav.rollout import Instructions
    from vln3d.nav.training import Agent, evaluate_splits, pairs, train
    from vln3d.runtime import compute_note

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
    visual = {b: lookup(stores[src], src, p.visual) for b, src in (("3d", "f_sem"), ("rgb", "rgb"))
              if src in p.visual.split("+") or (b == "3d" and p.schedule.distill_iterations)}
    if p.model.text_dim != int(language[scans[0]]["config"]["hidden_size"]):
        raise ValueError(f"model.text_dim {p.model.text_dim} != the language model's hidden_size "
                         f"{language[scans[0]]['config']['hidden_size']}")
    device = resolve_device(p.device, "train_navigator.device")
    lang = LastLayer.saved(language[scans[0]]["config"], Path(last_layer[scans[0]]), p.sentence)
    nav, distill = _policy(p, stores["rgb"][0])
    agent = Agent(lang, nav)
    weights = {name.removesuffix(".safetensors"): load_file(str(path)) for name, path in files.items()}
    loaded = _load_init(agent, weights, p, distill)
    teacher_lang = _teacher(agent, weights, p)
    agent.to(device)  # the optimizer's state is made on the device (or mapped there on resume)
    if teacher_lang is not None:
        teacher_lang.to(device)
    compute_note(device, p.precision, p.tf32)
    instructions = Instructions(states, lengths, index, int(language[scans[0]]["max_tokens"]))
    env = NavEnv(graphs.__getitem__, p.max_steps)
    eval_env = NavEnv(graphs.__getitem__, p.eval_max_steps)
    evals = {s: split_eps[s] for s in p.eval_splits if split_eps[s]}

    def on_eval(it: int) -> dict[str, object]:
        m, _ = evaluate_splits(agent, eval_env, evals, instructions, visual, p.schedule.eval_limit, p.precision)
        return {f"{s}_{k}": v[k] for s, v in m.items() for k in ("sr", "spl", "ne")}

    writer = SummaryWriter(str(workdir / "logs" / "tensorboard")) if is_main() else None
    try:
        curve = train(agent, env, pairs(split_eps[p.train_split]), instructions, visual, p.schedule, p.rl, p.seed,
                      workdir, on_eval, log=lambda it, d: [writer.add_scalar(k, v, it) for k, v in d.items()],
                      distill=distill, teacher_lang=teacher_lang, precision=p.precision)
    finally:
        if writer is not None:
            writer.close()
    if not is_main():
        return {}  # rank 0 evaluates and returns the outputs
    final, trajs = evaluate_splits(agent, eval_env, evals, instructions, visual, precision=p.precision)
    metrics = {"final": final, "curve": curve, "train_instructions": len(pairs(split_eps[p.train_split])),
               "visual": p.visual, "branches": list(nav.branches), "acting": list(nav.acting),
               "initialised": loaded, "empty_splits": empty}
    if teacher_lang is not None:
        metrics["teacher"] = "teacher_weights (its 3d branch and language layer)"
    return {"weights": save(on_host(agent.state_dict())), "metrics": metrics, "trajectories": trajs}


def _policy(p: Params, rgb: Mapping | None):
    """The branches this run builds, which of them act, and the distillation pair (or None)."""
    distill = None
    if p.schedule.distill_iterations:
        if "rgb" not in p.visual.split("+"):
            raise ValueError("schedule.distill_iterations distils the 3D branch into the RGB branch: "
                             f"visual must be rgb or f_sem+rgb, not {p.visual}")
        if not p.init_weights and not p.teacher_weights:
            raise ValueError("schedule.distill_iterations needs init_weights (or teacher_weights): a trained 3D "
                             "navigator (`pipeline export navigator`), the teacher")
        distill = ("3d", "rgb")
    return policy(p.visual, p.model, p.fusion, rgb, teacher=distill is not None), distill


def policy(visual: str, model: NavigatorConfig, fusion: str, rgb: Mapping | None, teacher: bool = False):
    """The navigator for ``visual`` (f_sem, rgb, f_sem+rgb or none): its branches (``teacher``:
    also a 3D branch that does not act, RGB*'s), which act, and how they fuse."""
    from vln3d.nav.fusion import Fused, Shared

    branches: dict[str, NavigatorConfig] = {}
    if visual == "none":  # no vision, no token positions: the navigator without its visual input
        branches["3d"] = replace(model, positions=False)
    if "f_sem" in visual.split("+") or teacher:
        branches["3d"] = model
    if "rgb" in visual.split("+"):
        dims = {int(a.shape[-1]) for a in rgb.values()} if rgb else set()
        if len(dims) != 1:
            raise ValueError(f"visual: {visual} needs rgb_features of one width, got {sorted(dims)}")
        branches["rgb"] = replace(model, tokens="views", visual_dim=dims.pop(), positions=model.view_angles)
    acting = [b for b, src in (("3d", "f_sem"), ("rgb", "rgb"), ("3d", "none")) if src in visual.split("+")]
    kind = Shared if fusion == "attention" and len(acting) > 1 else Fused  # one branch: nothing to fuse
    return kind(branches, acting)


def _load_init(agent, weights: Mapping[str, Mapping], p: Params, distill) -> list[str]:
    """Load ``weights["init"]`` (init_weights) and ``weights["teacher"]``'s teacher branch
    (teacher_weights); whole branches may be absent (a new RGB branch), nothing else. Returns the
    branches that were initialised."""
    if p.teacher_weights and not distill:
        raise ValueError("train_navigator.teacher_weights is a distillation teacher: it needs "
                         "schedule.distill_iterations > 0")
    have: list[str] = []
    init, teacher = weights.get("init"), weights.get("teacher")
    if init is not None:
        if teacher is not None and any(k.startswith(f"nav.branches.{distill[0]}.") for k in init):
            raise ValueError(f"train_navigator.init_weights {p.init_weights} has a {distill[0]} branch, and "
                             f"teacher_weights gives the teacher's: leave one of them out")
        have = _load(agent, init, "init_weights", p.init_weights)
    if teacher is not None:
        branch = {k: v for k, v in teacher.items() if k.startswith(f"nav.branches.{distill[0]}.")}
        if not branch:
            raise ValueError(f"train_navigator.teacher_weights {p.teacher_weights} has no {distill[0]} branch to "
                             "distil from")
        _load(agent, branch, "teacher_weights", p.teacher_weights)
        have = sorted({*have, distill[0]})
    elif distill is not None and distill[0] not in have:
        raise ValueError(f"train_navigator.init_weights {p.init_weights} has no {distill[0]} branch to distil from")
    return have


def _load(agent, state: Mapping, key: str, path: str) -> list[str]:
    """``state`` into ``agent`` (strict but for whole branches it lacks); the branches it held."""
    missing, unexpected = agent.load_state_dict(state, strict=False)
    have = sorted({k.split(".")[2] for k in state if k.startswith("nav.branches.")})
    partial = [k for k in missing if k.startswith("nav.branches.") and k.split(".")[2] in have]
    if key == "init_weights":  # the language layer too; a teacher gives only its branch
        partial += [k for k in missing if not k.startswith("nav.branches.")]
    if unexpected or partial:
        raise ValueError(f"train_navigator.{key} {path}: does not fit this model "
                         f"(unexpected {unexpected[:3]}, missing {partial[:3]})")
    return have


def _teacher(agent, weights: Mapping[str, Mapping], p: Params):
    """The distillation teacher's own language layer (frozen, in eval mode) from
    ``weights["teacher"]``, or None when there is none (init_weights' teacher shares the student's)."""
    if "teacher" not in weights:
        return None
    state = {k.removeprefix("lang."): v for k, v in weights["teacher"].items() if k.startswith("lang.")}
    lang = copy.deepcopy(agent.lang)
    missing, unexpected = lang.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"train_navigator.teacher_weights {p.teacher_weights}: its language layer does not fit "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    return lang.eval().requires_grad_(False)


def lookup(store: tuple[Mapping | None, Mapping | None], name: str, visual: str):
    features, index = store
    if features is None or index is None:
        stage = "encode" if name == "f_sem" else "rgb_features"
        raise ValueError(f"visual: {visual} needs the {stage} stage's features; this pipeline has none "
                         f"(use visual: none, or a pipeline with {stage})")
    rows = {s: {vp: i for i, vp in enumerate(index[s]["viewpoints"])} for s in index}

    def get(scan: str, vp: str) -> np.ndarray:
        try:
            return features[scan][rows[scan][vp]]
        except KeyError:
            raise KeyError(f"no {name} features for {scan}/{vp} in the feature store") from None

    return get


def _png(outputs: dict, params: Params, path: Path) -> None:
    from vln3d.viz.curves import navigator_png

    navigator_png(outputs["metrics"], path)


_COMMON = dict(version="2",  # 2: F_sem tokens with egocentric positions
               per="all", params=Params, resumable=True, views={"png": _png},
               portable=False,  # float training in torch: same-machine deterministic
               sources={"init": Source(_weights_file("init_weights", "init.safetensors", "a safetensors file"),
                                       "initial weights (init_weights)", shared=True),
                        "teacher": Source(_weights_file("teacher_weights", "teacher.safetensors",
                                                        "a trained 3D navigator"),
                                          "distillation teacher (teacher_weights)", shared=True)},
               outputs={"weights": Blob("safetensors"), "metrics": Json(), "trajectories": Json()},
               code=("vln3d.nav.env", "vln3d.nav.model", "vln3d.nav.fusion", "vln3d.nav.rollout", "vln3d.nav.training",
                     "vln3d.distributed",
                     "vln3d.nav.language", "vln3d.nav.metrics"))
LANGUAGE = {k: f"encode_instructions.{k}" for k in LANGUAGE_INPUTS}
STAGE = Stage("train_navigator", train_navigator,
              inputs={**LANGUAGE, "features": "encode.features", "feature_index": "encode.index"}, **_COMMON)
BLIND_STAGE = Stage("train_navigator", train_navigator, inputs=LANGUAGE, **_COMMON)
RGB = {"rgb": "rgb_features.features", "rgb_index": "rgb_features.index"}
RGB_STAGE = Stage("train_navigator", train_navigator,  # both branches' features: the paper's Table 2
                  inputs={**LANGUAGE, "features": "encode.features", "feature_index": "encode.index", **RGB},
                  **_COMMON)
RGB_ONLY_STAGE = Stage("train_navigator", train_navigator, inputs={**LANGUAGE, **RGB}, **_COMMON)
