"""docs/examples/occupancy.py, the guide's out-of-tree stage, runs on the demo dataset through
`pipeline run --pipeline module:attr` with no change to the package."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from vln3d.cli import main

pytestmark = pytest.mark.slow


def test_the_guides_out_of_tree_stage_runs_on_the_demo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.syspath_prepend(str(REPO / "docs" / "examples"))
    flags = ["--pipeline", "occupancy:pipeline", "--store", str(tmp_path / "s"), "--manifests", str(tmp_path / "m"),
             "--set", "dataset.synthetic.width=64", "--set", "dataset.synthetic.height=48", "--quiet"]
    assert main(["run", "--stage", "occupancy", *flags]) == 0
    assert main(["status", "--stage", "occupancy", "--strict", *flags]) == 0
    capsys.readouterr()
    assert main(["inspect", "occupancy", *flags]) == 0
    units = [ln.split()[0] for ln in capsys.readouterr().out.splitlines() if ln.startswith("occupancy@")]
    assert units
    from vln3d.config import apply_overrides, load_config
    from vln3d.pipeline import Engine, load_pipeline, outputs

    cfg = apply_overrides(load_config(None), ["dataset.synthetic.width=64", "dataset.synthetic.height=48"])
    eng = Engine.from_config(cfg, pipeline=load_pipeline("occupancy:pipeline"), store=str(tmp_path / "s"),
                             manifests=str(tmp_path / "m"))
    occ = outputs(eng, units[0])["occupancy"]
    grid = outputs(eng, units[0].replace("occupancy@", "voxelize@"))
    assert occ.shape == tuple(int(v) for v in grid["shape"][:2]) and occ.dtype == np.uint8
    assert occ.sum() == len({(int(x), int(y)) for x, y, _ in np.asarray(grid["coords"])})
    assert "occupancy" in sys.modules
