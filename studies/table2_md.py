"""Table 2's document as Markdown (docs/results/table2.md): what studies/table2.py writes as JSON,
in the tables docs/results.md §6 quotes, so that a reader (or the docs) takes the figures from one
rendering of the committed JSON instead of copying them by hand.

Three tables: every run's final metrics and the mean held-out SR of its last evaluations; every
paired comparison of one seed (exact McNemar, SR and SPL differences with their 95 % intervals,
the late-mean difference); and every comparison recorded for two seeds or more. A fourth where a
comparison was made on both labellings (``--oracle-rows``): the two side by side.
"""

from __future__ import annotations

from collections.abc import Callable

from navigation import LATE, late_sr

SPLITS = ("val_seen", "val_unseen")


def p_value(p: float) -> str:
    """A p value as docs/results.md writes it: two significant digits, scientific below 0.001."""
    return f"{p:.1e}" if p < 1e-3 else f"{p:.2g}"


def points(x: float) -> str:
    """A difference of rates in points with its sign (0.102 -> ``+10.2``)."""
    return f"{100 * x:+.1f}"


def interval(lo_hi: list[float]) -> str:
    """A 95 % interval of a difference, in points."""
    return f"[{points(lo_hi[0])}, {points(lo_hi[1])}]"


def difference(x: float, lo_hi: list[float]) -> str:
    """A difference in points with its 95 % interval (``+6.3 [+2.9, +9.8]``)."""
    return f"{points(x)} {interval(lo_hi)}"


def split_key(key: str) -> tuple[str, str, str]:
    """A comparison's key ``<labels>[, seed <n>], <split>: a vs b`` as (its head, its split, a vs b)."""
    tag, _, what = key.partition(": ")
    head, _, split = tag.rpartition(", ")
    return head, split, what


def _metrics(m: dict[str, float] | None) -> str:
    """NE / SR / SPL of one split (``-`` for what was not recorded)."""
    if not m:
        return "-"
    return " / ".join(f"{m[k]:.{d}f}" if k in m else "-" for k, d in (("ne", 2), ("sr", 3), ("spl", 3)))


def run_rows(doc: dict, order: Callable[[str], tuple]) -> list[str]:
    """The runs table: Table 2's runs (sorted by ``order``) and the navigation study's runs beside them."""
    curves = {**{k: r.get("curve", []) for k, r in doc["runs"].items()}, **doc.get("nav_curves", {})}
    runs = {k: (r["final"], r.get("seconds")) for k, r in doc["runs"].items()}
    runs.update({k: (doc[k], None) for k in doc.get("nav_curves", {}) if isinstance(doc.get(k), dict)})
    lines = ["| run | val_seen NE / SR / SPL | val_unseen NE / SR / SPL | "
             f"val_unseen SR, mean of the last {LATE} evaluations | unit CPU s |",
             "|---|---|---|---|---|"]
    for key in sorted(runs, key=order):
        final, seconds = runs[key]
        late = late_sr(curves.get(key, []), SPLITS[-1])
        lines.append(f"| {key} | {_metrics(final.get(SPLITS[0]))} | {_metrics(final.get(SPLITS[1]))} | "
                     f"{'-' if late is None else f'{late:.3f}'} | {'-' if seconds is None else f'{seconds:,.0f}'} |")
    return lines


def paired_rows(paired: dict[str, dict]) -> list[str]:
    """The per-seed comparisons table, in the order of their keys (``<labels>, seed <n>, <split>: a vs b``)."""
    lines = ["| comparison (a vs b) | the claim | split | a / b | p | SR difference | SPL difference | "
             f"last {LATE} evaluations |", "|---|---|---|---|---|---|---|---|"]
    for key in sorted(paired):
        m = paired[key]
        head, split, what = split_key(key)
        spl = difference(m["spl_difference"], m["spl_ci95"]) if "spl_difference" in m else "-"
        late = points(m["late_sr_difference"]) if "late_sr_difference" in m else "-"
        lines.append(f"| {head}: {what} | {m['claim']} | {split} | {m['only_a']} / {m['only_b']} | "
                     f"{p_value(m['p_two_sided'])} | {difference(m['sr_difference'], m['ci95'])} | {spl} | "
                     f"{late} |")
    return lines


def seed_rows(over: dict[str, dict]) -> list[str]:
    """The over-seeds table: each seed's SR difference (and p), their mean, the pooled McNemar, the late mean."""
    lines = ["| comparison (a vs b) | split | seeds | SR difference per seed (p) | mean | pooled a / b, p | "
             "mean of the late differences |", "|---|---|---|---|---|---|---|"]
    for key in sorted(over):
        m = over[key]
        labels, split, what = split_key(key)
        per = " / ".join(f"{points(d)} ({p_value(p)})" for d, p in zip(m["sr_difference"], m["p_two_sided"],
                                                                      strict=True))
        late = points(m["mean_late_sr_difference"]) if "mean_late_sr_difference" in m else "-"
        pooled = m["pooled"]
        lines.append(f"| {labels}: {what} | {split} | {', '.join(map(str, m['seeds']))} | {per} | "
                     f"{points(m['mean_sr_difference'])} | {pooled['only_a']} / {pooled['only_b']}, "
                     f"{p_value(pooled['p_two_sided'])} | {late} |")
    return lines


def _one_labelling(m: dict) -> str:
    """One labelling's side of :func:`labelling_rows`: the SR difference, its interval, its p value."""
    return f"{difference(m['sr_difference'], m['ci95'])}, p = {p_value(m['p_two_sided'])}"


def labelling_rows(paired: dict[str, dict]) -> list[str]:
    """The comparisons made on both labellings (the same seed, split and pair of rows on the
    learned segmenter's labels and on the oracle's), side by side: where the paper's ordering holds
    on either."""
    lines = ["| comparison (a vs b) | the claim | seed | split | SR difference, learned labels | "
             "SR difference, oracle labels |", "|---|---|---|---|---|---|"]
    for key in sorted(paired):
        oracle = paired.get("oracle, " + key.removeprefix("learned, "))
        if not key.startswith("learned, ") or oracle is None:
            continue
        head, split, what = split_key(key)
        m = paired[key]
        lines.append(f"| {what} | {m['claim']} | {head.removeprefix('learned, seed ')} | {split} | "
                     f"{_one_labelling(m)} | {_one_labelling(oracle)} |")
    return lines


def render(doc: dict, order: Callable[[str], tuple] = lambda k: (k,)) -> str:
    """The whole document: a title, the tables and what their columns mean."""
    parts = ["# Table 2 with learned inputs (written by studies/table2.py from table2.json)", "",
             "NE in metres, SR and SPL as fractions; differences in SR (or SPL) points, a - b, with 95 % "
             "intervals; a / b: the instructions only a solves / only b solves (exact McNemar); `pooled`: "
             f"those counts summed over the seeds (approximate); `last {LATE} evaluations`: the difference "
             f"of the two runs' mean SR over their last {LATE} whole-split evaluations (descriptive, no p value).",
             "", "## Runs (final weights)", "", *run_rows(doc, order),
             "", "## Paired comparisons, one seed", "", *paired_rows(doc.get("paired", {})),
             "", "## Over the seeds", "", *seed_rows(doc.get("over_seeds", {}))]
    both = labelling_rows(doc.get("paired", {}))
    if len(both) > 2:
        parts += ["", "## Learned against oracle labels: each comparison on both", "", *both]
    parts.append("")
    return "\n".join(parts)
