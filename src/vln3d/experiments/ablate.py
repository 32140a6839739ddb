"""`pipeline ablate`: the paper's Table 2 — six rows, each compared with its neighbour on one thing.

    1  3D            the 3D branch alone (F_sem)
    2  RGB           the RGB branch alone (36 view features)
    3  RGB*          the RGB branch, first distilled from the trained 3D branch, then fine-tuned alone
    4  3D + RGB      the trained 3D branch and a new RGB branch from scratch, fine-tuned together
    5  3D + RGB*     the trained 3D branch and the distilled RGB branch, fine-tuned together (stage 3)
    6† 3D + RGB*†    row 5's weights evaluated with 30 actions instead of 15 (not retrained)

Each row differs from the row it is compared with in the one thing the paper varies:

- rows 1 and 2 only in the visual feature: row 1 starts from the config's
  ``train_navigator.init_weights`` (at the paper's scale stage 1's 3D weights; empty: from
  scratch), row 2 from ``ablate.rgb_init`` (the same stage 1 with RGB features; empty: from
  scratch), each with its language layer from that file, else the language model's own;
- rows 2 and 3 only in distillation: row 3 starts from row 2's initialisation (language layer
  included) and first distils for ``distill_iterations`` from row 1's trained 3D branch
  (``teacher_weights``, read with row 1's own language layer, frozen), then trains as row 2;
- rows 1, 4 and 5: rows 4 and 5 continue row 1's trained weights (its language layer too) with a
  new RGB branch for the same ``schedule.iterations``; row 5 first distils it (the paper's stage 3);
- row 6 is ``evaluate_navigator`` over row 5's trained weights with ``max_steps: 30``:
  evaluation is a step of its own, so it retrains nothing.

A config for the RGB pipeline (``run.pipeline: vln3d.stages:rgb_pipeline``) plus an ``ablate``
section (:class:`AblationParams`). Each setting is the config with its ``train_navigator``
overrides, run through the pipeline on one store (upstream stages are shared and cached) with its
own manifests under ``<run.manifests>/<setting>``. The 3D setting runs first; its exported
weights (``<out>/3d.safetensors``) are the teacher and initialisation of rows 3-5.
Writes ``<out>/ablation.json``, ``ablation.md`` and ``ablation.png``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vln3d.atomic import write_bytes
from vln3d.config import Config, build, deep_merge
from vln3d.errors import ConfigError, Vln3dError

SETTINGS: dict[str, dict[str, Any]] = {
    "3D": {"visual": "f_sem", "row": "1"},
    "RGB": {"visual": "rgb", "row": "2"},
    "RGB*": {"visual": "rgb", "distill": True, "row": "3"},
    "3D + RGB": {"visual": "f_sem+rgb", "init": True, "row": "4"},
    "3D + RGB*": {"visual": "f_sem+rgb", "distill": True, "row": "5"},
    "3D + RGB*†": {"visual": "f_sem+rgb", "distill": True, "evaluates": "3D + RGB*", "max_steps": 30, "row": "6†"},
}
SLUGS = {"3D": "3d", "RGB": "rgb", "RGB*": "rgb-star", "3D + RGB": "3d-rgb", "3D + RGB*": "3d-rgb-star",
         "3D + RGB*†": "3d-rgb-star-30"}
COLUMNS = ("tl", "ne", "sr", "spl")
FEATURES = {"3D": ("f_sem",), "RGB": ("rgb",), "RGB*": ("rgb*",)}  # the paper's checkmark columns


@dataclass(frozen=True)
class AblationParams:
    settings: tuple[str, ...] = tuple(SETTINGS)
    distill_iterations: int = 100  # RGB* / 3D + RGB*: iterations of distillation before fine-tuning
    out: str = "out/ablation"  # the table, its JSON, the plot and the 3D teacher's weights
    # what rows 2 and 3 start from: row 1's train_navigator.init_weights, trained with RGB features
    # (the paper's stage 1 with RGB: configs/paper-stage1-rgb.yaml); "" = from scratch
    rgb_init: str = ""


def split_config(config: Config) -> tuple[Config, AblationParams]:
    """The pipeline config without its ``ablate`` section, and that section typed."""
    sections = dict(config.sections)
    params = build(AblationParams, sections.pop("ablate", {}), f"{config.source}: ablate")
    unknown = [s for s in params.settings if s not in SETTINGS]
    if unknown or not params.settings:
        raise ConfigError(f"{config.source}: ablate.settings {unknown or '[]'}: choose from {list(SETTINGS)}")
    return dataclasses.replace(config, sections=sections), params


def setting_config(config: Config, name: str, params: AblationParams, teacher: Path) -> Config:
    """``config`` with setting ``name``'s train_navigator overrides and its own manifests (module
    docstring: what each row starts from)."""
    setting = SETTINGS[name]
    over: dict[str, Any] = {"visual": setting["visual"]}
    if "f_sem" in setting["visual"].split("+"):
        if setting.get("distill") or setting.get("init"):  # rows 4-6: row 1's trained weights
            over["init_weights"] = str(teacher)
    else:  # rows 2 and 3: the RGB start, and row 3's teacher with its own language layer
        over["init_weights"] = params.rgb_init
        if setting.get("distill"):
            over["teacher_weights"] = str(teacher)
    # the starred rows distil first; the others never (whatever the base config says)
    over["schedule"] = {"distill_iterations": params.distill_iterations if setting.get("distill") else 0}
    sections = dict(config.sections)
    sections["train_navigator"] = deep_merge(sections.get("train_navigator", {}), over)
    if "max_steps" in setting:
        sections["evaluate_navigator"] = deep_merge(sections.get("evaluate_navigator", {}),
                                                    {"max_steps": setting["max_steps"]})
    run = dataclasses.replace(config.run, manifests=str(Path(config.run.manifests) / SLUGS[name]))
    return Config(run, sections, f"{config.source} [{name}]")


def ablate(config: Config, engine_for: Callable[[Config], Any], progress: bool = True) -> dict[str, Any]:
    """Run the settings (3D first when a starred one needs it); returns the results table."""
    from vln3d.pipeline import run
    from vln3d.pipeline.read import outputs, unit_record

    base, params = split_config(config)
    if params.rgb_init and not Path(params.rgb_init).is_file():
        raise ConfigError(f"{config.source}: ablate.rgb_init {params.rgb_init!r} is not a file: give the stage-1 "
                          "export with RGB features (configs/paper-stage1-rgb.yaml, then `pipeline export navigator`)")
    start = base.sections.get("train_navigator", {}).get("init_weights", "")
    if start and not params.rgb_init and any(not SETTINGS[s]["visual"].startswith("f_sem") for s in params.settings):
        raise ConfigError(f"{config.source}: ablate.rgb_init is empty but row 1 starts from "
                          f"train_navigator.init_weights {start!r}: rows 2 and 3 must start as row 1 does, from "
                          "the same stage trained with RGB features (configs/paper-stage1-rgb.yaml), or set "
                          "train_navigator.init_weights to '' for all")
    out = Path(params.out)
    out.mkdir(parents=True, exist_ok=True)
    teacher = out / "3d.safetensors"
    order = list(params.settings)
    for name in list(order):  # what a row needs runs before it: the 3D weights, row 6's row 5
        need = SETTINGS[name].get("evaluates")
        if need and need not in order:
            order.insert(0, need)
    if any(SETTINGS[s].get("distill") or SETTINGS[s].get("init") for s in order) and "3D" not in order:
        order.insert(0, "3D")
    order.sort(key=lambda s: (s != "3D", "evaluates" in SETTINGS[s]))
    results: dict[str, Any] = {}
    for name in order:
        eng = engine_for(setting_config(base, name, params, teacher))
        evaluates = "evaluates" in SETTINGS[name]
        if evaluates and "evaluate_navigator" not in eng.pipeline.by_name:
            raise Vln3dError(f"ablation setting {name} re-evaluates row 5's weights: the pipeline needs the "
                             "evaluate_navigator stage (vln3d.stages:rgb_pipeline has it)")
        stage = "evaluate_navigator" if evaluates else "train_navigator"
        report = run(eng, stages=[stage], progress=progress)
        if report.failures:
            raise Vln3dError(f"ablation setting {name}: {report.failures}")
        _, rec = unit_record(eng, f"{stage}@*")
        got = outputs(eng, f"{stage}@*")
        if name == "3D":
            weights = Path(got["weights"]).read_bytes()
            if not teacher.is_file() or teacher.read_bytes() != weights:
                write_bytes(teacher, weights, durable=False)
        metrics = got["metrics"]
        if evaluates:
            final = {s: {k: v for k, v in m.items() if k != "scored"} for s, m in metrics["splits"].items()
                     if m.get("scored")}
            results[name] = {"manifests": str(eng.manifests_root), "evaluates": SETTINGS[name]["evaluates"],
                             "max_steps": metrics["max_steps"], "final": final,
                             "seconds": round(float(rec["timing"]["seconds"]), 1), "curve": []}
            continue
        evals = evaluations(metrics["curve"])
        results[name] = {"manifests": str(eng.manifests_root), "acting": metrics.get("acting"),
                         "initialised": metrics.get("initialised", []), "final": metrics["final"],
                         "seconds": round(float(rec["timing"]["seconds"]), 1), "curve": evals}
    table = {"config": config.source, "out": str(out), "distill_iterations": params.distill_iterations,
             "settings": {s: results[s] for s in params.settings}}
    (out / "ablation.json").write_text(json.dumps(table, indent=1) + "\n")
    (out / "ablation.md").write_text(markdown(table) + "\n")
    plot(table, out / "ablation.png")
    return table


def evaluations(curve: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The points of a training curve where the greedy agent was scored on a split (they carry a
    ``<split>_sr``; the sampled rollouts' ``sampled_sr`` alone does not count)."""
    return [c for c in curve if any(k.endswith("_sr") and k != "sampled_sr" for k in c)]


def markdown(table: dict[str, Any]) -> str:
    """TL, NE, SR, SPL per setting on each evaluated split (the paper's Table 2 layout)."""
    splits = sorted({s for r in table["settings"].values() for s in r["final"]})
    head = ("| model | setting | 3D | RGB | RGB* | " + " | ".join(f"{s} {c.upper()}" for s in splits for c in COLUMNS)
            + " |")
    rows = [head, "|---|---|---|---|---|" + "---|" * (len(splits) * len(COLUMNS))]
    for name, r in table["settings"].items():
        marks = [("✓" if _uses(name, f) else "") for f in ("3D", "RGB", "RGB*")]
        cells = [SETTINGS[name]["row"], name, *marks]
        for s in splits:
            m = r["final"].get(s, {})
            cells += [f"{m[c]:.2f}" if c in ("tl", "ne") else f"{m[c]:.3f}" for c in COLUMNS] if m else ["-"] * 4
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _uses(name: str, feature: str) -> bool:
    """The paper's checkmarks: which features a row's navigator reads (RGB* = the distilled branch)."""
    setting = SETTINGS[name]
    if feature == "3D":
        return "f_sem" in setting["visual"].split("+")
    has_rgb = "rgb" in setting["visual"].split("+")
    return has_rgb and bool(setting.get("distill")) == (feature == "RGB*")


def plot(table: dict[str, Any], path: Path) -> None:
    """SR and SPL per setting and split as grouped bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(table["settings"])
    splits = sorted({s for r in table["settings"].values() for s in r["final"]})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100)
    width = 0.8 / max(1, len(splits))
    for ax, metric in zip(axes, ("sr", "spl"), strict=True):
        for j, s in enumerate(splits):
            vals = [table["settings"][n]["final"].get(s, {}).get(metric, 0.0) for n in names]
            ax.bar(np.arange(len(names)) + j * width, vals, width, label=s)
        ax.set_xticks(np.arange(len(names)) + width * (len(splits) - 1) / 2, names, fontsize=8)
        ax.set_title(metric.upper())
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
    fig.suptitle(f"navigator settings ({table['config']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
