"""Region queries "does class c occur in box B?" on one sparse voxel grid (section 3.1).

Boxes are half-open cell ranges ``[x1, x2) x [y1, y2) x [z1, z2)``; a query row is
``(x1, y1, z1, x2, y2, z2, c)``. Two samplers:

- :func:`paper_queries` — the paper's: random boxes inside the grid that hold at least one
  occupied cell, every class asked about every box, then per class the negatives truncated to
  the number of positives.
- :func:`matched_queries` — each positive (B, c) paired with a negative of the same class, the
  same box size and the same height range, placed elsewhere in the same grid where c is absent
  (and something else is present). Box size, height and class frequency then give nothing away:
  only knowing where things are answers it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class BoxCounter:
    """O(1) "how many cells of class c in this box" from per-class integral volumes."""

    def __init__(self, grid: Mapping[str, np.ndarray], num_classes: int = 150) -> None:
        coords = np.asarray(grid["coords"]).astype(np.int64)
        offsets = np.asarray(grid["offsets"]).astype(np.int64)
        classes = np.asarray(grid["classes"]).astype(np.int64)
        self.shape = tuple(int(v) for v in np.asarray(grid["shape"]))
        if len(coords) and np.any(coords.max(0) >= self.shape):
            raise ValueError(f"grid cells exceed its shape {self.shape}")
        self.present = np.unique(classes)
        self.index = {int(c): i for i, c in enumerate(self.present)}
        occ = np.zeros((len(self.present) + 1, *self.shape), dtype=np.int32)  # last: any class
        cell = np.repeat(np.arange(len(coords)), np.diff(offsets))
        if len(self.present):
            slot = np.searchsorted(self.present, classes)
            occ[slot, coords[cell, 0], coords[cell, 1], coords[cell, 2]] = 1
        occ[-1, coords[:, 0], coords[:, 1], coords[:, 2]] = 1
        integral = np.zeros((occ.shape[0], *(s + 1 for s in self.shape)), dtype=np.int32)
        integral[:, 1:, 1:, 1:] = occ.cumsum(1).cumsum(2).cumsum(3)
        self.integral = integral
        self.num_classes = num_classes

    def count(self, slot: int | np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Occupied cells of ``slot`` (class slot, or -1 for any) in boxes [lo, hi) (n, 3)."""
        v = self.integral[slot]
        x1, y1, z1 = lo[..., 0], lo[..., 1], lo[..., 2]
        x2, y2, z2 = hi[..., 0], hi[..., 1], hi[..., 2]
        return (v[x2, y2, z2] - v[x1, y2, z2] - v[x2, y1, z2] - v[x2, y2, z1]
                + v[x1, y1, z2] + v[x1, y2, z1] + v[x2, y1, z1] - v[x1, y1, z1])

    def contains(self, c: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        slot = self.index.get(int(c))
        if slot is None:
            return np.zeros(np.asarray(lo).shape[:-1], dtype=bool)
        return self.count(slot, lo, hi) > 0


def random_boxes(rng: np.random.Generator, shape: tuple[int, int, int], n: int, min_cells: tuple[int, int, int],
                 max_cells: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    shp = np.array(shape)
    size = rng.integers(np.minimum(min_cells, shp), np.minimum(max_cells, shp) + 1, size=(n, 3))
    lo = (rng.random((n, 3)) * (shp - size + 1)).astype(np.int64)
    return lo, lo + size


def paper_queries(counter: BoxCounter, rng: np.random.Generator, boxes: int, min_cells: tuple[int, int, int],
                  max_cells: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(queries (n, 7) int16, labels (n,) uint8), negatives per class truncated to the positives."""
    lo, hi = random_boxes(rng, counter.shape, boxes * 8, min_cells, max_cells)
    keep = counter.count(-1, lo, hi) > 0
    lo, hi = lo[keep][:boxes], hi[keep][:boxes]
    rows, labels = [], []
    for c in counter.present:
        if c >= counter.num_classes:
            continue
        inside = counter.contains(int(c), lo, hi)
        pos, neg = np.flatnonzero(inside), np.flatnonzero(~inside)
        neg = rng.permutation(neg)[: len(pos)]
        for idx, lab in ((pos, 1), (neg, 0)):
            rows.append(np.column_stack([lo[idx], hi[idx], np.full(len(idx), c)]))
            labels.append(np.full(len(idx), lab, dtype=np.uint8))
    return _pack(rows, labels)


def matched_queries(counter: BoxCounter, rng: np.random.Generator, boxes: int, min_cells: tuple[int, int, int],
                    max_cells: tuple[int, int, int], per_class: int, tries: int) -> tuple[np.ndarray, np.ndarray]:
    """Positive/negative pairs with equal class, box size and height range; see the module doc."""
    lo, hi = random_boxes(rng, counter.shape, boxes * 8, min_cells, max_cells)
    keep = counter.count(-1, lo, hi) > 0
    lo, hi = lo[keep], hi[keep]
    shp = np.array(counter.shape)
    rows, labels = [], []
    for c in counter.present:
        if c >= counter.num_classes:
            continue
        pos = np.flatnonzero(counter.contains(int(c), lo, hi))
        for i in rng.permutation(pos)[:per_class]:
            size = hi[i] - lo[i]
            cand_lo = np.zeros((tries, 3), dtype=np.int64)
            cand_lo[:, :2] = (rng.random((tries, 2)) * (shp[:2] - size[:2] + 1)).astype(np.int64)
            cand_lo[:, 2] = lo[i, 2]  # the same height range
            cand_hi = cand_lo + size
            ok = (~counter.contains(int(c), cand_lo, cand_hi)) & (counter.count(-1, cand_lo, cand_hi) > 0)
            ok &= np.any(cand_lo[:, :2] != lo[i, :2], axis=1)
            hit = np.flatnonzero(ok)
            if len(hit) == 0:
                continue  # no matching negative: drop the positive too, keeping the pairs exact
            j = hit[0]
            rows.append(np.array([[*lo[i], *hi[i], c], [*cand_lo[j], *cand_hi[j], c]]))
            labels.append(np.array([1, 0], dtype=np.uint8))
    return _pack(rows, labels)


def _pack(rows: list[np.ndarray], labels: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    if not rows:
        return np.zeros((0, 7), np.int16), np.zeros(0, np.uint8)
    return np.concatenate(rows).astype(np.int16), np.concatenate(labels)


def answer(counter: BoxCounter, queries: np.ndarray) -> np.ndarray:
    """Ground-truth labels of query rows (for tests and for re-labelling augmented grids)."""
    q = np.asarray(queries).astype(np.int64)
    out = np.zeros(len(q), dtype=np.uint8)
    for c in np.unique(q[:, 6]):
        sel = q[:, 6] == c
        out[sel] = counter.contains(int(c), q[sel, :3], q[sel, 3:6])
    return out


def answer_sparse(grid: Mapping[str, np.ndarray], queries: np.ndarray) -> np.ndarray:
    """The same labels as :func:`answer`, straight from the sparse cells (cheap for a few
    queries on a fresh grid, e.g. after augmentation: no integral volumes to build)."""
    q = np.asarray(queries).astype(np.int64)
    out = np.zeros(len(q), dtype=np.uint8)
    if not len(q):
        return out
    coords = np.asarray(grid["coords"]).astype(np.int64)
    cell = np.repeat(np.arange(len(coords)), np.diff(np.asarray(grid["offsets"]).astype(np.int64)))
    classes = np.asarray(grid["classes"]).astype(np.int64)
    for c in np.unique(q[:, 6]):
        sel = np.flatnonzero(q[:, 6] == c)
        pts = coords[cell[classes == c]]
        if not len(pts):
            continue
        lo, hi = q[sel, None, :3], q[sel, None, 3:6]
        inside = np.all((pts[None] >= lo) & (pts[None] < hi), axis=2)
        out[sel] = inside.any(1)
    return out
