"""Shared sources (models, checkpoints) are resolved before anything runs, for the stages a run needs."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import new_engine
from vln3d.config import apply_overrides, load_config
from vln3d.errors import ConfigError
from vln3d.pipeline import Engine, run
from vln3d.pipeline.runner import preflight


def _engine(tmp_path: Path, *settings: str) -> Engine:
    config = apply_overrides(load_config(None), list(settings))
    return new_engine(tmp_path, config=config, manifests=str(tmp_path / "m"))


def test_a_missing_checkpoint_stops_the_run_before_anything_runs(tmp_path: Path) -> None:
    eng = _engine(tmp_path, f"train_navigator.init_weights={tmp_path / 'stage1.safetensors'}")
    with pytest.raises(ConfigError, match=r"cannot run: train_navigator.init_weights .*stage1.safetensors"):
        run(eng, progress=False)
    assert not (tmp_path / "store").exists()  # not even the synthetic dataset was built


def test_only_the_stages_a_run_needs_are_asked_for_their_files(tmp_path: Path) -> None:
    eng = _engine(tmp_path, "segment.segmenter=hf", f"train_navigator.init_weights={tmp_path / 'x'}")
    with pytest.raises(ConfigError) as e:
        preflight(eng, eng.pipeline.ancestors(["voxelize"]))
    assert "segment.model_dir" in str(e.value) and "init_weights" not in str(e.value)
    preflight(eng, eng.pipeline.ancestors(["cameras"]))  # needs neither file


def test_the_mesh_oracle_needs_no_model(tmp_path: Path) -> None:
    eng = _engine(tmp_path)
    preflight(eng, set(eng.pipeline.by_name))


def test_a_device_the_machine_lacks_stops_the_run_before_anything_runs(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """``train_navigator.device: cuda`` on a machine without CUDA: refused by name before the
    stages before it run; a malformed name too; status is not a run and says nothing of it."""
    import torch

    from vln3d.pipeline import status

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    eng = _engine(tmp_path, "train_navigator.device=cuda", "pretrain.device=gpu0")
    with pytest.raises(ConfigError) as e:
        run(eng, progress=False)
    msg = str(e.value)
    assert "train_navigator.device: 'cuda' but CUDA is not available here" in msg
    assert "pretrain.device: 'gpu0' is not a device" in msg and "\n" not in msg
    assert not (tmp_path / "store").exists()
    preflight(eng, eng.pipeline.ancestors(["voxelize"]))  # voxelize's run needs neither
    assert status(eng)  # status plans without asking for the devices
