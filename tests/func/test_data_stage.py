"""The cameras stage and the dataset on synthetic scans, and every kind of bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from conftest import new_engine
from vln3d.cli import main
from vln3d.config import Config, RunOptions, apply_overrides
from vln3d.data.conf import read_conf
from vln3d.data.connectivity import load_graph
from vln3d.data.layout import ScanLayout, view_index
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.errors import DataError
from vln3d.pipeline import run
from vln3d.pipeline.describe import unit_detail
from vln3d.stages import default_pipeline

TINY = SynthParams(scans=2, width=48, height=40, episodes_per_scan=6)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("pristine") / "mp"
    generate(out, TINY, progress=False)
    return out


@pytest.fixture
def data(pristine, tmp_path):
    root = tmp_path / "mp"
    shutil.copytree(pristine, root)
    return root


def engine(tmp_path, data_root=None, sections=None, **kw):
    return new_engine(tmp_path, sections=sections, pipeline=default_pipeline(), data_root=data_root, **kw)


def first_vp(root, scan="synth000000"):
    return load_graph(root / "connectivity", scan).included_ids[0]


def test_cameras_in_the_viewpoint_frame(data, tmp_path):
    eng = engine(tmp_path, data)
    rep = run(eng, stages=["cameras"], progress=False)
    assert rep.ok, rep.failures
    n = sum(len(v) for v in eng.universe.values())
    assert rep.stages[0].ran == n
    vp = first_vp(data)
    detail = unit_detail(eng, f"cameras@synth000000/{vp}")
    from vln3d.store.codecs import load_artifact

    rec = eng.records.read(detail["key"])
    T = load_artifact(eng.objects, rec["outputs"]["cam_to_vp"])
    K = load_artifact(eng.objects, rec["outputs"]["intrinsics"])
    origin = load_artifact(eng.objects, rec["outputs"]["origin"])
    conf = read_conf(ScanLayout(data, "synth000000").conf_path)
    graph = load_graph(data / "connectivity", "synth000000")
    np.testing.assert_allclose(origin, graph.position(vp))
    np.testing.assert_allclose(T[view_index(1, 2), :3, 3], 0, atol=1e-6)
    for (cam, yaw), im in conf.views(vp).items():
        np.testing.assert_allclose(K[view_index(cam, yaw)], im.intrinsics)
        np.testing.assert_allclose(T[view_index(cam, yaw), :3, :3], im.cam_to_world[:3, :3])
    assert detail["outputs"]["image_size"]["max"] == 48


def run_keep_going(tmp_path, data):
    rep = run(engine(tmp_path, data), stages=["cameras"], keep_going=True, progress=False)
    return rep, dict(rep.failures)


def test_missing_image_fails_only_its_viewpoint(data, tmp_path):
    vp = first_vp(data)
    lay = ScanLayout(data, "synth000000")
    missing = lay.color_path(vp, 2, 4)
    missing.unlink()
    rep, failures = run_keep_going(tmp_path, data)
    assert list(failures) == [f"cameras@synth000000/{vp}"]
    assert "missing input file" in failures[f"cameras@synth000000/{vp}"] and str(missing) in failures[
        f"cameras@synth000000/{vp}"]
    total = sum(len(v) for v in engine(tmp_path, data).universe.values())
    assert rep.stages[0].ran == total - 1


def test_viewpoint_without_any_images(data, tmp_path):
    vp = first_vp(data, "synth000001")
    for f in ScanLayout(data, "synth000001").view_files(vp).values():
        f.unlink()
    _, failures = run_keep_going(tmp_path, data)
    assert list(failures) == [f"cameras@synth000001/{vp}"]
    assert vp in failures[f"cameras@synth000001/{vp}"]


def test_truncated_and_wrong_size_images(data, tmp_path):
    g = load_graph(data / "connectivity", "synth000000")
    a, b = g.included_ids[:2]
    lay = ScanLayout(data, "synth000000")
    depth = lay.depth_path(a, 1, 1)
    depth.write_bytes(depth.read_bytes()[: len(depth.read_bytes()) // 2])
    Image.new("RGB", (64, 40)).save(lay.color_path(b, 0, 3))
    _, failures = run_keep_going(tmp_path, data)
    assert set(failures) == {f"cameras@synth000000/{a}", f"cameras@synth000000/{b}"}
    assert "unreadable image" in failures[f"cameras@synth000000/{a}"] and depth.name in failures[
        f"cameras@synth000000/{a}"]
    assert "64x40" in failures[f"cameras@synth000000/{b}"] and "48x40" in failures[f"cameras@synth000000/{b}"]


def test_malformed_conf_line_fails_only_its_viewpoint(data, tmp_path):
    vp = first_vp(data)
    conf = ScanLayout(data, "synth000000").conf_path
    lines = conf.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith(f"scan {vp}_d1_3"))
    lines[k] = lines[k].rsplit(" ", 3)[0]  # drop three numbers
    conf.write_text("\n".join(lines) + "\n")
    _, failures = run_keep_going(tmp_path, data)
    assert list(failures) == [f"cameras@synth000000/{vp}"]
    msg = failures[f"cameras@synth000000/{vp}"]
    assert f"{conf}:{k + 1}" in msg and "16 numbers" in msg


def test_bad_viewpoint_id_is_reported_and_the_rest_completes(data, tmp_path):
    path = data / "connectivity" / "synth000000_connectivity.json"
    doc = json.loads(path.read_text())
    doc[1]["image_id"] = "../../etc"
    path.write_text(json.dumps(doc))
    rep = run(engine(tmp_path, data), stages=["cameras"], keep_going=True, progress=False)
    assert [u for u, _ in rep.failures] == ["dataset@synth000000"]
    assert "'../../etc'" in rep.failures[0][1] and "invalid viewpoint id" in rep.failures[0][1]
    assert rep.stages[0].ran == sum(len(v) for v in engine(tmp_path, data).universe.values())
    stopped = run(engine(tmp_path / "x", data), stages=["cameras"], progress=False)
    assert not stopped.stages  # without --keep-going nothing runs
    code = main(["status", "--strict", "--data-root", str(data), "--store", str(tmp_path / "store"),
                 "--manifests", str(tmp_path / "manifests")])
    assert code == 1  # a rejected viewpoint keeps status from being clean


def test_graph_not_in_the_schema_is_a_clear_error(data, tmp_path, capsys):
    path = data / "connectivity" / "synth000001_connectivity.json"
    path.write_text(json.dumps({"image_id": "x"}))
    with pytest.raises(DataError, match=r"synth000001_connectivity\.json: expected a non-empty JSON list"):
        engine(tmp_path, data).universe  # noqa: B018
    code = main(["check-data", "--data-root", str(data)])
    out = capsys.readouterr().out
    assert code == 1 and "synth000001: PROBLEMS" in out and "synth000000: OK" in out


def test_check_data_lists_every_problem(data, capsys):
    vp = first_vp(data)
    lay = ScanLayout(data, "synth000000")
    lay.color_path(vp, 0, 0).unlink()
    lay.depth_path(vp, 2, 5).write_bytes(b"not a png")
    code = main(["check-data", "--data-root", str(data), "--scan", "synth000000"])
    out = capsys.readouterr().out
    assert code == 1
    assert f"missing {lay.color_path(vp, 0, 0)}" in out and "unreadable image" in out
    assert main(["check-data", "--data-root", str(data), "--scan", "synth000001"]) == 0


def test_synthetic_dataset_is_built_once_per_store(tmp_path):
    sections = {"dataset": {"synthetic": {"scans": 1, "width": 40, "height": 32, "episodes_per_scan": 2}}}
    eng = engine(tmp_path, sections=sections)
    assert run(eng, stages=["cameras"], progress=False).ok
    root = eng.root
    assert root.parent == tmp_path / "store" / "datasets" and (root / "preview").is_dir()
    stamp = (root / "synthetic.json").stat().st_mtime_ns
    again = engine(tmp_path, sections=sections)
    rep = run(again, stages=["cameras"], progress=False)
    assert again.root == root and (root / "synthetic.json").stat().st_mtime_ns == stamp
    assert rep.stages[0].ran == 0 and rep.stages[0].cached > 0
    other = engine(tmp_path, sections={"dataset": {"synthetic": {**sections["dataset"]["synthetic"], "seed": 1}}})
    assert other.root != root


def test_data_root_without_scans_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no v1/scans folder"):
        engine(tmp_path, tmp_path / "empty").universe  # noqa: B018


def test_set_overrides_are_typed():
    cfg = apply_overrides(Config(RunOptions(), {}, "x"), ["dataset.synthetic.scans=3", "run.jobs=2"])
    assert cfg.sections["dataset"]["synthetic"]["scans"] == 3 and cfg.run.jobs == 2
    from vln3d.errors import ConfigError

    with pytest.raises(ConfigError, match=r"SECTION\.KEY=VALUE"):
        apply_overrides(cfg, ["scans3"])
    with pytest.raises(ConfigError, match=r"run\.jobs: expected an integer"):
        apply_overrides(cfg, ["run.jobs=two"])


def _short_ply(path):
    """The mesh with one face fewer declared than it holds."""
    raw = path.read_bytes()
    head, _, body = raw.partition(b"end_header")
    n = int(next(line for line in head.split(b"\n") if line.startswith(b"element face")).split()[2])
    path.write_bytes(head.replace(f"element face {n}".encode(), f"element face {n - 1}".encode()) + b"end_header"
                     + body)


def test_a_ply_that_declares_fewer_faces_than_it_holds_is_caught_by_check_data_and_segment(data, tmp_path, capsys):
    from vln3d.data.ply_extent import extent_problem

    mesh = ScanLayout(data, "synth000000").mesh_path
    assert extent_problem(mesh) == ""
    _short_ply(mesh)
    assert "more than declared (a count cut short" in extent_problem(mesh)
    assert main(["check-data", "--data-root", str(data), "--scan", "synth000000"]) == 1
    out = capsys.readouterr().out
    assert "synth000000: PROBLEMS" in out and "more than declared" in out
    rep = run(engine(tmp_path, data), stages=["segment"], keep_going=True, progress=False)
    causes = {u.split("/")[0]: c for u, c in rep.failures}
    assert "segment@synth000000" in causes and "its header declares" in causes["segment@synth000000"]
    assert not any(u.startswith("segment@synth000001") for u, _ in rep.failures)  # the other scan completes
    other = ScanLayout(data, "synth000001").mesh_path
    other.write_bytes(other.read_bytes()[:-7])  # truncated instead: less than declared
    assert "less than declared" in extent_problem(other)


def test_check_data_names_a_missing_mesh_and_a_conf_line_no_viewpoint_owns(data, capsys):
    lay = ScanLayout(data, "synth000000")
    lay.mesh_path.unlink()
    conf = ScanLayout(data, "synth000001").conf_path
    conf.write_text(conf.read_text() + "frobnicate 1 2 3\n")
    assert main(["check-data", "--data-root", str(data)]) == 1
    out = capsys.readouterr().out
    assert f"missing {lay.mesh_path}" in out and "synth000000: PROBLEMS" in out
    assert "unknown keyword 'frobnicate'" in out and "synth000001: PROBLEMS" in out
    assert main(["check-data", "--data-root", str(data), "--headers-only"]) == 1  # the mesh's absence, still


def test_an_r2r_episode_through_an_unknown_viewpoint_fails_encode_instructions_naming_it(data, tmp_path):
    r2r = data / "r2r" / "R2R_train.json"
    eps = json.loads(r2r.read_text())
    ep = next(e for e in eps if e["scan"] == "synth000000")
    ep["path"][1] = "f" * 32
    r2r.write_text(json.dumps(eps))
    rep = run(engine(tmp_path, data), stages=["encode_instructions"], keep_going=True, progress=False)
    causes = dict(rep.failures)
    msg = causes["encode_instructions@synth000000"]
    assert f"episode {ep['path_id']} of scan synth000000 goes through viewpoint {'f' * 32!r}" in msg
    assert "R2R_train.json" in msg and "synth000000_connectivity.json" in msg
    assert "encode_instructions@synth000001" not in causes


def test_a_bound_outside_its_range_is_a_config_error(tmp_path):
    from vln3d.errors import ConfigError

    for bad in (-1.0, 0.0):
        with pytest.raises(ConfigError, match=r"cameras\.max_offset_m is .*give a finite number > 0"):
            engine(tmp_path, sections={"cameras": {"max_offset_m": bad}})


def test_real_data_configs_say_what_they_compare_to(data, tmp_path, capsys):
    from pathlib import Path

    configs = Path(__file__).resolve().parents[2] / "configs"
    flags = ["--data-root", str(data), "--store", str(tmp_path / "s"), "--manifests", str(tmp_path / "m")]
    # the paper's setting: a learned segmenter, refused without its checkpoint before anything runs
    assert main(["run", "--config", str(configs / "matterport.yaml"), *flags, "--stage", "segment"]) == 2
    err = capsys.readouterr().err
    assert "segment.model_dir 'models/segmenter-ade20k'" in err and err[-1] == "\n" and err.count("\n") == 1
    # the oracle says so in its name and in the run's summary (a dry run's too)
    assert main(["run", "--config", str(configs / "matterport-oracle.yaml"), *flags, "--stage", "cameras"]) == 0
    out = capsys.readouterr().out
    assert "NOTE    perception is the ground-truth ORACLE" in out
    assert main(["run", "--config", str(configs / "matterport-oracle.yaml"), *flags, "--dry"]) == 0
    assert "ground-truth ORACLE" in capsys.readouterr().out
    # the synthetic demo's oracle is the demo's own ground truth: nothing to say
    assert engine(tmp_path).notes() == [] and engine(tmp_path, data, sections={"dataset": {"source": "matterport"}}
                                                    ).notes()[0].startswith("perception is the ground-truth ORACLE")
