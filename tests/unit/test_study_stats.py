"""The paired test of studies/navigation.py (docs/results.md section 2.2): exact McNemar on the
discordant instructions, per seed and pooled."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
import navigation  # studies/ is a folder of scripts, not a package

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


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
    table2.picture(doc, tmp_path / "t2.png", {"no vision, seed 0": {"val_unseen": {"sr": 0.17}}})
    assert (tmp_path / "t2.png").read_bytes()[:4] == b"\x89PNG"


class _Scores:  # the two fields of vln3d.nav.metrics.Scores that the outcomes keep
    def __init__(self, sr: float, spl: float) -> None:
        self.sr, self.spl = sr, spl


def _scores(solved: dict[str, float], ids: list[str]) -> dict[str, _Scores]:
    return {i: _Scores(float(i in solved), solved.get(i, 0.0)) for i in ids}


def test_recorded_outcomes_pair_runs_without_their_units(tmp_path: Path) -> None:
    import outcomes

    ids = ["1_0", "1_1", "2_0", "2_1", "3_0"]
    doc = outcomes.load(tmp_path / "o.json")
    outcomes.record(doc, "a", "val_unseen", _scores({"1_0": 0.9, "1_1": 0.5, "2_1": 1.0}, ids))
    outcomes.record(doc, "b", "val_unseen", _scores({"1_0": 0.7, "2_0": 0.8}, ids))
    outcomes.save(doc, tmp_path / "o.json")
    m = outcomes.paired(outcomes.load(tmp_path / "o.json"), "a", "b", "val_unseen")
    assert (m["only_a"], m["only_b"], m["instructions"]) == (2, 1, 5)
    assert m["sr_difference"] == 0.2  # as test_mcnemar_counts_only_the_instructions_one_agent_alone_solves
    # SPL differences (0.2, 0.5, -0.8, 1.0, 0): mean 0.18, sd 0.6648, half-width 1.96 sd / sqrt 5
    assert m["spl_difference"] == 0.18 and m["spl_ci95"] == pytest.approx([0.18 - 0.5827, 0.18 + 0.5827], abs=1e-4)


def test_outcomes_of_other_instructions_are_refused_and_a_changed_rerun_is_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import outcomes

    doc = outcomes.load(tmp_path / "o.json")
    outcomes.record(doc, "a", "val_seen", _scores({"1_0": 1.0}, ["1_0", "2_0"]))
    with pytest.raises(ValueError, match=r"b, val_seen: scored 3 instructions, the recorded runs 2 \(1 not in both\)"):
        outcomes.record(doc, "b", "val_seen", _scores({}, ["1_0", "2_0", "3_0"]))
    outcomes.record(doc, "a", "val_seen", _scores({"1_0": 1.0}, ["1_0", "2_0"]))
    assert capsys.readouterr().err == ""  # a rerun that reproduces says nothing
    outcomes.record(doc, "a", "val_seen", _scores({"2_0": 1.0}, ["1_0", "2_0"]))
    assert "a, val_seen: the recomputed run differs from its recorded outcomes" in capsys.readouterr().err
    assert doc["runs"]["a"]["val_seen"] == {"2_0": 1.0}


def test_table2_pairs_every_row_with_its_comparison_row_where_both_are_recorded() -> None:
    import table2

    ids = ["1_0", "2_0", "3_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 0, 3D", {"1_0": 1.0, "2_0": 0.5}), ("learned, seed 0, RGB", {"1_0": 1.0}),
                        ("no-vision, seed 0", {}), ("learned, seed 1, RGB*", {"3_0": 1.0}),
                        ("3D on oracle labels (navigation study), seed 0", {"2_0": 1.0})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    assert sorted(k for k in got if k.startswith("learned, seed 0, val_unseen")) == [
        "learned, seed 0, val_unseen: 3D vs 3D on oracle labels (navigation study)",
        "learned, seed 0, val_unseen: 3D vs no-vision", "learned, seed 0, val_unseen: RGB vs 3D"]
    assert not [k for k in got if "seed 1" in k]  # RGB* of seed 1 has no RGB of seed 1 recorded
    m = got["learned, seed 0, val_seen: RGB vs 3D"]
    assert (m["claim"], m["only_a"], m["only_b"], m["spl_difference"]) == ("3D > RGB", 0, 1, round(-0.5 / 3, 4))


def test_row_1_is_paired_with_its_own_no_vision_run_where_it_is_recorded() -> None:
    import table2

    ids = ["1_0", "2_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 0, 3D", {"1_0": 1.0, "2_0": 0.5}), ("no-vision, seed 0", {"1_0": 1.0}),
                        ("learned, seed 0, no vision", {}), ("learned, seed 1, 3D", {"1_0": 1.0}),
                        ("no-vision, seed 1", {})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    # seed 0 has its own baseline (same config, visual: none): the navigation study's is not used
    assert "learned, seed 0, val_seen: 3D vs no-vision" not in got
    m = got["learned, seed 0, val_seen: 3D vs no vision"]
    assert (m["claim"], m["only_a"], m["only_b"]) == ("3D > no vision", 2, 0)
    assert got["learned, seed 1, val_seen: 3D vs no-vision"]["only_a"] == 1  # seed 1: the study's, as before
    assert not [k for k in got if k.split(": ")[1].startswith("no vision")]  # the baseline is no row of its own


def test_the_oracle_label_3d_run_is_paired_with_row_1s_own_no_vision_run() -> None:
    import table2

    nav = table2.NAV_RUNS[1][1]
    ids = ["1_0", "2_0", "3_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in ((f"{nav}, seed 0", {"1_0": 1.0, "2_0": 1.0}), ("learned, seed 0, no vision", {"3_0": 1.0}),
                        (f"{nav}, seed 1", {"1_0": 1.0}), ("learned, seed 2, no vision", {})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = {k: m for k, m in table2.pairs(doc).items() if nav in k}
    assert sorted(got) == [f"learned, seed 0, {s}: {nav} vs no vision" for s in table2.SPLITS]  # same seed only
    m = got[f"learned, seed 0, val_unseen: {nav} vs no vision"]
    assert (m["claim"], m["only_a"], m["only_b"]) == ("3D > no vision, oracle labels", 2, 1)


def test_the_no_vision_baseline_is_row_1_with_visual_none_and_its_own_manifests(tmp_path: Path) -> None:
    import table2

    from vln3d.config import apply_overrides, load_config

    cfg = apply_overrides(load_config(str(CONFIGS / "table2.yaml")),
                          [f"run.manifests={tmp_path / 'm'}", f"ablate.out={tmp_path / 'o'}", "segment.segmenter=mesh",
                           "train_navigator.seed=3"])
    blind = table2.control_engine(cfg, table2.BLIND, tmp_path / "s")
    row1 = table2.row_engine(cfg, "3D", tmp_path / "s")
    got, want = blind.params["train_navigator"], row1.params["train_navigator"]
    assert (got.visual, want.visual, got.seed, got.schedule, got.rl) == ("none", "f_sem", 3, want.schedule, want.rl)
    assert blind.manifests_root != row1.manifests_root
    assert blind.params_digests["train_navigator"] != row1.params_digests["train_navigator"]
    upstream = [s for s in blind.params if not s.endswith("_navigator")]  # evaluate_navigator follows visual
    assert "encode" in upstream and all(blind.params_digests[s] == row1.params_digests[s] for s in upstream)


def test_the_long_rgb_control_is_row_2_trained_as_many_updates_as_row_3(tmp_path: Path) -> None:
    import table2

    from vln3d.config import apply_overrides, load_config

    cfg = apply_overrides(load_config(str(CONFIGS / "table2.yaml")),
                          [f"run.manifests={tmp_path / 'm'}", f"ablate.out={tmp_path / 'o'}", "segment.segmenter=mesh",
                           "train_navigator.seed=3"])
    store = tmp_path / "s"
    long, row2, row3 = (table2.control_engine(cfg, table2.LONG, store), table2.row_engine(cfg, "RGB", store),
                        table2.row_engine(cfg, "RGB*", store))
    got, want, star = (e.params["train_navigator"] for e in (long, row2, row3))
    assert (got.visual, got.seed, got.init_weights, got.schedule.distill_iterations) == ("rgb", 3, want.init_weights, 0)
    assert got.schedule.iterations == star.schedule.iterations + star.schedule.distill_iterations == 2800
    assert got.schedule == dataclasses.replace(want.schedule, iterations=2800)
    assert len({long.manifests_root, row2.manifests_root, row3.manifests_root}) == 3
    assert long.params_digests["train_navigator"] != row2.params_digests["train_navigator"]
    upstream = [s for s in long.params if not s.endswith("_navigator")]
    assert "rgb_extract" in upstream and all(long.params_digests[s] == row2.params_digests[s] for s in upstream)


def test_the_dropout_pair_is_row_1_and_no_vision_with_dropout_half_and_is_paired(tmp_path: Path) -> None:
    import table2

    from vln3d.config import apply_overrides, load_config

    cfg = apply_overrides(load_config(str(CONFIGS / "table2.yaml")),
                          [f"run.manifests={tmp_path / 'm'}", f"ablate.out={tmp_path / 'o'}", "segment.segmenter=mesh",
                           "train_navigator.seed=3"])
    store = tmp_path / "s"
    drop, blind_drop, blind = (table2.control_engine(cfg, name, store)
                               for name in (table2.DROP, table2.BLIND_DROP, table2.BLIND))
    row1 = table2.row_engine(cfg, "3D", store)
    d, bd, r1, b = (e.params["train_navigator"] for e in (drop, blind_drop, row1, blind))
    assert (d.visual, bd.visual, r1.model.dropout) == ("f_sem", "none", 0.1)
    assert d.model == dataclasses.replace(r1.model, dropout=0.5)
    assert bd.model == dataclasses.replace(b.model, dropout=0.5)
    assert (d.seed, d.schedule, bd.schedule) == (3, r1.schedule, r1.schedule)
    assert len({e.manifests_root for e in (drop, blind_drop, row1, blind)}) == 4
    ap = table2.arguments()  # a plain run trains the rows and two controls; the dropout pair only when named
    assert ap.parse_args([]).rows == [*table2.SETTINGS, table2.BLIND, table2.LONG]
    assert ap.parse_args(["--rows", table2.DROP, table2.BLIND_DROP]).rows == [table2.DROP, table2.BLIND_DROP]
    ids = ["1_0", "2_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 0, 3D", {"1_0": 1.0}),
                        (f"learned, seed 0, {table2.DROP}", {"1_0": 1.0, "2_0": 1.0}),
                        (f"learned, seed 0, {table2.BLIND_DROP}", {}), (f"learned, seed 0, {table2.BLIND}", {})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    m = got[f"learned, seed 0, val_unseen: {table2.DROP} vs {table2.BLIND_DROP}"]
    assert (m["claim"], m["only_a"], m["only_b"]) == ("3D > no vision, both at dropout 0.5", 2, 0)
    assert got[f"learned, seed 0, val_unseen: {table2.DROP} vs 3D"]["only_a"] == 1
    assert got[f"learned, seed 0, val_seen: {table2.BLIND_DROP} vs {table2.BLIND}"]["only_a"] == 0


def test_a_control_whose_config_value_is_not_one_is_named_in_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import table2

    from vln3d.config import apply_overrides, load_config

    cfg = apply_overrides(load_config(str(CONFIGS / "table2.yaml")),
                          [f"run.manifests={tmp_path / 'm'}", f"ablate.out={tmp_path / 'o'}", "segment.segmenter=mesh",
                           "train_navigator.schedule.iterations=many"])
    monkeypatch.setattr(table2, "config_for", lambda labels, seed, rows, store: cfg)
    out = tmp_path / "out"
    assert table2.main(["--seeds", "0", "--rows", table2.LONG, "--out", str(out), "--store", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("table2: ") and "train_navigator.schedule.iterations: expected an integer" in err[-1]
    assert not out.exists()  # nothing written


def test_rgb_star_is_paired_with_the_long_rgb_control_and_the_control_with_rgb() -> None:
    import table2

    ids = ["1_0", "2_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 0, RGB", {}), ("learned, seed 0, RGB*", {"1_0": 1.0, "2_0": 1.0}),
                        (f"learned, seed 0, {table2.LONG}", {"1_0": 1.0})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    m = got[f"learned, seed 0, val_unseen: RGB* vs {table2.LONG}"]
    assert (m["claim"], m["only_a"], m["only_b"]) == ("RGB* > RGB at equal updates", 1, 0)
    m = got[f"learned, seed 0, val_unseen: {table2.LONG} vs RGB"]
    assert (m["claim"], m["only_a"], m["only_b"]) == ("more updates help RGB", 1, 0)


def test_each_row_on_learned_labels_is_paired_with_the_same_row_on_the_oracles() -> None:
    import table2

    ids = ["1_0", "2_0", "3_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 2, 3D", {"1_0": 1.0}), ("oracle, seed 2, 3D", {"1_0": 1.0, "2_0": 1.0}),
                        (f"{table2.ORACLE_NAV}, seed 2", {"3_0": 1.0}), ("learned, seed 2, RGB", {"3_0": 1.0}),
                        ("learned, seed 2, 3D + RGB", {"2_0": 1.0}), ("oracle, seed 2, 3D + RGB", {}),
                        (f"learned, seed 2, {table2.BLIND}", {})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    m = got["learned, seed 2, val_unseen: 3D + RGB vs 3D + RGB (oracle labels)"]
    assert (m["claim"], m["runs"], m["only_a"], m["only_b"]) == (
        table2.ORACLE_CLAIM, ["learned, seed 2, 3D + RGB", "oracle, seed 2, 3D + RGB"], 1, 0)
    # row 1 against both oracle-label row 1s: Table 2's own and the navigation study's
    assert got["learned, seed 2, val_unseen: 3D vs 3D (oracle labels)"]["only_b"] == 1
    assert got[f"learned, seed 2, val_unseen: 3D vs {table2.ORACLE_NAV}"]["only_b"] == 1
    # an oracle-label row against a row that reads no labels: the one run both labellings share
    m = got["oracle, seed 2, val_unseen: 3D + RGB vs RGB"]
    assert (m["runs"], m["only_b"]) == (["oracle, seed 2, 3D + RGB", "learned, seed 2, RGB"], 1)
    assert got["oracle, seed 2, val_unseen: 3D vs no vision"]["runs"][1] == f"learned, seed 2, {table2.BLIND}"
    assert got["oracle, seed 2, val_unseen: 3D + RGB vs 3D"]["only_b"] == 2  # oracle against oracle
    assert not [k for k in got if k.startswith("oracle") and "(oracle labels)" in k]


def test_a_row_that_reads_no_labels_is_paired_with_both_labellings_comparison_row() -> None:
    import table2

    ids = ["1_0", "2_0", "3_0"]
    doc = {"instructions": {s: ids for s in table2.SPLITS}, "runs": {}}
    for run, solved in (("learned, seed 2, 3D", {"1_0": 1.0}), ("oracle, seed 2, 3D", {"1_0": 1.0, "2_0": 1.0}),
                        ("learned, seed 2, RGB", {"3_0": 1.0}), (f"learned, seed 2, {table2.LONG}", {})):
        doc["runs"][run] = {s: solved for s in table2.SPLITS}
    got = table2.pairs(doc)
    # 3D > RGB on the oracle's labels: row 2's one run against the oracle-label row 1
    m = got["oracle, seed 2, val_unseen: RGB vs 3D"]
    assert (m["claim"], m["runs"], m["only_a"], m["only_b"]) == (
        "3D > RGB", ["learned, seed 2, RGB", "oracle, seed 2, 3D"], 1, 2)
    assert got["learned, seed 2, val_unseen: RGB vs 3D"]["runs"][1] == "learned, seed 2, 3D"
    # two runs that read no labels have no oracle-label pair: it would be the learned one again
    assert not [k for k in got if k.startswith("oracle") and table2.LONG in k]


def test_rows_may_be_none_so_that_only_oracle_rows_run() -> None:
    import table2

    args = table2.arguments().parse_args(["--rows", "--oracle-rows", "RGB*", "3D + RGB"])
    assert (args.rows, args.oracle_rows) == ([], ["RGB*", "3D + RGB"])


def test_rows_with_none_and_no_oracle_rows_is_refused_in_one_line(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import table2

    assert table2.main(["--rows", "--out", str(tmp_path / "out"), "--store", str(tmp_path / "store")]) == 2
    assert capsys.readouterr().err.strip().endswith("--rows with no row and no --oracle-rows: nothing to run "
                                                     "(--redraw rewrites the files from what they record; "
                                                     "nothing was written)")
    assert not (tmp_path / "out").exists()


def test_an_outcomes_file_that_is_not_one_is_named_and_left_alone(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import outcomes
    import table2

    bad = tmp_path / "table2_outcomes.json"
    bad.write_text('{"runs": ')
    with pytest.raises(ValueError, match=r"table2_outcomes.json: not JSON"):
        outcomes.load(bad)
    (tmp_path / "list.json").write_text("[1]")
    with pytest.raises(ValueError, match=r"list.json: not an outcomes document"):
        outcomes.load(tmp_path / "list.json")
    # the study says so in one line before it runs anything, and the file stays as it was
    assert table2.main(["--seeds", "0", "--rows", "3D", "--out", str(tmp_path), "--store", str(tmp_path / "s")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(f"table2: {bad}: not JSON")
    assert bad.read_text() == '{"runs": '


@pytest.mark.parametrize(("text", "says"), [('{"runs": ', "not JSON"), ("[1]", "not a Table 2 document"),
                                            ('{"runs": {"learned, 3D": {}}, "paired": {}}',
                                             "'learned, 3D' is not a run name")])
def test_a_table_that_is_not_one_is_named_and_left_alone(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         text: str, says: str) -> None:
    import table2

    bad = tmp_path / "table2.json"
    bad.write_text(text)
    assert table2.main(["--seeds", "0", "--rows", "3D", "--out", str(tmp_path), "--store", str(tmp_path / "s")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(f"table2: {bad}: {says}")
    assert bad.read_text() == text and not (tmp_path / "s").exists()


def test_the_no_vision_run_is_recorded_in_the_table_and_its_outcomes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The study's loop writes the baseline's entry and per-instruction outcomes (its unit is
    stubbed: training it is an hour), and row 1's recorded outcomes are paired with it."""
    from types import SimpleNamespace

    import outcomes
    import table2

    from vln3d.config import apply_overrides, load_config

    cfg = apply_overrides(load_config(str(CONFIGS / "table2.yaml")),
                          [f"run.manifests={tmp_path / 'm'}", f"ablate.out={tmp_path / 'o'}", "segment.segmenter=mesh"])
    monkeypatch.setattr(table2, "config_for", lambda labels, seed, rows, store: cfg)
    final = {s: {"sr": 0.5, "spl": 0.4, "episodes": 2.0} for s in table2.SPLITS}
    scores = {s: {"1_0": SimpleNamespace(sr=1.0, spl=0.4), "2_0": SimpleNamespace(sr=0.0, spl=0.0)}
              for s in table2.SPLITS}
    monkeypatch.setattr(table2, "control_run", lambda config, name, store: (
        {"final": final, "seconds": 1.0, "curve": [], "name": name}, scores))
    out = tmp_path / "out"
    doc = {"instructions": {s: ["1_0", "2_0"] for s in table2.SPLITS},
           "runs": {"learned, seed 0, 3D": {s: {"1_0": 1.0, "2_0": 0.5} for s in table2.SPLITS}}}
    outcomes.save(doc, out / "table2_outcomes.json")
    assert table2.main(["--seeds", "0", "--rows", table2.BLIND, "--out", str(out), "--store", str(tmp_path / "s")]) == 0
    got = outcomes.load(out / "table2_outcomes.json")
    assert got["runs"]["learned, seed 0, no vision"] == {s: {"1_0": 0.4} for s in table2.SPLITS}
    written = json.loads((out / "table2.json").read_text())
    assert written["runs"]["learned, seed 0, no vision"]["final"] == final
    assert written["runs"]["learned, seed 0, no vision"]["name"] == table2.BLIND  # only the control asked for ran
    assert written["paired"]["learned, seed 0, val_unseen: 3D vs no vision"]["only_a"] == 1
    assert (out / "table2.png").stat().st_size > 0
    md = (out / "table2.md").read_text()  # the same document as Markdown
    assert "| learned, seed 0, no vision | - / 0.500 / 0.400 | - / 0.500 / 0.400 | - | 1 |" in md  # no NE, no curve
    assert "| learned, seed 0: 3D vs no vision | 3D > no vision | val_unseen | 1 / 0 |" in md
    before = {f: (out / f).read_bytes() for f in ("table2.json", "table2_outcomes.json", "table2.md")}
    (out / "table2.md").unlink()

    def no_run(*_: object) -> None:
        raise AssertionError("--redraw ran a unit")

    monkeypatch.setattr(table2, "config_for", no_run)
    monkeypatch.setattr(table2, "control_run", no_run)
    monkeypatch.setattr(table2, "variant_engine", no_run)
    assert table2.main(["--redraw", "--out", str(out), "--store", str(tmp_path / "s")]) == 0
    assert {f: (out / f).read_bytes() for f in before} == before  # the same files from what they record
    assert not (tmp_path / "s").exists()
    elsewhere = tmp_path / "typo"
    elsewhere.mkdir()
    assert table2.main(["--redraw", "--out", str(elsewhere)]) == 2  # nothing to redraw: said, not written
    assert "--redraw: " + str(elsewhere / "table2.json") + " does not exist" in capsys.readouterr().err
    assert list(elsewhere.iterdir()) == []


def test_comparisons_of_two_seeds_are_summarised_over_the_seeds() -> None:
    import table2

    paired = {f"learned, seed {s}, val_unseen: RGB vs 3D": {"claim": "3D > RGB", "only_a": a, "only_b": b,
                                                             "p_two_sided": p, "sr_difference": d}
              for s, a, b, p, d in ((0, 213, 164, 0.0133, 0.043), (1, 150, 170, 0.29, -0.017))}
    paired["learned, seed 0, val_seen: RGB vs 3D"] = {**paired["learned, seed 0, val_unseen: RGB vs 3D"]}
    got = table2.over_seeds(paired)
    assert list(got) == ["learned, val_unseen: RGB vs 3D"]  # val_seen has one seed: no summary
    m = got["learned, val_unseen: RGB vs 3D"]
    assert (m["seeds"], m["sr_difference"], m["mean_sr_difference"]) == ([0, 1], [0.043, -0.017], 0.013)
    assert (m["pooled"]["only_a"], m["pooled"]["only_b"]) == (363, 334)
    assert m["pooled"]["p_two_sided"] == pytest.approx(stats.binomtest(334, 697, 0.5).pvalue, rel=5e-3)


def test_late_sr_averages_a_runs_last_whole_split_evaluations() -> None:
    import table2

    curve = [{"iteration": 200 * i, "val_unseen_sr": 0.1 * i, "val_seen_sr": 0.5} for i in range(1, 8)]
    curve.insert(3, {"iteration": 650, "il": 1.0})  # a logged step without evaluations is not one
    assert table2.LATE == 5
    assert table2.late_sr(curve, "val_unseen") == pytest.approx((0.3 + 0.4 + 0.5 + 0.6 + 0.7) / 5)
    assert table2.late_sr(curve[:2], "val_unseen") == pytest.approx(0.15)  # fewer than five: all of them
    assert table2.late_sr(curve, "test") is None


def test_each_comparison_carries_its_late_difference_where_both_curves_are_known() -> None:
    import table2

    def curve(sr: float) -> list[dict]:
        return [{"iteration": 200 * i, "val_unseen_sr": sr + 0.01 * i} for i in range(1, 13)]

    runs = {s: [f"learned, seed {s}, 3D", f"learned, seed {s}, no vision"] for s in (0, 1)}
    paired = {f"learned, seed {s}, val_unseen: 3D vs no vision": {
        "claim": "3D > no vision", "runs": runs[s], "only_a": 9, "only_b": 3, "p_two_sided": 0.15,
        "sr_difference": 0.05} for s in (0, 1)}
    curves = {runs[0][0]: curve(0.30), runs[0][1]: curve(0.20), runs[1][0]: curve(0.25)}  # seed 1's blind: none
    got = table2.with_late(paired, curves)
    assert got["learned, seed 0, val_unseen: 3D vs no vision"]["late_sr_difference"] == pytest.approx(0.10)
    assert got["learned, seed 0, val_unseen: 3D vs no vision"]["late_sr_range"] == pytest.approx([0.10, 0.10])
    assert "late_sr_difference" not in got["learned, seed 1, val_unseen: 3D vs no vision"]
    assert "mean_late_sr_difference" not in table2.over_seeds(got)["learned, val_unseen: 3D vs no vision"]
    curves[runs[1][1]] = [{**c, "val_unseen_sr": c["val_unseen_sr"] - 0.1 * (i == 11)}
                          for i, c in enumerate(curve(0.25))]  # its final evaluation 10 points lower
    assert table2.with_late(got, curves)["learned, seed 1, val_unseen: 3D vs no vision"]["late_sr_range"] \
        == pytest.approx([0.0, 0.1])
    # evaluated only (row 6's runs): no late evaluations on either side, no late difference
    assert "late_sr_difference" not in table2.with_late(paired, {r: [] for r in runs[0]})[
        "learned, seed 0, val_unseen: 3D vs no vision"]
    curves[runs[1][1]] = curve(0.25)
    both = table2.over_seeds(table2.with_late(got, curves))["learned, val_unseen: 3D vs no vision"]
    assert both["mean_late_sr_difference"] == pytest.approx(0.05)


def test_a_run_recorded_without_a_curve_has_no_late_difference() -> None:
    import table2

    curve = [{"iteration": 200, "val_unseen_sr": 0.3}]
    doc = {"runs": {"learned, seed 0, 3D": {"final": {}, "curve": curve}, "learned, seed 0, no vision": {"final": {}}},
           "nav_curves": {f"{table2.ORACLE_NAV}, seed 0": curve}}
    assert table2.curves_of(doc) == {"learned, seed 0, 3D": curve, "learned, seed 0, no vision": [],
                                     f"{table2.ORACLE_NAV}, seed 0": curve}
    paired = {"learned, seed 0, val_unseen: 3D vs no vision": {"runs": ["learned, seed 0, 3D",
                                                                        "learned, seed 0, no vision"]}}
    assert "late_sr_difference" not in table2.with_late(paired, table2.curves_of(doc))[
        "learned, seed 0, val_unseen: 3D vs no vision"]


def test_each_no_vision_run_is_drawn_at_its_final_weights_and_at_its_late_mean(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.figure
    import table2

    drawn = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path, **kw: drawn.append(fig))
    final = {"val_unseen": {"sr": 0.19, "episodes": 1152}}
    doc = {"runs": {f"learned, seed 1, {table2.BLIND}": {"final": final, "curve": [
        {"iteration": 200 * i, "val_unseen_sr": 0.1 + 0.01 * i} for i in range(1, 13)]}}}
    blind, late = table2.baselines(doc)
    label = "no vision (row 1 with visual: none, seed 1)"
    assert blind == {label: final} and late == {label: {"val_unseen": pytest.approx(0.20)}}
    table2.picture(doc, tmp_path / "t2.png", blind, None, late)
    ys = sorted(round(float(line.get_ydata()[0]), 3) for line in drawn[0].axes[1].get_lines()
                if line.get_linestyle() == "--")
    assert ys == [0.19, 0.2]  # the final weights and the late mean, one line each
    assert not [line for line in drawn[0].axes[0].get_lines() if line.get_linestyle() == "--"]  # no val_seen


def test_the_picture_shows_every_interval_and_every_seeds_no_vision_run(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.figure
    import table2

    drawn = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path, **kw: drawn.append(fig))
    doc = {"runs": {"learned, seed 0, 3D + RGB*": {"final": {"val_seen": {"sr": 0.812, "episodes": 1056}}},
                    f"learned, seed 1, {table2.LONG}": {"final": {"val_unseen": {"sr": 0.3, "episodes": 1152}},
                                                        "curve": [{"iteration": 200, "val_unseen_sr": 0.26},
                                                                  {"iteration": 400, "val_unseen_sr": 0.30}]}},
           "nav_curves": {f"{table2.ORACLE_NAV}, seed 1": [{"iteration": 200, "val_unseen_sr": 0.5}]}}
    blind = {f"no vision, seed {s}": {"val_unseen": {"sr": 0.19 + 0.01 * s}} for s in range(4)}
    oracle = {0: {"val_unseen": {"sr": 0.23, "episodes": 1152}}, 1: {"val_unseen": {"sr": 0.92, "episodes": 1152}}}
    table2.picture(doc, tmp_path / "t2.png", blind, oracle)
    axes = drawn[0].axes
    # the navigation study's oracle run: a square per seed at row 1, on the held-out panel only
    squares = [line.get_xydata()[0] for line in axes[1].get_lines() if line.get_marker() == "s"]
    assert sorted(round(float(y), 2) for _, y in squares) == [0.23, 0.92] and len({x for x, _ in squares}) == 2
    assert not [line for line in axes[0].get_lines() if line.get_marker() == "s"]
    # the late means: a cross where a run's curve has evaluations of the split (the control, oracle seed 1)
    crosses = sorted(round(float(line.get_xydata()[0][1]), 2) for line in axes[1].get_lines()
                     if line.get_marker() == "x")
    assert crosses == [0.28, 0.5] and not [line for line in axes[0].get_lines() if line.get_marker() == "x"]
    top = table2.sr_interval(0.92, 1152)[1]
    assert axes[0].get_ylim()[1] >= top and axes[1].get_ylim()[1] >= top  # nothing clipped, one y for both
    labels = [t.get_text() for t in axes[-1].get_legend().get_texts()]
    assert [t for t in labels if t.startswith("no vision")] == list(blind)  # a line per seed, however many
    assert table2.LONG_LABEL in labels  # the control, beside row 2
    assert sum("last 5 evaluations" in t for t in labels) == 1
    # the legend beside the panels, over no data (it hid a held-out SR of 0.42 when inside)
    drawn[0].canvas.draw()
    box = axes[-1].get_legend().get_window_extent()
    assert all(not box.overlaps(ax.get_window_extent()) for ax in axes)


def test_table_2s_own_oracle_row_1_is_drawn_beside_the_navigation_studys(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.figure
    import table2

    drawn = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, path, **kw: drawn.append(fig))
    final = {"val_unseen": {"sr": 0.31, "episodes": 1152}}
    doc = {"runs": {"oracle, seed 2, 3D": {"final": final}, "oracle, seed 2, RGB*": {"final": final}}}
    table2.picture(doc, tmp_path / "t2.png", None, {2: {"val_unseen": {"sr": 0.29, "episodes": 1152}}})
    lines = drawn[0].axes[1].get_lines()
    dots = sorted(float(line.get_xydata()[0][0]) for line in lines if line.get_marker() == "o")
    squares = [float(line.get_xydata()[0][0]) for line in lines if line.get_marker() == "s"]
    assert len(dots) == 2 and dots[1] == pytest.approx(2.15)  # row 3 on the oracle's labels
    assert len(squares) == 1 and abs(squares[0] - dots[0]) > 0.1  # the square is not under Table 2's dot


def test_a_study_names_the_kernels_that_keep_it_from_the_committed_bytes() -> None:
    from common import CAPS, kernel_note

    avx512 = "sse4_2 avx avx2 fma avx512f avx512bw"
    assert kernel_note("AVX2", "sse4_2 avx avx2 fma", {}) is None  # the committed results' machine
    assert kernel_note("AVX2", avx512, {"ONEDNN_MAX_CPU_ISA": "AVX2"}) is None  # capped: the same bytes
    both = kernel_note("AVX512", avx512, {})
    assert "ATen AVX512 and oneDNN AVX-512" in both and CAPS in both
    onednn = kernel_note("AVX2", avx512, {"ATEN_CPU_CAPABILITY": "avx2"})  # ATen capped, oneDNN not
    assert "oneDNN AVX-512" in onednn and "ATen" not in onednn
    assert "will not give their bytes" in kernel_note("DEFAULT", "sse4_2", {})
