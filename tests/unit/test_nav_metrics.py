"""R2R scoring: the official shortest-path submission, hand-checked numbers, rejected trajectories."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from realdata import real_data
from vln3d.cli import main
from vln3d.data.connectivity import NavGraph
from vln3d.data.r2r import Episode, load_split
from vln3d.errors import DataError
from vln3d.nav.metrics import GraphCache, evaluate, load_submission, parse_submission, score_path

REAL = real_data()  # the full release when present, else tests/data/real_sample
R2R, CONN = REAL.r2r, REAL.connectivity
REFERENCE = R2R / "reference" / "val_unseen_shortest_agent.json"


def shortest_tl(split: str) -> float:
    """Mean graph shortest-path length start -> goal over a split's instructions: the
    shortest-path agent's TL (R2R's own 'distance' field is rounded differently)."""
    eps, graphs = load_split(R2R, split), GraphCache(CONN)
    total = sum(graphs(e.scan).distance(e.path[0], e.path[-1]) * len(e.instructions) for e in eps)
    return total / sum(len(e.instructions) for e in eps)


def line_graph(xs: list[float]) -> NavGraph:
    """Viewpoints v0..vn on the x axis, joined in a chain."""
    n = len(xs)
    ids = tuple(f"{i:032x}" for i in range(n))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = xs
    adj = np.zeros((n, n), bool)
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = True
    return NavGraph("scanA", ids, poses, np.ones(n, bool), np.full(n, 1.5), adj, adj)


def test_reference_submission_scores_perfectly_on_val_unseen() -> None:
    eps = load_split(R2R, "val_unseen")
    means, _ = evaluate(load_submission(REFERENCE), eps, GraphCache(CONN))
    assert means["episodes"] == (2349 if REAL.full else 45)
    assert means["ne"] == pytest.approx(0.0, abs=1e-9)
    assert means["sr"] == 1.0 and means["osr"] == 1.0 and means["spl"] == pytest.approx(1.0)
    assert means["tl"] == pytest.approx(shortest_tl("val_unseen"), abs=0.005)
    if REAL.full:
        assert means["tl"] == pytest.approx(9.48, abs=0.005)  # the published figure
    assert means["ndtw"] > 0.99


def test_hand_checked_numbers_on_a_chain() -> None:
    g = line_graph([0.0, 2.0, 4.0, 6.0, 8.0])
    v = g.ids
    ep = Episode(1, "scanA", (v[0], v[1], v[2], v[3]), 0.0, ("go",), 6.0)
    # stops one node short: NE 2 m (success), TL 4, SPL = 6 / max(4, 6) = 1
    s = score_path(g, ep, [v[0], v[1], v[2]], "1_0")
    assert (s.ne, s.sr, s.tl, s.spl) == (2.0, 1.0, 4.0, 1.0)
    # overshoots and comes back: TL 10, SPL 6 / 10, oracle success
    s = score_path(g, ep, [v[0], v[1], v[2], v[3], v[4], v[3]], "1_0")
    assert s.sr == 1.0 and s.tl == 10.0 and s.spl == pytest.approx(0.6)
    # stays at the start: NE 6, failure, osr 0, nDTW = exp(-(0+2+4+6) / (4 * 3))
    s = score_path(g, ep, [v[0]], "1_0")
    assert (s.sr, s.osr, s.spl) == (0.0, 0.0, 0.0)
    assert s.ndtw == pytest.approx(math.exp(-12 / 12))
    # the exact reference path: nDTW 1; turning in place (repeated viewpoints) adds nothing
    s = score_path(g, ep, [v[0], v[0], v[1], v[2], v[3], v[3]], "1_0")
    assert s.ndtw == pytest.approx(1.0) and s.tl == 6.0 and s.steps == 3


@pytest.mark.parametrize("path,message", [
    ([1, 2], "starts at"),
    ([0, 2], "does not join"),
])
def test_invalid_trajectories_name_the_instr_id(path: list[int], message: str) -> None:
    g = line_graph([0.0, 2.0, 4.0])
    ep = Episode(7, "scanA", (g.ids[0], g.ids[1], g.ids[2]), 0.0, ("go",), 4.0)
    with pytest.raises(DataError, match=rf"instr_id 7_0: .*{message}"):
        score_path(g, ep, [g.ids[i] for i in path], "7_0")


def test_missing_unknown_and_duplicate_ids_are_rejected() -> None:
    g = line_graph([0.0, 2.0])
    ep = Episode(3, "scanA", g.ids, 0.0, ("a", "b"), 2.0)
    one = {"3_0": [g.ids[0], g.ids[1]]}
    with pytest.raises(DataError, match="instr_id 3_1 has no trajectory"):
        evaluate(one, [ep], lambda s: g)
    means, _ = evaluate(one, [ep], lambda s: g, allow_missing=True)
    assert means["episodes"] == 1 and means["sr"] == 1.0
    with pytest.raises(DataError, match="instr_id 9_0 is not in the split"):
        evaluate({**one, "9_0": [g.ids[0]]}, [ep], lambda s: g, allow_missing=True)
    entry = {"instr_id": "3_0", "trajectory": [[g.ids[0], 0.0, 0.0]]}
    with pytest.raises(DataError, match="instr_id 3_0 appears twice"):
        parse_submission([entry, entry], "sub.json")
    with pytest.raises(DataError, match=r"sub.json: instr_id 3_0: step 0: heading and elevation must be finite"):
        parse_submission([{"instr_id": "3_0", "trajectory": [[g.ids[0], "north", 0.0]]}], "sub.json")
    with pytest.raises(DataError, match=r"sub.json: instr_id 3_0: step 1"):
        parse_submission([{"instr_id": "3_0", "trajectory": [[g.ids[0]], 7]}], "sub.json")


def test_vln_duet_submissions_score_as_their_r2r_form(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """DUET's submit_*.json: each step is the list of viewpoints one decision moved through."""
    g = line_graph([0.0, 2.0, 4.0, 6.0])
    ep = Episode(3, "scanA", g.ids[:3], 0.0, ("a",), 4.0)
    duet = parse_submission([{"instr_id": "3_0", "trajectory": [[g.ids[0]], [g.ids[1], g.ids[2]], [g.ids[3]]]}], "d")
    r2r = parse_submission([{"instr_id": "3_0", "trajectory": [[v, 0.0, 0.0] for v in g.ids]}], "r")
    assert duet == r2r
    assert evaluate(duet, [ep], lambda s: g)[0] == evaluate(r2r, [ep], lambda s: g)[0]


def test_cli_evaluate_json_has_eval_py_names(capsys: pytest.CaptureFixture) -> None:
    data = json.loads(REFERENCE.read_text())
    assert main(["evaluate", "--split", "val_unseen", "--trajectories", str(REFERENCE), "--r2r-dir", str(R2R),
                 "--connectivity-dir", str(CONN), "--json", "--allow-missing"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == len(data) and isinstance(out["episodes"], int)
    assert out["success_rate"] == out["sr"] == 1.0 and out["oracle success_rate"] == out["osr"]
    assert out["nav_error"] == out["ne"] and out["length"] == out["tl"] and "spl" in out


def test_cli_evaluate(tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    assert main(["evaluate", "--split", "val_unseen", "--trajectories", str(REFERENCE), "--r2r-dir", str(R2R),
                 "--connectivity-dir", str(CONN), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sr"] == 1.0 and out["spl"] == pytest.approx(1.0)
    assert out["tl"] == pytest.approx(shortest_tl("val_unseen"), abs=0.005)
    monkeypatch.delenv("VLN3D_R2R_DIR", raising=False)
    assert main(["evaluate", "--split", "val_unseen", "--trajectories", str(REFERENCE)]) == 2
    assert "--r2r-dir or set $VLN3D_R2R_DIR" in capsys.readouterr().err
    monkeypatch.setenv("VLN3D_R2R_DIR", str(R2R))
    monkeypatch.setenv("VLN3D_CONNECTIVITY_DIR", str(CONN))
    data = json.loads(REFERENCE.read_text())
    other = next(d for d in data if d["trajectory"][0][0] != data[5]["trajectory"][0][0])
    data[5]["trajectory"].insert(0, [other["trajectory"][0][0], 0.0, 0.0])  # a wrong start
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["evaluate", "--split", "val_unseen", "--trajectories", str(bad)]) == 2
    assert f"instr_id {data[5]['instr_id']}" in capsys.readouterr().err


def test_unreadable_inputs_name_the_file(tmp_path: Path) -> None:
    from vln3d.stages.datasets import NavDatasetParams
    from vln3d.stages.datasets import nav_partitions as partitions

    bad = tmp_path / "sub.json"
    bad.write_text("[{")
    with pytest.raises(DataError, match=f"{bad}: not readable JSON"):
        load_submission(bad)
    with pytest.raises(DataError, match=f"trajectory file {tmp_path / 'none.json'} does not exist"):
        load_submission(tmp_path / "none.json")
    p = NavDatasetParams(connectivity_dir=str(CONN), r2r_dir=str(tmp_path), splits=("val_unseen",))
    with pytest.raises(DataError, match=f"R2R annotations {tmp_path / 'R2R_val_unseen.json'} do not exist"):
        partitions(p, tmp_path)


def test_cls_and_oracle_error_by_hand() -> None:
    from vln3d.nav.path_scores import cls, oracle_error, without_repeats

    g = line_graph([0.0, 2.0, 4.0, 6.0, 8.0])
    ref = list(g.ids[:3])  # 0 -> 2 -> 4 m
    assert cls(g, ref, ref) == pytest.approx(1.0)  # the reference itself
    # stopping at the start: coverage (1 + e^-2/3 + e^-4/3) / 3, expected length 4 * pc, length 0
    pc = (1 + math.exp(-2 / 3) + math.exp(-4 / 3)) / 3
    assert cls(g, [g.ids[0]], ref) == pytest.approx(pc * (4 * pc) / (4 * pc + 4 * pc))
    # overshooting to 8 m: full coverage, length 8 against 4
    assert cls(g, list(g.ids), ref) == pytest.approx(4 / (4 + 4))
    assert oracle_error(g, list(g.ids[:2]), g.ids[2]) == pytest.approx(2.0)
    assert without_repeats([g.ids[0], g.ids[0], g.ids[1], g.ids[1]]) == [g.ids[0], g.ids[1]]


def test_cli_evaluate_reports_cls_oracle_error_per_instruction_and_lists_splits(tmp_path: Path,
                                                                              capsys: pytest.CaptureFixture) -> None:
    lines = tmp_path / "per.jsonl"
    flags = ["--trajectories", str(REFERENCE), "--r2r-dir", str(R2R), "--connectivity-dir", str(CONN)]
    assert main(["evaluate", "--split", "val_unseen", *flags, "--per-instruction", str(lines), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # the shortest-path agent: at the goal each time; its path is the reference but where ties differ
    assert 0.99 < out["cls"] <= 1.0 and out["oracle_error"] == pytest.approx(0.0, abs=1e-9)
    assert out["duet"]["CLS"] == out["cls"] and out["duet"]["oracle_sr"] == out["osr"]
    rows = [json.loads(x) for x in lines.read_text().splitlines()]
    assert len(rows) == out["episodes"] and rows == sorted(rows, key=lambda r: r["instr_id"])
    assert {"instr_id", "ne", "sr", "spl", "ndtw", "cls", "oracle_error", "steps"} <= set(rows[0])
    assert main(["evaluate", "--split", "val_unseen", *flags]) == 0
    assert "  CLS " in (said := capsys.readouterr().out) and "OE 0.00 m" in said
    assert main(["evaluate", "--split", "val_unsen", *flags]) == 2
    err = capsys.readouterr().err
    assert "--split 'val_unsen'" in err and "splits there: " in err and "val_unseen" in err


def _square_room(z0: float) -> tuple[np.ndarray, np.ndarray]:
    """A 4 m x 4 m floor at ``z0`` (2 triangles) and one 2.5 m wall along x = 0 (2 triangles)."""
    xyz = np.array([[0, 0, z0], [4, 0, z0], [4, 4, z0], [0, 4, z0],
                    [0, 0, z0], [0, 4, z0], [0, 4, z0 + 2.5], [0, 0, z0 + 2.5]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return xyz, faces


def test_the_floor_plan_takes_the_floor_near_the_start_and_the_walls_above_it() -> None:
    from vln3d.viz.episode import floor_plan

    xyz, faces = _square_room(1.0)
    floors, walls = floor_plan(xyz, faces, floor_z=1.0)
    assert floors.shape == (2, 3, 2) and walls.shape == (2, 2, 2)
    assert np.allclose(walls[..., 0], 0.0)  # the wall's footprint: the line x = 0
    assert np.allclose(sorted(walls[0, :, 1]), [0.0, 4.0]) or np.allclose(sorted(walls[1, :, 1]), [0.0, 4.0])
    floors, walls = floor_plan(xyz, faces, floor_z=5.0)  # another storey: nothing of this one
    assert len(floors) == 0 and len(walls) == 0


def test_cli_evaluate_draws_an_episode_on_its_floor_plan(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from vln3d.data.layout import ScanLayout
    from vln3d.data.ply import write_ply

    flags = ["--split", "val_unseen", "--trajectories", str(REFERENCE), "--r2r-dir", str(R2R),
             "--connectivity-dir", str(CONN)]
    iid = sorted(load_submission(REFERENCE))[0]
    ep = next(e for e in load_split(R2R, "val_unseen") if iid in e.instr_ids())
    out = tmp_path / "episode.png"
    assert main(["evaluate", *flags, "--draw", iid, "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"wrote {out}: {iid}" in capsys.readouterr().out
    graph = GraphCache(CONN)(ep.scan)
    start = graph.index[ep.path[0]]
    xyz, faces = _square_room(float(graph.positions[start, 2] - graph.heights[start]))
    mesh = ScanLayout(tmp_path / "mp", ep.scan).mesh_path
    mesh.parent.mkdir(parents=True)
    verts = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    verts["x"], verts["y"], verts["z"] = xyz.T
    write_ply(mesh, verts, faces, {"category_id": np.zeros(len(faces), "<i4")})
    with_plan = tmp_path / "plan.png"
    assert main(["evaluate", *flags, "--draw", iid, "--png", str(with_plan), "--data-root", str(tmp_path / "mp")]) == 0
    assert with_plan.stat().st_size > 0 and f"on the floor plan of {mesh}" in capsys.readouterr().out
    assert main(["evaluate", *flags, "--draw", "nope_0", "--png", str(out)]) == 2
    assert "--draw 'nope_0'" in capsys.readouterr().err
    assert main(["evaluate", *flags, "--draw", iid]) == 2
    assert "go together" in capsys.readouterr().err
    assert main(["evaluate", *flags, "--draw", "best", "--png", str(out)]) == 0  # every one succeeds: the first id
    assert f"wrote {out}: {iid} " in capsys.readouterr().out
    assert main(["evaluate", *flags, "--draw", iid, "--png", str(out), "--data-root", str(tmp_path / "none")]) == 2
    assert "no house mesh" in capsys.readouterr().err
