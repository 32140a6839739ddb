"""Synthetic scans: the real Matterport layout, exact geometry and labels, graphs, episodes."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from vln3d.data.categories import ade20k_index, matterport_categories
from vln3d.data.conf import connectivity_pose, read_conf
from vln3d.data.connectivity import list_scans, load_graph
from vln3d.data.geometry import backproject
from vln3d.data.images import read_color, read_depth
from vln3d.data.layout import DEPTH_UNITS_PER_M, VIEWS, ScanLayout
from vln3d.data.ply import read_ply
from vln3d.data.r2r import load_split
from vln3d.data.synthetic.furniture import STRUCTURE, K
from vln3d.data.synthetic.generate import SynthParams, generate

SMALL = SynthParams(scans=2, width=80, height=64, episodes_per_scan=12)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    scans = generate(out, SMALL, progress=False)
    return out, scans


def tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_is_the_real_one(synth):
    out, scans = synth
    assert list_scans(out / "connectivity") == [s.scan for s in scans]
    for s in scans:
        lay = ScanLayout(out, s.scan)
        conf = read_conf(lay.conf_path)
        graph = load_graph(out / "connectivity", s.scan)
        assert lay.mesh_path.is_file()
        for vp in graph.ids:
            views = conf.views(vp)
            assert len(views) == VIEWS
            for (_cam, _yaw), im in views.items():
                assert read_color(lay.color_dir / im.color, (80, 64)).shape == (64, 80, 3)
                assert read_depth(lay.depth_dir / im.depth, (80, 64)).dtype == np.uint16
            np.testing.assert_allclose(connectivity_pose(views[1, 2].cam_to_world),
                                       graph.poses[graph.index[vp]], atol=1e-6)


def test_depth_backprojects_onto_the_mesh_and_labels_match(synth):
    import open3d as o3d

    out, scans = synth
    s = scans[0]
    lay = ScanLayout(out, s.scan)
    mesh = read_ply(lay.mesh_path)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.xyz.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    conf = read_conf(lay.conf_path)
    vp = s.ids[0]
    total = agree = 0
    for im in conf.views(vp).values():
        depth = read_depth(lay.depth_dir / im.depth).astype(np.float64) / DEPTH_UNITS_PER_M
        pts = backproject(depth, im.intrinsics, im.cam_to_world)
        assert len(pts) > 0.9 * depth.size  # a closed house: almost every ray hits
        dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert np.percentile(dist, 99) < 0.01 and dist.max() < 0.02
        # the category of the nearest face is the category the generator gave that object
        closest = scene.compute_closest_points(o3d.core.Tensor(pts.astype(np.float32)))
        cats = mesh.face_data["category_id"][closest["primitive_ids"].numpy()]
        objs = mesh.face_data["segment_id"][closest["primitive_ids"].numpy()]
        expect = np.array([o.category_id for o in s.mesh.objects])[objs]
        total += len(cats)
        agree += int((cats == expect).sum())
    assert agree == total


def test_categories_are_real_and_cover_20_ade20k_classes(synth):
    _, scans = synth
    cats, ade = matterport_categories(), ade20k_index()
    for kind in list(K.values()):
        assert kind.ade20k in ade, kind
    for _, ade_name, _ in STRUCTURE.values():
        assert ade_name in ade
    used = {o.ade20k for s in scans for o in s.mesh.objects}
    assert len(used) >= 20, used
    assert all(o.category_id in cats for s in scans for o in s.mesh.objects)


def test_rooms_get_their_furniture(synth):
    _, scans = synth
    for s in scans:
        rooms = {r.index: r.kind for r in s.plan.rooms}
        for o in s.mesh.objects:
            if o.kind in ("toilet", "bathtub"):
                assert rooms[o.room] == "bathroom"
            if o.kind == "bed":
                assert rooms[o.room] == "bedroom"
            if o.kind in ("fridge", "stove"):
                assert rooms[o.room] == "kitchen"


def test_graphs_are_connected_with_short_edges(synth):
    out, scans = synth
    for s in scans:
        g = load_graph(out / "connectivity", s.scan)
        inc = g.included_ids
        assert len(inc) >= 8
        assert all(np.isfinite(g.distance(inc[0], v)) for v in inc)
        i, j = np.nonzero(g.adjacency)
        lengths = np.linalg.norm(g.positions[i, :2] - g.positions[j, :2], axis=1)  # 3.5 m in plan
        assert lengths.max() <= 3.5 + 1e-6 and lengths.min() > 0.5
        assert np.all((g.heights > 1.4) & (g.heights < 1.6))


def test_episodes_are_valid_r2r(synth):
    out, _scans = synth
    train, seen, unseen = (load_split(out / "r2r", s) for s in ("train", "val_seen", "val_unseen"))
    assert train and seen and unseen
    assert {e.scan for e in unseen}.isdisjoint({e.scan for e in train})
    assert len({e.path_id for e in train + seen + unseen}) == len(train + seen + unseen)
    for e in train + seen + unseen:
        g = load_graph(out / "connectivity", e.scan)
        assert 4 <= len(e.path) <= 7
        length = sum(g.edge_length(a, b) for a, b in zip(e.path, e.path[1:], strict=False))
        assert 5.0 <= length <= 25.0 and e.distance == pytest.approx(length, abs=0.01)
        assert all(b in g.neighbors(a) for a, b in zip(e.path, e.path[1:], strict=False))
        assert list(e.path) == g.shortest_path(e.path[0], e.path[-1])
        assert len(e.instructions) == 3 and len(set(e.instructions)) == 3


def test_generation_is_deterministic_and_refuses_to_overwrite(tmp_path, synth):
    p = SynthParams(scans=1, width=48, height=40, episodes_per_scan=4)
    generate(tmp_path / "a", p, progress=False)
    generate(tmp_path / "b", p, progress=False)
    da = {k: v for k, v in tree_digest(tmp_path / "a").items() if "preview" not in k}
    db = {k: v for k, v in tree_digest(tmp_path / "b").items() if "preview" not in k}
    assert da == db and len(da) > 36
    with pytest.raises(FileExistsError):
        generate(tmp_path / "a", p, progress=False)
    assert not list(tmp_path.glob(".*tmp*"))


def test_realism_options(tmp_path):
    p = SynthParams(scans=1, width=48, height=40, episodes_per_scan=2, depth_holes=0.1, depth_noise=0.01)
    generate(tmp_path / "noisy", p, progress=False)
    lay = ScanLayout(tmp_path / "noisy", "synth000000")
    depth = np.stack([read_depth(f) for f in sorted(lay.depth_dir.glob("*.png"))[:18]])
    assert 0.06 < np.mean(depth == 0) < 0.14


def test_the_house_mesh_reads_the_same_through_plyfile(synth):
    """The generated house mesh (what the mesh segmenter and the floor plans read) through vln3d's
    PLY reader and through plyfile: the same vertices, faces and face columns."""
    plyfile = pytest.importorskip("plyfile", reason="plyfile is a test extra: pip install -e '.[test]'")
    out, scans = synth
    path = ScanLayout(out, scans[0].scan).mesh_path
    ours, theirs = read_ply(path), plyfile.PlyData.read(str(path))
    np.testing.assert_array_equal(ours.faces, np.stack(theirs["face"].data["vertex_indices"]))
    np.testing.assert_array_equal(ours.xyz, np.stack([theirs["vertex"].data[k] for k in "xyz"], 1).astype(np.float64))
    for name in ("category_id", "segment_id"):
        np.testing.assert_array_equal(ours.face_data[name], theirs["face"].data[name])
