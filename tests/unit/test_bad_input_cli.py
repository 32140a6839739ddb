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

    _, flags = _store(make_engine, tmp_path)
    from cli_runs import cli_env

    env = cli_env(tmp_path / "log")
    cmd = f"{sys.executable} -m vln3d status {' '.join(flags)} | true"  # the reader is gone before a byte is written
    r = subprocess.run(["bash", "-c", cmd], env=env, capture_output=True, text=True)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


def _actions(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                for a in sub._actions:
                    yield name, a
        else:
            yield "(top)", action


def test_every_subcommand_and_flag_has_help() -> None:
    import argparse

    from vln3d.cli.args import build_parser

    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    assert all(c.help for c in sub._choices_actions), "a subcommand has no help"
    missing = [f"{cmd} {'/'.join(a.option_strings) or a.dest}" for cmd, a in _actions(ap)
               if not isinstance(a, argparse._HelpAction) and not a.help]
    assert missing == []


def test_store_options_work_before_the_subcommand_and_version(make_engine, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture) -> None:
    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main([*flags, "status", "--strict"]) == 0
    before = capsys.readouterr().out
    assert main(["status", "--strict", *flags]) == 0
    assert capsys.readouterr().out == before and "FRESH" in before
    # --set adds up from both places; the subcommand's value of an option wins
    assert main([*flags, "--set", "square.offset=1", "status", "--strict"]) == 1
    assert main([*flags[:-2], "--data-root", "/nonexistent", "status", "--data-root", flags[-1]]) == 0
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and "vln3d 0.1" in capsys.readouterr().out


def test_quiet_anywhere_silences_every_progress_line(make_engine, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    import os

    from vln3d.progress import QUIET_ENV

    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["--quiet", *flags, "run", "--force"]) == 0
    assert "100%|" not in capsys.readouterr().err
    assert QUIET_ENV not in os.environ  # restored after the command
    assert main([*flags, "run", "--force"]) == 0
    assert "100%|" in capsys.readouterr().err


def test_inspect_lists_a_stage_or_a_scan_and_prints_units_for_people(make_engine, tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture) -> None:
    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["inspect", "gen", *flags]) == 0
    out = capsys.readouterr().out
    assert "gen@s0/v0" in out and "gen@s1/v3" in out and "8 units: 8 FRESH" in out
    assert main(["inspect", "gen@*", *flags]) == 0  # every unit of a per-viewpoint stage
    assert "8 units: 8 FRESH" in capsys.readouterr().out
    assert main(["inspect", "gen@s1", *flags]) == 0  # a scan of a per-viewpoint stage: its units
    out = capsys.readouterr().out
    assert "gen@s1/v0" in out and "gen@s0" not in out and "4 units: 4 FRESH" in out
    assert main(["inspect", "gen@s0/v2", *flags]) == 0
    out = capsys.readouterr().out
    assert out.startswith("gen@s0/v2  v1  key sha256:") and "outputs:" in out and "float32 (8,)" in out
    assert main(["inspect", "gen@s0/v2", "--json", *flags]) == 0
    assert json.loads(capsys.readouterr().out)["outputs"]["x"]["shape"] == [8]
    assert main(["inspect", "gen@nope", *flags]) == 2
    assert "no scan 'nope'" in capsys.readouterr().err


def test_metrics_print_as_a_table() -> None:
    from vln3d.cli.render import metrics_table

    lines = metrics_table({"val_seen": {"episodes": 18.0, "ne": 12.7035, "sr": 0.0, "spl": 0.1, "tl": 10.5},
                           "val_unseen": {"episodes": 4, "ne": 3.0, "sr": 0.5, "spl": 0.25, "tl": 9.0}})
    assert lines[0].split() == ["split", "episodes", "NE", "(m)", "SR", "SPL", "TL", "(m)"]
    assert lines[1].split() == ["val_seen", "18", "12.704", "0.000", "0.100", "10.500"]
    assert lines[2].split()[:3] == ["val_unseen", "4", "3.000"]


def test_export_honours_or_refuses_its_flags_and_says_which_run(make_engine, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture) -> None:
    import shutil

    import h5py

    from vln3d.pipeline import run

    eng = make_engine(ref="engine_stages:EXPORT_PIPELINE")
    assert run(eng, progress=False).ok
    flags = ["--pipeline", "engine_stages:EXPORT_PIPELINE", "--store", str(eng.store_root), "--manifests",
             str(eng.manifests_root), "--data-root", str(tmp_path / "data")]
    out = tmp_path / "f.h5"
    capsys.readouterr()
    for bad, message in ((["--format", "json"], "--format json: export features writes hdf5"),
                         (["--split", "val_seen"], "--split is for export trajectories")):
        assert main(["export", "features", "--out", str(out), *bad, *flags]) == 2
        assert message in capsys.readouterr().err and not out.exists()
    assert main(["export", "features", "--out", str(out), *flags]) == 0
    said = capsys.readouterr().out
    assert "wrote 8 viewpoints (2 scans)" in said and f"from the 2 encode units in {eng.manifests_root}" in said
    with h5py.File(out) as f:
        assert f.attrs["rows"] == "tokens" and f.attrs["tokens"] == 16 and "not the 36 views" in f.attrs["not_views"]
        d = f["s0_v1"]
        assert d.shape == (16, 8) and d.attrs["scanId"] == "s0" and d.attrs["viewpointId"] == "v1"
        assert str(d.attrs["unit_key"]).startswith("sha256:")
    # another config of the stage: exported (the manifests' run), and said so
    assert main(["export", "features", "--out", str(out), "--set", "encode.channels=4", *flags]) == 0
    assert "not this command's config" in capsys.readouterr().out
    # the store and the manifests disagree: refused, naming both and the command that mends it
    other = tmp_path / "other-store"
    shutil.copytree(eng.store_root, other)
    shutil.rmtree(other / "runs")
    i = flags.index("--store") + 1
    assert main(["export", "features", "--out", str(out), *flags[:i], str(other), *flags[i + 1:]]) == 2
    err = capsys.readouterr().err
    assert "disagree" in err and "its run record is not in store" in err
    assert "pipeline run --stage encode --pipeline engine_stages:EXPORT_PIPELINE" in err
    # empty manifests with a fresh store: the hint says the run computes nothing
    j = flags.index("--manifests") + 1
    empty = [*flags[:j], str(tmp_path / "none"), *flags[j + 1:]]
    assert main(["export", "features", "--out", str(out), *empty]) == 2
    assert "so it computes nothing" in capsys.readouterr().err


def test_the_hints_after_a_run_repeat_its_flags_and_name_units_that_exist(make_engine, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture) -> None:
    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["run", *flags, "--set", "gen.fail=[\"s0/v0\"]", "--keep-going"]) == 1
    out = capsys.readouterr().out
    # long flags are said once, then the hints refer to them (not ~900 characters of repeats)
    said = next(line for line in out.splitlines() if line.startswith("The commands below take this run's flags:"))
    assert f"--pipeline engine_stages:PIPELINE --store {flags[3]}" in said and "--set 'gen.fail=[\"s0/v0\"]'" in said
    hints = [line for line in out.splitlines() if "`pipeline " in line]
    assert hints and "`pipeline status …`" in out and not any("--store" in line for line in hints)
    assert "summary@" not in out.split("Look at")[1]  # it failed: the hint names a unit that exists
    assert "inspect total@s1 " in out  # total@s0 was skipped


def test_each_run_writes_a_log_in_the_store_with_the_tracebacks(make_engine, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture) -> None:
    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["run", *flags, "--set", "gen.fail=[\"s1/v1\"]", "--keep-going", "--quiet"]) == 1
    out = capsys.readouterr().out
    log = Path(out.split("log: ")[1].split()[0])
    assert log.parent == tmp_path / "store" / "logs" / "runs" and log.is_file()
    text = log.read_text()
    assert "command: " in text and "gen v1: 8 units (" in text
    assert "FAILED gen@s1/v1: ValueError: synthetic failure of s1/v1" in text and "Traceback" in text
    assert "Traceback" not in out  # the terminal gets one line, the log the rest
    assert text.rstrip().endswith("end")


def test_failures_with_one_cause_print_as_one_line(make_engine, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from vln3d.pipeline import run

    eng = make_engine(ref="engine_stages:SOURCE_PIPELINE")  # no text files: every unit's source is missing
    (tmp_path / "data").mkdir()
    assert not run(eng, keep_going=True, progress=False).ok
    flags = ["--pipeline", "engine_stages:SOURCE_PIPELINE", "--store", str(eng.store_root), "--manifests",
             str(eng.manifests_root), "--data-root", str(tmp_path / "data")]
    capsys.readouterr()
    assert main(["run", *flags, "--keep-going", "--quiet"]) == 1
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("FAILED")]
    assert len(lines) == 1 and "missing input file" in lines[0] and "(and 7 more units with the same cause)" in lines[0]


@pytest.mark.parametrize("setting, message", [
    ("pretrain.encoder.grid=[128,128,16]",
     "pretrain.encoder.grid is [128, 128, 16], but voxelize makes [128, 128, 32]"),
    ("sample_queries.num_classes=40", "sample_queries.num_classes is 40, but voxelize.num_classes is 150"),
    ("pretrain.head.num_classes=151", "pretrain.head.num_classes is 151, but voxelize.num_classes is 150"),
])
def test_values_stages_share_are_checked_before_anything_runs(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                              setting: str, message: str) -> None:
    store = tmp_path / "store"
    assert main(["run", "--set", setting, "--store", str(store), "--manifests", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "inconsistent config" in err and message in err and err.count("\n") == 1
    assert not store.exists()  # found at plan time: nothing was built or computed


def test_the_default_config_is_consistent() -> None:
    from vln3d.config import load_config
    from vln3d.pipeline import Engine

    for cfg in ("configs/default.yaml", "configs/smoke.yaml", "configs/paper.yaml", "configs/study.yaml"):
        Engine.from_config(load_config(str(Path(__file__).resolve().parents[2] / cfg)))


def test_global_options_before_a_command_that_does_not_read_them_are_refused(capsys: pytest.CaptureFixture,
                                                                              tmp_path: Path) -> None:
    """issue 30: nothing given is silently ignored; ablate takes --config before or after it."""
    for argv, flag in ((["--set", "a.b=1", "evaluate", "--split", "x", "--trajectories", "y"], "--set"),
                       (["--store", str(tmp_path), "check-data", "--data-root", str(tmp_path)], "--store"),
                       (["--config", "c.yaml", "synth", "--out", str(tmp_path / "o")], "--config"),
                       (["--data-root", str(tmp_path), "init-backbone", "--out", str(tmp_path / "b")], "--data-root")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"pipeline {argv[2]} takes no {flag} (given before the command)" in err and err.count("\n") == 1
    assert main(["ablate"]) == 2 and "ablate needs --config" in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "none.yaml"), "ablate"]) == 2  # taken: it is the file that is missing
    assert "none.yaml" in capsys.readouterr().err


def test_inspect_takes_the_digest_prefixes_the_cli_prints(make_engine, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    import json

    eng, flags = _store(make_engine, tmp_path)
    rec = next(eng.records.iter_records())
    digest = rec["outputs"][next(iter(rec["outputs"]))]["digest"]
    capsys.readouterr()
    for given, field in ((rec["key"][:19] + "...", "record"), (digest[:19], "object")):
        assert main(["inspect", given, *flags]) == 0
        shown = json.loads(capsys.readouterr().out)
        assert (shown["record"]["key"] == rec["key"]) if field == "record" else shown["object"] == digest
    assert main(["inspect", "sha256:abc", *flags]) == 2 and "at least 6 hex" in capsys.readouterr().err
    assert main(["inspect", "sha256:" + "0" * 10, *flags]) == 2 and "starts with it" in capsys.readouterr().err
    folder = eng.objects.objects / "ff"
    folder.mkdir(parents=True, exist_ok=True)
    for tail in ("eeee" + "1" * 58, "eeee" + "2" * 58):
        (folder / f"{tail}.npy").write_bytes(b"x")
    assert main(["inspect", "sha256:ffeeee", *flags]) == 2
    assert "ambiguous: 2 names start with it" in capsys.readouterr().err


def test_verbose_shows_the_engine_log_on_stderr_and_the_run_log_is_written_through_logging(
        make_engine, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import logging

    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["run", *flags, "--quiet", "--set", "gen.fail=[\"s0/v0\"]", "--keep-going"]) == 1
    err = capsys.readouterr().err
    assert "vln3d.run" not in err  # default: warnings only
    assert main(["-v", "run", *flags, "--set", "gen.fail=[\"s0/v0\"]", "--keep-going"]) == 1
    err = capsys.readouterr().err
    assert "INFO vln3d.run: FAILED gen@s0/v0: ValueError: synthetic failure" in err
    assert "Traceback" not in err  # the traceback is detail: -vv
    assert main(["run", *flags, "-vv", "--set", "gen.fail=[\"s0/v0\"]", "--keep-going"]) == 1
    assert "Traceback" in capsys.readouterr().err
    logs = sorted((Path(flags[3]) / "logs" / "runs").glob("*.log"))
    text = logs[-1].read_text()
    assert "FAILED gen@s0/v0" in text and "Traceback" in text and text.rstrip().endswith("end")
    assert not [h for h in logging.getLogger("vln3d").handlers if isinstance(h, logging.StreamHandler)
                and not isinstance(h, logging.FileHandler)]  # main() leaves no handler behind


def test_inspect_overview_sizes_are_what_the_store_holds(make_engine, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture) -> None:
    """issue 30: a portable manifest writes "machine-dependent" for float outputs' sizes; the
    overview reads the records, so square's 8 arrays are their real bytes, not 0."""
    import json

    from vln3d.pipeline import run

    eng = make_engine(ref="engine_stages:MACHINE_PIPELINE")
    assert run(eng, progress=False).ok
    flags = ["--pipeline", "engine_stages:MACHINE_PIPELINE", "--store", str(eng.store_root), "--manifests",
             str(eng.manifests_root), "--data-root", str(tmp_path / "data")]
    manifest = json.loads((eng.manifests_root / "square" / "s0.lock.json").read_text())
    assert next(iter(manifest["partitions"].values()))["outputs"]["y"]["digest"] == "machine-dependent"
    capsys.readouterr()
    assert main(["inspect", *flags, "--json"]) == 0
    rows = {r["stage"]: r for r in json.loads(capsys.readouterr().out)}
    y = rows["square"]["outputs"]["y"]
    stored = sum(r["outputs"]["y"]["bytes"] for r in eng.records.iter_records() if r["stage"] == "square")
    assert y["artifacts"] == 8 and y["bytes"] == stored > 0 and y["not_stored"] == 0
    assert main(["inspect", *flags]) == 0
    out = capsys.readouterr().out
    assert "summary v1 [all] 1 partition " in out and "8 artifacts" in out
    # a transient stage's outputs are recorded, not stored: 0 bytes, and said so
    t = make_engine(ref="engine_stages:TRANSIENT_PIPELINE", store=str(tmp_path / "t"), manifests=str(tmp_path / "tm"))
    assert run(t, progress=False).ok
    assert main(["inspect", "--pipeline", "engine_stages:TRANSIENT_PIPELINE", "--store", str(tmp_path / "t"),
                 "--manifests", str(tmp_path / "tm"), "--data-root", str(tmp_path / "data")]) == 0
    out = capsys.readouterr().out
    assert "0.00 MB stored, 8 not stored (transient: recomputed when read)" in out
