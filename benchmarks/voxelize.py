"""project + voxelize of one viewpoint at the real resolution (18 x 1280 x 1024 depth).

One synthetic viewpoint is rendered at 1280x1024 (about 23.6 M valid depth pixels). Timed, one
core, medians: our projection kernel, our voxelizer (class histograms per cell), and on the
same points three baselines: open3d's legacy ``voxel_down_sample`` (computes less: no class
histogram), a plain ``np.unique`` voxelizer with histograms, and the memory floor (``np.copy``
of the points). Then how our voxelizer's time grows with the number of points, and the bytes
stored per viewpoint.

    OMP_NUM_THREADS=1 python benchmarks/voxelize.py [--repeats 5] [--width 1280 --height 1024]
"""

from __future__ import annotations

import argparse
import io
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from timing import median_time
from vln3d.data.categories import ade20k_index
from vln3d.data.layout import CAMERAS, DEPTH_UNITS_PER_M, YAWS, view_index
from vln3d.data.synthetic.generate import SynthParams, build_scan
from vln3d.data.synthetic.render import Renderer
from vln3d.data.synthetic.rig import intrinsics, rig
from vln3d.data.synthetic.viewpoints import candidate_points
from vln3d.stages.project import Params as ProjectParams
from vln3d.stages.project import project_views
from vln3d.stages.voxelize import Params, voxelize


def render_viewpoint(width: int, height: int):
    rng = np.random.default_rng(0)
    plan, mesh, furn = build_scan("bench", SynthParams(), rng)
    verts, faces, face_obj = mesh.arrays()
    colors = np.array([o.color for o in mesh.objects], np.uint8)[face_obj]
    ade = ade20k_index()
    face_label = np.array([ade[o.ade20k] for o in mesh.objects], np.uint8)[face_obj]
    renderer = Renderer(verts, faces, colors)
    xy, _ = candidate_points(plan, furn.footprints, rng, 1.6)
    pos = np.array([*xy[len(plan.doors)], 1.5])
    cams = rig(pos, 0.3)
    depths, labels, Ks, Ts = [], [], [], []
    for cam in range(CAMERAS):
        K = intrinsics(cam, width, height)
        for yaw in range(YAWS):
            v = renderer.render(K, cams[cam, yaw], width, height)
            depths.append(np.round(v.depth * DEPTH_UNITS_PER_M).clip(0, 65535).astype(np.uint16))
            labels.append(np.where(v.face >= 0, face_label[np.maximum(v.face, 0)], 255).astype(np.uint8))
            T = cams[cam, yaw].copy()
            T[:3, 3] -= pos
            Ks.append(K)
            Ts.append(T)
    order = [view_index(c, y) for c in range(CAMERAS) for y in range(YAWS)]
    assert order == list(range(18))
    return depths, np.stack(labels), np.stack(Ks), np.stack(Ts)



def unique_voxelizer(xyz_m: np.ndarray, labels: np.ndarray, p: Params):
    """The plain numpy way: cell ids, then np.unique over (cell, class) pairs."""
    n = round(2 * p.half_extent_xy / p.voxel_xy)
    nz = round(2 * p.half_extent_z / p.voxel_z)
    offset = np.array([p.half_extent_xy, p.half_extent_xy, p.half_extent_z])
    idx = np.floor((xyz_m + offset) /
                   [p.voxel_xy, p.voxel_xy, p.voxel_z]).astype(np.int64)
    ok = (labels < p.num_classes) & np.all((idx >= 0) & (idx < [n, n, nz]), axis=1)
    cell = (idx[ok, 0] * n + idx[ok, 1]) * nz + idx[ok, 2]
    keys, counts = np.unique(cell * 256 + labels[ok], return_counts=True)
    return keys // 256, keys % 256, counts


def stored_bytes(arrays: dict[str, np.ndarray]) -> int:
    total = 0
    for a in arrays.values():
        buf = io.BytesIO()
        np.save(buf, a)
        total += buf.tell()
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=1024)
    args = ap.parse_args()
    import open3d as o3d
    import zstandard

    t0 = time.perf_counter()
    depths, labels, Ks, Ts = render_viewpoint(args.width, args.height)
    print(f"rendered 18 x {args.width}x{args.height} in {time.perf_counter() - t0:.1f} s")
    pp, vp = ProjectParams(far_m=16.0), Params()
    pts, lab = project_views(depths, labels, Ks, Ts, pp)  # compiles the kernels once
    voxelize(pts[:1000], lab[:1000], vp)
    n = len(pts)
    xyz = (pts / 1000.0).astype(np.float32)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    rows = {
        "project (ours, 18 depth images -> points)": median_time(lambda: project_views(depths, labels, Ks, Ts, pp),
                                                                  args.repeats),
        "voxelize (ours, with class histograms)": median_time(lambda: voxelize(pts, lab, vp), args.repeats),
        "open3d voxel_down_sample (no histograms)": median_time(lambda: pc.voxel_down_sample(vp.voxel_xy),
                                                                 args.repeats),
        "np.unique voxelizer (with histograms)": median_time(lambda: unique_voxelizer(xyz, lab, vp),
                                                              max(1, args.repeats // 2)),
        "np.copy of the points (memory floor)": median_time(lambda: np.copy(xyz), args.repeats),
    }
    ours = rows["voxelize (ours, with class histograms)"]
    print(f"\n{n / 1e6:.1f} M points, one core, medians of {args.repeats}")
    print("| step | seconds | ours vs this |")
    print("|---|---|---|")
    for name, t in rows.items():
        print(f"| {name} | {t:.3f} | {t / ours:.2f}x |")
    print("\nours, growth with the number of points:")
    print("| points | seconds | ns / point |")
    print("|---|---|---|")
    for m in (1_000_000, 3_000_000, 10_000_000, n):
        m = min(m, n)
        t = median_time(lambda m=m: voxelize(pts[:m], lab[:m], vp), args.repeats)
        print(f"| {m / 1e6:.1f} M | {t:.3f} | {1e9 * t / m:.1f} |")
    grid = voxelize(pts, lab, vp)
    seg = zstandard.ZstdCompressor(level=9).compress(labels.tobytes())
    print(f"\nbytes per viewpoint at {args.width}x{args.height}: voxelize {stored_bytes(grid) / 1e6:.2f} MB "
          f"({len(grid['coords'])} occupied cells, {len(grid['classes'])} class counts); "
          f"project {stored_bytes({'p': pts, 'l': lab}) / 1e6:.0f} MB; segment labels {len(seg) / 1e6:.2f} MB "
          f"(zstd); a dense k x 150 float32 matrix would be {len(grid['coords']) * 600 / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
