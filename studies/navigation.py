"""The navigation results of docs/results.md.

    python studies/navigation.py            # synthetic: 3D features vs the no-vision ablation
    python studies/navigation.py --real     # also read back the real-R2R no-vision run

Synthetic: configs/nav-synthetic.yaml twice per training seed (visual f_sem and none), same seed
and schedule within a pair, through the pipeline (cached; manifests under
<store>/study-manifests/nav-*). Each pair is compared on the same instructions (exact McNemar
test), and the discordant counts are also pooled over the seeds. Real: the
train_navigator unit of ``pipeline run --config configs/r2r-blind.yaml`` (manifests/r2r-blind),
which this script does not start (about an hour on 2 CPU cores). Writes docs/results/navigation.json
and docs/results/navigation_curves.png and prints a markdown table.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from common import ROOT, engine, metrics, parser, run_stage

VARIANTS = {"3D": [], "no-vision": ["train_navigator.visual=none"]}
SEEDS = (0, 1)


def variant_engine(variant: str, seed: int, store: Path):
    """The engine of one run (manifests <store>/study-manifests/nav-<variant>-seed<seed>)."""
    overrides = [*VARIANTS[variant], f"train_navigator.seed={seed}"]
    return engine("nav-synthetic.yaml", overrides, store, store / "study-manifests" / f"nav-{variant}-seed{seed}")


def run_name(variant: str, seed: int) -> str:
    return f"synthetic {variant}, seed {seed}"


def run_variant(variant: str, seed: int, store: Path) -> dict:
    eng = variant_engine(variant, seed, store)
    return {"overrides": VARIANTS[variant], "seed": seed,
            "metrics": run_stage(run_name(variant, seed), eng, "train_navigator")}


def successes(eng, split: str) -> dict[str, bool]:
    """instr_id -> success (< 3 m) of the unit's greedy trajectories on ``split``."""
    from vln3d.data.r2r import load_split
    from vln3d.nav.metrics import GraphCache, evaluate, parse_submission
    from vln3d.pipeline.read import unit_record
    from vln3d.store.codecs import load_artifact

    _, rec = unit_record(eng, "train_navigator@*")
    sub = parse_submission(load_artifact(eng.objects, rec["outputs"]["trajectories"])[split], split)
    _, per = evaluate(sub, load_split(eng.root / "r2r", split), GraphCache(eng.root / "connectivity"))
    return {iid: bool(s.sr) for iid, s in per.items()}


def mcnemar(a: dict[str, bool], b: dict[str, bool]) -> dict[str, float]:
    """Paired comparison on the same instructions: a-only and b-only successes, exact two-sided p."""
    if a.keys() != b.keys():
        raise ValueError(f"the runs scored different instructions ({len(a.keys() ^ b.keys())} not in both, "
                         f"e.g. {sorted(a.keys() ^ b.keys())[0]}): they cannot be paired")
    return exact_test(sum(a[i] and not b[i] for i in a), sum(b[i] and not a[i] for i in a))


def exact_test(only_a: int, only_b: int) -> dict[str, float]:
    """Exact two-sided McNemar p from the two discordant counts."""
    n, k = only_a + only_b, min(only_a, only_b)
    p = min(1.0, 2 * sum(math.comb(n, j) for j in range(k + 1)) / 2**n) if n else 1.0
    return {"only_3d": only_a, "only_no_vision": only_b, "p_two_sided": float(f"{p:.3g}")}


def pooled(per_seed: list[dict[str, float]]) -> dict[str, float]:
    """McNemar on the discordant counts summed over seeds (approximate: one instruction appears
    once per seed, so the pairs are not all independent)."""
    return exact_test(sum(m["only_3d"] for m in per_seed), sum(m["only_no_vision"] for m in per_seed))


def means(results: dict[str, dict], seeds: tuple[int, ...]) -> str:
    """Mean (min-max) over seeds of SR, SPL and NE per variant and split, as markdown rows."""
    rows = ["| run | split | seeds | NE (m) | SR | SPL |", "|---|---|---|---|---|---|"]
    for variant in VARIANTS:
        finals = [results[run_name(variant, s)]["metrics"]["final"] for s in seeds]
        for split in finals[0]:
            cells = []
            for key, fmt in (("ne", ".2f"), ("sr", ".3f"), ("spl", ".3f")):
                v = [f[split][key] for f in finals]
                cells.append(f"{sum(v) / len(v):{fmt}} ({min(v):{fmt}}-{max(v):{fmt}})")
            rows.append(f"| {variant} | {split} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def late_means(results: dict[str, dict], last: int = 5) -> str:
    """SR on each split averaged over each run's last ``last`` evaluations (whole splits): how
    much of a gap is the luck of the final checkpoint, as markdown rows."""
    rows = [f"| run | split | SR, mean of the last {last} evaluations (iterations) |", "|---|---|---|"]
    for name, r in results.items():
        for split in r["metrics"]["final"]:
            ev = [c for c in r["metrics"]["curve"] if f"{split}_sr" in c][-last:]
            if not ev:
                rows.append(f"| {name} | {split} | no evaluations (schedule.eval_every 0) |")
                continue
            mean = sum(c[f"{split}_sr"] for c in ev) / len(ev)
            rows.append(f"| {name} | {split} | {mean:.3f} ({ev[0]['iteration']}-{ev[-1]['iteration']}) |")
    return "\n".join(rows)


def table(results: dict[str, dict]) -> str:
    rows = ["| run | split | instructions | NE (m) | SR | OSR | SPL | TL (m) | nDTW |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        for split, m in r["metrics"]["final"].items():
            rows.append(f"| {name} | {split} | {int(m['episodes'])} | {m['ne']:.2f} | {m['sr']:.3f} | {m['osr']:.3f} | "
                        f"{m['spl']:.3f} | {m['tl']:.2f} | {m['ndtw']:.3f} |")
    return "\n".join(rows)


def curves_png(results: dict[str, dict], path: Path) -> None:
    """SR against iteration: one panel per synthetic split with every synthetic run on it (3D
    solid, no-vision dashed, a colour per seed), and one panel per other run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    synth = {k: v for k, v in results.items() if k.startswith("synthetic")}
    others = {k: v for k, v in results.items() if k not in synth}
    splits = list(next(iter(synth.values()))["metrics"]["final"]) if synth else []
    panels = [(f"synthetic, {split}", {k: [split] for k in synth}) for split in splits]
    panels += [(name, {name: list(r["metrics"]["final"])}) for name, r in others.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4), dpi=100, squeeze=False)
    for ax, (title, lines) in zip(axes[0], panels, strict=True):
        for name, line_splits in lines.items():
            r = results[name]
            style = dict(linestyle="--" if "no-vision" in name else "-", marker="o", markersize=3)
            if "seed" in r:
                style["color"] = f"C{r['seed']}"
            for split in line_splits:
                ev = [c for c in r["metrics"]["curve"] if f"{split}_sr" in c]
                label = name.removeprefix("synthetic ") if name in synth else f"{split} SR"
                ax.plot([c["iteration"] for c in ev], [c[f"{split}_sr"] for c in ev], label=label, **style)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("iteration")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 0.6)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--real", action="store_true", help="include the real-R2R no-vision run (must have run)")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="training seeds (default: %(default)s)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = tuple(dict.fromkeys(args.seeds))
    results = {run_name(v, s): run_variant(v, s, args.store) for s in seeds for v in VARIANTS}
    splits = list(results[run_name("3D", seeds[0])]["metrics"]["final"])
    paired: dict[str, dict] = {}
    for split in splits:
        per_seed = [mcnemar(successes(variant_engine("3D", s, args.store), split),
                            successes(variant_engine("no-vision", s, args.store), split)) for s in seeds]
        paired[split] = {**{f"seed {s}": m for s, m in zip(seeds, per_seed, strict=True)},
                         "pooled over seeds": pooled(per_seed)}
    if args.real:
        real = engine("r2r-blind.yaml", [], args.store, ROOT / "manifests" / "r2r-blind")
        results["real R2R no-vision"] = {"config": "configs/r2r-blind.yaml",
                                         "metrics": metrics(real, "train_navigator")}
    curves_png(results, args.out / "navigation_curves.png")
    results["paired success, 3D vs no-vision (McNemar)"] = paired
    (args.out / "navigation.json").write_text(json.dumps(results, separators=(",", ":")) + "\n")
    print(table({k: v for k, v in results.items() if "metrics" in v}))
    print()
    print(means(results, seeds))
    print()
    print(late_means({k: v for k, v in results.items() if k.startswith("synthetic")}))
    print()
    for split, by in paired.items():
        for what, m in by.items():
            print(f"{split}, {what}: 3D alone succeeds on {m['only_3d']}, no-vision alone on "
                  f"{m['only_no_vision']} (exact McNemar p = {m['p_two_sided']})")
    print(f"\nwrote {args.out / 'navigation.json'} and {args.out / 'navigation_curves.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
