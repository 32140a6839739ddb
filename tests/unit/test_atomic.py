"""vln3d.atomic.publishing_dir: a folder appears whole or not at all."""

from __future__ import annotations

from pathlib import Path

import pytest

from vln3d.atomic import publishing_dir


def test_the_folder_appears_only_when_filled(tmp_path: Path) -> None:
    final = tmp_path / "models" / "m"
    with publishing_dir(final) as part:
        (part / "a.json").write_text("{}")
        assert not final.exists()  # a reader sees nothing yet
    assert [p.name for p in final.iterdir()] == ["a.json"]
    assert [p.name for p in final.parent.iterdir()] == ["m"]  # nothing left beside it


def test_a_failed_fill_leaves_nothing_and_the_first_writer_stays(tmp_path: Path) -> None:
    final = tmp_path / "m"
    with pytest.raises(RuntimeError), publishing_dir(final) as part:
        (part / "a.json").write_text("{}")
        raise RuntimeError("export failed")
    assert list(tmp_path.iterdir()) == []
    with publishing_dir(final) as part:
        (part / "a.json").write_text("second")
        final.mkdir()  # another writer of the same content lands first
        (final / "a.json").write_text("first")
    assert (final / "a.json").read_text() == "first"
    assert [p.name for p in tmp_path.iterdir()] == ["m"]
