"""Issue 29's bad input that still gave a traceback or ran code it should not: one line naming
the file, key or unit, and nothing run or written that should not be."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vln3d.cli import main

REPO = Path(__file__).resolve().parents[2]


def _store(make_engine, tmp_path: Path) -> tuple[object, list[str]]:
    from vln3d.pipeline import run

    eng = make_engine()
    assert run(eng, progress=False).ok
    return eng, ["--pipeline", "engine_stages:PIPELINE", "--store", str(eng.store_root), "--manifests",
                 str(eng.manifests_root), "--data-root", str(tmp_path / "data")]


def _one_line(capsys: pytest.CaptureFixture, *needles: str) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert all(n in err for n in needles), err
    return err


def test_a_stray_file_or_folder_in_objects_is_named_and_set_aside(make_engine, tmp_path, capsys) -> None:
    eng, flags = _store(make_engine, tmp_path)
    (eng.store_root / "objects" / "zz").mkdir()
    (eng.store_root / "objects" / "zz" / "junk").write_text("junk")
    folder = next(p for p in (eng.store_root / "objects").iterdir() if p.name != "zz")
    (folder / ("0" * 62 + ".npy")).mkdir()  # a folder where an object would be
    capsys.readouterr()
    assert main(["gc", "--dry", *flags]) == 0  # gc leaves what it does not know, and says so
    assert "that are no objects" in capsys.readouterr().out
    assert main(["verify", *flags]) == 1
    out = capsys.readouterr().out
    assert "zz" in out and "not an object of this store" in out
    assert main(["verify", *flags]) == 0  # set aside: the store is whole again


def test_a_binary_config_is_one_line(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\xff\xfe\x00binary")
    assert main(["--config", str(bad), "status"]) == 2
    _one_line(capsys, str(bad), "not a UTF-8 text file")


@pytest.mark.parametrize("jobs", ["0", "-3", "99999999999"])
def test_jobs_out_of_range_is_refused_before_anything_runs(make_engine, tmp_path, capsys, jobs) -> None:
    _, flags = _store(make_engine, tmp_path)
    capsys.readouterr()
    assert main(["run", "--jobs", jobs, *flags]) == 2
    _one_line(capsys, "--jobs (run.jobs)", "cores")


@pytest.mark.parametrize("flag", ["--store", "--manifests"])
def test_a_store_or_manifests_naming_a_file_is_one_line(tmp_path, capsys, flag) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main([flag, str(afile), "status"]) == 2
    _one_line(capsys, str(afile), "is a file, not a folder")


def test_a_scan_id_with_a_dot_is_one_line_naming_the_dataset(tmp_path) -> None:
    from conftest import new_engine
    from engine_stages import CHAIN, DataParams
    from vln3d.errors import DataError
    from vln3d.pipeline import Dataset, Pipeline

    eng = new_engine(tmp_path, pipeline=Pipeline(CHAIN, Dataset(lambda p, root: {"a.b": ["v0"]}, DataParams)))
    with pytest.raises(DataError, match=r"the dataset under .*invalid scan id 'a.b'"):
        eng.partitions(eng.pipeline.stages[0])


def test_a_pickled_npy_is_never_unpickled_and_named(make_engine, tmp_path, capsys) -> None:
    import io

    eng, flags = _store(make_engine, tmp_path)
    rec = next(r for r in eng.records.iter_records() if r["stage"] == "gen" and r["partition"] == "s0/v0")
    buf = io.BytesIO()
    np.save(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    forged = eng.objects.put_bytes(buf.getvalue(), "npy")  # a well-named object holding a pickle
    eng.records.write({**rec, "outputs": {"x": {**rec["outputs"]["x"], "digest": forged}}})
    capsys.readouterr()
    assert main(["inspect", "gen@s0/v0", *flags]) == 2
    _one_line(capsys, "never unpickled")


def test_no_pipeline_code_from_the_working_folder(tmp_path) -> None:
    (tmp_path / "evilmod.py").write_text(f"open({str(tmp_path / 'ran')!r}, 'w').close()\nP = None\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-m", "vln3d", "--pipeline", "evilmod:P", "status"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "found only in the working folder" in r.stderr, r.stderr
    assert not (tmp_path / "ran").exists()  # nothing of it ran
    r = subprocess.run([sys.executable, "-m", "vln3d", "--pipeline", "os:getpid", "status"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not a Pipeline nor a function annotated" in r.stderr and "nothing was called" \
        in r.stderr, r.stderr


def test_a_pipeline_file_is_found_next_to_its_config(tmp_path) -> None:
    from vln3d.config import load_config
    from vln3d.pipeline import Engine, load_pipeline

    folder = tmp_path / "cfg"
    folder.mkdir()
    (folder / "mine.py").write_text("from engine_stages import PIPELINE\nfrom vln3d.pipeline import Pipeline\n\n\n"
                                    "def make() -> Pipeline:\n    return PIPELINE\n")
    (folder / "run.yaml").write_text("run:\n  pipeline: mine.py:make\n")
    eng = Engine.from_config(load_config(folder / "run.yaml"), store=str(tmp_path / "s"),
                             manifests=str(tmp_path / "m"), data_root=str(tmp_path / "d"))
    assert eng.pipeline.ref == f"{(folder / 'mine.py').resolve()}:make"  # what a worker loads again
    assert [s.name for s in load_pipeline(eng.pipeline.ref).stages] == [s.name for s in eng.pipeline.stages]


def test_a_number_yaml_reads_as_text_is_a_number(tmp_path) -> None:
    from vln3d.config import apply_overrides, load_config
    from vln3d.pipeline import Engine

    eng = Engine.from_config(apply_overrides(load_config(None), ["voxelize.voxel_xy=1e-1"]),
                             store=str(tmp_path / "s"), manifests=str(tmp_path / "m"))
    assert eng.params["voxelize"].voxel_xy == 0.1


def test_a_base_that_leaves_the_config_tree_is_refused(tmp_path, monkeypatch, capsys) -> None:
    inner = tmp_path / "a" / "b"
    inner.mkdir(parents=True)
    (inner / "c.yaml").write_text("base: ../../../../../../../etc/passwd\n")
    monkeypatch.chdir(inner)
    assert main(["--config", str(inner / "c.yaml"), "status"]) == 2
    err = _one_line(capsys, "is not a config file")
    assert "root:" not in err  # nothing of the file is echoed
    (tmp_path / "far.yaml").write_text("gen: {seed: 1}\n")
    (inner / "c.yaml").write_text("base: ../../far.yaml\n")  # two folders up: outside its tree
    assert main(["--config", str(inner / "c.yaml"), "status"]) == 2
    _one_line(capsys, "leaves the tree of the config given")


def test_evaluate_on_no_trajectories_is_an_error(tmp_path, capsys) -> None:
    from conftest import SHARED_DATA

    if not (SHARED_DATA / "r2r").is_dir():
        pytest.skip("needs the R2R files of ../shared/data")
    (tmp_path / "t.json").write_text("[]")
    code = main(["evaluate", "--split", "val_seen", "--trajectories", str(tmp_path / "t.json"), "--allow-missing",
                 "--r2r-dir", str(SHARED_DATA / "r2r"), "--connectivity-dir", str(SHARED_DATA / "connectivity")])
    assert code == 2
    _one_line(capsys, "no trajectory of split val_seen to score")
