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
