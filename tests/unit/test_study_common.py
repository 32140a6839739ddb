"""studies/common.py: the learned segmenter's export, which studies running side by side share."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "studies"))
import common  # studies/ is a folder of scripts, not a package

KEY = "sha256:" + "ab" * 32


@pytest.fixture
def unit(monkeypatch: pytest.MonkeyPatch) -> None:
    """A train_segmenter unit 'cached' (no engine, no training)."""
    monkeypatch.setattr(common, "engine", lambda *a, **k: object())
    monkeypatch.setattr(common, "run_stage", lambda *a, **k: {})
    monkeypatch.setattr(common, "unit_record", lambda eng, ref: ("", {"key": KEY}))
    monkeypatch.setattr(common, "outputs", lambda eng, ref: {"config": {}, "weights": "w.safetensors"})


def test_the_segmenter_folder_appears_whole(unit: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    final = tmp_path / "models" / f"segmenter-{'ab' * 6}"

    def export(config, weights, out: Path) -> None:
        assert not final.exists(), "a reader beside this study would see the folder half written"
        (out / "model.safetensors").write_bytes(b"weights")
        (out / "config.json").write_text(json.dumps({}))

    monkeypatch.setattr("vln3d.models.seg_training.export_pretrained", export)
    assert common.learned_segmenter(tmp_path) == final
    assert sorted(p.name for p in final.iterdir()) == ["config.json", "model.safetensors"]
    assert [p.name for p in final.parent.iterdir()] == [final.name]  # nothing left beside it
    monkeypatch.setattr("vln3d.models.seg_training.export_pretrained", lambda *a: pytest.fail("exported twice"))
    assert common.learned_segmenter(tmp_path) == final  # exported once per unit key


def test_of_two_exports_of_one_unit_the_first_stays(unit: None, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    final = tmp_path / "models" / f"segmenter-{'ab' * 6}"

    def export(config, weights, out: Path) -> None:
        (out / "config.json").write_text("{}")
        final.mkdir()  # the study beside this one lands its export first
        (final / "config.json").write_text('{"first": true}')

    monkeypatch.setattr("vln3d.models.seg_training.export_pretrained", export)
    assert common.learned_segmenter(tmp_path) == final
    assert json.loads((final / "config.json").read_text()) == {"first": True}
    assert [p.name for p in final.parent.iterdir()] == [final.name]
