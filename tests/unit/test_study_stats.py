"""The paired test of studies/navigation.py (docs/results.md section 2.2): exact McNemar on the
discordant instructions, per seed and pooled."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
import navigation  # studies/ is a folder of scripts, not a package


@pytest.mark.parametrize(("a", "b"), [(115, 82), (105, 91), (3, 0), (0, 0), (10, 10)])
def test_exact_test_is_a_two_sided_binomial_on_discordant_pairs(a: int, b: int) -> None:
    got = navigation.exact_test(a, b)
    want = stats.binomtest(a, a + b, 0.5).pvalue if a + b else 1.0
    assert got["only_a"] == a and got["only_b"] == b
    assert got["p_two_sided"] == pytest.approx(want, rel=5e-3)  # three significant digits


def test_mcnemar_counts_only_the_instructions_one_agent_alone_solves() -> None:
    three_d = {"1_0": True, "1_1": True, "2_0": False, "2_1": True, "3_0": False}
    blind = {"1_0": True, "1_1": False, "2_0": True, "2_1": False, "3_0": False}
    m = navigation.mcnemar(three_d, blind)
    assert (m["only_a"], m["only_b"], m["instructions"]) == (2, 1, 5)
    # SR 3/5 against 2/5: +0.2; paired differences (0, 1, -1, 1, 0): sd 0.837, 95 % half-width 1.96 sd / sqrt 5
    assert m["sr_difference"] == 0.2 and m["ci95"] == pytest.approx([0.2 - 0.7334, 0.2 + 0.7334], abs=1e-4)


def test_pooled_sums_the_discordant_counts_over_seeds() -> None:
    per_seed = [navigation.exact_test(115, 82), navigation.exact_test(105, 91)]
    m = navigation.pooled(per_seed)
    assert (m["only_a"], m["only_b"]) == (220, 173)
    assert m["p_two_sided"] == pytest.approx(stats.binomtest(220, 393, 0.5).pvalue, rel=5e-3)


def test_runs_that_scored_different_instructions_are_not_paired() -> None:
    with pytest.raises(ValueError, match=r"different instructions \(1 not in both, e\.g\. 2_0\)"):
        navigation.mcnemar({"1_0": True, "2_0": False}, {"1_0": True})


def test_table2_intervals_are_wilsons_and_its_picture_is_drawn(tmp_path: Path) -> None:
    import table2

    got = table2.sr_interval(0.25, 1152)
    want = stats.binomtest(288, 1152).proportion_ci(method="wilson")
    assert got == pytest.approx((want.low, want.high), abs=1e-5)  # z = 1.96 against scipy's 1.95996
    doc = {"runs": {f"{labels}, seed {s}, {row}": {"final": {sp: {"sr": 0.2 + 0.01 * s, "episodes": 100}
                                                            for sp in table2.SPLITS}}
                    for labels in ("learned", "oracle") for s in (0, 1) for row in ("3D", "RGB")}}
    table2.picture(doc, tmp_path / "t2.png", {"val_unseen": {"sr": 0.17}})
    assert (tmp_path / "t2.png").read_bytes()[:4] == b"\x89PNG"
