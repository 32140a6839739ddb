"""The paper's Table 2 with learned inputs (docs/results.md §6; issue 31, items 4 and 5).

    python studies/table2.py --seeds 0 1                 # every row, both seeds (cached units are read back)
    python studies/table2.py --seeds 0 --rows 3D         # one row of one seed
    python studies/table2.py --seeds 2 --rows --oracle-rows 3D "RGB*"   # rows 1 and 3 on the mesh labels only
    python studies/table2.py --redraw                    # the files again from what they record, nothing run

configs/table2.yaml through ``pipeline ablate``'s own function, once per training seed and per
labelling: ``learned`` (the learned segmenter's labels, the paper's setting) and, for the rows
given with ``--oracle-rows``, ``oracle`` (the mesh labels), both with the learned RGB backbone.
The learned models come from their cached units (studies/common.learned_segmenter,
studies/backbone.learned_backbone). Each row is compared with its comparison row on the same
instructions (exact McNemar, the SR difference and its 95 % interval), each row on learned labels
with the same row on the oracle's (where both ran; a row that reads no labels, row 2 and the
controls ``RGB long`` and ``no vision``, is one run for both labellings), and row 1 with its
no-vision baseline (``--rows ... "no vision"``, in the default: row 1's config, labels, upstream
units, seed and schedule with ``train_navigator.visual: none``; where a seed has none recorded,
the navigation study's ``no-vision, fold config`` run, if it is in this store), and row 3 with
``"RGB long"`` (in the default: row 2 trained ``ablate.distill_iterations`` longer, as many updates
as row 3, so that RGB* against RGB is not also 400 updates against none).
Writes docs/results/table2.json, table2.md (its tables, studies/table2_md.py), table2.png (SR per
row with intervals, learned against oracle labels) and table2_outcomes.json: every run's
per-instruction outcomes (studies/outcomes.py), so that the paired tests are computed from what is
committed, whichever runs are in this store.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import outcomes
import table2_md
from backbone import learned_backbone
from common import ROOT, engine, learned_segmenter, metrics, parser, print_kernel_note, run_stage, unit_seconds
from navigation import LATE, episode_scores, late_entries, late_sr, pooled, variant_engine

from vln3d.config import apply_overrides, build, load_config
from vln3d.errors import Vln3dError
from vln3d.experiments.ablate import SETTINGS, ablate, evaluations, setting_config, split_config
from vln3d.nav.configs import Schedule
from vln3d.pipeline import Engine

SPLITS = ("val_seen", "val_unseen")
#: the no-vision baseline of row 1: its config, upstream and schedule with ``visual: none``
BLIND = "no vision"
#: row 2 trained for as many updates as row 3 (``distill_iterations`` more): RGB* against RGB
#: with its extra updates taken out
LONG = "RGB long"
LONG_LABEL = "control: row 2 trained for as many updates as row 3"
#: toward the issue's +10 goal (3D over no vision on the held-out scans): row 1 and its no-vision
#: baseline, both with the navigator's dropout at 0.5 (0.1 in every row), the usual R2R remedy
#: for an agent that memorises its training houses (EnvDrop's 0.5); not run by default
DROP, BLIND_DROP = "3D, dropout 0.5", "no vision, dropout 0.5"
#: (row, the row it is compared with, what the paper claims of the pair)
COMPARISONS = (("RGB", "3D", "3D > RGB"), ("RGB*", "RGB", "RGB* > RGB"), ("3D + RGB", "3D", "fusion helps"),
               ("3D + RGB", "RGB", "fusion helps"),
               ("3D + RGB*", "3D + RGB", "3D + RGB* > 3D + RGB"), ("3D + RGB*", "RGB*", "3D + RGB* > RGB*"),
               ("3D + RGB*†", "3D + RGB*", "row 6 > row 5"),
               ("RGB*", LONG, "RGB* > RGB at equal updates"), (LONG, "RGB", "more updates help RGB"),
               (DROP, BLIND_DROP, "3D > no vision, both at dropout 0.5"), (DROP, "3D", "dropout 0.5 helps 3D"),
               (BLIND_DROP, BLIND, "dropout 0.5 helps no vision"))
#: the navigation study's runs of the same scans, episodes and schedule: (variant, name here, claim)
NAV_RUNS = (("no-vision, fold config", "no-vision", "3D > no vision"),
            ("3D fold", "3D on oracle labels (navigation study)", "learned labels keep the 3D branch"))
#: the name of the navigation study's oracle-label row 1 here (its runs are "<this>, seed <n>")
ORACLE_NAV = NAV_RUNS[1][1]
#: the rows and controls that read no labels (no F_sem, no teacher): one run serves both labellings
NO_LABELS = ("RGB", LONG, BLIND)
#: what pairing a row on learned labels with the same row on the oracle's asks (``--oracle-rows``)
ORACLE_CLAIM = "learned labels cost the row nothing"
ORACLE_CLAIMS = {"3D": NAV_RUNS[1][2]}


def run_key(name: str) -> tuple[str, int, str]:
    """``"<labels>, seed <n>, <rest>"`` (a run, or a comparison's tag with its split) as
    (labels, seed, rest)."""
    labels, _, tail = name.partition(", seed ")
    seed, _, rest = tail.partition(", ")
    if not seed.isdigit():
        raise ValueError(f"{name!r} is not a run name ('<labels>, seed <n>, <row>')")
    return labels, int(seed), rest


def run_order(name: str) -> tuple[str, int, int]:
    """Where a run goes in a table: by labelling, seed, then Table 2's rows and the controls in order
    (the navigation study's runs, named ``<name>, seed <n>``, after their labelling's)."""
    labels, seed, rest = run_key(name)
    rows = [*SETTINGS, *CONTROLS]
    return labels, seed, rows.index(rest) if rest in rows else len(rows)


def load_table(path: Path) -> dict:
    """The table written before at ``path`` (an empty one if there is none); ValueError naming the
    file if it is not JSON, not a table, or holds a run whose name is not one."""
    doc = outcomes.read_json(path, {"runs": {}, "paired": {}})
    if not (isinstance(doc, dict) and all(isinstance(doc.get(k), dict) for k in ("runs", "paired"))):
        raise ValueError(f"{path}: not a Table 2 document (an object with 'runs' and 'paired' objects)")
    for name in doc["runs"]:
        try:
            run_key(name)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    return doc


def seeds_of(doc: dict) -> list[int]:
    """The training seeds of a table's runs."""
    return sorted({run_key(k)[1] for k in doc["runs"]})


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


def _no_vision(row_cfg, params) -> list[str]:
    """``no vision``: row 1 reading no visual features."""
    return ["train_navigator.visual=none"]


def _as_many_updates_as_row_3(row_cfg, params) -> list[str]:
    """``RGB long``: row 2 trained ``distill_iterations`` longer (row 3 distils, then trains as long)."""
    where = f"{row_cfg.source}: train_navigator.schedule"
    schedule = build(Schedule, row_cfg.sections.get("train_navigator", {}).get("schedule", {}), where)
    return [f"train_navigator.schedule.iterations={schedule.iterations + params.distill_iterations}"]


def _dropout(row_cfg, params) -> list[str]:
    """``3D, dropout 0.5``: row 1 with the navigator's dropout at 0.5."""
    return ["train_navigator.model.dropout=0.5"]


def _no_vision_dropout(row_cfg, params) -> list[str]:
    """``no vision, dropout 0.5``: the no-vision baseline with the navigator's dropout at 0.5."""
    return [*_no_vision(row_cfg, params), *_dropout(row_cfg, params)]


#: the controls: name -> (the row whose config it varies, its manifests folder beside the rows',
#: what it changes: (row config, ablate params) -> overrides)
CONTROLS = {BLIND: ("3D", "no-vision", _no_vision), LONG: ("RGB", "rgb-long", _as_many_updates_as_row_3),
            DROP: ("3D", "3d-dropout", _dropout), BLIND_DROP: ("3D", "no-vision-dropout", _no_vision_dropout)}
#: the controls a plain run trains (the dropout pair is asked for by name)
DEFAULT_CONTROLS = (BLIND, LONG)


def control_engine(config, name: str, store: Path) -> Engine:
    """A control's engine (CONTROLS): its row's config with what the control changes and its own
    manifests, on the same labels, upstream units and seed (``no vision`` reads no F_sem; its unit
    still hangs off row 1's upstream)."""
    base, params = split_config(config)
    row, folder, change = CONTROLS[name]
    row_cfg = setting_config(base, row, params, Path(params.out) / "3d.safetensors")
    sets = [*change(row_cfg, params), f"run.manifests={Path(base.run.manifests) / folder}"]
    return Engine.from_config(apply_overrides(row_cfg, sets), store=str(store))


def control_run(config, name: str, store: Path) -> tuple[dict, dict[str, dict]]:
    """Train (or read back) a control: its table entry and split -> its scores."""
    eng = control_engine(config, name, store)
    m = run_stage(name, eng, "train_navigator")
    entry = {"final": m["final"], "seconds": unit_seconds(eng, "train_navigator"), "curve": evaluations(m["curve"])}
    return entry, {split: episode_scores(eng, split) for split in SPLITS}


def row_scores(config, row: str, store: Path) -> dict[str, dict]:
    """split -> instr_id -> Scores of a row's trajectories (row 6: its re-evaluation)."""
    stage = "evaluate_navigator" if "evaluates" in SETTINGS[row] else "train_navigator"
    eng = row_engine(config, row, store)
    return {split: episode_scores(eng, split, stage) for split in SPLITS}


def pairs(outs: outcomes.Doc) -> dict[str, dict]:
    """Every paired comparison whose two runs have recorded outcomes: each row against its
    comparison row (same labels and seed; a row that reads no labels, row 2, against both
    labellings' comparison row), row 1 (either labelling) against the no-vision run,
    each row on learned labels against the same row on the oracle's labels (row 1: Table 2's,
    else the navigation study's), and the navigation study's oracle-label row 1 against row 1's
    own no-vision run."""
    got = {}
    for run in outs["runs"]:
        if run.partition(", seed ")[0] not in ("learned", "oracle"):  # the navigation study's runs
            continue
        labels, seed, row = run_key(run)
        tag = f"{labels}, seed {seed}"
        # a comparison row that reads no labels is the same run for both labellings: the learned one's
        against = [(tag, b, f"{'learned' if b in NO_LABELS else labels}, seed {seed}, {b}", claim)
                   for a, b, claim in COMPARISONS if a == row]
        if row in NO_LABELS:  # such a row (then learned) against an oracle-label comparison row too
            against += [(f"oracle, seed {seed}", b, f"oracle, seed {seed}, {b}", claim)
                        for a, b, claim in COMPARISONS if a == row and b not in NO_LABELS]
        if row == "3D":
            own = f"learned, seed {seed}, {BLIND}"  # the baseline on row 1's own config, else the navigation study's
            against.append((tag, BLIND, own, "3D > no vision") if own in outs["runs"]
                           else (tag, "no-vision", f"no-vision, seed {seed}", "3D > no vision"))
        oracle = f"oracle, seed {seed}, {row}"
        if labels == "learned" and oracle in outs["runs"]:  # the same row on the mesh oracle's labels
            against.append((tag, f"{row} (oracle labels)", oracle, ORACLE_CLAIMS.get(row, ORACLE_CLAIM)))
        if labels == "learned" and row == "3D":  # and with the navigation study's row 1 on the oracle's labels
            against.append((tag, ORACLE_NAV, f"{ORACLE_NAV}, seed {seed}", ORACLE_CLAIMS[row]))
        for where, name, other, claim in against:
            for split in SPLITS:
                if outcomes.has(outs, run, split) and outcomes.has(outs, other, split):
                    got[f"{where}, {split}: {row} vs {name}"] = {"claim": claim, "runs": [run, other],
                                                                  **outcomes.paired(outs, run, other, split)}
    for run in outs["runs"]:  # the navigation study's oracle-label 3D run against row 1's own no-vision run
        seed = run.removeprefix(f"{ORACLE_NAV}, seed ")
        blind = f"learned, seed {seed}, {BLIND}"
        for split in SPLITS if seed.isdigit() else ():
            if outcomes.has(outs, run, split) and outcomes.has(outs, blind, split):
                got[f"learned, seed {seed}, {split}: {ORACLE_NAV} vs {BLIND}"] = {
                    "claim": "3D > no vision, oracle labels", "runs": [run, blind],
                    **outcomes.paired(outs, run, blind, split)}
    return got


def late_evaluations(curve: list[dict], split: str, last: int = LATE) -> list[float]:
    """SR on ``split`` at a run's last ``last`` whole-split evaluations (navigation.late_entries)."""
    return [c[f"{split}_sr"] for c in late_entries(curve, split, last)]


def curves_of(doc: dict) -> dict[str, list[dict]]:
    """run -> its recorded evaluations: Table 2's runs (a run recorded without a curve has none)
    and the navigation study's runs read from this store (``nav_curves``)."""
    return {**{k: r.get("curve", []) for k, r in doc["runs"].items()}, **doc.get("nav_curves", {})}


def with_late(paired: dict[str, dict], curves: dict[str, list[dict]]) -> dict[str, dict]:
    """``paired`` with each comparison's ``late_sr_difference`` (the difference of its two runs'
    :func:`late_sr`) and ``late_sr_range`` (the least and greatest difference between their
    evaluations matched from the last), where both runs' curves are known (``curves``: run -> its
    evaluations) and have as many late evaluations."""
    got = {}
    for key, m in paired.items():
        split = key.partition(": ")[0].rpartition(", ")[2]
        ev = [late_evaluations(curves[r], split) if r in curves else [] for r in m.get("runs", ())]
        m = {k: v for k, v in m.items() if k not in ("late_sr_difference", "late_sr_range")}
        if len(ev) == 2 and ev[0] and len(ev[0]) == len(ev[1]):
            diffs = [a - b for a, b in zip(*ev, strict=True)]
            m["late_sr_difference"] = round(sum(diffs) / len(diffs), 4)
            m["late_sr_range"] = [round(min(diffs), 4), round(max(diffs), 4)]
        got[key] = m
    return got


def over_seeds(paired: dict[str, dict]) -> dict[str, dict]:
    """Each comparison recorded for two seeds or more: its SR difference per seed and their mean,
    and McNemar on the discordant counts summed over the seeds (navigation.pooled: approximate,
    the same instruction is counted once per seed)."""
    groups: dict[str, dict[int, dict]] = {}
    for key, m in paired.items():
        tag, _, what = key.partition(": ")
        labels, seed, split = run_key(tag)
        groups.setdefault(f"{labels}, {split}: {what}", {})[seed] = m
    got = {}
    for key, per in sorted(groups.items()):
        if len(per) < 2:
            continue
        seeds = sorted(per)
        diffs = [per[s]["sr_difference"] for s in seeds]
        got[key] = {"claim": per[seeds[0]]["claim"], "seeds": seeds, "sr_difference": diffs,
                    "mean_sr_difference": round(sum(diffs) / len(diffs), 4),
                    "p_two_sided": [per[s]["p_two_sided"] for s in seeds],
                    "pooled": pooled([per[s] for s in seeds])}
        late = [per[s].get("late_sr_difference") for s in seeds]
        if None not in late:
            got[key]["mean_late_sr_difference"] = round(sum(late) / len(late), 4)
    return got


def upstream_seconds(config, labels: str, row: str, store: Path) -> dict[str, float]:
    """CPU seconds of the per-all units every row is built on, from their run records (so a cached
    rerun reports the same): the segmenter (learned labels), the backbone and F_sem's encoder (as
    recorded in the manifests of ``row``, a row that has run)."""
    seg = engine("segmenter.yaml", [], store, ROOT / "manifests" / "segmenter")
    stages = ("train_segmenter", "train_backbone") if labels == "learned" else ("train_backbone",)
    got = {stage: unit_seconds(seg, stage) for stage in stages}
    return {**got, "pretrain": unit_seconds(row_engine(config, row, store), "pretrain")}


def sr_interval(sr: float, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of a success rate over ``n`` instructions."""
    import math

    z = 1.96
    centre = (sr + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(sr * (1 - sr) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def baselines(doc: dict) -> tuple[dict[str, dict[str, dict[str, float]]], dict[str, dict[str, float]]]:
    """The no-vision runs the picture draws: legend label -> split -> final metrics, and label ->
    split -> :func:`late_sr` (row 1's own no-vision run of each seed; else the navigation study's
    seed 0, final only)."""
    blind: dict[str, dict[str, dict[str, float]]] = {}
    late: dict[str, dict[str, float]] = {}
    for seed in seeds_of(doc):
        run = doc["runs"].get(f"learned, seed {seed}, {BLIND}")
        if run is not None:
            label = f"no vision (row 1 with visual: none, seed {seed})"
            blind[label] = run["final"]
            late[label] = {split: v for split in SPLITS if (v := late_sr(run.get("curve", []), split)) is not None}
    if not blind and "no-vision, seed 0" in doc:
        blind = {"no vision (navigation study, seed 0)": doc["no-vision, seed 0"]}
    return blind, late


def _beside(i: int, n: int) -> float:
    """The x offset of the ``i``-th of ``n`` runs drawn side by side at one place (one per seed)."""
    return 0.08 * (i - (n - 1) / 2)


def _dot(ax, x: float, m: dict[str, float], label: str | None, style: dict) -> float:
    """One run's SR at ``x`` with its 95 % Wilson interval; returns the interval's top."""
    lo, hi = sr_interval(m["sr"], int(m["episodes"]))
    ax.errorbar(x, m["sr"], yerr=[[m["sr"] - lo], [hi - m["sr"]]], capsize=3, markersize=5, label=label, **style)
    return hi


def _late_mark(ax, x: float, curve: list[dict], split: str, colour: str, label: str | None) -> bool:
    """A cross at ``x``: the run's :func:`late_sr` on ``split``; False (nothing drawn) without evaluations."""
    late = late_sr(curve, split)
    if late is not None:
        ax.plot(x, late, marker="x", markersize=6, ls="none", color=colour, label=label)
    return late is not None


def picture(doc: dict, path: Path, blind: dict[str, dict[str, dict[str, float]]] | None = None,
            oracle_3d: dict[int, dict[str, dict[str, float]]] | None = None,
            blind_late: dict[str, dict[str, float]] | None = None) -> None:
    """SR per row (one panel per split): a dot per seed with its 95 % interval, learned labels
    and oracle labels side by side (``oracle_3d``: seed -> split -> metrics of the navigation
    study's 3D run on oracle labels: squares at row 1, beside Table 2's own row 1 on oracle labels
    where it has one), each
    no-vision run (``blind``: its legend label -> split -> metrics) as a line, and its late mean
    (``blind_late``: the same label -> split -> :func:`late_sr`) as a paler line; labelled, with a
    caption."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SPLITS), figsize=(16, 4.8), dpi=110, sharey=True)
    rows = list(SETTINGS)
    at = list(enumerate(rows))
    learned, oracle = {"fmt": "o", "color": "tab:red"}, {"fmt": "o", "color": "tab:blue"}
    # (labelling, (x, row) placed, offset, legend, style): the rows, and the RGB-long control beside row 2
    series = (("learned", at, -0.15, "learned labels (segmenter trained on the training scans)", learned),
              ("learned", [(rows.index("RGB"), LONG)], 0.32, LONG_LABEL, {**learned, "mfc": "white"}),
              ("oracle", at, 0.15, "mesh-oracle labels (--oracle-rows: segment.segmenter: mesh)", oracle))
    seeds = seeds_of(doc)
    top = 0.8  # raised to the highest interval drawn
    late_label = f"x: mean SR of the run's last {LATE} evaluations (a dot: its final weights)"
    for ax, split in zip(axes, SPLITS, strict=True):
        crossed = False
        for labels, placed, dx, legend, style in series:
            shown = False
            for si, seed in enumerate(seeds):
                for x, row in placed:
                    r = doc["runs"].get(f"{labels}, seed {seed}, {row}")
                    if r is None or split not in r["final"]:
                        continue
                    at_x = x + dx + _beside(si, len(seeds))
                    top = max(top, _dot(ax, at_x, r["final"][split], None if shown else legend, style))
                    shown = True
                    crossed |= _late_mark(ax, at_x, r.get("curve", []), split, style["color"],
                                          None if crossed else late_label)
        nav = sorted(s for s, final in (oracle_3d or {}).items() if split in final)
        nav_x = 0.38 if any(run_key(k)[::2] == ("oracle", "3D") for k in doc["runs"]) else 0.15  # beside Table 2's
        for si, seed in enumerate(nav):
            top = max(top, _dot(ax, nav_x + _beside(si, len(nav)), oracle_3d[seed][split],
                                None if si else "mesh-oracle labels (configs/fold.yaml, navigation study)",
                                {**oracle, "fmt": "s"}))
            crossed |= _late_mark(ax, nav_x + _beside(si, len(nav)),
                                  doc.get("nav_curves", {}).get(f"{ORACLE_NAV}, seed {seed}", []), split,
                                  oracle["color"], None if crossed else late_label)
        for i, (label, final) in enumerate((blind or {}).items()):
            ls = ("--", ":", "-.")[i % 3]
            if split in final:
                top = max(top, final[split]["sr"])
                ax.axhline(final[split]["sr"], color="0.3", ls=ls, lw=1, label=label)
            late = (blind_late or {}).get(label, {}).get(split)
            if late is not None:
                ax.axhline(late, color="0.7", ls=ls, lw=1.5, label=f"{label}: mean of its last {LATE} evaluations")
        ax.set_xticks(range(len(rows)), [f"{SETTINGS[r]['row']}: {r}" for r in rows], rotation=20, fontsize=8)
        ax.set_title(f"{split} ({'held-out scans' if split == 'val_unseen' else 'training scans, unseen paths'})",
                     fontsize=10)
        ax.set_xlabel("Table 2 row")
        ax.set_xlim(-0.5, len(rows) - 0.5)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylim(0, min(1.0, math.ceil(top * 10 + 0.2) / 10))  # shared y
    axes[0].set_ylabel("success rate (fraction, 95 % Wilson interval)")
    # beside the panels, not over them: a run can reach any height of either
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    fig.text(0.01, 0.01, "The paper's Table 2 on the study's synthetic scans, every input learned from the 8 training "
             "scans: F_sem from configs/fold.yaml's encoder, RGB from train_backbone's ResNet-18, labels from "
             "train_segmenter (red) or the mesh oracle (blue; row 2 reads no labels). One dot per training seed "
             "(its final weights); a "
             f"cross: the same run's mean SR over its last {LATE} whole-split evaluations, 200 iterations apart; "
             "python studies/table2.py.", fontsize=7.5, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    try:
        return table(argv)
    except (ValueError, Vln3dError) as e:  # a table or outcomes file that is not one, runs that cannot be paired,
        # or a config value that is not one (named by its key)
        print(f"table2: {e}", file=sys.stderr)
        return 2


def arguments() -> argparse.ArgumentParser:
    """The study's command line: --seeds, --rows (the rows and the controls; the dropout pair only
    when named), --oracle-rows, and common.parser's --store and --out."""
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--rows", nargs="*", default=[*SETTINGS, *DEFAULT_CONTROLS], choices=[*SETTINGS, *CONTROLS],
                    help=f"Table 2's rows, and the controls (learned labels): {BLIND!r}, row 1 with visual: none; "
                         f"{LONG!r}, row 2 trained as many updates as row 3; {DROP!r} and {BLIND_DROP!r}, "
                         "row 1 and no vision with the navigator's dropout at 0.5 (not run unless named); "
                         "--rows with none: no row on learned labels (only --oracle-rows)")
    ap.add_argument("--oracle-rows", nargs="*", default=[], choices=list(SETTINGS),
                    help="also run these rows on the mesh oracle's labels")
    ap.add_argument("--redraw", action="store_true",
                    help="run nothing: rewrite --out's table, picture and table2.md from the runs and outcomes "
                         "it records (no store needed)")
    return ap


def table(argv: list[str] | None) -> int:
    """Run the rows asked for (cached units are read back) and write the table, outcomes, picture."""
    args = arguments().parse_args(argv)
    print_kernel_note()
    path, opath = args.out / "table2.json", args.out / "table2_outcomes.json"
    missing = [f for f in (path, opath) if args.redraw and not f.is_file()]
    if missing:
        raise ValueError(f"--redraw: {missing[0]} does not exist: give the --out that holds table2.json and "
                         "table2_outcomes.json (nothing was written)")
    if not (args.redraw or args.rows or args.oracle_rows):
        raise ValueError("--rows with no row and no --oracle-rows: nothing to run (--redraw rewrites the files "
                         "from what they record; nothing was written)")
    doc = load_table(path)
    outs = outcomes.load(opath)
    for seed in [] if args.redraw else args.seeds:
        table_rows = [r for r in args.rows if r not in CONTROLS]
        for name in (c for c in CONTROLS if c in args.rows):
            cfg = config_for("learned", seed, table_rows or [CONTROLS[name][0]], args.store)
            entry, scores = control_run(cfg, name, args.store)
            doc["runs"][f"learned, seed {seed}, {name}"] = entry
            for split, got in scores.items():
                outcomes.record(outs, f"learned, seed {seed}, {name}", split, got)
        for labels, rows in (("learned", table_rows), ("oracle", args.oracle_rows)):
            if not rows:
                continue
            cfg = config_for(labels, seed, rows, args.store)
            table = ablate(cfg, lambda c: Engine.from_config(c, store=str(args.store)))
            doc.setdefault("upstream_seconds", {})[labels] = upstream_seconds(cfg, labels, rows[0], args.store)
            for row, r in table["settings"].items():
                run = f"{labels}, seed {seed}, {row}"
                doc["runs"][run] = {k: r[k] for k in ("final", "seconds", "curve")}
                for split, scores in row_scores(cfg, row, args.store).items():
                    outcomes.record(outs, run, split, scores)
        for variant, name, _ in NAV_RUNS:  # where the navigation study's run is in this store
            try:
                other = variant_engine(variant, seed, args.store)
                m = metrics(other, "train_navigator")
                doc[f"{name}, seed {seed}"] = m["final"]
                doc.setdefault("nav_curves", {})[f"{name}, seed {seed}"] = evaluations(m["curve"])
                for split in SPLITS:
                    outcomes.record(outs, f"{name}, seed {seed}", split, episode_scores(other, split))
            except Vln3dError as e:
                if not outcomes.has(outs, f"{name}, seed {seed}", SPLITS[-1]):
                    print(f"comparisons with {name}, seed {seed} left out (not recorded, not in this store): {e}",
                          file=sys.stderr)
    doc["paired"].update(pairs(outs))
    doc["paired"] = with_late(doc["paired"], curves_of(doc))
    doc["over_seeds"] = over_seeds(doc["paired"])
    outcomes.save(outs, opath)
    args.out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    blind, blind_late = baselines(doc)
    picture(doc, args.out / "table2.png", blind,
            {seed: doc[f"{ORACLE_NAV}, seed {seed}"] for seed in seeds_of(doc) if f"{ORACLE_NAV}, seed {seed}" in doc},
            blind_late)
    (args.out / "table2.md").write_text(table2_md.render(doc, run_order))
    curves = curves_of(doc)
    for key, r in doc["runs"].items():
        cells = "  ".join(f"{s} SR {r['final'][s]['sr']:.3f} SPL {r['final'][s]['spl']:.3f}"
                          + (f" (last {LATE} evaluations {late:.3f})" if (late := late_sr(curves[key], s)) is not None
                             else "") for s in r["final"])
        print(f"{key}: {cells}  ({r['seconds'] / 60:.0f} min)")
    for key, m in doc["paired"].items():
        spl = (f", SPL {m['spl_difference']:+.3f} [{m['spl_ci95'][0]:+.3f}, {m['spl_ci95'][1]:+.3f}]"
               if "spl_difference" in m else "")
        print(f"{key} [{m['claim']}]: {m['only_a']} / {m['only_b']}, p = {m['p_two_sided']}, "
              f"SR {m['sr_difference']:+.3f} [{m['ci95'][0]:+.3f}, {m['ci95'][1]:+.3f}]{spl}")
    for key, m in doc["over_seeds"].items():
        per = ", ".join(f"seed {s} {d:+.3f} (p = {p})" for s, d, p in zip(m["seeds"], m["sr_difference"],
                                                                         m["p_two_sided"], strict=True))
        late = (f"; last {LATE} evaluations {m['mean_late_sr_difference']:+.3f}"
                if "mean_late_sr_difference" in m else "")
        print(f"{key} [{m['claim']}], over seeds: SR {m['mean_sr_difference']:+.3f} ({per}); pooled "
              f"{m['pooled']['only_a']} / {m['pooled']['only_b']}, p = {m['pooled']['p_two_sided']}{late}")
    print(f"\nwrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
