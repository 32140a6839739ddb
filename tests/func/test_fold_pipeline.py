"""configs/fold.yaml's F_sem through the pipeline at smoke scale (issue 31, item 3)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.slow
def test_a_fold_run_pretrains_encodes_and_navigates_on_f_sem_alone(tmp_path) -> None:
    """configs/fold.yaml's settings at smoke scale through the pipeline: pretrain scores only
    F_sem's answers (no skip, so no separate F_sem-only entries), encode stores 16 tokens of
    out_channels, and the navigator trains on them."""
    from test_navigation_pipeline import TINY_NAV

    from vln3d.config import Config, RunOptions
    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.pipeline import Engine, run
    from vln3d.pipeline.read import outputs
    from vln3d.stages import default_pipeline

    pre = {"steps": 2, "eval_every": 2, "checkpoint_every": 2, "batch_size": 2, "queries_per_viewpoint": 8,
           "encoder": {"widths": [8, 8, 8, 8, 8], "out_channels": 1088, "fold_stage": 2, "fold_channels": 16},
           "head": {"kind": "box", "dim": 1088, "skip_stage": -1, "decode_width": 8, "hidden": 8}}
    nav = {**TINY_NAV, "model": {**TINY_NAV["model"], "visual_dim": 1088}}
    data = tmp_path / "mp"
    generate(data, SynthParams(scans=1, width=48, height=40, episodes_per_scan=8), progress=False)
    eng = Engine.from_config(Config(RunOptions(), {"pretrain": pre, "train_navigator": nav}, "t"),
                             pipeline=default_pipeline(), store=str(tmp_path / "store"),
                             manifests=str(tmp_path / "m"), data_root=str(data))
    rep = run(eng, progress=False)
    assert rep.ok, rep.failures
    m = outputs(eng, "pretrain@*")
    assert m["config"]["encoder"]["fold_stage"] == 2 and set(m["metrics"]["final"]) == {
        "train_paper", "train_matched", "val_paper", "val_matched"}
    feats = outputs(eng, "encode@synth000000")["features"]
    assert feats.shape[1:] == (16, 1088) and np.isfinite(np.asarray(feats, np.float32)).all()
    assert "val_seen" in outputs(eng, "train_navigator@*")["metrics"]["final"]
