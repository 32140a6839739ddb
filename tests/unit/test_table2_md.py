"""studies/table2_md.py: Table 2's JSON document rendered as the Markdown tables docs/results.md quotes."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
import table2_md  # studies/ is a folder of scripts, not a package


def _curve(srs: list[float]) -> list[dict]:
    return [{"iteration": 200 * (i + 1), "val_unseen_sr": sr} for i, sr in enumerate(srs)]


def _final(sr: float) -> dict:
    return {s: {"ne": 9.0725, "sr": sr, "spl": sr / 2, "episodes": 1152.0} for s in table2_md.SPLITS}


DOC = {
    "runs": {"learned, seed 1, 3D": {"final": _final(0.25), "seconds": 3440.4, "curve": _curve([0.2] * 5 + [0.3] * 5)},
             "learned, seed 0, 3D": {"final": _final(0.2422), "seconds": 3820.5, "curve": []}},
    "3D on oracle labels (navigation study), seed 0": _final(0.233),
    "nav_curves": {"3D on oracle labels (navigation study), seed 0": _curve([0.1] * 6)},
    "paired": {"learned, seed 0, val_unseen: 3D vs no vision": {
        "claim": "3D > no vision", "only_a": 204, "only_b": 148, "p_two_sided": 0.0033, "sr_difference": 0.0486,
        "ci95": [0.0173, 0.0798], "spl_difference": 0.064, "spl_ci95": [0.035, 0.092], "late_sr_difference": 0.09},
        "learned, seed 0, val_seen: 3D vs no vision": {
        "claim": "3D > no vision", "only_a": 424, "only_b": 89, "p_two_sided": 2.7e-53, "sr_difference": 0.3172,
        "ci95": [0.28, 0.355]}},
    "over_seeds": {"learned, val_unseen: 3D vs no vision": {
        "claim": "3D > no vision", "seeds": [0, 1], "sr_difference": [0.0486, 0.059], "p_two_sided": [0.0033, 1.6e-4],
        "mean_sr_difference": 0.0538, "pooled": {"only_a": 396, "only_b": 272, "p_two_sided": 1.8e-6}}},
}


def test_p_values_and_differences_are_written_as_the_docs_write_them() -> None:
    assert [table2_md.p_value(p) for p in (0.0033, 0.5, 1.6e-4, 2.7e-53)] == ["0.0033", "0.5", "1.6e-04", "2.7e-53"]
    assert (table2_md.points(0.1016), table2_md.points(-0.005), table2_md.interval([-0.0123, 0.04])) == (
        "+10.2", "-0.5", "[-1.2, +4.0]")


def test_every_run_has_its_final_metrics_late_mean_and_cpu_time_in_the_given_order() -> None:
    lines = table2_md.run_rows(DOC, order=lambda k: (k.startswith("3D on"), k))
    assert lines[2:] == [
        "| learned, seed 0, 3D | 9.07 / 0.242 / 0.121 | 9.07 / 0.242 / 0.121 | - | 3,820 |",
        "| learned, seed 1, 3D | 9.07 / 0.250 / 0.125 | 9.07 / 0.250 / 0.125 | 0.300 | 3,440 |",  # its last 5: 0.3
        "| 3D on oracle labels (navigation study), seed 0 | 9.07 / 0.233 / 0.117 | 9.07 / 0.233 / 0.117 | 0.100 | - |"]


def test_each_comparison_has_its_counts_test_intervals_and_late_difference() -> None:
    lines = table2_md.paired_rows(DOC["paired"])
    assert lines[2:] == [
        "| learned, seed 0: 3D vs no vision | 3D > no vision | val_seen | 424 / 89 | 2.7e-53 | +31.7 [+28.0, +35.5] "
        "| - | - |",
        "| learned, seed 0: 3D vs no vision | 3D > no vision | val_unseen | 204 / 148 | 0.0033 | +4.9 [+1.7, +8.0] "
        "| +6.4 [+3.5, +9.2] | +9.0 |"]


def test_the_seeds_summary_has_each_seed_the_mean_and_the_pooled_test() -> None:
    lines = table2_md.seed_rows(DOC["over_seeds"])
    assert lines[2:] == ["| learned: 3D vs no vision | val_unseen | 0, 1 | +4.9 (0.0033) / +5.9 (1.6e-04) | +5.4 "
                         "| 396 / 272, 1.8e-06 | - |"]


def test_the_document_has_its_three_tables_under_their_headings() -> None:
    md = table2_md.render(DOC)
    heads = [line for line in md.splitlines() if line.startswith("#")]
    assert heads == ["# Table 2 with learned inputs (written by studies/table2.py from table2.json)",
                     "## Runs (final weights)", "## Paired comparisons, one seed", "## Over the seeds"]
    assert md.count("| learned, seed 0: 3D vs no vision |") == 2 and md.endswith("\n")


def test_a_comparison_made_on_both_labellings_is_written_side_by_side() -> None:
    both = {f"{labels}, seed 2, val_unseen: RGB vs 3D": {
        "claim": "3D > RGB", "only_a": a, "only_b": b, "p_two_sided": p, "sr_difference": d,
        "ci95": [d - 0.03, d + 0.03]}
        for labels, a, b, p, d in (("learned", 9, 2, 0.065, 0.063), ("oracle", 5, 4, 1.0, 0.017))}
    one = DOC["paired"]["learned, seed 0, val_unseen: 3D vs no vision"]
    only_learned = {"learned, seed 2, val_unseen: 3D vs no vision": one}  # no oracle counterpart: left out
    assert table2_md.labelling_rows({**both, **only_learned})[2:] == [
        "| RGB vs 3D | 3D > RGB | 2 | val_unseen | +6.3 [+3.3, +9.3], p = 0.065 | +1.7 [-1.3, +4.7], p = 1 |"]
    md = table2_md.render({**DOC, "paired": {**DOC["paired"], **both}})
    tail = md.split("## Learned against oracle labels: each comparison on both\n\n")[1]
    assert tail.splitlines() == table2_md.labelling_rows(both) and md.endswith("|\n")  # the last table, whole
    assert "## Learned against oracle labels" not in table2_md.render(DOC)  # none made on both: no table
