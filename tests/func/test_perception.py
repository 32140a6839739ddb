"""segment -> project -> voxelize on synthetic scans (noise off), pictures and exports."""

from __future__ import annotations

import os

import numpy as np
import pytest

from conftest import REPO
from vln3d.cli import main
from vln3d.config import Config, RunOptions
from vln3d.data.categories import ade20k_index
from vln3d.data.layout import ScanLayout
from vln3d.data.mapping import VOID, category_lookup, map_categories, read_table
from vln3d.data.ply import read_ply
from vln3d.data.synthetic.furniture import STRUCTURE, K
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.errors import ConfigError
from vln3d.models.voxels import sparse_batch
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs
from vln3d.stages import default_pipeline
from vln3d.store.mcap_io import summarize_mcap

TABLE = REPO / "configs" / "mappings" / "matterport_to_ade20k.tsv"  # the link to the shipped table


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("perc")
    generate(tmp / "mp", SynthParams(scans=1, width=64, height=52, episodes_per_scan=2), progress=False)
    cfg = Config(RunOptions(), {}, "test")  # the shipped mapping table, from a folder outside the repo
    eng = Engine.from_config(cfg, pipeline=default_pipeline(), store=str(tmp / "store"),
                             manifests=str(tmp / "manifests"), data_root=str(tmp / "mp"))
    cwd = os.getcwd()
    os.chdir(tmp)
    try:
        rep = run(eng, stages=["voxelize"], progress=False)
    finally:
        os.chdir(cwd)
    assert rep.ok, rep.failures
    return eng, tmp


def test_mapping_table_is_valid_and_maps_every_synthetic_kind():
    table = read_table(TABLE)
    lut = category_lookup(table)
    ade = ade20k_index()
    from vln3d.data.categories import matterport_category_index

    idx = matterport_category_index()
    for kind in K.values():
        assert lut[idx[kind.matterport]] == ade[kind.ade20k], kind.name
    for cat, ade_name, _ in STRUCTURE.values():
        assert lut[idx[cat]] == ade[ade_name]
    assert map_categories(np.array([-1, 0, 10**6]), lut).tolist() == [VOID, VOID, VOID]
    misc = next(i for i, r in __import__("vln3d.data.categories", fromlist=["x"]).matterport_categories().items()
                if r["mpcat40"] == "misc" and r["raw_category"] not in table["raw_category"])
    assert lut[misc] == VOID  # documented: unmapped categories are void


def test_projected_points_lie_on_the_mesh_with_its_labels(ran):
    import open3d as o3d

    eng, tmp = ran
    scan = next(iter(eng.universe))
    mesh = read_ply(ScanLayout(tmp / "mp", scan).mesh_path)
    face_ade = map_categories(mesh.face_data["category_id"], category_lookup(read_table(TABLE)))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.xyz.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    for vp in eng.universe[scan][:3]:
        cams = outputs(eng, f"cameras@{scan}/{vp}")
        proj = outputs(eng, f"project@{scan}/{vp}")
        world = np.asarray(proj["points"]) / 1000.0 + cams["origin"]
        assert len(world) > 0.8 * 18 * 64 * 52
        q = o3d.core.Tensor(world.astype(np.float32))
        dist = scene.compute_distance(q).numpy()
        assert np.max(dist) < 0.01
        nearest = face_ade[scene.compute_closest_points(q)["primitive_ids"].numpy()]
        agree = np.mean(nearest == np.asarray(proj["labels"]))
        assert agree > 0.99, agree
        # points are millimetres in the viewpoint's frame, z up: the floor lies below the camera
        # (about its height), the ceiling above it
        height = cams["origin"][2] - float(np.min(mesh.xyz[:, 2]))
        z = np.asarray(proj["points"])[:, 2] / 1000.0
        assert abs(float(np.min(z)) + height) < 0.1 and float(np.max(z)) > 0.5  # the floor slab is 5 cm


def test_segment_log_opens_as_foxglove_mcap(ran):
    eng, _ = ran
    scan = next(iter(eng.universe))
    vp = eng.universe[scan][0]
    seg = outputs(eng, f"segment@{scan}/{vp}")
    assert seg["labels"].shape == (18, 52, 64) and seg["labels"].dtype == np.uint8
    info = summarize_mcap(seg["log"])
    assert info["topics"]["/camera_00/image"] == {"messages": 1, "schema": "foxglove.CompressedImage"}
    assert info["topics"]["/tf"] == {"messages": 18, "schema": "foxglove.FrameTransform"}
    assert len([t for t in info["topics"] if t.endswith("/labels")]) == 18
    assert info["metadata"]["provenance"]["stage"] == "segment"
    assert info["metadata"]["provenance"]["partition"] == f"{scan}/{vp}"


def test_voxel_grid_and_encoder_batch(ran):
    eng, _ = ran
    scan = next(iter(eng.universe))
    vps = eng.universe[scan][:2]
    grids = [outputs(eng, f"voxelize@{scan}/{vp}") for vp in vps]
    coords, feats = sparse_batch(grids)
    assert coords.shape[1] == 4 and feats.shape == (len(coords), 150)
    assert set(np.unique(coords[:, 0])) == {0, 1}
    assert coords[:, 1:3].max() < 128 and coords[:, 3].max() < 32
    proj = outputs(eng, f"project@{scan}/{vps[0]}")
    inside = np.asarray(proj["labels"]) < 150
    assert feats[coords[:, 0] == 0].sum() <= inside.sum()
    assert feats[coords[:, 0] == 0].sum() > 0.9 * inside.sum()  # nearly all points fall in the grid
    ade = ade20k_index()
    present = set(np.flatnonzero(feats.sum(0)))
    assert {ade["wall"], ade["floor"], ade["ceiling"]} <= present


def _read_points(path):
    """A binary point PLY as vln3d writes it: (xyz, class ids), read with numpy alone."""
    raw = path.read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    n = int(next(line for line in head.split(b"\n") if line.startswith(b"element vertex")).split()[2])
    rows = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                      ("blue", "u1"), ("class", "<u2")], count=n)
    assert len(body) == rows.nbytes
    return np.stack([rows["x"], rows["y"], rows["z"]], 1), rows["class"]


def test_inspect_png_and_ply(ran, tmp_path, capsys):
    from PIL import Image

    eng, tmp = ran
    scan = next(iter(eng.universe))
    vp = eng.universe[scan][0]
    base = ["--store", str(eng.store_root), "--manifests", str(eng.manifests_root), "--data-root", str(tmp / "mp")]
    png, ply = tmp_path / "v.png", tmp_path / "v.ply"
    assert main(["inspect", f"voxelize@{scan}/{vp}", "--png", str(png), "--ply", str(ply), *base]) == 0
    assert Image.open(png).size[0] > 600
    xyz, classes = _read_points(ply)
    assert len(xyz) == len(outputs(eng, f"voxelize@{scan}/{vp}")["coords"])
    pts = tmp_path / "p.ply"
    assert main(["inspect", f"project@{scan}/{vp}", "--ply", str(pts), *base]) == 0
    xyz, classes = _read_points(pts)
    out = outputs(eng, f"project@{scan}/{vp}")
    assert len(xyz) == len(out["points"]) and np.array_equal(classes, np.asarray(out["labels"]))  # class ids kept
    assert np.allclose(xyz, np.asarray(out["points"]) / 1000.0, atol=1e-6)
    o3d = pytest.importorskip("open3d")  # the same file through another reader (the test extra has it)
    assert len(o3d.io.read_point_cloud(str(pts)).points) == len(xyz)
    capsys.readouterr()
    assert main(["inspect", "voxelize", "--png", str(png), *base]) == 0  # a bare stage: its first unit, named
    assert f"wrote {png}: voxelize@{scan}/" in capsys.readouterr().out
    assert main(["inspect", f"cameras@{scan}/{vp}", "--png", str(png), *base]) == 2
    assert "has no --png view" in capsys.readouterr().err
    # segment's label maps and sample_queries' boxes (issue 30), pictures of the pipeline's own views
    for stage in ("segment", "sample_queries"):
        if stage == "sample_queries":
            assert run(eng, stages=[stage], progress=False).ok
        out = tmp_path / f"{stage}.png"
        assert main(["inspect", f"{stage}@{scan}/{vp}", "--png", str(out), *base]) == 0
        assert Image.open(out).size[0] > 600


def test_depth_holes_and_limits_are_dropped():
    from vln3d.stages.project import Params, project_views

    depth = np.full((4, 5), 8000, np.uint16)  # 2 m
    depth[0, 0] = 0
    depth[1, 1] = 100  # 2.5 cm: nearer than near_m
    depth[2, 2] = 60000  # 15 m: beyond far_m
    K = np.array([[5.0, 0, 2.5], [0, 5.0, 2.0], [0, 0, 1]])
    T = np.eye(4)
    pts, lab = project_views([depth], np.full((1, 4, 5), 7, np.uint8), K[None], T[None], Params())
    assert len(pts) == 17 and set(lab.tolist()) == {7}
    assert np.all(pts[:, 2] == -2000)  # looking down -z in camera axes = -z here
    # pixel (row 3, col 4) is bottom-right: +x, -y in the OpenGL camera (origin bottom-left)
    x = (4 + 0.5 - 2.5) / 5 * 2000
    y = (4 - 3.5 - 2.0) / 5 * 2000
    assert [round(x), round(y), -2000] in pts.tolist()


def test_hf_segmenter_batches_views_across_viewpoints(ran, tmp_path):
    """segment.batch_size 36: two viewpoints' 36 views in one forward pass, in one worker; the same
    keys (batch_size is not keyed) and labels as 18 at a time."""
    from tiny_models import tiny_segmenter as tiny_model
    from vln3d.pipeline.read import unit_record

    eng, tmp = ran
    model = tiny_model(tmp_path / "segformer")
    scan = next(iter(eng.universe))
    vps = list(eng.universe[scan][:3])

    def hf_engine(batch_size, name):
        sec = {"segment": {"segmenter": "hf", "model_dir": str(model), "mapping_table": str(TABLE),
                           "batch_size": batch_size, "mcap": False}}
        return Engine.from_config(Config(RunOptions(), sec, "t"), pipeline=default_pipeline(),
                                  store=str(tmp_path / name), manifests=str(tmp_path / f"m-{name}"),
                                  data_root=str(tmp / "mp"), viewpoints=vps)

    together, alone = hf_engine(36, "together"), hf_engine(18, "alone")
    assert run(together, stages=["segment"], progress=False).ok and run(alone, stages=["segment"], progress=False).ok
    batches = [unit_record(together, f"segment@{scan}/{vp}")[1]["timing"].get("batch", 1) for vp in vps]
    assert batches == [2, 2, 1]  # three viewpoints, two a call
    for vp in vps:
        a, b = unit_record(together, f"segment@{scan}/{vp}")[1], unit_record(alone, f"segment@{scan}/{vp}")[1]
        assert a["key"] == b["key"] and "batch" not in b["timing"]
        la, lb = outputs(together, f"segment@{scan}/{vp}")["labels"], outputs(alone, f"segment@{scan}/{vp}")["labels"]
        assert la.shape == lb.shape == (18, 52, 64) and np.mean(la == lb) > 0.999


def test_hf_segmenter_through_the_stage(ran, tmp_path):
    from tiny_models import tiny_segmenter as tiny_model
    from vln3d.pipeline import status

    eng, tmp = ran
    model = tiny_model(tmp_path / "segformer")
    sections = {"segment": {"segmenter": "hf", "model_dir": str(model), "mapping_table": str(TABLE)}}

    def hf_engine(sec):
        return Engine.from_config(Config(RunOptions(), sec, "t"), pipeline=default_pipeline(),
                                  store=str(tmp_path / "store"), manifests=str(tmp_path / "m"),
                                  data_root=str(tmp / "mp"), viewpoints=[eng.universe[next(iter(eng.universe))][0]])

    rep = run(hf_engine(sections), stages=["segment"], progress=False)
    assert rep.ok, rep.failures
    scan = next(iter(eng.universe))
    vp = eng.universe[scan][0]
    seg = outputs(hf_engine(sections), f"segment@{scan}/{vp}")
    assert seg["labels"].shape == (18, 52, 64) and seg["labels"].max() < 150
    weights = next(model.glob("*.safetensors"))
    weights.write_bytes(weights.read_bytes()[:-8] + b"\0" * 8)  # a different checkpoint, same path
    rows = {r.stage: r for r in status(hf_engine(sections), stages=["segment"])}
    assert next(iter(rows["segment"].causes)) == "sources: model"
    bad = {"segment": {**sections["segment"], "model_dir": str(tmp_path / "missing")}}
    with pytest.raises(ConfigError, match=r"cannot run: segment\.model_dir") as e:  # before anything runs
        run(hf_engine(bad), stages=["segment"], keep_going=True, progress=False)
    assert "missing" in str(e.value) and "150 ADE20K classes" in str(e.value)
