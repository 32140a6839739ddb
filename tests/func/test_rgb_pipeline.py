"""The RGB branch end to end on a synthetic scan: features extracted from the colour images
through a tiny ResNet, the five settings' building blocks (RGB, fused, RGB* by distillation),
and the TSV round trip (export -> import through the TSV pipeline gives the same features)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_navigation_pipeline import TINY_NAV, TINY_PRETRAIN, _weight_names

from conftest import new_engine
from tiny_models import rgb_world
from vln3d.cli import main
from vln3d.config import Config, RunOptions
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record
from vln3d.stages import rgb_pipeline, rgb_tsv_pipeline


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return rgb_world(tmp_path_factory.mktemp("rgb"))


def _engine(tmp: Path, data: Path, weights: Path, nav: dict, pipeline=None, sections: dict | None = None) -> Engine:
    extract = {"backbone": "resnet18", "weights": str(weights), "view_width": 40, "view_height": 30,
               "input_size": 32}
    sec = {"pretrain": TINY_PRETRAIN, "rgb_extract": extract, "train_navigator": {**TINY_NAV, **nav},
           **(sections or {})}
    return new_engine(tmp, sections=sec, pipeline=pipeline or rgb_pipeline(), manifests=str(tmp / "m"), data_root=data)


def _metrics(eng: Engine) -> dict:
    return outputs(eng, "train_navigator@*")["metrics"]


@pytest.mark.slow  # a training loop: make test-slow
def test_fused_and_distilled_rgb_branches(tmp_path: Path, scan: tuple[Path, Path]) -> None:
    data, weights = scan
    eng = _engine(tmp_path, data, weights, {"visual": "f_sem+rgb"})
    rep = run(eng, progress=False)
    assert rep.ok, rep.failures
    feats = outputs(eng, "rgb_features@synth000000")["features"]
    assert feats.dtype == np.float32 and feats.shape[1:] == (36, 512) and np.isfinite(feats).all()
    assert feats.std(axis=1).mean() > 0  # the 36 views differ
    m = _metrics(eng)
    assert m["branches"] == ["3d", "rgb"] and m["acting"] == ["3d", "rgb"] and "val_seen" in m["final"]
    # RGB*: stage 1 trains 3D only; its weights are the teacher the RGB branch first mimics
    eng3d = _engine(tmp_path, data, weights, {"visual": "f_sem"})
    assert run(eng3d, stages=["train_navigator"], progress=False).ok
    assert main(["export", "navigator", "--out", str(tmp_path / "3d.safetensors"), "--store", str(tmp_path / "store"),
                 "--manifests", str(tmp_path / "m"), "--data-root", str(data)]) == 0
    star = {"visual": "rgb", "init_weights": str(tmp_path / "3d.safetensors"),
            "schedule": {**TINY_NAV["schedule"], "distill_iterations": 2}}
    eng_s = _engine(tmp_path, data, weights, star)
    rep = run(eng_s, stages=["train_navigator"], progress=False)
    assert rep.ok, rep.failures
    m = _metrics(eng_s)
    assert m["acting"] == ["rgb"] and m["initialised"] == ["3d"]
    assert [("distill" in c, "il" in c) for c in m["curve"]] == [(True, False)] * 2 + [(False, True)] * 3
    assert m["curve"][0]["distill"] > 0
    _, rec = unit_record(eng_s, "train_navigator@*")
    names = _weight_names(eng_s, rec)
    assert any(k.startswith("nav.branches.rgb.") for k in names)
    # distillation without a teacher is refused, naming the setting
    bad = _engine(tmp_path, data, weights, {"visual": "rgb", "schedule": {**TINY_NAV["schedule"],
                                                                          "distill_iterations": 2}})
    rep = run(bad, stages=["train_navigator"], keep_going=True, progress=False)
    assert not rep.ok and "distill_iterations needs init_weights" in str(rep.failures)


def test_tsv_export_and_import_round_trip(tmp_path: Path, scan: tuple[Path, Path]) -> None:
    data, weights = scan
    eng = _engine(tmp_path, data, weights, {"visual": "rgb"})
    assert run(eng, stages=["rgb_features"], progress=False).ok
    tsv = tmp_path / "feats.tsv"
    assert main(["export", "rgb", "--out", str(tsv), "--store", str(tmp_path / "store"), "--manifests",
                 str(tmp_path / "m"), "--data-root", str(data)]) == 0
    extracted = outputs(eng, "rgb_features@synth000000")["features"]
    h5 = tmp_path / "feats.h5"  # HAMT's layout: 36 rows per viewpoint, image_w / image_h / vfov on each dataset
    assert main(["export", "rgb", "--format", "hdf5", "--out", str(h5), "--store", str(tmp_path / "store"),
                 "--manifests", str(tmp_path / "m"), "--data-root", str(data)]) == 0
    import h5py

    index = outputs(eng, "rgb_features@synth000000")["index"]
    with h5py.File(h5, "r") as f:
        d = f[f"synth000000_{index['viewpoints'][0]}"]
        assert d.shape == (36, 512) and np.array_equal(d[...], np.asarray(extracted[0]))
        assert (d.attrs["image_w"], d.attrs["image_h"], d.attrs["vfov"]) == (index["image_w"], index["image_h"],
                                                                             index["vfov"])
    sections = {"dataset": {"connectivity_dir": str(data / "connectivity"), "r2r_dir": str(data / "r2r")},
                "rgb_features": {"tsv": str(tsv), "dim": 512, "image_w": 40, "image_h": 30}}
    eng2 = Engine.from_config(Config(RunOptions(), {**sections, "train_navigator": {**TINY_NAV, "visual": "rgb"}},
                                     "t"), pipeline=rgb_tsv_pipeline(), store=str(tmp_path / "store2"),
                              manifests=str(tmp_path / "m2"))
    rep = run(eng2, progress=False)
    assert rep.ok, rep.failures
    imported = outputs(eng2, "rgb_features@synth000000")["features"]
    assert imported.tobytes() == np.asarray(extracted).tobytes()
    assert _metrics(eng2)["acting"] == ["rgb"]
    main(["export", "rgb", "--out", str(tmp_path / "again.tsv"), "--store", str(tmp_path / "store2"),
          "--manifests", str(tmp_path / "m2")])
    assert (tmp_path / "again.tsv").read_bytes() == tsv.read_bytes()
    # a TSV that lacks one of the scan's viewpoints is refused, naming the file and scan
    lines = tsv.read_bytes().split(b"\r\n")
    (tmp_path / "short.tsv").write_bytes(b"\r\n".join(lines[1:]))
    sections["rgb_features"]["tsv"] = str(tmp_path / "short.tsv")
    eng3 = Engine.from_config(Config(RunOptions(), {**sections, "train_navigator": {**TINY_NAV, "visual": "rgb"}},
                                     "t"), pipeline=rgb_tsv_pipeline(), store=str(tmp_path / "store3"),
                              manifests=str(tmp_path / "m3"))
    rep = run(eng3, stages=["rgb_features"], keep_going=True, progress=False)
    assert not rep.ok and "short.tsv: scan synth000000 lacks 1 of its graph's viewpoints" in str(rep.failures)
    # sizes other than the configured ones are refused, naming the viewpoint and both values
    sections["rgb_features"] = {"tsv": str(tsv), "dim": 512}  # default 640 x 480, the file says 40 x 30
    eng4 = Engine.from_config(Config(RunOptions(), {**sections, "train_navigator": {**TINY_NAV, "visual": "rgb"}},
                                     "t"), pipeline=rgb_tsv_pipeline(), store=str(tmp_path / "store4"),
                              manifests=str(tmp_path / "m4"))
    rep = run(eng4, stages=["rgb_features"], keep_going=True, progress=False)
    assert not rep.ok and "has image_w, image_h, vfov (40, 30, 60), config says (640, 480, 60)" in str(rep.failures)


@pytest.mark.slow  # a training loop: make test-slow
def test_ablate_writes_the_six_rows_of_table_2(tmp_path: Path, scan: tuple[Path, Path],
                                              capsys: pytest.CaptureFixture) -> None:
    import json

    from vln3d.config import load_config
    from vln3d.experiments.ablate import SETTINGS, setting_config, split_config
    from vln3d.pipeline.read import unit_record

    data, weights = scan
    nav = {**TINY_NAV, "schedule": {**TINY_NAV["schedule"], "iterations": 2}}
    cfg = {"run": {"pipeline": "vln3d.stages:rgb_pipeline", "manifests": str(tmp_path / "m")},
           "pretrain": TINY_PRETRAIN, "train_navigator": nav,
           "rgb_extract": {"backbone": "resnet18", "weights": str(weights), "view_width": 40, "view_height": 30,
                           "input_size": 32},
           "ablate": {"distill_iterations": 1, "out": str(tmp_path / "out")}}
    (tmp_path / "ablation.yaml").write_text(json.dumps(cfg))
    assert main(["ablate", "--config", str(tmp_path / "ablation.yaml"), "--store", str(tmp_path / "store"),
                 "--data-root", str(data), "--quiet"]) == 0
    table = json.loads((tmp_path / "out" / "ablation.json").read_text())
    rows = table["settings"]
    assert list(rows) == ["3D", "RGB", "RGB*", "3D + RGB", "3D + RGB*", "3D + RGB*†"]
    acting = {k: v.get("acting") for k, v in rows.items()}
    assert acting == {"3D": ["3d"], "RGB": ["rgb"], "RGB*": ["rgb"], "3D + RGB": ["3d", "rgb"],
                      "3D + RGB*": ["3d", "rgb"], "3D + RGB*†": None}
    # rows 4 and 5 differ only in the RGB branch's start: the same 3D weights, the same fine-tuning
    assert rows["3D + RGB"]["initialised"] == ["3d"] == rows["3D + RGB*"]["initialised"]
    tuned = {k: [c["iteration"] for c in rows[k]["curve"]][-1] for k in ("3D + RGB", "3D + RGB*")}
    assert tuned["3D + RGB*"] - tuned["3D + RGB"] == 1  # row 5's one distillation iteration comes first
    # row 6 re-evaluates row 5's trained weights with 30 actions: the same weights, nothing retrained
    assert rows["3D + RGB*†"]["max_steps"] == 30 and rows["3D + RGB*†"]["final"]["val_seen"]["episodes"] > 0
    base, params = split_config(load_config(tmp_path / "ablation.yaml"))
    engines = {k: Engine.from_config(setting_config(base, k, params, tmp_path / "out" / "3d.safetensors"),
                                     store=str(tmp_path / "store"), data_root=str(data))
               for k in ("3D + RGB*", "3D + RGB*†")}
    _, trained = unit_record(engines["3D + RGB*"], "train_navigator@*")
    _, evaluated = unit_record(engines["3D + RGB*†"], "evaluate_navigator@*")
    assert evaluated["inputs"]["weights"] == trained["outputs"]["weights"]["digest"]
    assert engines["3D + RGB*"].params["train_navigator"] == engines["3D + RGB*†"].params["train_navigator"]
    md = (tmp_path / "out" / "ablation.md").read_text()
    assert md.startswith("| model | setting | 3D | RGB | RGB* | val_seen TL | val_seen NE | val_seen SR |")
    assert [ln.split(" | ")[0] for ln in md.splitlines()[2:]] == [f"| {SETTINGS[k]['row']}" for k in rows]
    assert "| 3 | RGB* |  |  | ✓ |" in md and "| 4 | 3D + RGB | ✓ | ✓ |  |" in md
    assert (tmp_path / "out" / "ablation.png").stat().st_size > 1000
    assert (tmp_path / "out" / "3d.safetensors").is_file()
    assert len(list((tmp_path / "m").iterdir())) == 6  # one manifest folder per row
    (tmp_path / "bad.yaml").write_text(json.dumps({**cfg, "ablate": {"settings": ["4D"]}}))
    assert main(["ablate", "--config", str(tmp_path / "bad.yaml"), "--store", str(tmp_path / "store"),
                 "--data-root", str(data), "--quiet"]) != 0
    assert "ablate.settings ['4D']: choose from ['3D', 'RGB'" in capsys.readouterr().err


def test_init_backbone_writes_a_loadable_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from vln3d.models.resnet import load_backbone

    assert main(["init-backbone", "--name", "resnet18", "--seed", "3", "--out", str(tmp_path / "a.safetensors")]) == 0
    main(["init-backbone", "--name", "resnet18", "--seed", "3", "--out", str(tmp_path / "b.safetensors")])
    assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()
    assert load_backbone("resnet18", tmp_path / "a.safetensors").dim == 512
    assert main(["init-backbone", "--name", "resnet7", "--out", str(tmp_path / "c.safetensors")]) == 2
    assert "--name: backbone 'resnet7' is not one of" in capsys.readouterr().err
