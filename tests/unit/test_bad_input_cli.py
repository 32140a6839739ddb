"""Bad input on the command line gets one line naming the flag or file, never a traceback
(issue 16, "Errors with a cause": `synth --scans 0`, `--resolution 0x0`, `verify` of no store)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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


def _graph_root(tmp_path: Path) -> tuple[Path, Path]:
    """A scan folder with a connectivity graph, enough for listing partitions."""
    from vln3d.data.connectivity import graph_to_json

    root = tmp_path / "mp"
    (root / "v1" / "scans" / "scanA").mkdir(parents=True)
    (root / "connectivity").mkdir()
    eye = np.eye(4)[None].repeat(2, 0)
    eye[1, 0, 3] = 1.0
    doc = graph_to_json(["a" * 32, "b" * 32], eye, [True, True], [1.5, 1.5], np.ones((2, 2), bool),
                        np.ones((2, 2), bool))
    graph = root / "connectivity" / "scanA_connectivity.json"
    graph.write_text(json.dumps(doc))
    return root, graph


def test_a_graph_file_with_an_unexpected_name_is_named(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root, graph = _graph_root(tmp_path)
    graph.rename(graph.with_name("scanA.json"))
    assert main(["status", "--data-root", str(root), "--store", str(tmp_path / "s"),
                 "--manifests", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "scanA.json not read: a graph file must be named <scan>_connectivity.json" in err
    assert err.count("\n") == 1 and not (tmp_path / "s").exists()


def test_a_deeply_nested_graph_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root, graph = _graph_root(tmp_path)
    graph.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["status", "--data-root", str(root), "--store", str(tmp_path / "s"),
                 "--manifests", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert f"{graph}: not readable JSON" in err and "Traceback" not in err and err.count("\n") == 1


def test_a_deeply_nested_manifest_or_record_is_one_line(make_engine, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    eng, flags = _store(make_engine, tmp_path)
    path = eng.manifests_root / "square" / "s0.lock.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    capsys.readouterr()
    assert main(["status", *flags]) == 2
    err = capsys.readouterr().err
    assert f"manifest {path} is not valid JSON" in err and err.count("\n") == 1
    path.unlink()
    rec = next(r for r in eng.records.iter_records() if r["stage"] == "gen")
    rpath = eng.records.path(rec["key"])
    rpath.chmod(0o644)
    rpath.write_text("{" * 100_000)
    assert main(["verify", *flags]) == 1
    out = capsys.readouterr().out
    assert f"run record {rpath} is unreadable" in out


def test_output_into_a_closed_pipe_is_not_a_traceback(make_engine, tmp_path: Path) -> None:
    import subprocess
    import sys

    from conftest import HELPERS

    _, flags = _store(make_engine, tmp_path)
    env = {**__import__("os").environ, "PYTHONPATH": str(HELPERS)}
    cmd = f"{sys.executable} -m vln3d status {' '.join(flags)} | head -c 10"
    r = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], env=env, capture_output=True, text=True)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
