"""The region-query study of docs/results.md: pretraining variants on the same held-out queries.

    python studies/region_query.py                 # every variant (cached ones are read back)
    python studies/region_query.py --only box-skip # one variant

Each variant is configs/study.yaml plus ``--set`` overrides, run through the pipeline (so each
is a cached, content-addressed pretrain unit; manifests go to <store>/study-manifests/<name>).
Writes docs/results/region_query.json and docs/results/region_query_*.png and prints a markdown
table: balanced accuracy on held-out scans' paper-style and matched queries, the F_sem-only path
where the head has one, and the baselines fitted on the same training viewpoints.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from common import engine, learned_labels, parser, print_kernel_note, run_stage, unit_seconds

#: variant -> (config, overrides); LEARNED in the overrides: the learned segmenter's labels
#: (configs/segmenter.yaml, exported; studies/common.learned_labels) instead of the mesh oracle's
LEARNED = "<learned labels>"
VARIANTS: dict[str, tuple[str, list[str]]] = {k: ("study.yaml", v) for k, v in {
    # the paper's head (one attention query over 16 tokens) and encoder widths, trained on paper queries
    "paper-head": ["pretrain.head.kind=attention", "pretrain.head.skip_stage=-1", "pretrain.dense_weight=0",
                   "pretrain.train_on=paper", "pretrain.encoder.widths=[16,32,64,64,128]", "pretrain.steps=400",
                   "pretrain.eval_every=100", "pretrain.baselines=false"],
    # configs/study.yaml as it is: noisy-OR pooling, the F_sem-only path weighted 0.25
    "box-skip": [],
    # the fair comparison (issue 18): the paper's head with box-skip's budget and data: the same
    # 3000 steps, encoder widths, batch, lr, augmentation and training queries (paper + matched);
    # only the dense per-cell loss, which needs the box head's decoded map, has no counterpart
    "paper-head-fair": ["pretrain.head.kind=attention", "pretrain.head.skip_stage=-1", "pretrain.dense_weight=0",
                        "pretrain.baselines=false"],
}.items()}
# issue 31, item 3: F_sem that carries the 1 m stage (configs/fold.yaml; its every answer is F_sem's)
VARIANTS["fold"] = ("fold.yaml", [])
# issue 31, item 1: the same on the learned segmenter's labels (queries and grids from them, as
# in the paper, where no ground truth exists)
VARIANTS["fold-learned"] = ("fold.yaml", [LEARNED])


def variant_engine(name: str, store: Path):
    """The engine of one variant (its manifests: <store>/study-manifests/<name>)."""
    config, overrides = VARIANTS[name]
    sets = [s for o in overrides for s in (learned_labels(store) if o == LEARNED else [o])]
    return engine(config, sets, store, store / "study-manifests" / name)


def against_the_oracle(store: Path) -> dict[str, dict]:
    """What of the true scene survives learned labels: the held-out viewpoints' mesh-oracle
    queries (those of the fold variant) answered by (a) the fold-learned encoder from the
    learned segmenter's grids (the paper's setting, scored against the truth) and (b) the
    oracle-trained fold encoder from those same learned grids (the segmenter's errors at test
    time only). Balanced accuracy, as the other rows."""
    import numpy as np
    from safetensors.torch import load_file

    from vln3d.models.configs import EncoderConfig, HeadConfig
    from vln3d.models.pretraining import RegionQueryModel, evaluate
    from vln3d.models.voxels import GRID_KEYS
    from vln3d.pipeline.read import outputs

    engines = {"learned": variant_engine("fold-learned", store), "oracle": variant_engine("fold", store)}
    val_scans = set(engines["oracle"].params["pretrain"].val_scans)
    vps = [p.id for p in engines["oracle"].partitions(engines["oracle"].pipeline.stage("voxelize"))
           if p.scan in val_scans]
    grids = {v: {k: np.asarray(a) for k, a in outputs(engines["learned"], f"voxelize@{v}").items() if k in GRID_KEYS}
             for v in vps}
    truth = {v: outputs(engines["oracle"], f"sample_queries@{v}") for v in vps}
    out = {}
    for trained, what in (("learned", "trained on learned labels, learned grids in"),
                          ("oracle", "trained on oracle labels, learned grids in")):
        unit = outputs(engines[trained], "pretrain@*")
        cfg = unit["config"]
        model = RegionQueryModel(EncoderConfig(**{k: tuple(v) if isinstance(v, list) else v
                                                  for k, v in cfg["encoder"].items()}), HeadConfig(**cfg["head"]))
        model.load_state_dict(load_file(str(unit["weights"])))
        out[what] = {kind: evaluate(model, [(grids[v], np.asarray(truth[v][kind]),
                                             np.asarray(truth[v][f"{kind}_labels"])) for v in vps])
                     for kind in ("paper", "matched")}
    return out


def run_variant(name: str, variant: tuple[str, list[str]], store: Path) -> dict:
    config, overrides = variant
    eng = variant_engine(name, store)
    metrics = run_stage(name, eng, "pretrain")
    out = {"overrides": overrides, "metrics": metrics, "unit_seconds": unit_seconds(eng, "pretrain")}
    return out if config == "study.yaml" else {"config": f"configs/{config}", **out}


def table(results: dict[str, dict]) -> str:
    rows = ["| variant | val paper bacc | val matched bacc | matched, F_sem only | train matched bacc |",
            "|---|---|---|---|---|"]
    for name, r in results.items():
        f = r["metrics"]["final"]
        fsem = f.get("val_matched_fsem", {}).get("bacc", "-")
        if r.get("config") == "configs/fold.yaml":  # no skip: every answer is F_sem's
            fsem = f"{f['val_matched']['bacc']:.3f}"
        rows.append(f"| {name} | {f['val_paper']['bacc']:.3f} | {f['val_matched']['bacc']:.3f} | {fsem} | "
                    f"{f['train_matched']['bacc']:.3f} |")
    for r in results.values():
        if "baselines" in r["metrics"]:
            b = r["metrics"]["baselines"]
            rows += ["", "| baseline (same held-out queries) | val paper bacc | val matched bacc |", "|---|---|---|"]
            for k in b["val_paper"]:
                rows.append(f"| {k} | {b['val_paper'][k]['bacc']:.3f} | {b['val_matched'][k]['bacc']:.3f} |")
            break
    return "\n".join(rows)


def curves_png(results: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), dpi=100)
    for ax, kind in zip(axes, ("paper", "matched"), strict=True):
        for name, r in results.items():
            ev = [c for c in r["metrics"]["curve"] if f"val_{kind}" in c]
            own = " (on its own learned-label queries)" if LEARNED in r.get("overrides", []) else ""
            ax.plot([c["step"] for c in ev], [c[f"val_{kind}"]["bacc"] for c in ev], marker="o", label=name + own)
            fs = [c for c in ev if f"val_{kind}_fsem" in c]
            if fs:
                ax.plot([c["step"] for c in fs], [c[f"val_{kind}_fsem"]["bacc"] for c in fs], marker=".", ls="--",
                        label=f"{name} (F_sem only)")
        base = next((r["metrics"]["baselines"][f"val_{kind}"] for r in results.values() if "baselines" in r["metrics"]),
                    None)
        for k, style in (("histogram_mlp", "-."), ("tile_32", ":"), ("tile_8", ":")):
            if base and k in base:
                ax.axhline(base[k]["bacc"], ls=style, color="0.4", lw=1)
                ax.text(ax.get_xlim()[0], base[k]["bacc"], f" {k}", va="bottom", fontsize=7, color="0.3")
        ax.axhline(0.5, color="0.7", lw=0.8)
        ax.set_title(f"held-out {kind} queries")
        ax.set_xlabel("pretraining step (batch of 4 viewpoints)")
        ax.set_ylabel("balanced accuracy")
        ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 0.0 if kind == "paper" else 0.1))
    fig.text(0.01, 0.01, "Region-query pretraining variants (python studies/region_query.py): balanced accuracy on the "
             "held-out scans' queries over the steps; grey lines: the baselines fitted on the training viewpoints "
             "(oracle-label queries). fold: every answer from F_sem alone (configs/fold.yaml).",
             fontsize=7.5, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--only", action="append", default=[], choices=sorted(VARIANTS))
    args = ap.parse_args(argv)
    print_kernel_note()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "region_query.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for name in args.only or list(VARIANTS):
        results[name] = run_variant(name, VARIANTS[name], args.store)
        path.write_text(json.dumps(results, indent=1) + "\n")
    if {"fold", "fold-learned"} <= set(args.only or VARIANTS):
        results["fold-learned"]["against_the_oracle"] = against_the_oracle(args.store)
        path.write_text(json.dumps(results, indent=1) + "\n")
        for what, r in results["fold-learned"]["against_the_oracle"].items():
            print(f"oracle's held-out queries, {what}: paper bacc {r['paper']['bacc']:.3f}, "
                  f"matched bacc {r['matched']['bacc']:.3f}")
    results = {k: results[k] for k in VARIANTS if k in results}
    curves_png(results, args.out / "region_query_curves.png")
    print(table(results))
    print(f"\nwrote {path} and {args.out / 'region_query_curves.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
