"""The exact ray caster: the BVH finds what brute force finds (bit for bit), ties go to the
lowest triangle, the machine code has no FMA or approximate reciprocal, Embree agrees."""

from __future__ import annotations

import numpy as np
import pytest

from vln3d.data.raycast import TriangleCaster, _hit
from vln3d.data.synthetic.generate import SynthParams, build_scan


@pytest.fixture(scope="module")
def house() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    _, mesh, _ = build_scan("t", SynthParams(), np.random.default_rng([0, 0]))
    return mesh.arrays()


def _rays(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    o = np.column_stack([rng.uniform(0.5, 9.5, n), rng.uniform(0.5, 7.5, n), rng.uniform(0.3, 2.2, n)])
    return o, rng.normal(size=(n, 3))


def brute_force(v: np.ndarray, f: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle for every ray, with the caster's own intersection arithmetic."""
    c = TriangleCaster(v, f)
    t = np.full(len(d), np.inf)
    tri = np.full(len(d), -1)
    for r in range(len(d)):
        for k in range(len(f)):
            h = _hit(*o[r], *d[r], c.v0, c.e1, c.e2, k)
            if h < t[r]:
                t[r], tri[r] = h, k
    return t, tri


def test_bvh_finds_exactly_what_brute_force_finds(house) -> None:
    v, f, _ = house
    o, d = _rays(300)
    t, tri = TriangleCaster(v, f).cast(o, d)
    bt, btri = brute_force(v, f, o, d)
    assert np.array_equal(t, bt)  # the same bits: the BVH prunes nothing it should not
    assert np.array_equal(tri, btri)
    assert (tri >= 0).mean() > 0.99  # closed rooms: nearly every ray hits


def test_ties_go_to_the_lowest_triangle_index() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 1], [2, 1, 0]])  # the same triangle three times
    o, d = np.array([0.2, 0.2, 1.0]), np.array([[0.0, 0.0, -1.0]])
    t, tri = TriangleCaster(v, f).cast(o, d)
    assert t[0] == 1.0 and tri[0] == 0
    t, tri = TriangleCaster(v, f[::-1]).cast(o, d)
    assert tri[0] == 0
    t, tri = TriangleCaster(v, f).cast(o, np.array([[0.0, 0.0, 1.0]]))  # pointing away: a miss
    assert t[0] == np.inf and tri[0] == -1


def test_the_hit_distance_is_exact_where_arithmetic_allows() -> None:
    # Embree returns 0.99999994 here (its reciprocal is approximate); IEEE division gives 1.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    t, _ = TriangleCaster(v, np.array([[0, 1, 2]])).cast(np.array([0.1, 0.1, 1.0]), np.array([[0.0, 0.0, -1.0]]))
    assert t[0] == 1.0


def test_results_do_not_depend_on_ray_batching(house) -> None:
    v, f, _ = house
    o, d = _rays(2000, seed=5)
    c = TriangleCaster(v, f)
    t, tri = c.cast(o, d)
    parts = [c.cast(o[i:i + 7], d[i:i + 7]) for i in range(0, len(d), 7)]
    assert np.array_equal(t, np.concatenate([p[0] for p in parts]))
    assert np.array_equal(tri, np.concatenate([p[1] for p in parts]))


def test_embree_agrees_up_to_its_float32_rounding(house) -> None:
    o3d = pytest.importorskip("open3d")
    v, f, obj = house
    o, d = _rays(20000, seed=3)
    t, tri = TriangleCaster(v, f).cast(o, d)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    length = np.sqrt((d * d).sum(axis=1))
    ans = scene.cast_rays(o3d.core.Tensor(np.hstack([o, d / length[:, None]]).astype(np.float32)))
    te = ans["t_hit"].numpy()
    ke = ans["primitive_ids"].numpy().astype(np.int64)
    both = np.isfinite(te) & (tri >= 0)
    assert both.mean() > 0.99
    same = both & (obj[tri] == obj[np.where(both, ke, 0)])
    assert same.sum() > 0.97 * both.sum()  # the rest: rays from inside walls, coincident faces
    np.testing.assert_allclose(t[same] * length[same], te[same], rtol=1e-4, atol=1e-4)


def test_bad_meshes_are_refused() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    with pytest.raises(ValueError, match="face indices"):
        TriangleCaster(v, np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="non-finite"):
        TriangleCaster(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="no triangles"):
        TriangleCaster(v, np.zeros((0, 3), int))


def test_machine_code_has_no_fused_multiply_add_or_approximate_reciprocal(house) -> None:
    """FMA contraction or rcpps would make the bits depend on the CPU; numba without fastmath
    must emit neither. Checked on fresh (uncached: cached code cannot be inspected) compilations
    of the kernels' own Python for this CPU, which has FMA when the test runs on x86-64-v3."""
    from numba import njit

    from vln3d.data import raycast
    from vln3d.models import kernels

    v, f, _ = house
    c = TriangleCaster(v, f)
    lo, hi = np.zeros((1, 3)), np.ones((1, 3))
    cases = [
        (raycast._hit, (0.1, 0.2, 1.0, 0.0, 0.0, -1.0, c.v0, c.e1, c.e2, 0)),
        (raycast._slab, (0.5, 0.5, 2.0, 0.0, 0.0, -1.0, lo, hi, 0, np.inf)),
        (kernels.project_view, (np.ones((2, 2), np.uint16), np.zeros((2, 2), np.uint8), np.eye(3), np.eye(4),
                                0, 9, 1, 4000.0, np.empty((4, 3), np.int16), np.empty(4, np.uint8), 0)),
    ]
    forbidden = ("vfmadd", "vfmsub", "vfnmadd", "vfnmsub", "rcpps", "rcpss", "rsqrtps", "rsqrtss", "rcp14")
    for fn, args in cases:
        fresh = njit(fn.py_func)
        fresh(*args)
        asm = fresh.inspect_asm(fresh.signatures[0]).lower()
        assert "mulsd" in asm or "vmulsd" in asm or "mulpd" in asm, fn  # float64 arithmetic is there
        found = [op for op in forbidden if op in asm]
        assert not found, f"{fn.py_func.__name__}: {found}"
