"""Readers against the real public data: the full release ($VLN3D_TEST_DATA or ../shared/data)
where a test needs it, else the committed sample (tests/data/real_sample)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from conftest import SHARED_DATA, SKIP_NO_SHARED
from realdata import full_data, real_data
from vln3d.data.conf import connectivity_pose, parse_conf, read_conf, write_conf
from vln3d.data.connectivity import list_scans, load_graph, parse_graph
from vln3d.data.r2r import load_split, parse_episodes
from vln3d.errors import DataError

CONF = SHARED_DATA / "matterport" / "sample" / "1LXtFkjw3qL_undistorted_camera_parameters_excerpt.conf"
PANO = "03a8325e3b054e3fad7e1e7091f9d283"
needs_conf = pytest.mark.skipif(not CONF.is_file(), reason=SKIP_NO_SHARED)
REAL = real_data()  # the full release, or the committed sample
SAMPLE_SCAN = "8WUmhLawc2A"  # in both


@needs_conf
def test_real_conf_reproduces_the_connectivity_pose():
    conf = read_conf(CONF)
    views = conf.views(PANO)
    assert len(views) == 12 and conf.n_images == 2358
    assert views[1, 2].intrinsics[0, 0] == pytest.approx(1076.01)
    graph = load_graph(REAL.connectivity, "1LXtFkjw3qL")
    pose = connectivity_pose(views[1, 2].cam_to_world)
    np.testing.assert_allclose(pose, graph.poses[graph.index[PANO]], atol=1e-6)


@needs_conf
def test_conf_roundtrip(tmp_path):
    conf = read_conf(CONF)
    images = [conf.views(PANO)[k] for k in sorted(conf.views(PANO))]
    write_conf(tmp_path / "x.conf", images)
    again = read_conf(tmp_path / "x.conf").views(PANO)
    for k, im in conf.views(PANO).items():
        np.testing.assert_allclose(again[k].cam_to_world, im.cam_to_world, atol=1e-9)
        np.testing.assert_allclose(again[k].intrinsics, im.intrinsics, atol=1e-6)


GOOD = "scan a_d1_2.png a_i1_2.jpg 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"


@pytest.mark.parametrize("lines, message", [
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", "scan a_d1_2.png a_i1_2.jpg 1 0 0"], ":2: a 'scan' line has"),
    ([GOOD], ":1: a 'scan' line before any 'intrinsics_matrix'"),
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", GOOD.replace("a_d1_2", "a_d1_3")], "different views"),
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", GOOD.replace("a_i1_2", "a_i3_2")], "cam 0..2, yaw 0..5"),
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", GOOD.replace(" 0 0 0 1", " 0 0 0 2")], "last row"),
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", GOOD.replace("1 0 0 0 0 1", "2 0 0 0 0 1", 1)], "orthonormal"),
    (["intrinsics_matrix 1 0 1 0 1 x 0 0 1"], ":1: not a number"),
    (["intrinsics_matrix 1 0 1 0 1 1 0 0 1", GOOD, GOOD], ":3: view a_i1_2.jpg is listed twice"),
    (["bogus 1"], "unknown keyword 'bogus'"),
])
def test_malformed_conf_lines_name_file_and_line(tmp_path, lines, message):
    with pytest.raises(DataError) as e:
        parse_conf(lines, tmp_path / "s.conf")
    assert "s.conf" in str(e.value) and message in str(e.value)


def test_all_90_real_graphs_load():
    conn = full_data().connectivity
    scans = list_scans(conn)
    assert len(scans) == 90
    total = included = 0
    for scan in scans:
        g = load_graph(conn, scan)
        total += len(g.ids)
        included += int(g.included.sum())
        assert g.adjacency.sum() > 0
    assert total == 10800 and included > 10000


def test_graph_distances_and_paths():
    g = load_graph(REAL.connectivity, SAMPLE_SCAN)
    a, b = g.included_ids[0], g.included_ids[-1]
    path = g.shortest_path(a, b)
    assert path[0] == a and path[-1] == b
    length = sum(g.edge_length(u, v) for u, v in itertools.pairwise(path))
    assert g.distance(a, b) == pytest.approx(length)
    for u, v in itertools.pairwise(path):
        assert v in g.neighbors(u)
    assert g.distance(a, a) == 0.0


def test_r2r_counts_match_the_published_statistics():
    expected = {"train": (4675, 14039), "val_seen": (340, 1021), "val_unseen": (783, 2349), "test": (1391, 4173)}
    for split, (paths, instr) in expected.items():
        eps = load_split(full_data().r2r, split)
        assert (len(eps), sum(len(e.instructions) for e in eps)) == (paths, instr), split


def test_r2r_paths_follow_real_graph_edges():
    eps = load_split(REAL.r2r, "val_seen")[:40]
    assert eps
    for e in eps:
        g = load_graph(REAL.connectivity, e.scan)
        for u, v in zip(e.path, e.path[1:], strict=False):
            assert v in g.neighbors(u), (e.path_id, u, v)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d[0].pop("pose"), "missing keys ['pose']"),
    (lambda d: d[0].__setitem__("pose", [1, 2]), "'pose' must be 16 finite numbers"),
    (lambda d: d[1].__setitem__("unobstructed", [True]), "'unobstructed' must be"),
    (lambda d: d[0].__setitem__("image_id", "../etc"), "invalid viewpoint id"),
    (lambda d: d[0].__setitem__("included", "yes"), "'included' must be a boolean"),
])
def test_malformed_graphs_are_clear_errors(mutate, message):
    data = json.loads((REAL.connectivity / f"{SAMPLE_SCAN}_connectivity.json").read_text())
    mutate(data)
    with pytest.raises(DataError) as e:
        parse_graph(data, SAMPLE_SCAN, "g.json")
    assert "g.json" in str(e.value) and message in str(e.value)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d[0].pop("instructions"), "missing key 'instructions'"),
    (lambda d: d[0].__setitem__("path", ["ok", "a/b"]), "invalid viewpoint id 'a/b'"),
    (lambda d: d[0].__setitem__("scan", ".."), "invalid scan id"),
    (lambda d: d[1].__setitem__("path_id", d[0]["path_id"]), "duplicate path_id"),
    (lambda d: d[0].__setitem__("instructions", []), "non-empty list"),
])
def test_malformed_r2r_is_a_clear_error(mutate, message):
    data = json.loads((REAL.r2r / "R2R_val_seen.json").read_text())[:3]
    mutate(data)
    with pytest.raises(DataError) as e:
        parse_episodes(data, "R2R_x.json")
    assert "R2R_x.json" in str(e.value) and message in str(e.value)


def test_a_ply_that_holds_other_than_its_header_declares_is_named(tmp_path):
    from vln3d.data.ply import write_ply
    from vln3d.data.ply_extent import extent_problem

    verts = np.zeros(4, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    path = tmp_path / "m.ply"
    write_ply(path, verts, faces, {"category_id": np.array([1, 2], dtype="<i4")})
    assert extent_problem(path) == ""
    path.write_bytes(path.read_bytes().replace(b"element face 2", b"element face 1"))
    assert "more than declared" in extent_problem(path) and str(path) in extent_problem(path)
    text = tmp_path / "a.ply"
    text.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
                    "3 0 1 2\n")
    assert extent_problem(text) == ""
    text.write_text(text.read_text() + "3 0 2 1\n")
    assert "5 element lines" in extent_problem(text) and "more than declared" in extent_problem(text)
    (tmp_path / "b.ply").write_bytes(b"junk")
    assert "not a PLY file" in extent_problem(tmp_path / "b.ply")


def _plyfile_reading(path):
    """The same file through plyfile (another library's reader): vertices, faces, face columns."""
    plyfile = pytest.importorskip("plyfile", reason="plyfile is a test extra: pip install -e '.[test]'")
    data = plyfile.PlyData.read(str(path))
    face = data["face"].data
    faces = np.stack(face["vertex_indices"]).astype(np.int64)
    cols = {name: np.asarray(face[name]) for name in face.dtype.names if name != "vertex_indices"}
    return np.asarray(data["vertex"].data), faces, cols


@pytest.mark.parametrize("text", [False, True], ids=["binary", "ascii"])
def test_the_ply_reader_reads_what_plyfile_reads(tmp_path, text):
    """vln3d's PLY reader (kept: it names the declared counts and the bytes a truncated or padded
    file holds, which plyfile does not) against plyfile on the same bytes."""
    from vln3d.data.ply import read_ply, write_ply

    rng = np.random.default_rng(0)
    verts = np.zeros(50, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    for k in "xyz":
        verts[k] = rng.normal(size=50)
    faces = rng.integers(0, 50, size=(80, 3))
    cols = {"category_id": rng.integers(0, 40, 80).astype("<i4"), "segment_id": rng.integers(0, 9, 80).astype("<i4")}
    path = tmp_path / "m.ply"
    if text:
        head = ["ply", "format ascii 1.0", "element vertex 50", "property float x", "property float y",
                "property float z", "element face 80", "property list uchar int vertex_indices",
                "property int category_id", "property int segment_id", "end_header"]
        rows = [f"{v['x']:.6f} {v['y']:.6f} {v['z']:.6f}" for v in verts]
        rows += [f"3 {a} {b} {c} {k} {s}" for (a, b, c), k, s in zip(faces, *cols.values(), strict=True)]
        path.write_text("\n".join(head + rows) + "\n")
    else:
        write_ply(path, verts, faces, cols)
    ours = read_ply(path)
    v, f, c = _plyfile_reading(path)
    np.testing.assert_array_equal(ours.faces, f)
    for k in "xyz":
        np.testing.assert_array_equal(ours.vertices[k], v[k])
    assert set(ours.face_data) == set(c)
    for name, col in c.items():
        np.testing.assert_array_equal(ours.face_data[name], col)
