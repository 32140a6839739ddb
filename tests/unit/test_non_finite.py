"""Non-finite numbers never pass silently (issue 16, item 2): every reader refuses NaN,
Infinity and overflowing numbers, naming the file and the field; one viewpoint's NaN pose fails
only that viewpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from realdata import real_data
from vln3d.config import build
from vln3d.data.connectivity import load_graph, parse_graph, viewpoint_pose
from vln3d.data.jsonfile import read_json
from vln3d.data.r2r import load_split, parse_episodes
from vln3d.errors import ConfigError, DataError
from vln3d.nav.metrics import load_submission, parse_submission

REAL = real_data()
SCAN = "8WUmhLawc2A"


def _graph() -> list[dict]:
    return json.loads((REAL.connectivity / f"{SCAN}_connectivity.json").read_text())


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_json_files_refuse_non_finite_numbers(tmp_path: Path, token: str) -> None:
    p = tmp_path / "x.json"
    p.write_text(f'{{"a": [1, {token}]}}')
    with pytest.raises(DataError, match=r"x.json: not readable JSON"):
        read_json(p, "missing")


@pytest.mark.parametrize("field, value", [("pose", float("nan")), ("pose", float("inf")), ("height", float("nan"))])
def test_graphs_refuse_non_finite_poses_and_heights(tmp_path: Path, field: str, value: float) -> None:
    data = _graph()
    if field == "pose":
        data[2]["pose"][3] = value
    else:
        data[2]["height"] = value
    with pytest.raises(DataError, match=rf"g.json: entry 2 \({data[2]['image_id']}\): '{field}' must be .*finite"):
        parse_graph(data, SCAN, "g.json")
    conn = tmp_path / "conn"
    conn.mkdir()
    (conn / f"{SCAN}_connectivity.json").write_text(json.dumps(data))  # json writes NaN / Infinity
    with pytest.raises(DataError, match=rf"{SCAN}_connectivity.json: not readable JSON"):
        load_graph(conn, SCAN)
    # the pose reader of the cameras stage fails the bad viewpoint only
    path = conn / f"{SCAN}_connectivity.json"
    if field == "pose":
        with pytest.raises(DataError, match=rf"\({data[2]['image_id']}\): 'pose' must be 16 finite numbers"):
            viewpoint_pose(path, data[2]["image_id"])
    assert viewpoint_pose(path, data[0]["image_id"]).shape == (4, 4)


@pytest.mark.parametrize("field", ["heading", "distance"])
def test_r2r_refuses_non_finite_heading_and_distance(tmp_path: Path, field: str) -> None:
    data = json.loads((REAL.r2r / "R2R_val_seen.json").read_text())[:2]
    data[1][field] = float("nan")
    with pytest.raises(DataError, match=rf"R2R_x.json.*'{field}' must be a finite number"):
        parse_episodes(data, "R2R_x.json")
    (tmp_path / "R2R_val_seen.json").write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"R2R_val_seen\.json: not readable JSON"):
        load_split(tmp_path, "val_seen")


def test_trajectories_refuse_non_finite_headings(tmp_path: Path) -> None:
    vp = _graph()[0]["image_id"]
    sub = [{"instr_id": "1_0", "trajectory": [[vp, 0.0, 0.0], [vp, float("nan"), 0.0]]}]
    with pytest.raises(DataError, match=r"sub.json: instr_id 1_0: step 1: heading and elevation must be finite"):
        parse_submission(sub, "sub.json")
    (tmp_path / "sub.json").write_text(json.dumps(sub))
    with pytest.raises(DataError, match=r"sub\.json: not readable JSON"):
        load_submission(tmp_path / "sub.json")


def test_configs_refuse_non_finite_numbers() -> None:
    from vln3d.stages.voxelize import Params

    for bad in (float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=r"cfg.yaml: voxelize.voxel_xy: expected a finite number"):
            build(Params, {"voxel_xy": bad}, "cfg.yaml: voxelize")
    assert build(Params, {"voxel_xy": 0.25}, "cfg.yaml: voxelize").voxel_xy == 0.25


def test_a_nan_pose_fails_its_viewpoint_alone_through_the_engine(tmp_path: Path) -> None:
    from vln3d.config import Config, RunOptions
    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.pipeline import Engine, run
    from vln3d.stages import default_pipeline

    (s,) = generate(tmp_path / "mp", SynthParams(scans=1, width=32, height=24, episodes_per_scan=2), progress=False)
    path = tmp_path / "mp" / "connectivity" / f"{s.scan}_connectivity.json"
    data = json.loads(path.read_text())
    data[3]["pose"][7] = float("nan")
    path.write_text(json.dumps(data))
    eng = Engine.from_config(Config(RunOptions(), {}, "t"), pipeline=default_pipeline(), store=str(tmp_path / "st"),
                             manifests=str(tmp_path / "m"), data_root=str(tmp_path / "mp"))
    rep = run(eng, stages=["cameras"], keep_going=True, progress=False)
    bad = data[3]["image_id"]
    assert not rep.ok and [s.ran for s in rep.stages if s.stage == "cameras"] == [len(data) - 1]
    assert [a for a, _ in rep.failures] == [f"dataset@{s.scan}"]  # the dataset reports it, naming the entry
    (why,) = [w for _, w in rep.failures]
    assert bad in why and path.name in why and "entry 3" in why and "'pose' must be 16 finite numbers" in why
