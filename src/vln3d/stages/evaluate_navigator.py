"""evaluate_navigator: a trained navigator's greedy trajectories on R2R splits, scored (per="all").

A separate step that consumes ``train_navigator``'s weights, so evaluation settings are not part
of the training unit's key: evaluating with 30 actions (Table 2's row 6) or on another split
re-evaluates the same weights and never retrains. The navigator's shape (``visual``, ``fusion``,
``sentence``, ``model``) is ``train_navigator``'s, derived when a config leaves it out
(:data:`DERIVED`). A split without goals (R2R ``test``: each path is its start alone) gets
trajectories in the leaderboard format and no scores (``metrics[split]["scored"]`` is false).
Outputs: ``metrics`` (NE/SR/OSR/SPL/TL/nDTW/SDTW per scored split) and ``trajectories``
(per split, the official submission format).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vln3d.nav.configs import NavigatorConfig
from vln3d.pipeline import Json, Stage
from vln3d.stages.train_navigator import LANGUAGE, RGB, lookup, policy


@dataclass(frozen=True)
class Params:
    splits: tuple[str, ...] = ("val_seen", "val_unseen")
    max_steps: int = 15  # the paper's Table 2: 15; its row 6: 30
    batch_size: int = field(default=64, metadata={"key": False})  # episodes per greedy rollout
    # the trained navigator's shape: train_navigator's values unless a config sets them
    visual: Literal["f_sem", "rgb", "f_sem+rgb", "none"] = "f_sem"
    fusion: Literal["logits", "attention"] = "logits"
    sentence: Literal["cls", "mean"] = "cls"
    model: NavigatorConfig = field(default_factory=NavigatorConfig)
    threads: int = field(default=1, metadata={"key": False})
    # where it decodes (vln3d.devices): not keyed; bf16 / tf32 change results: keyed when set
    device: str = field(default="auto", metadata={"key": False})
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})


def _from_training(name: str):
    def derive(params: Mapping[str, Any]) -> Any:
        return getattr(params["train_navigator"], name)

    return derive


DERIVED = {f"evaluate_navigator.{k}": _from_training(k) for k in ("visual", "fusion", "sentence", "model")}


def evaluate_navigator(states: Mapping, lengths: Mapping, index: Mapping, episodes: Mapping, graph: Mapping,
                       last_layer: Mapping, language: Mapping, weights: Path, p: Params,
                       features: Mapping | None = None, feature_index: Mapping | None = None,
                       rgb: Mapping | None = None, rgb_index: Mapping | None = None) -> dict[str, object]:
    """Greedy decoding of the trained navigator on ``splits``, scored where the split has goals."""
    import torch
    from safetensors.torch import load_file

    from vln3d.data.connectivity import parse_graph
    from vln3d.data.r2r import parse_episodes
    from vln3d.devices import matmul_precision, resolve_device, torch_threads
    from vln3d.nav.env import NavEnv
    from vln3d.nav.language import LastLayer
    from vln3d.nav.rollout import Instructions
    from vln3d.nav.training import Agent, evaluate_splits, pairs, run_split
    from vln3d.runtime import compute_note

    scans = sorted(states)
    graphs = {s: parse_graph(graph[s], s, f"encode_instructions@{s}.graph") for s in scans}
    state = load_file(str(weights))
    branches = {k.split(".")[2] for k in state if k.startswith("nav.branches.")}
    nav = policy(p.visual, p.model, p.fusion, rgb, teacher="3d" in branches and p.visual == "rgb")
    agent = Agent(LastLayer.saved(language[scans[0]]["config"], Path(last_layer[scans[0]]), p.sentence), nav)
    missing, unexpected = agent.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"train_navigator.weights do not fit evaluate_navigator's navigator (visual {p.visual}, "
                         f"fusion {p.fusion}): missing {missing[:3]}, unexpected {unexpected[:3]}")
    device = resolve_device(p.device, "evaluate_navigator.device")
    agent.to(device)
    compute_note(device, p.precision, p.tf32)
    stores = {"f_sem": (features, feature_index), "rgb": (rgb, rgb_index)}
    visual = {b: lookup(stores[src], src, p.visual) for b, src in (("3d", "f_sem"), ("rgb", "rgb"))
              if src in p.visual.split("+")}
    instructions = Instructions(states, lengths, index, int(language[scans[0]]["max_tokens"]))
    env = NavEnv(graphs.__getitem__, p.max_steps)
    metrics: dict[str, Any] = {"max_steps": p.max_steps, "splits": {}}
    trajectories: dict[str, list] = {}
    with torch_threads(p.threads), matmul_precision(p.tf32), torch.no_grad():
        for split in p.splits:
            eps = [e for s in scans for e in parse_episodes(episodes[s].get(split, []), f"{s}:{split}")]
            if not eps:  # e.g. val_unseen of a one-scan demo; all of them empty is an error (below)
                metrics["splits"][split] = {"scored": False, "episodes": 0, "why": "no episodes in the encoded scans"}
                continue
            if all(len(e.path) == 1 for e in eps):  # no goals (R2R test): the leaderboard scores it
                trajectories[split] = run_split(agent, env, pairs(eps), instructions, visual, p.batch_size,
                                                p.precision)
                metrics["splits"][split] = {"scored": False, "episodes": len(eps),
                                            "why": "no goals in this split: score it on the R2R leaderboard"}
                continue
            scored, trajs = evaluate_splits(agent, env, {split: eps}, instructions, visual, precision=p.precision)
            metrics["splits"][split] = {"scored": True, **scored[split]}
            trajectories[split] = trajs[split]
    if not trajectories:
        raise ValueError(f"evaluate_navigator.splits {list(p.splits)} have no episodes in the encoded scans "
                         "(encode_instructions.splits lists what is encoded)")
    return {"metrics": metrics, "trajectories": trajectories}


_INPUTS = {**LANGUAGE, "weights": "train_navigator.weights"}
_COMMON = dict(version="1", per="all", params=Params, outputs={"metrics": Json(), "trajectories": Json()},
               code=("vln3d.nav.env", "vln3d.nav.model", "vln3d.nav.fusion", "vln3d.nav.rollout", "vln3d.nav.training",
                     "vln3d.nav.language", "vln3d.nav.metrics"),
               portable=False)  # torch float32 decoding: same-machine deterministic
STAGE = Stage("evaluate_navigator", evaluate_navigator,
              inputs={**_INPUTS, "features": "encode.features", "feature_index": "encode.index"}, **_COMMON)
RGB_STAGE = Stage("evaluate_navigator", evaluate_navigator,
                  inputs={**_INPUTS, "features": "encode.features", "feature_index": "encode.index", **RGB},
                  **_COMMON)
