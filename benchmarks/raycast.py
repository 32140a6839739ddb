"""The exact ray caster (vln3d.data.raycast) against Embree (open3d's RaycastingScene), on the
same rays: one synthetic viewpoint's 18 camera images of a demo house.

Embree is the baseline the generator and the mesh oracle used until their bytes had to be the
same on every CPU; the exact caster trades speed for that (docs/engine.md, "Portability").
Medians of --repeats, both on all cores (numba prange / Embree's TBB), in one process.

    python benchmarks/raycast.py [--repeats 5] [--width 640 --height 512]
"""

from __future__ import annotations

import argparse

import numpy as np

from timing import median_time
from vln3d.data.geometry import pixel_rays_cam, rotate
from vln3d.data.layout import CAMERAS, YAWS
from vln3d.data.raycast import TriangleCaster
from vln3d.data.synthetic.generate import SynthParams, build_scan
from vln3d.data.synthetic.rig import intrinsics, rig
from vln3d.data.synthetic.viewpoints import candidate_points


def viewpoint_rays(width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    plan, mesh, furn = build_scan("bench", SynthParams(), rng)
    verts, faces, _ = mesh.arrays()
    xy, _ = candidate_points(plan, furn.footprints, rng, 1.6)
    cams = rig(np.array([*xy[len(plan.doors)], 1.5]), 0.3)
    o, d = [], []
    for cam in range(CAMERAS):
        for yaw in range(YAWS):
            T = cams[cam, yaw]
            dirs = rotate(pixel_rays_cam(intrinsics(cam, width, height), width, height).reshape(-1, 3), T[:3, :3])
            d.append(dirs)
            o.append(np.broadcast_to(T[:3, 3], dirs.shape))
    return verts, faces, np.concatenate(o), np.concatenate(d)



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=512)
    args = ap.parse_args()
    import open3d as o3d

    v, f, o, d = viewpoint_rays(args.width, args.height)
    caster = TriangleCaster(v, f)
    caster.cast(o[:10], d[:10])  # compile (cached after the first run)
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    rays = o3d.core.Tensor(np.hstack([o, d / length[:, None]]).astype(np.float32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    scene.cast_rays(rays[:10])
    t_build_exact = median_time(lambda: TriangleCaster(v, f), args.repeats)
    t_exact = median_time(lambda: caster.cast(o, d), args.repeats)
    t_embree = median_time(lambda: scene.cast_rays(rays), args.repeats)
    n = len(d)
    print(f"{len(f)} triangles, {n / 1e6:.1f} M rays (18 x {args.width} x {args.height}), medians of {args.repeats}")
    print(f"exact caster: {t_exact:.3f} s ({n / t_exact / 1e6:.2f} M rays/s), BVH build {t_build_exact * 1e3:.0f} ms")
    print(f"Embree (baseline): {t_embree:.3f} s ({n / t_embree / 1e6:.2f} M rays/s)")
    print(f"exact / Embree: {t_exact / t_embree:.1f}x the time")


if __name__ == "__main__":
    main()
