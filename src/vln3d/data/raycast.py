"""Ray casting against a triangle mesh that gives the same bits on every x86-64 CPU.

Why not Embree (open3d's RaycastingScene): its hit distances come from SIMD code whose shape
depends on the CPU it runs on (Embree picks a 4- or 8-wide BVH by CPU model, and divides with
the approximate ``rcpps`` instruction, whose low bits differ between Intel and AMD), so the
same rays gave depth images that differed in their last bits between two machines — and every
depth that sits near a rounding step or a texture cell border then changed a stored byte.

Here every number is computed in IEEE-754 float64 with ``+ - * /`` and comparisons only: no
fused multiply-add (numba without ``fastmath`` emits none; a test checks the machine code), no
approximate reciprocal, no transcendental function, no BLAS, no reduction whose order could
change. The nearest hit wins and ties go to the lowest triangle index, so the answer never
depends on traversal order or thread count.

Units: whatever the vertices and ray origins are in (metres here); ``t`` is in units of the
ray direction's length (pass camera directions scaled to z = -1 and ``t`` is the z-depth).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from vln3d.data.geometry import norm3

LEAF = 4  # triangles per BVH leaf
PAD = 1e-7  # node boxes grow by this much (units of the vertices): no crack at node borders


class TriangleCaster:
    """A BVH over triangles ``faces`` (m, 3) of ``vertices`` (n, 3), both converted to float64."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"need vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
        if len(f) == 0:
            raise ValueError("the mesh has no triangles")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"face indices must lie in 0..{len(v) - 1}")
        if not np.all(np.isfinite(v)):
            raise ValueError("the mesh has non-finite vertex coordinates")
        self.v0 = np.ascontiguousarray(v[f[:, 0]])
        self.e1 = v[f[:, 1]] - self.v0
        self.e2 = v[f[:, 2]] - self.v0
        lo = np.minimum(np.minimum(v[f[:, 0]], v[f[:, 1]]), v[f[:, 2]])
        hi = np.maximum(np.maximum(v[f[:, 0]], v[f[:, 1]]), v[f[:, 2]])
        self.node_lo, self.node_hi, self.node_a, self.node_b, self.order = _build(lo, hi)
        self.num_triangles = len(f)

    def normals(self) -> np.ndarray:
        """Unit geometric normals (m, 3) float64, e1 x e2 (the winding's side)."""
        return _unit_normals(self.e1, self.e2)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit per ray: ``t`` (n,) float64 (inf on a miss) and the triangle index (n,) int64
        (-1 on a miss). Hits at t <= 0 do not count. ``origins`` may be one (3,) point."""
        d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        o = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape))
        t = np.full(len(d), np.inf)
        tri = np.full(len(d), -1, dtype=np.int64)
        _cast(o, d, self.v0, self.e1, self.e2, self.node_lo, self.node_hi, self.node_a, self.node_b,
              self.order, t, tri)
        return t, tri


def _build(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Median-split BVH, built deterministically: (node lo, node hi, a, b, triangle order).
    Inner node: a, b = child indices; leaf: a = -1 - first, b = count (into ``order``)."""
    n = len(lo)
    cap = 2 * n
    node_lo = np.empty((cap, 3))
    node_hi = np.empty((cap, 3))
    node_a = np.empty(cap, np.int64)
    node_b = np.empty(cap, np.int64)
    order = np.arange(n, dtype=np.int64)
    centre2 = lo + hi  # twice the centroid: exact, and the ordering is the same
    count = _build_nodes(lo, hi, centre2, order, node_lo, node_hi, node_a, node_b)
    return node_lo[:count].copy(), node_hi[:count].copy(), node_a[:count].copy(), node_b[:count].copy(), order


@njit(cache=True)
def _build_nodes(lo, hi, centre2, order, node_lo, node_hi, node_a, node_b):  # pragma: no cover - numba
    stack = np.empty((128, 3), np.int64)  # (node, first, count)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, len(order)
    top = 1
    count = 1
    while top > 0:
        top -= 1
        node, first, cnt = stack[top, 0], stack[top, 1], stack[top, 2]
        blo = np.full(3, np.inf)
        bhi = np.full(3, -np.inf)
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for i in range(first, first + cnt):
            k = order[i]
            for a in range(3):
                blo[a] = min(blo[a], lo[k, a])
                bhi[a] = max(bhi[a], hi[k, a])
                clo[a] = min(clo[a], centre2[k, a])
                chi[a] = max(chi[a], centre2[k, a])
        for a in range(3):
            node_lo[node, a] = blo[a] - PAD
            node_hi[node, a] = bhi[a] + PAD
        axis = 0
        for a in range(1, 3):
            if chi[a] - clo[a] > chi[axis] - clo[axis]:
                axis = a
        if cnt <= LEAF or chi[axis] - clo[axis] <= 0.0:
            node_a[node] = -1 - first
            node_b[node] = cnt
            continue
        seg = order[first:first + cnt].copy()
        keys = np.empty(cnt)
        for i in range(cnt):
            keys[i] = centre2[seg[i], axis]
        idx = np.argsort(keys, kind="mergesort")  # stable: equal keys keep index order
        for i in range(cnt):
            order[first + i] = seg[idx[i]]
        half = cnt // 2
        left, right = count, count + 1
        count += 2
        node_a[node], node_b[node] = left, right
        stack[top, 0], stack[top, 1], stack[top, 2] = right, first + half, cnt - half
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2] = left, first, half
        top += 2
    return count


@njit(cache=True)
def _slab(o0, o1, o2, inv0, inv1, inv2, lo, hi, node, tmax):  # pragma: no cover - numba
    """Entry distance of the ray into node's box, or inf when it misses (or enters past tmax)."""
    tn = 0.0
    tf = tmax
    for a in range(3):
        o = o0 if a == 0 else (o1 if a == 1 else o2)
        inv = inv0 if a == 0 else (inv1 if a == 1 else inv2)
        if inv == 0.0:  # direction 0 on this axis (inv is set to 0 then): inside the slab or not
            if o < lo[node, a] or o > hi[node, a]:
                return np.inf
            continue
        t0 = (lo[node, a] - o) * inv
        t1 = (hi[node, a] - o) * inv
        if t0 > t1:
            t0, t1 = t1, t0
        if t0 > tn:
            tn = t0
        if t1 < tf:
            tf = t1
        if tn > tf:
            return np.inf
    return tn


CHUNK = 256  # rays per parallel task: one traversal stack each


@njit(cache=True, parallel=True)
def _cast(o, d, v0, e1, e2, node_lo, node_hi, node_a, node_b, order, t_out, tri_out):  # pragma: no cover
    n = len(d)
    for c in prange((n + CHUNK - 1) // CHUNK):
        stack = np.empty(128, np.int64)  # nodes to visit
        enter = np.empty(128)  # the ray's entry distance into each (pruned again when popped)
        for r in range(c * CHUNK, min(n, (c + 1) * CHUNK)):
            t_out[r], tri_out[r] = _nearest(o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], v0, e1, e2,
                                            node_lo, node_hi, node_a, node_b, order, stack, enter)


@njit(cache=True)
def _nearest(o0, o1, o2, d0, d1, d2, v0, e1, e2, node_lo, node_hi, node_a, node_b, order, stack,
             enter):  # pragma: no cover - numba
    inv0 = 1.0 / d0 if d0 != 0.0 else 0.0
    inv1 = 1.0 / d1 if d1 != 0.0 else 0.0
    inv2 = 1.0 / d2 if d2 != 0.0 else 0.0
    best_t = np.inf
    best = -1
    if _slab(o0, o1, o2, inv0, inv1, inv2, node_lo, node_hi, 0, best_t) == np.inf:
        return best_t, best
    stack[0] = 0
    enter[0] = 0.0
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        if enter[top] > best_t:  # a nearer hit was found since it was pushed
            continue
        a = node_a[node]
        if a >= 0:
            b = node_b[node]
            ta = _slab(o0, o1, o2, inv0, inv1, inv2, node_lo, node_hi, a, best_t)
            tb = _slab(o0, o1, o2, inv0, inv1, inv2, node_lo, node_hi, b, best_t)
            # the nearer child is visited first (pushed last); the result does not depend on it
            if ta <= tb:
                first, t_first, second, t_second = b, tb, a, ta
            else:
                first, t_first, second, t_second = a, ta, b, tb
            if t_first < np.inf:
                stack[top], enter[top] = first, t_first
                top += 1
            if t_second < np.inf:
                stack[top], enter[top] = second, t_second
                top += 1
            continue
        start = -1 - a
        for i in range(start, start + node_b[node]):
            k = order[i]
            t = _hit(o0, o1, o2, d0, d1, d2, v0, e1, e2, k)
            if t < best_t or (t == best_t and t < np.inf and k < best):
                best_t, best = t, k
    return best_t, best


@njit(cache=True)
def _hit(o0, o1, o2, d0, d1, d2, v0, e1, e2, k):  # pragma: no cover - numba
    """Moller-Trumbore in float64: the hit distance of triangle k, or inf."""
    a0, a1, a2 = e1[k, 0], e1[k, 1], e1[k, 2]
    b0, b1, b2 = e2[k, 0], e2[k, 1], e2[k, 2]
    p0 = d1 * b2 - d2 * b1
    p1 = d2 * b0 - d0 * b2
    p2 = d0 * b1 - d1 * b0
    det = a0 * p0 + a1 * p1 + a2 * p2
    if det == 0.0:
        return np.inf
    s0, s1, s2 = o0 - v0[k, 0], o1 - v0[k, 1], o2 - v0[k, 2]
    u = (s0 * p0 + s1 * p1 + s2 * p2) / det
    if u < 0.0 or u > 1.0:
        return np.inf
    q0 = s1 * a2 - s2 * a1
    q1 = s2 * a0 - s0 * a2
    q2 = s0 * a1 - s1 * a0
    v = (d0 * q0 + d1 * q1 + d2 * q2) / det
    if v < 0.0 or u + v > 1.0:
        return np.inf
    t = (b0 * q0 + b1 * q1 + b2 * q2) / det
    return t if t > 0.0 else np.inf


def _unit_normals(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    n = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                  e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                  e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    length = norm3(n)
    return n / np.where(length > 0, length, 1.0)[:, None]
