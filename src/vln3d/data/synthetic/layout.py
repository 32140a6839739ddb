"""Floor plans: a rectangle split recursively into rooms, with doorways between neighbours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WALL_T = 0.06  # each room's own wall thickness (m); neighbours' walls stand back to back
DOOR_W = 1.0
DOOR_H = 2.1


@dataclass(frozen=True)
class Room:
    """An axis-aligned room [x0, x1] x [y0, y1] (m, world frame)."""

    index: int
    kind: str
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    @property
    def center(self) -> tuple[float, float]:
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin


@dataclass(frozen=True)
class Door:
    """A doorway in the wall between rooms a and b: centre (x, y); the wall runs along ``axis``."""

    a: int
    b: int
    x: float
    y: float
    axis: str  # "x": the wall is parallel to x (door faces +-y); "y": parallel to y


@dataclass(frozen=True)
class FloorPlan:
    width: float
    depth: float
    wall_height: float
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]

    def room_at(self, x: float, y: float) -> Room | None:
        for r in self.rooms:
            if r.contains(x, y):
                return r
        return None


def _split(rects: list[tuple[float, float, float, float]], n: int, rng: np.random.Generator,
           min_size: float) -> list[tuple[float, float, float, float]]:
    rects = list(rects)
    for _ in range(200):
        if len(rects) >= n:
            break
        rects.sort(key=lambda r: (r[2] - r[0]) * (r[3] - r[1]), reverse=True)
        for i, (x0, y0, x1, y1) in enumerate(rects):
            w, d = x1 - x0, y1 - y0
            along_x = w >= d
            span = w if along_x else d
            if span < 2 * min_size:
                continue
            cut = float(np.round(rng.uniform(max(0.35, min_size / span), min(0.65, 1 - min_size / span)) * span, 1))
            rects.pop(i)
            if along_x:
                rects += [(x0, y0, x0 + cut, y1), (x0 + cut, y0, x1, y1)]
            else:
                rects += [(x0, y0, x1, y0 + cut), (x0, y0 + cut, x1, y1)]
            break
        else:
            break
    return rects


def _kinds(areas: list[float], rng: np.random.Generator) -> list[str]:
    order = np.argsort(areas)[::-1]
    kinds = [""] * len(areas)
    pool = ["living room", "kitchen", "bedroom", "bedroom", "dining room", "office", "bedroom"]
    for rank, i in enumerate(order[:-1]):
        kinds[i] = pool[rank] if rank < len(pool) else "bedroom"
    kinds[order[-1]] = "bathroom"
    return kinds


def _shared_edges(rooms: list[Room]) -> list[tuple[int, int, float, float, float, str]]:
    """(a, b, fixed coordinate, lo, hi, axis) for rooms touching along >= 1.4 m of wall."""
    out = []
    for a in rooms:
        for b in rooms:
            if a.index >= b.index:
                continue
            for fixed_a, fixed_b, lo, hi, axis in (
                (a.x1, b.x0, max(a.y0, b.y0), min(a.y1, b.y1), "y"),
                (b.x1, a.x0, max(a.y0, b.y0), min(a.y1, b.y1), "y"),
                (a.y1, b.y0, max(a.x0, b.x0), min(a.x1, b.x1), "x"),
                (b.y1, a.y0, max(a.x0, b.x0), min(a.x1, b.x1), "x"),
            ):
                if abs(fixed_a - fixed_b) < 1e-6 and hi - lo >= 1.4:
                    out.append((a.index, b.index, fixed_a, lo, hi, axis))
    return out


def make_floor_plan(rng: np.random.Generator, rooms_min: int = 5, rooms_max: int = 7) -> FloorPlan:
    """A random house: 5-7 rooms, every room reachable through doorways."""
    width = float(np.round(rng.uniform(10.0, 13.0), 1))
    depth = float(np.round(rng.uniform(8.0, 11.0), 1))
    n = int(rng.integers(rooms_min, rooms_max + 1))
    rects = _split([(0.0, 0.0, width, depth)], n, rng, min_size=2.6)
    rects.sort()
    kinds = _kinds([(r[2] - r[0]) * (r[3] - r[1]) for r in rects], rng)
    rooms = [Room(i, kinds[i], *r) for i, r in enumerate(rects)]
    edges = _shared_edges(rooms)
    order = rng.permutation(len(edges))
    parent = list(range(len(rooms)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    doors = []
    bath = next(r.index for r in rooms if r.kind == "bathroom")
    for k in order:
        a, b, fixed, lo, hi, axis = edges[k]
        joins = find(a) != find(b)
        extra = not joins and bath not in (a, b) and rng.random() < 0.35
        if not (joins or extra):
            continue
        parent[find(a)] = find(b)
        t = float(np.round(rng.uniform(lo + 0.7, hi - 0.7), 2))
        x, y = (t, fixed) if axis == "x" else (fixed, t)
        doors.append(Door(a, b, x, y, axis))
    return FloorPlan(width, depth, float(np.round(rng.uniform(2.5, 2.8), 2)), tuple(rooms), tuple(doors))
