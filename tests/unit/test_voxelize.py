"""The voxel kernel against a brute-force reference, exactly, borders and outside included."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from vln3d.errors import StageError
from vln3d.stages.voxelize import Params, voxelize


def reference(points: np.ndarray, labels: np.ndarray, p: Params):
    vxy, vz = round(p.voxel_xy * 1000), round(p.voxel_z * 1000)
    hxy, hz = round(p.half_extent_xy * 1000), round(p.half_extent_z * 1000)
    nx, nz = 2 * hxy // vxy, 2 * hz // vz
    cells: dict[tuple[int, int, int], Counter] = {}
    for (x, y, z), c in zip(points.tolist(), labels.tolist(), strict=True):
        if c >= p.num_classes:
            continue
        ix, iy, iz = (x + hxy) // vxy, (y + hxy) // vxy, (z + hz) // vz  # python floor division
        if 0 <= ix < nx and 0 <= iy < nx and 0 <= iz < nz:
            cells.setdefault((ix, iy, iz), Counter())[c] += 1
    return sorted(cells.items())


def cloud(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    pts = rng.integers(-9000, 9000, size=(n, 3))
    pts[:, 2] = rng.integers(-4500, 4500, size=n)
    border = rng.random(n) < 0.3  # a third exactly on cell borders
    pts[border, :2] = (pts[border, :2] // 125) * 125
    pts[border, 2] = (pts[border, 2] // 250) * 250
    pts[:20] = [[8000, 0, 0], [-8000, 0, 0], [0, 7999, 0], [0, -8001, 0], [0, 0, 4000], [0, 0, -4000],
                [0, 0, 3999], [7875, 7875, 3750], [-1, -1, -1], [0, 0, 0]] * 2
    labels = rng.integers(0, 152, size=n).astype(np.uint8)
    labels[rng.random(n) < 0.05] = 255  # void
    return pts.astype(np.int16), labels


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    pts, labels = cloud(rng, 20000)
    # a few dense cells, so counts exceed one per class
    pts[-3000:] = rng.integers(0, 125, size=(3000, 3))
    p = Params()
    out = voxelize(pts, labels, p)
    ref = reference(pts, labels, p)
    assert [tuple(c) for c in out["coords"].tolist()] == [c for c, _ in ref]
    offs = out["offsets"]
    assert offs[0] == 0 and offs[-1] == len(out["classes"])
    for i, (_, counter) in enumerate(ref):
        got = dict(zip(out["classes"][offs[i]:offs[i + 1]].tolist(), out["counts"][offs[i]:offs[i + 1]].tolist(),
                       strict=True))
        assert got == dict(counter)
        assert list(got) == sorted(got)


def test_borders_and_outside():
    pts = np.array([[8000, 0, 0], [7999, 0, 0], [-8000, -8000, -4000], [0, 0, 0], [-1, 0, 0]], np.int16)
    out = voxelize(pts, np.zeros(5, np.uint8), Params())
    assert out["coords"].tolist() == [[0, 0, 0], [63, 64, 16], [64, 64, 16], [127, 64, 16]]
    assert Params().shape == (128, 128, 32)


def test_other_grids_and_bad_params():
    rng = np.random.default_rng(3)
    pts, labels = cloud(rng, 5000)
    p = Params(voxel_xy=0.25, voxel_z=0.5, half_extent_xy=4.0, half_extent_z=2.0, num_classes=40)
    out = voxelize(pts, labels, p)
    assert len(out["coords"]) == len(reference(pts, labels, p))
    assert out["coords"][:, :2].max() < 32 and out["coords"][:, 2].max() < 8
    with pytest.raises(StageError, match="whole positive millimetres"):
        voxelize(pts, labels, Params(voxel_xy=0.1234))
    with pytest.raises(StageError, match="multiple"):
        voxelize(pts, labels, Params(voxel_xy=0.3))


def test_storage_is_sparse():
    rng = np.random.default_rng(4)
    pts, labels = cloud(rng, 50000)
    out = voxelize(pts, labels, Params())
    k = len(out["coords"])
    stored = sum(a.nbytes for a in out.values())
    assert stored < k * 150 * 4 / 20  # far below a dense k x 150 float32 matrix
