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

from common import ROOT, engine, metrics, parser, print_kernel_note, run_stage

#: variant -> (config, overrides)
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "3D": ("nav-synthetic.yaml", []),
    "no-vision": ("nav-synthetic.yaml", ["train_navigator.visual=none"]),
    # issue 31: F_sem with the 1 m stage folded in (configs/fold.yaml, item 3) on the mesh
    # oracle's labels; the no-vision run of that config is its paired baseline (the same run as
    # no-vision above, up to the F_sem it ignores). The learned labels' 3D run is Table 2's row 1
    # (studies/table2.py), which pairs with these.
    "3D fold": ("fold.yaml", []),
    "no-vision, fold config": ("fold.yaml", ["train_navigator.visual=none"]),
}
#: (a, b): a compared with b on the same instructions, where both have run
PAIRS = (("3D", "no-vision"), ("3D fold", "no-vision, fold config"), ("3D fold", "3D"))
SEEDS = (0, 1)


def slug(variant: str) -> str:
    return variant.replace(",", "").replace(" ", "-")


def variant_engine(variant: str, seed: int, store: Path):
    """The engine of one run (manifests <store>/study-manifests/nav-<variant>-seed<seed>)."""
    config, overrides = VARIANTS[variant]
    return engine(config, [*overrides, f"train_navigator.seed={seed}"], store,
                  store / "study-manifests" / f"nav-{slug(variant)}-seed{seed}")


def run_name(variant: str, seed: int) -> str:
    return f"synthetic {variant}, seed {seed}"


def run_variant(variant: str, seed: int, store: Path) -> dict:
    eng = variant_engine(variant, seed, store)
    config, overrides = VARIANTS[variant]
    return {"config": f"configs/{config}", "overrides": overrides, "seed": seed,
            "metrics": run_stage(run_name(variant, seed), eng, "train_navigator")}


def episode_scores(eng, split: str, stage: str = "train_navigator") -> dict:
    """instr_id -> Scores (vln3d.nav.metrics) of a unit's greedy trajectories on ``split``
    (``stage``: the per-all unit whose ``trajectories`` are read, e.g. evaluate_navigator)."""
    from vln3d.data.r2r import load_split
    from vln3d.nav.metrics import GraphCache, evaluate, parse_submission
    from vln3d.pipeline.read import unit_record
    from vln3d.store.codecs import load_artifact

    _, rec = unit_record(eng, f"{stage}@*")
    sub = parse_submission(load_artifact(eng.objects, rec["outputs"]["trajectories"])[split], split)
    _, per = evaluate(sub, load_split(eng.root / "r2r", split), GraphCache(eng.root / "connectivity"))
    return per


def successes(eng, split: str) -> dict[str, bool]:
    """instr_id -> success (< 3 m) of the unit's greedy trajectories on ``split``."""
    return {iid: bool(s.sr) for iid, s in episode_scores(eng, split).items()}


def paired_difference(a: dict[str, float], b: dict[str, float]) -> tuple[float, float, float]:
    """The mean of a - b over the same instructions and its 95 % interval (normal, from the
    paired differences): (mean, low, high), rounded to 4 places."""
    if a.keys() != b.keys():
        raise ValueError(f"the runs scored different instructions ({len(a.keys() ^ b.keys())} not in both, "
                         f"e.g. {sorted(a.keys() ^ b.keys())[0]}): they cannot be paired")
    d = [float(a[i]) - float(b[i]) for i in a]
    n = len(d)
    mean = sum(d) / n if n else 0.0
    half = 1.96 * math.sqrt(sum((x - mean) ** 2 for x in d) / (n - 1) / n) if n > 1 else float("nan")
    return round(mean, 4), round(mean - half, 4), round(mean + half, 4)


def mcnemar(a: dict[str, bool], b: dict[str, bool]) -> dict[str, float]:
    """Paired comparison on the same instructions: a-only and b-only successes, exact two-sided
    p, and the SR difference a - b with its 95 % interval (normal, from the paired differences)."""
    mean, lo, hi = paired_difference(a, b)
    only_a = sum(a[i] and not b[i] for i in a)
    only_b = sum(b[i] and not a[i] for i in a)
    return {**exact_test(only_a, only_b), "instructions": len(a), "sr_difference": mean, "ci95": [lo, hi]}


def exact_test(only_a: int, only_b: int) -> dict[str, float]:
    """Exact two-sided McNemar p from the two discordant counts."""
    n, k = only_a + only_b, min(only_a, only_b)
    p = min(1.0, 2 * sum(math.comb(n, j) for j in range(k + 1)) / 2**n) if n else 1.0
    return {"only_a": only_a, "only_b": only_b, "p_two_sided": float(f"{p:.3g}")}


def pooled(per_seed: list[dict[str, float]]) -> dict[str, float]:
    """McNemar on the discordant counts summed over seeds (approximate: one instruction appears
    once per seed, so the pairs are not all independent)."""
    return exact_test(sum(m["only_a"] for m in per_seed), sum(m["only_b"] for m in per_seed))


def means(results: dict[str, dict], seeds: tuple[int, ...]) -> str:
    """Mean (min-max) over seeds of SR, SPL and NE per variant and split, as markdown rows."""
    rows = ["| run | split | seeds | NE (m) | SR | SPL |", "|---|---|---|---|---|---|"]
    for variant in VARIANTS:
        if not all(run_name(variant, s) in results for s in seeds):
            continue
        finals = [results[run_name(variant, s)]["metrics"]["final"] for s in seeds]
        for split in finals[0]:
            cells = []
            for key, fmt in (("ne", ".2f"), ("sr", ".3f"), ("spl", ".3f")):
                v = [f[split][key] for f in finals]
                cells.append(f"{sum(v) / len(v):{fmt}} ({min(v):{fmt}}-{max(v):{fmt}})")
            rows.append(f"| {variant} | {split} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


#: the whole-split evaluations a run's late mean averages (one every ``eval_every`` iterations, the
#: last at the final weights): held-out SR moves 5-9 points between evaluations, so a difference
#: of final weights is also read against the difference of these means (here and in table2.py)
LATE = 5


def late_entries(curve: list[dict], split: str, last: int = LATE) -> list[dict]:
    """A run's last ``last`` curve entries that evaluated ``split`` whole (fewer if it has fewer)."""
    return [c for c in curve if f"{split}_sr" in c][-last:]


def late_sr(curve: list[dict], split: str, last: int = LATE) -> float | None:
    """SR on ``split`` averaged over a run's last ``last`` whole-split evaluations (None if it has none)."""
    ev = late_entries(curve, split, last)
    return round(sum(c[f"{split}_sr"] for c in ev) / len(ev), 4) if ev else None


def late_means(results: dict[str, dict], last: int = LATE) -> str:
    """SR on each split averaged over each run's last ``last`` evaluations (whole splits): how
    much of a gap is the luck of the final checkpoint, as markdown rows."""
    rows = [f"| run | split | SR, mean of the last {last} evaluations (iterations) |", "|---|---|---|"]
    for name, r in results.items():
        for split in r["metrics"]["final"]:
            ev = late_entries(r["metrics"]["curve"], split, last)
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
    """SR against iteration: one panel per synthetic split with every synthetic run on it (a
    colour per variant, a line style per seed), and one panel per other run."""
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
            style = dict(linestyle=("-", "--", ":")[r.get("seed", 0) % 3], marker="o", markersize=3)
            variant = name.removeprefix("synthetic ").rsplit(", seed", 1)[0]
            if variant in VARIANTS:
                style["color"] = f"C{list(VARIANTS).index(variant)}"
            for split in line_splits:
                ev = [c for c in r["metrics"]["curve"] if f"{split}_sr" in c]
                label = name.removeprefix("synthetic ") if name in synth else f"{split} SR"
                ax.plot([c["iteration"] for c in ev], [c[f"{split}_sr"] for c in ev], label=label, **style)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("iteration")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 0.6)
        ax.legend(fontsize=7)
    fig.text(0.01, 0.01, "Greedy SR on each whole split over training (python studies/navigation.py): one colour per "
             "variant, solid seed 0, dashed seed 1, dotted seed 2; synthetic val_unseen is the two held-out scans.",
             fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--real", action="store_true", help="include the real-R2R no-vision run (must have run)")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="training seeds (default: %(default)s)")
    ap.add_argument("--only", action="append", default=[], choices=list(VARIANTS),
                    help="run these variants (default: all); the JSON keeps the others' recorded results")
    args = ap.parse_args(argv)
    print_kernel_note()
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = tuple(dict.fromkeys(args.seeds))
    chosen = args.only or list(VARIANTS)
    path = args.out / "navigation.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for s in seeds:
        for v in chosen:
            results[run_name(v, s)] = run_variant(v, s, args.store)
    if args.real:
        real = engine("r2r-blind.yaml", [], args.store, ROOT / "manifests" / "r2r-blind")
        results["real R2R no-vision"] = {"config": "configs/r2r-blind.yaml",
                                         "metrics": metrics(real, "train_navigator")}
    runs = {k: v for k, v in results.items() if "metrics" in v}
    curves_png(runs, args.out / "navigation_curves.png")
    for a, b in PAIRS:  # paired on the same instructions, where both were run now (their units are here)
        if a not in chosen or b not in chosen:
            continue
        paired: dict[str, dict] = {}
        for split in runs[run_name(a, seeds[0])]["metrics"]["final"]:
            per_seed = [mcnemar(successes(variant_engine(a, s, args.store), split),
                                successes(variant_engine(b, s, args.store), split)) for s in seeds]
            paired[split] = {**{f"seed {s}": m for s, m in zip(seeds, per_seed, strict=True)},
                             **({"pooled over seeds": pooled(per_seed)} if len(seeds) > 1 else {})}
        results[f"paired success, {a} vs {b} (McNemar)"] = {"a": a, "b": b, **paired}
    path.write_text(json.dumps(results, separators=(",", ":")) + "\n")
    print(table(runs))
    print()
    print(means(results, seeds))
    print()
    print(late_means({k: v for k, v in runs.items() if k.startswith("synthetic")}))
    print()
    for key, by in results.items():
        if not key.startswith("paired success") or "a" not in by:
            continue
        for split, per in by.items():
            if split in ("a", "b"):
                continue
            for what, m in per.items():
                ci = f", SR {m['sr_difference']:+.3f} [{m['ci95'][0]:+.3f}, {m['ci95'][1]:+.3f}]" if "ci95" in m else ""
                print(f"{split}, {what}: {by['a']} alone succeeds on {m['only_a']}, {by['b']} alone on "
                      f"{m['only_b']} (exact McNemar p = {m['p_two_sided']}{ci})")
    print(f"\nwrote {path} and {args.out / 'navigation_curves.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
