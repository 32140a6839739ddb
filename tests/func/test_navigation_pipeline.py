"""The navigation stages through the engine: on a synthetic scan with F_sem, and on real R2R
graphs without images (the no-vision pipeline); exported trajectories score as recorded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from realdata import real_data
from vln3d.cli import main
from vln3d.config import Config, RunOptions
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.errors import ConfigError
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record
from vln3d.stages import default_pipeline, navigation_pipeline
from vln3d.store.codecs import load_artifact

TINY_PRETRAIN = {"steps": 2, "eval_every": 2, "checkpoint_every": 2, "batch_size": 2, "queries_per_viewpoint": 8,
                 "encoder": {"widths": [8, 8, 8, 8, 8], "out_channels": 64}, "head": {"dim": 64, "heads": 4,
                                                                                      "hidden": 32}}
TINY_NAV = {"model": {"hidden": 32, "heads": 2, "visual_dim": 64},
            "schedule": {"iterations": 3, "batch_size": 4, "eval_every": 2, "checkpoint_every": 2},
            "eval_splits": ["val_seen"]}


def _weight_names(eng: Engine, rec: dict) -> list[str]:
    from safetensors import safe_open

    path = load_artifact(eng.objects, rec["outputs"]["weights"])
    with safe_open(str(path), "pt") as f:
        return list(f.keys())


def test_synthetic_scan_with_f_sem(tmp_path: Path) -> None:
    data = tmp_path / "mp"
    generate(data, SynthParams(scans=1, width=48, height=40, episodes_per_scan=8), progress=False)
    eng = Engine.from_config(Config(RunOptions(), {"pretrain": TINY_PRETRAIN, "train_navigator": TINY_NAV}, "t"),
                             pipeline=default_pipeline(), store=str(tmp_path / "store"),
                             manifests=str(tmp_path / "m"), data_root=str(data))
    assert run(eng, stages=["train_navigator"], progress=False).ok
    _, rec = unit_record(eng, "train_navigator@*")
    metrics = load_artifact(eng.objects, rec["outputs"]["metrics"])
    assert metrics["visual"] == "f_sem" and [c["iteration"] for c in metrics["curve"]] == [1, 2, 3]
    assert "val_seen_sr" in metrics["curve"][1]
    assert [k for k in _weight_names(eng, rec) if "vis_pos" in k]  # F_sem tokens with positions
    final = metrics["final"]["val_seen"]
    out = tmp_path / "traj.json"
    assert main(["export", "trajectories", "--split", "val_seen", "--out", str(out), "--store",
                 str(tmp_path / "store"), "--manifests", str(tmp_path / "m"), "--data-root", str(data)]) == 0
    assert main(["evaluate", "--split", "val_seen", "--trajectories", str(out), "--r2r-dir", str(data / "r2r"),
                 "--connectivity-dir", str(data / "connectivity"), "--json"]) == 0
    states = outputs(eng, "encode_instructions@synth000000")["states"]
    assert states.dtype == np.float16 and states.shape[1:] == (80, 384)
    assert len(json.loads(out.read_text())) == final["episodes"]
    # stage 2 of a schedule starts from exported weights: a hashed source, so another file retrains
    weights = tmp_path / "stage1.safetensors"
    assert main(["export", "navigator", "--out", str(weights), "--store", str(tmp_path / "store"),
                 "--manifests", str(tmp_path / "m"), "--data-root", str(data)]) == 0
    nav2 = {**TINY_NAV, "init_weights": str(weights), "schedule": {**TINY_NAV["schedule"], "iterations": 1}}
    eng2 = Engine.from_config(Config(RunOptions(), {"pretrain": TINY_PRETRAIN, "train_navigator": nav2}, "t"),
                              pipeline=default_pipeline(), store=str(tmp_path / "store"),
                              manifests=str(tmp_path / "m"), data_root=str(data))
    rep = run(eng2, stages=["train_navigator"], progress=False)
    assert rep.ok and [s.ran for s in rep.stages if s.stage == "train_navigator"] == [1]
    weights.unlink()  # refused before anything runs, naming the key (a shared source)
    with pytest.raises(ConfigError, match=r"cannot run: train_navigator.init_weights .* is not a file"):
        run(eng2, stages=["train_navigator"], force=True, keep_going=True, progress=False)


def test_no_vision_pipeline_on_real_graphs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    scan = "8194nk5LbLH"  # a val_unseen scan: 3 splits' files are read, its episodes are all val_unseen
    data = real_data()  # the full release, or the committed sample: the same two scans either way
    sections = {"dataset": {"connectivity_dir": str(data.connectivity),
                            "r2r_dir": str(data.r2r), "scans": [scan, "8WUmhLawc2A"]},
                "train_navigator": {**TINY_NAV, "visual": "none", "eval_splits": ["val_unseen"],
                                    "model": {"hidden": 32, "heads": 2}}}
    eng = Engine.from_config(Config(RunOptions(), sections, "t"), pipeline=navigation_pipeline(),
                             store=str(tmp_path / "store"), manifests=str(tmp_path / "m"))
    rep = run(eng, progress=False)
    assert rep.ok, rep.failures
    _, rec = unit_record(eng, "train_navigator@*")
    metrics = load_artifact(eng.objects, rec["outputs"]["metrics"])
    assert metrics["visual"] == "none" and metrics["final"]["val_unseen"]["episodes"] == 45  # its 15 paths x 3
    assert not [k for k in _weight_names(eng, rec) if "vis_pos" in k]  # the ablation has no token positions
    bad = dict(sections, train_navigator={**sections["train_navigator"], "visual": "f_sem"})
    eng2 = Engine.from_config(Config(RunOptions(), bad, "t"), pipeline=navigation_pipeline(),
                              store=str(tmp_path / "store"), manifests=str(tmp_path / "m2"))
    rep2 = run(eng2, keep_going=True, progress=False)
    assert not rep2.ok and "visual: f_sem needs the encode stage" in str(rep2.failures)
