"""R2R-format episodes on a synthetic graph: paths of 4-7 viewpoints, 5-25 m, each with three
templated instructions that name the rooms and objects passed and where to stop."""

from __future__ import annotations

import numpy as np

from vln3d.data.connectivity import NavGraph
from vln3d.data.r2r import Episode
from vln3d.data.synthetic.layout import FloorPlan
from vln3d.data.synthetic.mesh import SceneObject

NOUNS = {"bed": "bed", "nightstand": "nightstand", "wardrobe": "wardrobe", "dresser": "dresser",
         "sofa": "sofa", "armchair": "armchair", "coffee_table": "coffee table", "tv_stand": "tv stand",
         "tv": "television", "bookshelf": "bookshelf", "plant": "plant", "picture": "painting", "rug": "rug",
         "table": "dining table", "chair": "chair", "toilet": "toilet", "sink": "sink", "bathtub": "bathtub",
         "mirror": "mirror", "fridge": "fridge", "stove": "stove", "counter": "counter",
         "island": "kitchen island", "desk": "desk", "office_chair": "office chair", "lamp": "lamp"}


def _near(objects: list[SceneObject], p: np.ndarray, radius: float, exclude: set[str]) -> list[str]:
    found = []
    for o in objects:
        if o.kind not in NOUNS:
            continue
        cx, cy = (o.bounds[0] + o.bounds[3]) / 2, (o.bounds[1] + o.bounds[4]) / 2
        dx, dy = float(cx - p[0]), float(cy - p[1])
        d = float(np.sqrt(dx * dx + dy * dy))  # not hypot: libm's, whose last bit may vary
        if d <= radius and NOUNS[o.kind] not in exclude:
            found.append((d, NOUNS[o.kind]))
    return [n for _, n in sorted(found)]


def _room_name(plan: FloorPlan, p: np.ndarray) -> str:
    r = plan.room_at(float(p[0]), float(p[1]))
    return r.kind if r is not None else "doorway"


def describe(plan: FloorPlan, objects: list[SceneObject], graph: NavGraph, path: list[str],
             rng: np.random.Generator) -> tuple[str, str, str]:
    pos = [graph.position(v) for v in path]
    rooms = [_room_name(plan, p) for p in pos]
    start, goal = rooms[0], rooms[-1]
    if goal == "doorway":
        goal = next((r for r in reversed(rooms) if r != "doorway"), "hallway")
    passed_rooms = [r for r in dict.fromkeys(rooms[1:-1]) if r not in ("doorway", start, goal)]
    goal_objs = _near(objects, pos[-1], 1.8, set())
    goal_obj = goal_objs[0] if goal_objs else None
    mid = []
    for p in pos[1:-1]:
        mid += _near(objects, p, 1.5, {goal_obj} if goal_obj else set())
    mid_obj = mid[0] if mid else None
    stop = f"the {goal_obj}" if goal_obj else f"the middle of the {goal}"
    verb = rng.choice(["stop next to", "wait by", "stop in front of"])
    leave = f"Walk out of the {start}" if start not in ("doorway", goal) else "Walk forward"
    through = f" and go through the {passed_rooms[0]}" if passed_rooms else ""
    past = f" Go past the {mid_obj}" if mid_obj else " Keep going"
    first = f"{leave}{through}.{past} and {verb} {stop} in the {goal}."
    second = (f"Head into the {goal}" + (f", passing the {mid_obj}" if mid_obj else "") +
              (f". Stop when you reach the {goal_obj}." if goal_obj else ". Stop once you are inside."))
    third = (f"Leave the {start if start != 'doorway' else 'doorway'} behind" +
             (f", walk past the {mid_obj}" if mid_obj else "") +
             f" and {rng.choice(['wait', 'stop'])} " +
             (f"by the {goal_obj} in the {goal}." if goal_obj else f"inside the {goal}."))
    return first, second, third


def sample_episodes(plan: FloorPlan, objects: list[SceneObject], graph: NavGraph, count: int,
                    rng: np.random.Generator, first_path_id: int) -> list[Episode]:
    """Up to ``count`` distinct episodes with 4-7 viewpoints and 5-25 m of path."""
    ids = graph.included_ids
    out, seen = [], set()
    for _ in range(count * 40):
        if len(out) >= count or len(ids) < 2:
            break
        a, b = (ids[k] for k in rng.choice(len(ids), 2, replace=False))
        if (a, b) in seen:
            continue
        seen.add((a, b))
        if not np.isfinite(graph.distance(a, b)):
            continue
        path = graph.shortest_path(a, b)
        length = graph.distance(a, b)
        if not (4 <= len(path) <= 7 and 5.0 <= length <= 25.0):
            continue
        instr = describe(plan, objects, graph, path, rng)
        out.append(Episode(first_path_id + len(out), graph.scan, tuple(path),
                           float(np.round(rng.uniform(0, 2 * np.pi), 3)), instr, float(np.round(length, 2))))
    return out
