"""The paper's Table 2 with learned inputs (docs/results.md §6; issue 31, items 4 and 5).

    python studies/table2.py --seeds 0 1                 # every row, both seeds (cached units are read back)
    python studies/table2.py --seeds 0 --rows 3D         # one row of one seed

configs/table2.yaml through ``pipeline ablate``'s own function, once per training seed and per
labelling: ``learned`` (the learned segmenter's labels, the paper's setting) and, for the rows
given with ``--oracle-rows``, ``oracle`` (the mesh labels), both with the learned RGB backbone.
The learned models come from their cached units (studies/common.learned_segmenter,
studies/backbone.learned_backbone). Each row is compared with its comparison row on the same
instructions (exact McNemar, the SR difference and its 95 % interval), and the 3D-reading rows
with the no-vision run of studies/navigation.py (``no-vision, fold config``), where it has run.
Writes docs/results/table2.json and table2.png (SR per row with intervals, learned against oracle labels).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from backbone import learned_backbone
from common import ROOT, learned_segmenter, metrics, parser
from navigation import mcnemar, successes, variant_engine

from vln3d.config import apply_overrides, load_config
from vln3d.errors import Vln3dError
from vln3d.experiments.ablate import SETTINGS, ablate, setting_config, split_config
from vln3d.pipeline import Engine

#: (row, the row it is compared with, what the paper claims of the pair)
COMPARISONS = (("RGB", "3D", "3D > RGB"), ("RGB*", "RGB", "RGB* > RGB"), ("3D + RGB", "3D", "fusion helps"),
               ("3D + RGB*", "3D + RGB", "3D + RGB* > 3D + RGB"), ("3D + RGB*", "RGB*", "3D + RGB* > RGB*"),
               ("3D + RGB*†", "3D + RGB*", "row 6 > row 5"))
SPLITS = ("val_seen", "val_unseen")


def config_for(labels: str, seed: int, rows: list[str], store: Path):
    """configs/table2.yaml for one labelling and seed, its learned models filled in."""
    weights, _ = learned_backbone(store)
    sets = [f"rgb_extract.weights={weights}", f"train_navigator.seed={seed}",
            f"run.manifests={store / 'study-manifests' / f'table2-{labels}-seed{seed}'}",
            f"ablate.out={store / 'table2' / f'{labels}-seed{seed}'}", f"ablate.settings={json.dumps(rows)}"]
    sets += ([f"segment.model_dir={learned_segmenter(store)}"] if labels == "learned" else ["segment.segmenter=mesh"])
    return apply_overrides(load_config(str(ROOT / "configs" / "table2.yaml")), sets)


def row_engine(config, row: str, store: Path) -> Engine:
    """The engine of one row of an ablation config (its own manifests), as ablate builds it."""
    base, params = split_config(config)
    teacher = Path(params.out) / "3d.safetensors"
    return Engine.from_config(setting_config(base, row, params, teacher), store=str(store))


def row_successes(config, row: str, split: str, store: Path) -> dict[str, bool]:
    """instr_id -> success of a row's trajectories on ``split`` (row 6: its re-evaluation)."""
    eng = row_engine(config, row, store)
    if "evaluates" not in SETTINGS[row]:
        return successes(eng, split)
    from vln3d.data.r2r import load_split
    from vln3d.nav.metrics import GraphCache, evaluate, parse_submission
    from vln3d.pipeline.read import unit_record
    from vln3d.store.codecs import load_artifact

    _, rec = unit_record(eng, "evaluate_navigator@*")
    sub = parse_submission(load_artifact(eng.objects, rec["outputs"]["trajectories"])[split], split)
    _, per = evaluate(sub, load_split(eng.root / "r2r", split), GraphCache(eng.root / "connectivity"))
    return {iid: bool(s.sr) for iid, s in per.items()}


def sr_interval(sr: float, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of a success rate over ``n`` instructions."""
    import math

    z = 1.96
    centre = (sr + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(sr * (1 - sr) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def picture(doc: dict, path: Path, blind: dict[str, dict[str, float]] | None = None,
            oracle_3d: dict[str, dict[str, float]] | None = None) -> None:
    """SR per row (one panel per split): a dot per seed with its 95 % interval, learned labels
    and oracle labels side by side (``oracle_3d``: the navigation study's 3D run on oracle
    labels, drawn at row 1 when Table 2 has no oracle row), the no-vision run as a line;
    labelled, with a caption."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SPLITS), figsize=(13, 4.8), dpi=110, sharey=True)
    rows = list(SETTINGS)
    styles = {"learned": ("tab:red", -0.15, "learned labels (segmenter trained on the training scans)"),
              "oracle": ("tab:blue", 0.15, "mesh-oracle labels")}
    seeds = sorted({int(k.split(", ")[1].split()[1]) for k in doc["runs"]})
    for ax, split in zip(axes, SPLITS, strict=True):
        for labels, (colour, dx, label) in styles.items():
            shown = False
            for si, seed in enumerate(seeds):
                for x, row in enumerate(rows):
                    r = doc["runs"].get(f"{labels}, seed {seed}, {row}")
                    if r is None or split not in r["final"]:
                        continue
                    m = r["final"][split]
                    lo, hi = sr_interval(m["sr"], int(m["episodes"]))
                    ax.errorbar(x + dx + 0.08 * (si - (len(seeds) - 1) / 2), m["sr"],
                                yerr=[[m["sr"] - lo], [hi - m["sr"]]], fmt="o", color=colour, capsize=3,
                                markersize=5, label=None if shown else label)
                    shown = True
        if oracle_3d and split in oracle_3d and not any(k.startswith("oracle") for k in doc["runs"]):
            m = oracle_3d[split]
            lo, hi = sr_interval(m["sr"], int(m["episodes"]))
            ax.errorbar(styles["oracle"][1], m["sr"], yerr=[[m["sr"] - lo], [hi - m["sr"]]], fmt="s",
                        color=styles["oracle"][0], capsize=3, markersize=5,
                        label="mesh-oracle labels (configs/fold.yaml, navigation study)")
        if blind and split in blind:
            ax.axhline(blind[split]["sr"], color="0.3", ls="--", lw=1, label="no vision (same schedule)")
        ax.set_xticks(range(len(rows)), [f"{SETTINGS[r]['row']}: {r}" for r in rows], rotation=20, fontsize=8)
        ax.set_title(f"{split} ({'held-out scans' if split == 'val_unseen' else 'training scans, unseen paths'})",
                     fontsize=10)
        ax.set_xlabel("Table 2 row")
        ax.set_xlim(-0.5, len(rows) - 0.5)
        ax.set_ylim(0, 0.8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success rate (fraction, 95 % Wilson interval)")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.text(0.01, 0.01, "The paper's Table 2 on the study's synthetic scans, every input learned from the 8 training "
             "scans: F_sem from configs/fold.yaml's encoder, RGB from train_backbone's ResNet-18, labels from "
             "train_segmenter (red) or the mesh oracle (blue). One dot per training seed; "
             "python studies/table2.py.", fontsize=7.5, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--rows", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--oracle-rows", nargs="*", default=[], choices=list(SETTINGS),
                    help="also run these rows on the mesh oracle's labels")
    args = ap.parse_args(argv)
    path = args.out / "table2.json"
    doc = json.loads(path.read_text()) if path.exists() else {"runs": {}, "paired": {}}
    configs = {}
    for seed in args.seeds:
        for labels, rows in (("learned", args.rows), ("oracle", args.oracle_rows)):
            if not rows:
                continue
            cfg = config_for(labels, seed, rows, args.store)
            table = ablate(cfg, lambda c: Engine.from_config(c, store=str(args.store)))
            configs[(labels, seed)] = cfg
            for row, r in table["settings"].items():
                doc["runs"][f"{labels}, seed {seed}, {row}"] = {k: r[k] for k in ("final", "seconds", "curve")}
    # paired comparisons, where both rows ran now (their units are in this store)
    for (labels, seed), cfg in configs.items():
        ran = set(args.rows if labels == "learned" else args.oracle_rows)
        pairs = [(a, b, claim) for a, b, claim in COMPARISONS if a in ran and b in ran]
        if labels == "learned" and "3D" in ran and "3D" in args.oracle_rows:
            pairs.append(("3D", "3D (oracle labels)", "learned labels keep the 3D branch"))
        for a, b, claim in pairs:
            for split in SPLITS:
                sa = row_successes(cfg, a, split, args.store)
                sb = (row_successes(configs[("oracle", seed)], "3D", split, args.store) if b.endswith("(oracle labels)")
                      else row_successes(cfg, b, split, args.store))
                doc["paired"][f"{labels}, seed {seed}, {split}: {a} vs {b}"] = {"claim": claim, **mcnemar(sa, sb)}
        if "3D" in ran:  # against the navigation study's runs of the same scans, episodes and schedule
            nav_runs = (("no-vision, fold config", "no-vision", "3D > no vision"),
                        ("3D fold", "3D on oracle labels (navigation study)", "learned labels keep the 3D branch"))
            for variant, name, claim in nav_runs:
                if labels == "oracle" and variant == "3D fold":
                    continue
                try:
                    other = variant_engine(variant, seed, args.store)
                    doc[f"{name}, seed {seed}"] = metrics(other, "train_navigator")["final"]
                    for split in SPLITS:
                        doc["paired"][f"{labels}, seed {seed}, {split}: 3D vs {name}"] = {
                            "claim": claim, **mcnemar(row_successes(cfg, "3D", split, args.store),
                                                      successes(other, split))}
                except Vln3dError as e:  # not run yet: say which comparison is left out and why
                    print(f"comparison with {name} left out: {e}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    picture(doc, args.out / "table2.png", doc.get("no-vision, seed 0"),
            doc.get("3D on oracle labels (navigation study), seed 0"))
    for key, r in doc["runs"].items():
        cells = "  ".join(f"{s} SR {r['final'][s]['sr']:.3f} SPL {r['final'][s]['spl']:.3f}" for s in r["final"])
        print(f"{key}: {cells}  ({r['seconds'] / 60:.0f} min)")
    for key, m in doc["paired"].items():
        print(f"{key} [{m['claim']}]: {m['only_a']} / {m['only_b']}, p = {m['p_two_sided']}, "
              f"SR {m['sr_difference']:+.3f} [{m['ci95'][0]:+.3f}, {m['ci95'][1]:+.3f}]")
    print(f"\nwrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
