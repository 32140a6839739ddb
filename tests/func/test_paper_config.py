"""configs/paper.yaml end to end on a synthetic data root at smoke scale (a tiny local 150-class
segmenter, sizes shrunk with --set), its fail-fast without a segmenter checkpoint, and stage 3
(configs/paper-stage3.yaml: the 3D stages joined with an R2R feature TSV written here)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import new_engine
from tiny_models import tiny_segmenter
from vln3d.cli import main
from vln3d.config import apply_overrides, load_config
from vln3d.data.rgb_tsv import Row, write_tsv
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.pipeline import Engine
from vln3d.pipeline.read import outputs

pytestmark = pytest.mark.slow  # the slow training loops: `make test-slow` (CI runs it after `make test`)

REPO = Path(__file__).resolve().parents[2]
# paper.yaml at smoke scale: only sizes and the two checkpoints this machine lacks (BERT -> MiniLM)
SMALL = ["encode_instructions.model_dir=''", "train_navigator.model.text_dim=384", "train_navigator.init_weights=''",
         "pretrain.steps=2", "pretrain.eval_every=2", "pretrain.checkpoint_every=2", "pretrain.batch_size=2",
         "pretrain.queries_per_viewpoint=8", "pretrain.encoder.widths=[8,8,8,8,8]", "pretrain.encoder.out_channels=64",
         "pretrain.head.dim=64", "pretrain.head.heads=4", "pretrain.head.hidden=32",
         "train_navigator.model.hidden=32", "train_navigator.model.heads=2", "train_navigator.model.visual_dim=64",
         "train_navigator.schedule.iterations=3", "train_navigator.schedule.batch_size=4",
         "train_navigator.schedule.eval_every=2", "train_navigator.schedule.checkpoint_every=2",
         "train_navigator.eval_splits=[val_seen]"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("paper")
    generate(root / "mp", SynthParams(scans=1, width=64, height=48, episodes_per_scan=8), progress=False)
    # a leaderboard-style test split: val_seen's instructions with each path cut to its start (no goals)
    r2r = root / "mp" / "r2r"
    test = [{**e, "path": e["path"][:1], "path_id": 90000 + i} for i, e in
            enumerate(json.loads((r2r / "R2R_val_seen.json").read_text()))]
    for e in test:
        e.pop("distance", None)
    (r2r / "R2R_test.json").write_text(json.dumps(test))
    tiny_segmenter(root / "segmenter")
    return {"root": root, "data": root / "mp", "segmenter": root / "segmenter"}


def _flags(world: dict[str, Path], config: str, *settings: str) -> list[str]:
    sets = [f for s in settings for f in ("--set", s)]
    return ["--config", str(REPO / "configs" / config), "--data-root", str(world["data"]),
            "--store", str(world["root"] / "store"), "--manifests", str(world["root"] / "m"), "--quiet", *sets]


def test_without_a_segmenter_checkpoint_it_stops_before_anything_runs(world: dict[str, Path], tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    store = tmp_path / "store"
    code = main(["run", "--config", str(REPO / "configs" / "paper.yaml"), "--data-root", str(world["data"]),
                 "--store", str(store), "--manifests", str(tmp_path / "m"), "--set",
                 f"segment.model_dir={tmp_path / 'nowhere'}"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "segment.model_dir" in err and "150 ADE20K classes" in err and "config.json" in err
    assert not store.exists()  # nothing ran: no store, no mesh oracle in its place


def test_a_segmenter_with_other_classes_is_refused_by_name(world: dict[str, Path], tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    import transformers as tf

    cfg = tf.SegformerConfig(num_labels=19, hidden_sizes=[8, 16, 24, 32], depths=[1, 1, 1, 1],
                             num_attention_heads=[1, 1, 1, 1], decoder_hidden_size=16)
    tf.SegformerForSemanticSegmentation(cfg).save_pretrained(tmp_path / "city")
    code = main(["run", *_flags(world, "paper.yaml", f"segment.model_dir={tmp_path / 'city'}")])
    err = capsys.readouterr().err
    assert code == 2 and "has 19 classes, not ADE20K's 150" in err


@pytest.fixture(scope="module")
def trained(world: dict[str, Path]) -> dict[str, Path]:
    """paper.yaml run once at smoke scale on the world's store: what the tests after it read (each
    of them also runs alone, e.g. with -k)."""
    assert main(["run", *_flags(world, "paper.yaml", f"segment.model_dir={world['segmenter']}", *SMALL)]) == 0
    return world


def test_paper_yaml_runs_every_stage_with_a_local_segmenter(trained: dict[str, Path]) -> None:
    world = trained
    eng = _engine(world, "paper.yaml", f"segment.model_dir={world['segmenter']}", *SMALL)
    assert eng.params["segment"].segmenter == "hf" and eng.params["project"].stride == 1
    assert eng.params["train_navigator"].schedule.il_norm == "episode"
    metrics = outputs(eng, "train_navigator@*")["metrics"]
    assert metrics["visual"] == "f_sem" and metrics["final"]["val_seen"]["episodes"] > 0
    assert "il" in metrics["curve"][-1] and "rl" in metrics["curve"][-1]
    labels = outputs(eng, f"segment@synth000000/{eng.universe['synth000000'][0]}")["labels"]
    assert labels.shape[0] == 18  # labelled by the model, through the hf path
    # evaluate_navigator, a step of its own: val_seen scored, test (no goals) trajectories only
    ev = outputs(eng, "evaluate_navigator@*")
    assert ev["metrics"]["splits"]["val_seen"]["scored"] and ev["metrics"]["splits"]["val_seen"]["episodes"] > 0
    assert ev["metrics"]["splits"]["test"]["scored"] is False
    assert ev["metrics"]["splits"]["val_seen"]["sr"] == metrics["final"]["val_seen"]["sr"]  # the same greedy run


def test_the_leaderboard_submission_for_the_test_split(trained: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    world = trained
    out = world["root"] / "test_submission.json"
    seg = f"segment.model_dir={world['segmenter']}"
    assert main(["export", "trajectories", "--split", "test", "--out", str(out),
                 *_flags(world, "paper.yaml", seg, *SMALL)]) == 0
    assert "the leaderboard scores it" in capsys.readouterr().out
    sub = json.loads(out.read_text())
    test = json.loads((world["data"] / "r2r" / "R2R_test.json").read_text())
    assert {t["instr_id"] for t in sub} == {f"{e['path_id']}_{k}" for e in test for k in range(len(e["instructions"]))}
    assert all(t["trajectory"][0][0] == next(e["path"][0] for e in test if t["instr_id"].startswith(f"{e['path_id']}_"))
               for t in sub)  # each starts where its episode starts, in [viewpoint, heading, elevation] steps


def test_30_actions_re_evaluate_the_same_weights_without_retraining(trained: dict[str, Path]) -> None:
    world = trained
    from vln3d.pipeline import run

    seg = f"segment.model_dir={world['segmenter']}"
    eng = _engine(world, "paper.yaml", seg, *SMALL, "evaluate_navigator.max_steps=30")
    report = run(eng, progress=False)
    ran = {s.stage: s.ran for s in report.stages}
    assert report.ok and ran["evaluate_navigator"] == 1 and ran["train_navigator"] == 0 and ran["pretrain"] == 0
    assert outputs(eng, "evaluate_navigator@*")["metrics"]["max_steps"] == 30


def _engine(world: dict[str, Path], config: str, *settings: str) -> Engine:
    cfg = apply_overrides(load_config(REPO / "configs" / config), list(settings))
    return new_engine(world["root"], config=cfg, manifests=str(world["root"] / "m"), data_root=world["data"])


def _places_tsv(world: dict[str, Path]) -> Path:
    """A tiny stand-in for the R2R release's Places365 TSV: 36 x 16 random features a viewpoint."""
    tsv = world["root"] / "places365.tsv"
    if not tsv.is_file():
        stage2 = _engine(world, "paper.yaml", f"segment.model_dir={world['segmenter']}", *SMALL)
        graph_ids = outputs(stage2, "encode@synth000000")["index"]["viewpoints"]
        rng = np.random.default_rng(0)
        write_tsv([Row("synth000000", vp, 640, 480, 60, rng.standard_normal((36, 16)).astype(np.float32))
                   for vp in graph_ids], tsv)
    return tsv


def test_stage_3_joins_the_3d_stages_with_an_r2r_feature_tsv(trained: dict[str, Path]) -> None:
    """3D + RGB* from the stage-2 export: the RGB branch reads the TSV, the 3D units are reused."""
    world = trained
    seg = f"segment.model_dir={world['segmenter']}"
    stage2 = _engine(world, "paper.yaml", seg, *SMALL)
    init = world["root"] / "stage2.safetensors"
    assert main(["export", "navigator", "--out", str(init), *_flags(world, "paper.yaml", seg, *SMALL)]) == 0
    tsv = _places_tsv(world)
    settings = [seg, *SMALL, f"rgb_features.tsv={tsv}", "rgb_features.dim=16", f"train_navigator.init_weights={init}",
                "train_navigator.schedule.distill_iterations=2"]
    assert main(["run", *_flags(world, "paper-stage3.yaml", *settings)]) == 0
    eng = _engine(world, "paper-stage3.yaml", *settings)
    assert eng.params["train_navigator"].fusion == "attention"  # the paper's single navigator
    assert [s.name for s in eng.pipeline.order][-3:] == ["encode", "train_navigator", "evaluate_navigator"]
    from vln3d.pipeline import status

    assert all(r.state == "FRESH" for r in status(eng))
    metrics = outputs(eng, "train_navigator@*")["metrics"]
    assert metrics["visual"] == "f_sem+rgb" and metrics["final"]["val_seen"]["episodes"] > 0
    assert any("distill" in c for c in metrics["curve"])
    assert metrics["branches"] == ["3d", "rgb"] and metrics["acting"] == ["3d", "rgb"]
    # the 3D units are stage 2's: pretrain and encode ran once for both configs
    assert outputs(eng, "encode@synth000000")["index"] == outputs(stage2, "encode@synth000000")["index"]


def _flat(obj: object, prefix: str = "") -> dict[str, object]:
    import dataclasses

    out: dict[str, object] = {}
    for k, v in (dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj).items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_table_2_at_the_papers_scale_runs_its_six_rows_each_one_change_from_its_neighbour(
        trained: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    """configs/paper-ablation.yaml through `pipeline ablate` at smoke scale (rows 1-3 from scratch:
    the stage-1 exports are ''): the paper's fusion, and each row's navigator params differ from
    its comparison row's in the one thing the paper varies."""
    from vln3d.experiments.ablate import setting_config, split_config

    world = trained
    out, manifests = world["root"] / "paper-ablation", world["root"] / "paper-ablation-m"
    settings = [f"segment.model_dir={world['segmenter']}", *SMALL, f"rgb_features.tsv={_places_tsv(world)}",
                "rgb_features.dim=16", "ablate.rgb_init=''", "ablate.distill_iterations=2", f"ablate.out={out}",
                f"run.manifests={manifests}"]
    flags = ["--config", str(REPO / "configs" / "paper-ablation.yaml"), "--data-root", str(world["data"]),
             "--store", str(world["root"] / "store"), "--quiet", *[f for s in settings for f in ("--set", s)]]
    assert main(["ablate", *flags]) == 0
    rows = json.loads((out / "ablation.json").read_text())["settings"]
    assert list(rows) == ["3D", "RGB", "RGB*", "3D + RGB", "3D + RGB*", "3D + RGB*†"]
    assert all(rows[k]["final"]["val_seen"]["episodes"] > 0 for k in rows)
    assert rows["RGB*"]["initialised"] == ["3d"]  # the teacher only: row 2's start otherwise
    config = apply_overrides(load_config(REPO / "configs" / "paper-ablation.yaml"), settings)
    base, params = split_config(config)
    nav = {k: _flat(Engine.from_config(setting_config(base, k, params, out / "3d.safetensors"),
                                       store=str(world["root"] / "store"), data_root=str(world["data"])
                                       ).params["train_navigator"]) for k in rows}
    assert nav["3D + RGB"]["fusion"] == "attention" == nav["3D + RGB*"]["fusion"]

    def changed(a: str, b: str) -> set[str]:
        return {k for k in nav[a] if nav[a][k] != nav[b][k]}

    assert changed("3D", "RGB") == {"visual"}
    assert changed("RGB", "RGB*") == {"schedule.distill_iterations", "teacher_weights"}
    assert changed("3D", "3D + RGB") == {"visual", "init_weights"}  # row 1's trained weights, continued
    assert changed("3D + RGB", "3D + RGB*") == {"schedule.distill_iterations"}
    assert changed("3D + RGB*", "3D + RGB*†") == set()  # row 6: the same weights, evaluated with 30 actions
    # at the paper's scale row 1 starts from stage 1, so rows 2 and 3 must too (their own stage 1)
    refused = [*flags, "--set", f"train_navigator.init_weights={out / '3d.safetensors'}"]
    assert main(["ablate", *refused]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ablate.rgb_init is empty" in err and "paper-stage1-rgb.yaml" in err
    assert main(["ablate", *flags, "--set", f"ablate.rgb_init={out / 'nowhere.safetensors'}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ablate.rgb_init" in err and "nowhere.safetensors' is not a file" in err


def test_a_dry_run_of_paper_yaml_without_data_or_checkpoints_shows_the_run_and_its_cost(
        tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    """`pipeline run --config configs/paper.yaml --dry` on a machine with nothing: the stages, the
    units each would run at Matterport3D's size, each missing checkpoint and folder by key, the
    projected cost from the cost table, exit 0; nothing written."""
    monkeypatch.chdir(tmp_path)  # models/... are relative: none of them here
    store = tmp_path / "store"
    code = main(["run", "--config", str(REPO / "configs" / "paper.yaml"), "--store", str(store), "--dry"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.startswith("cannot plan the run from the data yet") and "the data: give --data-root" in out
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln and ln.split()[0] in
            ("cameras", "segment", "project", "voxelize", "sample_queries", "pretrain", "encode",
             "encode_instructions", "train_navigator", "evaluate_navigator")}
    assert len(rows) == 10 and rows["cameras"][1:3] == ["viewpoint", "10,567"] and rows["pretrain"][1:3] == ["all", "1"]
    assert rows["encode_instructions"][1:3] == ["scan", "90"]
    assert "segment.model_dir 'models/upernet-swin-ade20k'" in out and "models/bert-base-uncased" in out
    assert "train_navigator.init_weights 'models/navigator-stage1.safetensors'" in out
    assert "measured: python benchmarks/navigator_paper.py" in out and "assumed: UperNet + Swin-B" in out
    assert not store.exists()
    assert main(["run", "--config", str(REPO / "configs" / "paper.yaml"), "--store", str(store), "--dry",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    by = {s["stage"]: s for s in doc["stages"]}
    assert doc["preview"] and by["train_navigator"]["cpu_h"] > 24 * 30  # months of CPU: the table's figure
    assert by["segment"]["gpu_h"] == pytest.approx(7.4 * 10567 / 3600)
    assert doc["totals"]["disk_gb"] > 1


def test_a_dry_run_with_a_data_root_but_no_checkpoints_counts_the_data(world: dict[str, Path],
                                                                       capsys: pytest.CaptureFixture) -> None:
    code = main(["run", "--config", str(REPO / "configs" / "paper.yaml"), "--data-root", str(world["data"]),
                 "--store", str(world["root"] / "dry-store"), "--dry", "--set", "segment.model_dir=/nowhere"])
    out = capsys.readouterr().out
    assert code == 0 and "  segment: segment.model_dir '/nowhere'" in out and "the data:" not in out
    cams = next(ln.split() for ln in out.splitlines() if ln.startswith("cameras "))
    assert cams[1] == "viewpoint" and 0 < int(cams[2]) < 100  # the synthetic scan's viewpoints
    assert "units at the size of the data root" in out
