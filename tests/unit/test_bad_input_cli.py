"""Bad input on the command line gets one line naming the flag or file, never a traceback
(issue 16, "Errors with a cause": `synth --scans 0`, `--resolution 0x0`, `verify` of no store)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vln3d.cli import main


@pytest.mark.parametrize("args, message", [
    (["--scans", "0"], "scans must be at least 1, got 0 (dataset.synthetic.scans, --scans)"),
    (["--resolution", "0x0"], "width must be at least 16, got 0 (dataset.synthetic.width, --resolution)"),
    (["--resolution", "64x4"], "height must be at least 16, got 4"),
    (["--episodes", "-1"], "episodes_per_scan must be at least 0, got -1"),
])
def test_synth_refuses_parameters_that_make_no_dataset(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                        args: list[str], message: str) -> None:
    assert main(["synth", "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_verify_of_a_store_that_does_not_exist_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["verify", "--store", str(tmp_path / "nope")]) == 2
    assert f"store {tmp_path / 'nope'} does not exist" in capsys.readouterr().err
    assert not (tmp_path / "nope").exists()


def _store(make_engine, tmp_path: Path):
    from vln3d.pipeline import run

    eng = make_engine()
    assert run(eng, progress=False).ok
    return eng, ["--pipeline", "engine_stages:PIPELINE", "--store", str(eng.store_root), "--manifests",
                 str(eng.manifests_root), "--data-root", str(tmp_path / "data")]


def test_a_manifest_with_merge_markers_is_one_line_naming_it(make_engine, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture) -> None:
    eng, flags = _store(make_engine, tmp_path)
    path = eng.manifests_root / "square" / "s0.lock.json"
    path.write_text("<<<<<<< HEAD\n{}\n=======\n{}\n>>>>>>> other\n")
    capsys.readouterr()
    assert main(["status", *flags]) == 2
    err = capsys.readouterr().err
    assert f"manifest {path} is not valid JSON" in err and "restore it from git" in err and "Traceback" not in err


def test_a_corrupt_run_record_is_reported_and_recomputed(make_engine, tmp_path: Path, test_log: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    from conftest import read_log

    eng, flags = _store(make_engine, tmp_path)
    rec = next(r for r in eng.records.iter_records() if r["stage"] == "square")
    path = eng.records.path(rec["key"])
    path.chmod(0o644)
    path.write_text("{broken")
    capsys.readouterr()
    assert main(["verify", *flags]) == 1
    assert f"CORRUPT run record {path} is unreadable: moved to {path.stem}.corrupt" in capsys.readouterr().out
    before = len(read_log(test_log))
    assert main(["run", *flags]) == 0
    assert read_log(test_log)[before:] == [f"square {rec['partition']}"]  # that unit alone
    assert main(["verify", *flags]) == 0
