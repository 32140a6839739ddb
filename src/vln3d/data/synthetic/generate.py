"""Write synthetic scans in the exact Matterport3D layout, with graphs and R2R episodes.

``<out>/v1/scans/<scan>/{undistorted_color_images, undistorted_depth_images,
undistorted_camera_parameters, house_segmentations}``, ``<out>/connectivity/<scan>_connectivity.json``
(+ scans.txt), ``<out>/r2r/R2R_{train,val_seen,val_unseen}.json``, ``<out>/preview/<scan>.png`` and
``<out>/synthetic.json`` (the parameters). Deterministic for a seed. The folder appears
atomically: it is built under a temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vln3d.data.conf import CameraImage, connectivity_pose, write_conf
from vln3d.data.connectivity import graph_to_json, parse_graph
from vln3d.data.images import write_color, write_depth
from vln3d.data.layout import CAMERAS, DEPTH_UNITS_PER_M, YAWS, ScanLayout, color_name, depth_name
from vln3d.data.ply import write_ply
from vln3d.data.r2r import Episode, save_episodes
from vln3d.data.synthetic.episodes import sample_episodes
from vln3d.data.synthetic.furniture import Furnisher, build_structure
from vln3d.data.synthetic.layout import FloorPlan, make_floor_plan
from vln3d.data.synthetic.mesh import MeshBuilder
from vln3d.data.synthetic.params import GENERATOR_VERSION, SynthParams
from vln3d.data.synthetic.render import Renderer, add_realism
from vln3d.data.synthetic.rig import intrinsics, rig
from vln3d.data.synthetic.viewpoints import Placed, candidate_points, connect
from vln3d.errors import ConfigError
from vln3d.progress import Progress


@dataclass
class SynthScan:
    """Everything known about one generated scan (kept for tests and previews)."""

    scan: str
    plan: FloorPlan
    mesh: MeshBuilder
    placed: Placed
    ids: list[str]
    episodes: list[Episode]


def scan_ids(p: SynthParams) -> list[str]:
    return [f"synth{p.seed:03d}{k:03d}" for k in range(p.scans)]


def _connected(plan: FloorPlan) -> bool:
    seen, todo = {0}, [0]
    while todo:
        r = todo.pop()
        for d in plan.doors:
            for a, b in ((d.a, d.b), (d.b, d.a)):
                if a == r and b not in seen:
                    seen.add(b)
                    todo.append(b)
    return len(seen) == len(plan.rooms)


def build_scan(scan: str, p: SynthParams, rng: np.random.Generator) -> tuple[FloorPlan, MeshBuilder, Furnisher]:
    for _ in range(50):
        plan = make_floor_plan(rng, p.rooms_min, p.rooms_max)
        if _connected(plan):
            break
    else:
        raise RuntimeError(f"{scan}: could not draw a connected floor plan")
    mesh = MeshBuilder()
    build_structure(plan, mesh, rng)
    furn = Furnisher(plan, mesh, rng)
    furn.furnish()
    return plan, mesh, furn


def write_scan(out: Path, scan: str, p: SynthParams, rng: np.random.Generator, first_path_id: int,
               progress: bool = True) -> SynthScan:
    """Generate, render and write one scan; returns what was made."""
    plan, mesh, furn = build_scan(scan, p, rng)
    verts, faces, face_obj = mesh.arrays()
    colors = np.array([o.color for o in mesh.objects], dtype=np.uint8)[face_obj]
    renderer = Renderer(verts, faces, colors)
    xy, rooms = candidate_points(plan, furn.footprints, rng, p.viewpoint_spacing_m)
    cam_z = np.round(1.5 + rng.uniform(-0.05, 0.05, len(xy)), 4)
    placed = connect(plan, xy, rooms, cam_z, renderer)
    ids = [rng.bytes(16).hex() for _ in range(len(xy))]
    layout = ScanLayout(out, scan)
    for d in (layout.color_dir, layout.depth_dir, layout.conf_path.parent, layout.mesh_path.parent):
        d.mkdir(parents=True, exist_ok=True)
    conf_images, poses = [], []
    bar = Progress(f"synth {scan}", len(ids), enabled=progress)
    for i, pano in enumerate(ids):
        cams = rig(placed.positions[i], float(rng.uniform(0, 2 * np.pi)))
        poses.append(connectivity_pose(cams[1, 2]))
        for cam in range(CAMERAS):
            K = intrinsics(cam, p.width, p.height)
            for yaw in range(YAWS):
                view = renderer.render(K, cams[cam, yaw], p.width, p.height)
                view = add_realism(view, rng, p.depth_noise, p.depth_holes, p.rgb_noise, p.lighting)
                write_color(layout.color_path(pano, cam, yaw), view.rgb)
                raw = np.round(view.depth * DEPTH_UNITS_PER_M)
                write_depth(layout.depth_path(pano, cam, yaw), np.where(raw > 65535, 0, raw))
                conf_images.append(CameraImage(pano, cam, yaw, depth_name(pano, cam, yaw),
                                               color_name(pano, cam, yaw), K, cams[cam, yaw], 0))
        bar.update("ok")
    bar.close()
    write_conf(layout.conf_path, conf_images)
    _write_mesh(layout.mesh_path, verts, faces, face_obj, mesh)
    doc = graph_to_json(ids, np.stack(poses), list(placed.included), list(placed.positions[:, 2]),
                        placed.visible, placed.unobstructed)
    (out / "connectivity").mkdir(exist_ok=True)
    (out / "connectivity" / f"{scan}_connectivity.json").write_text(json.dumps(doc))
    graph = parse_graph(doc, scan, scan)
    episodes = sample_episodes(plan, mesh.objects, graph, p.episodes_per_scan, rng, first_path_id)
    return SynthScan(scan, plan, mesh, placed, ids, episodes)


def _write_mesh(path: Path, verts: np.ndarray, faces: np.ndarray, face_obj: np.ndarray, mesh: MeshBuilder) -> None:
    dt = np.dtype([(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz", "tx", "ty")] +
                  [(n, "u1") for n in ("red", "green", "blue")])
    v = np.zeros(len(verts), dtype=dt)
    v["x"], v["y"], v["z"] = verts.T
    vcol = np.zeros((len(verts), 3), dtype=np.uint8)
    vcol[faces.reshape(-1)] = np.repeat(np.array([o.color for o in mesh.objects], np.uint8)[face_obj], 3, axis=0)
    v["red"], v["green"], v["blue"] = vcol.T
    cats = np.array([o.category_id for o in mesh.objects], dtype=np.int32)
    write_ply(path, v, faces, {"material_id": face_obj.astype(np.int32), "segment_id": face_obj.astype(np.int32),
                               "category_id": cats[face_obj]})


def _splits(scans: list[SynthScan]) -> dict[str, list[Episode]]:
    n_unseen = max(1, len(scans) // 4) if len(scans) >= 2 else 0
    seen, unseen = scans[: len(scans) - n_unseen], scans[len(scans) - n_unseen:]
    out: dict[str, list[Episode]] = {"train": [], "val_seen": [], "val_unseen": []}
    for s in seen:
        cut = round(len(s.episodes) * 0.75)
        out["train"] += s.episodes[:cut]
        out["val_seen"] += s.episodes[cut:]
    for s in unseen:
        out["val_unseen"] += s.episodes
    return out


def check_params(p: SynthParams) -> None:
    """A ConfigError naming the first parameter that cannot make a dataset."""
    flags = {"scans": "--scans", "width": "--resolution", "height": "--resolution", "episodes_per_scan": "--episodes"}
    for name, low in (("scans", 1), ("width", 16), ("height", 16), ("episodes_per_scan", 0), ("rooms_min", 2)):
        if getattr(p, name) < low:
            raise ConfigError(f"synthetic scans: {name} must be at least {low}, got {getattr(p, name)} "
                              f"(dataset.synthetic.{name}{', ' + flags[name] if name in flags else ''})")
    if p.rooms_max < p.rooms_min:
        raise ConfigError(f"synthetic scans: rooms_max ({p.rooms_max}) is below rooms_min ({p.rooms_min})")
    for name in ("viewpoint_spacing_m", "depth_noise", "depth_holes", "rgb_noise", "lighting"):
        if getattr(p, name) < 0 or (name == "viewpoint_spacing_m" and getattr(p, name) <= 0):
            raise ConfigError(f"synthetic scans: {name} must be positive, got {getattr(p, name)} "
                              f"(dataset.synthetic.{name})")


def generate(out: Path, p: SynthParams, progress: bool = True) -> list[SynthScan]:
    """Write a whole synthetic dataset to ``out`` (which must not exist yet)."""
    check_params(p)
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} already exists; choose a new --out folder")
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        scans, next_id = [], 1
        for k, scan in enumerate(scan_ids(p)):
            s = write_scan(tmp, scan, p, np.random.default_rng([p.seed, k]), next_id, progress)
            next_id += len(s.episodes)
            scans.append(s)
            _preview(tmp, s)
        (tmp / "connectivity" / "scans.txt").write_text("".join(s.scan + "\n" for s in scans))
        (tmp / "r2r").mkdir()
        for split, eps in _splits(scans).items():
            save_episodes(tmp / "r2r" / f"R2R_{split}.json", eps)
        (tmp / "synthetic.json").write_text(json.dumps({"generator_version": GENERATOR_VERSION,
                                                         "params": asdict(p)}, indent=1, sort_keys=True))
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return scans


def _preview(out: Path, s: SynthScan) -> None:
    from vln3d.data.synthetic.preview import draw_plan

    (out / "preview").mkdir(exist_ok=True)
    draw_plan(s, out / "preview" / f"{s.scan}.png")
