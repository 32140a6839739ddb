"""A resumable unit's time over its attempts (vln3d.pipeline.attempts)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from vln3d.pipeline import attempts


def _checkpoint(workdir: Path, at: float) -> None:
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "agent.safetensors").write_bytes(b"x")
    os.utime(workdir / "agent.safetensors", (at, at))


def test_a_killed_attempt_counts_until_its_last_checkpoint_and_the_record_sums_them(tmp_path: Path) -> None:
    wd = tmp_path / "work" / "ab12"
    assert attempts.begin(wd, 1000.0) == []  # the first attempt: nothing earlier
    _checkpoint(wd, 1600.0)  # ... checkpointed at +600 s, then killed (nothing more written)
    earlier = attempts.begin(wd, 2000.0)
    assert earlier == [{"started": 1000.0, "seconds": 600.0}]
    _checkpoint(wd, 2250.0)  # the second attempt killed too, 250 s after it began
    earlier = attempts.begin(wd, 3000.0)
    assert [a["seconds"] for a in earlier] == [600.0, 250.0]
    got = attempts.timing(earlier, 3000.0, 100.0)
    assert got["seconds"] == 950.0 and got["started"] == "1970-01-01T00:50:00Z"
    assert [a["seconds"] for a in got["attempts"]] == [600.0, 250.0, 100.0]


def test_an_attempt_that_wrote_nothing_counts_zero_and_one_attempt_lists_none(tmp_path: Path) -> None:
    wd = tmp_path / "w"
    _checkpoint(wd, 500.0)  # an older attempt's checkpoint, before this one began
    attempts.begin(wd, 1000.0)
    assert attempts.begin(wd, 2000.0) == [{"started": 1000.0, "seconds": 0.0}]
    assert attempts.timing([], 5.0, 2.5) == {"started": "1970-01-01T00:00:05Z", "seconds": 2.5}


def test_the_note_is_not_a_write_of_the_stage_and_a_bad_count_sets_it_aside(tmp_path: Path) -> None:
    wd = tmp_path / "w"
    attempts.begin(wd, 1000.0)
    os.utime(attempts.attempts_path(wd), (1900.0, 1900.0))  # the note itself is newer than any checkpoint
    assert attempts.begin(wd, 2000.0) == [{"started": 1000.0, "seconds": 0.0}]
    attempts.attempts_path(wd).write_text('[{"started": 1.0, "seconds": "many"}]')
    assert "unreadable" in attempts.begin(wd, 3000.0)[0]


def test_a_note_that_is_not_one_is_set_aside_and_said(tmp_path: Path) -> None:
    wd = tmp_path / "w"
    wd.mkdir()
    attempts.attempts_path(wd).write_text('[{"started": ')
    earlier = attempts.begin(wd, 10.0)
    assert ".attempts.json" in earlier[0]["unreadable"]
    got = attempts.timing(earlier, 10.0, 1.0)
    assert got["seconds"] == 1.0 and "unreadable" in got["attempts"][0]
    assert json.loads(attempts.attempts_path(wd).read_text())[-1] == {"started": 10.0}
