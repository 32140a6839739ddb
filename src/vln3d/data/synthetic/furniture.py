"""What goes where: a catalogue of object kinds (Matterport category -> ADE20K class) per room
type, built from boxes, placed against walls or in the open without blocking doorways."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vln3d.data.categories import matterport_category_index
from vln3d.data.synthetic.layout import DOOR_H, DOOR_W, WALL_T, FloorPlan, Room
from vln3d.data.synthetic.mesh import MeshBuilder, SceneObject


@dataclass(frozen=True)
class Kind:
    """An object kind: Matterport raw category, ADE20K class, size (w, d, h) range in metres."""

    name: str
    matterport: str
    ade20k: str
    size_lo: tuple[float, float, float]
    size_hi: tuple[float, float, float]
    color: tuple[int, int, int]
    place: str = "wall"  # wall | free | wall_mounted


K = {k.name: k for k in [
    Kind("bed", "bed", "bed", (1.4, 1.9, 0.45), (1.8, 2.1, 0.6), (180, 150, 120)),
    Kind("pillow", "pillow", "pillow", (0.5, 0.35, 0.12), (0.6, 0.4, 0.16), (235, 235, 225)),
    Kind("nightstand", "nightstand", "chest of drawers", (0.4, 0.4, 0.5), (0.5, 0.45, 0.6), (120, 85, 60)),
    Kind("lamp", "lamp", "lamp", (0.25, 0.25, 0.5), (0.3, 0.3, 0.6), (250, 220, 150)),
    Kind("wardrobe", "wardrobe", "wardrobe", (1.0, 0.55, 1.9), (1.6, 0.6, 2.1), (140, 100, 70)),
    Kind("dresser", "dresser", "chest of drawers", (0.9, 0.45, 0.8), (1.2, 0.5, 0.9), (130, 90, 60)),
    Kind("sofa", "couch", "sofa", (1.8, 0.85, 0.8), (2.4, 0.95, 0.9), (90, 110, 150)),
    Kind("armchair", "armchair", "armchair", (0.8, 0.8, 0.8), (0.9, 0.9, 0.9), (150, 70, 70)),
    Kind("coffee_table", "coffee table", "coffee table", (0.9, 0.5, 0.4), (1.2, 0.7, 0.45), (110, 80, 50), "free"),
    Kind("tv_stand", "tv stand", "cabinet", (1.2, 0.4, 0.5), (1.6, 0.45, 0.55), (60, 60, 60)),
    Kind("tv", "tv", "television receiver", (1.0, 0.08, 0.6), (1.3, 0.1, 0.75), (20, 20, 25)),
    Kind("bookshelf", "bookshelf", "bookcase", (0.8, 0.3, 1.8), (1.2, 0.35, 2.0), (160, 120, 80)),
    Kind("plant", "plant", "plant", (0.4, 0.4, 0.8), (0.6, 0.6, 1.3), (60, 140, 60)),
    Kind("picture", "picture", "painting", (0.6, 0.03, 0.45), (1.0, 0.04, 0.8), (200, 90, 40), "wall_mounted"),
    Kind("rug", "rug", "rug", (1.6, 1.2, 0.01), (2.4, 1.8, 0.015), (170, 40, 50), "free"),
    Kind("table", "dining table", "table", (1.4, 0.85, 0.75), (1.8, 1.0, 0.78), (150, 105, 65), "free"),
    Kind("chair", "chair", "chair", (0.45, 0.45, 0.9), (0.5, 0.5, 0.95), (100, 70, 45)),
    Kind("toilet", "toilet", "toilet", (0.4, 0.65, 0.75), (0.45, 0.7, 0.8), (245, 245, 245)),
    Kind("sink", "sink", "sink", (0.55, 0.45, 0.85), (0.7, 0.5, 0.9), (230, 230, 235)),
    Kind("bathtub", "bathtub", "bathtub", (1.5, 0.7, 0.55), (1.7, 0.8, 0.6), (240, 240, 245)),
    Kind("mirror", "mirror", "mirror", (0.5, 0.03, 0.7), (0.7, 0.04, 0.9), (190, 210, 220), "wall_mounted"),
    Kind("towel", "towel", "towel", (0.4, 0.05, 0.6), (0.5, 0.06, 0.7), (90, 160, 200), "wall_mounted"),
    Kind("fridge", "refrigerator", "refrigerator", (0.7, 0.7, 1.8), (0.8, 0.75, 1.9), (215, 215, 220)),
    Kind("stove", "stove", "stove", (0.6, 0.6, 0.9), (0.75, 0.65, 0.92), (70, 70, 75)),
    Kind("counter", "kitchen counter", "countertop", (1.2, 0.6, 0.9), (2.0, 0.65, 0.92), (200, 190, 170)),
    Kind("microwave", "microwave", "microwave", (0.45, 0.35, 0.28), (0.5, 0.4, 0.3), (40, 40, 40)),
    Kind("cabinet", "kitchen cabinet", "cabinet", (0.8, 0.35, 0.7), (1.2, 0.35, 0.7), (180, 160, 130), "wall_mounted"),
    Kind("island", "kitchen island", "kitchen island", (1.2, 0.7, 0.9), (1.6, 0.9, 0.92), (120, 120, 130), "free"),
    Kind("desk", "desk", "desk", (1.1, 0.6, 0.74), (1.5, 0.7, 0.76), (170, 140, 100)),
    Kind("office_chair", "office chair", "swivel chair", (0.55, 0.55, 1.0), (0.6, 0.6, 1.1), (30, 30, 35)),
    Kind("monitor", "monitor", "monitor", (0.5, 0.15, 0.35), (0.6, 0.2, 0.4), (25, 25, 30)),
    Kind("curtain", "curtain", "curtain", (1.2, 0.06, 1.9), (1.6, 0.08, 2.1), (200, 180, 140), "wall_mounted"),
]}

STRUCTURE = {"wall": ("wall", "wall", (205, 200, 190)), "floor": ("floor", "floor", (150, 120, 90)),
             "ceiling": ("ceiling", "ceiling", (240, 240, 240)), "door": ("door", "door", (110, 75, 45)),
             "window": ("window", "windowpane", (170, 200, 230))}

# room kind -> [(object kind, probability, how many)]
RECIPES = {
    "bedroom": [("bed", 1.0, 1), ("nightstand", 0.9, 2), ("wardrobe", 0.7, 1), ("dresser", 0.5, 1),
                ("plant", 0.3, 1), ("picture", 0.8, 2), ("rug", 0.4, 1), ("curtain", 0.6, 1)],
    "living room": [("sofa", 1.0, 1), ("armchair", 0.8, 2), ("coffee_table", 0.9, 1), ("tv_stand", 0.9, 1),
                    ("bookshelf", 0.7, 1), ("plant", 0.8, 2), ("picture", 0.9, 2), ("rug", 0.7, 1),
                    ("curtain", 0.6, 1)],
    "kitchen": [("fridge", 1.0, 1), ("stove", 1.0, 1), ("counter", 1.0, 2), ("cabinet", 0.9, 2),
                ("island", 0.4, 1), ("plant", 0.3, 1)],
    "dining room": [("table", 1.0, 1), ("bookshelf", 0.4, 1), ("plant", 0.6, 2), ("picture", 0.9, 2),
                    ("curtain", 0.5, 1)],
    "bathroom": [("toilet", 1.0, 1), ("sink", 1.0, 1), ("bathtub", 0.8, 1), ("towel", 0.8, 1)],
    "office": [("desk", 1.0, 1), ("office_chair", 1.0, 1), ("bookshelf", 0.9, 2), ("plant", 0.5, 1),
               ("picture", 0.6, 1), ("armchair", 0.3, 1)],
}


def _jitter(rng: np.random.Generator, color: tuple[int, int, int]) -> tuple[int, int, int]:
    c = np.clip(np.array(color) + rng.integers(-18, 19, 3), 0, 255)
    return int(c[0]), int(c[1]), int(c[2])


def _category(name: str) -> int:
    return matterport_category_index()[name]


class Furnisher:
    """Places each room's objects; keeps footprints apart and doorways clear."""

    def __init__(self, plan: FloorPlan, mesh: MeshBuilder, rng: np.random.Generator) -> None:
        self.plan, self.mesh, self.rng = plan, mesh, rng
        self.footprints: list[tuple[float, float, float, float]] = []
        self.keep_out = [(d.x - DOOR_W / 2 - 0.3, d.y - 1.0, d.x + DOOR_W / 2 + 0.3, d.y + 1.0) if d.axis == "x"
                         else (d.x - 1.0, d.y - DOOR_W / 2 - 0.3, d.x + 1.0, d.y + DOOR_W / 2 + 0.3)
                         for d in plan.doors]
        self.windows: list[tuple[int, str, float, float, float]] = []  # room, side, lo, hi, fixed

    def new(self, kind: Kind, room: Room) -> SceneObject:
        return self.mesh.new_object(kind.name, _category(kind.matterport), kind.ade20k, room.index,
                                    _jitter(self.rng, kind.color))

    def free(self, rect: tuple[float, float, float, float], pad: float = 0.05) -> bool:
        x0, y0, x1, y1 = rect
        for fx0, fy0, fx1, fy1 in self.footprints + self.keep_out:
            if x0 < fx1 + pad and fx0 - pad < x1 and y0 < fy1 + pad and fy0 - pad < y1:
                return False
        return True

    def wall_slot(self, room: Room, w: float, d: float, side: str | None = None) -> tuple | None:
        """A footprint of size w (along the wall) x d against one wall; returns (rect, side)."""
        sides = [side] if side else list(self.rng.permutation(["n", "s", "e", "w"]))
        for s in sides:
            for _ in range(12):
                inset = WALL_T + 0.01
                if s in ("n", "s"):
                    span = (room.x0 + inset, room.x1 - inset - w)
                    if span[1] <= span[0]:
                        continue
                    x = self.rng.uniform(*span)
                    y = room.y1 - inset - d if s == "n" else room.y0 + inset
                    rect = (x, y, x + w, y + d)
                else:
                    span = (room.y0 + inset, room.y1 - inset - w)
                    if span[1] <= span[0]:
                        continue
                    y = self.rng.uniform(*span)
                    x = room.x1 - inset - d if s == "e" else room.x0 + inset
                    rect = (x, y, x + d, y + w)
                if self.free(rect):
                    return rect, s
        return None

    def free_slot(self, room: Room, w: float, d: float, margin: float = 0.9) -> tuple | None:
        for _ in range(25):
            lo_x, hi_x = room.x0 + margin, room.x1 - margin - w
            lo_y, hi_y = room.y0 + margin, room.y1 - margin - d
            if hi_x <= lo_x or hi_y <= lo_y:
                return None
            x, y = self.rng.uniform(lo_x, hi_x), self.rng.uniform(lo_y, hi_y)
            rect = (x, y, x + w, y + d)
            if self.free(rect, pad=0.25):
                return rect
        return None

    def furnish(self) -> None:
        for room in self.plan.rooms:
            for name, prob, count in RECIPES[room.kind]:
                for _ in range(count):
                    if self.rng.random() < prob:
                        self.place(K[name], room)

    def _size(self, kind: Kind) -> np.ndarray:
        return self.rng.uniform(kind.size_lo, kind.size_hi)

    def place(self, kind: Kind, room: Room) -> None:
        w, d, h = self._size(kind)
        if kind.place == "wall_mounted":
            self._mount(kind, room, w, d, h)
            return
        if kind.place == "free":
            rect = self.free_slot(room, w, d, margin=0.6 if kind.name == "rug" else 0.9)
            if rect is None:
                return
            if kind.name != "rug":
                self.footprints.append(rect)
            self._build(kind, room, rect, h, side=None)
            return
        got = self.wall_slot(room, w, d)
        if got is None:
            return
        rect, side = got
        self.footprints.append(rect)
        self._build(kind, room, rect, h, side)

    def _mount(self, kind: Kind, room: Room, w: float, d: float, h: float) -> None:
        """Pictures, mirrors, towels, wall cabinets and curtains: on a wall, clear of doorways."""
        z0 = {"picture": 1.3, "mirror": 1.2, "towel": 0.9, "cabinet": 1.45, "curtain": 0.3}[kind.name]
        for _ in range(15):
            s = str(self.rng.choice(["n", "s", "e", "w"]))
            if s in ("n", "s"):
                lo, hi = room.x0 + 0.3, room.x1 - 0.3 - w
                if hi <= lo:
                    continue
                t = self.rng.uniform(lo, hi)
                y = room.y1 - WALL_T - d if s == "n" else room.y0 + WALL_T
                rect = (t, y, t + w, y + d)
            else:
                lo, hi = room.y0 + 0.3, room.y1 - 0.3 - w
                if hi <= lo:
                    continue
                t = self.rng.uniform(lo, hi)
                x = room.x1 - WALL_T - d if s == "e" else room.x0 + WALL_T
                rect = (x, t, x + d, t + w)
            if any(_overlap(rect, k, 0.0) for k in self.keep_out):
                continue
            obj = self.new(kind, room)
            self.mesh.box(obj, (rect[0], rect[1], z0), (rect[2], rect[3], min(z0 + h, self.plan.wall_height - 0.05)))
            return

    def _build(self, kind: Kind, room: Room, rect: tuple, h: float, side: str | None) -> None:
        x0, y0, x1, y1 = rect
        obj = self.new(kind, room)
        box = self.mesh.box
        if kind.name in ("table", "desk", "coffee_table"):
            top = 0.04
            box(obj, (x0, y0, h - top), (x1, y1, h))
            for lx, ly in ((x0, y0), (x1 - 0.05, y0), (x0, y1 - 0.05), (x1 - 0.05, y1 - 0.05)):
                box(obj, (lx, ly, 0), (lx + 0.05, ly + 0.05, h - top))
            if kind.name == "table":
                self._chairs(room, rect)
            elif kind.name == "desk":
                self._on_top(K["monitor"], room, rect, h, side)
        elif kind.name in ("chair", "office_chair"):
            seat = 0.46
            box(obj, (x0, y0, seat - 0.05), (x1, y1, seat))
            for lx, ly in ((x0, y0), (x1 - 0.04, y0), (x0, y1 - 0.04), (x1 - 0.04, y1 - 0.04)):
                box(obj, (lx, ly, 0), (lx + 0.04, ly + 0.04, seat - 0.05))
            self._back(obj, rect, side, seat, h, 0.06)
        elif kind.name in ("sofa", "armchair"):
            box(obj, (x0, y0, 0), (x1, y1, 0.45))
            self._back(obj, rect, side, 0.45, h, 0.2)
        elif kind.name == "bed":
            box(obj, (x0, y0, 0), (x1, y1, h))
            self._back(obj, rect, side, h, h + 0.5, 0.08)
            self._pillows(room, rect, side, h)
        elif kind.name == "toilet":
            box(obj, (x0, y0, 0), (x1, y1, 0.42))
            self._back(obj, rect, side, 0.42, h, 0.2)
        else:
            box(obj, (x0, y0, 0), (x1, y1, h))
            if kind.name == "nightstand":
                self._on_top(K["lamp"], room, rect, h, side)
            elif kind.name == "tv_stand":
                self._on_top(K["tv"], room, rect, h, side)
            elif kind.name == "counter" and self.rng.random() < 0.5:
                self._on_top(K["microwave"], room, rect, h, side)

    def _back(self, obj: SceneObject, rect: tuple, side: str | None, z0: float, z1: float, t: float) -> None:
        x0, y0, x1, y1 = rect
        lo, hi = {"n": ((x0, y1 - t), (x1, y1)), "s": ((x0, y0), (x1, y0 + t)),
                  "e": ((x1 - t, y0), (x1, y1)), "w": ((x0, y0), (x0 + t, y1))}.get(side or "s")
        self.mesh.box(obj, (lo[0], lo[1], z0), (hi[0], hi[1], z1))

    def _on_top(self, kind: Kind, room: Room, rect: tuple, z: float, side: str | None) -> None:
        w, d, h = self._size(kind)
        x0, y0, x1, y1 = rect
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        if side in ("e", "w"):
            w, d = d, w
        w, d = min(w, x1 - x0), min(d, y1 - y0)
        obj = self.new(kind, room)
        self.mesh.box(obj, (cx - w / 2, cy - d / 2, z), (cx + w / 2, cy + d / 2, z + h))

    def _pillows(self, room: Room, rect: tuple, side: str | None, z: float) -> None:
        x0, y0, x1, y1 = rect
        kind = K["pillow"]
        w, d, h = self._size(kind)
        for k in range(2):
            obj = self.new(kind, room)
            if side in ("n", "s", None):
                cx = x0 + (x1 - x0) * (0.28 + 0.44 * k)
                cy = y1 - 0.12 - d / 2 if side == "n" else y0 + 0.12 + d / 2
                self.mesh.box(obj, (cx - w / 2, cy - d / 2, z), (cx + w / 2, cy + d / 2, z + h))
            else:
                cy = y0 + (y1 - y0) * (0.28 + 0.44 * k)
                cx = x1 - 0.12 - d / 2 if side == "e" else x0 + 0.12 + d / 2
                self.mesh.box(obj, (cx - d / 2, cy - w / 2, z), (cx + d / 2, cy + w / 2, z + h))

    def _chairs(self, room: Room, rect: tuple) -> None:
        x0, y0, x1, y1 = rect
        kind = K["chair"]
        long_x = (x1 - x0) >= (y1 - y0)
        for k in range(4):
            w, d, h = self._size(kind)
            t = 0.3 + 0.4 * (k % 2)
            if long_x:
                cx = x0 + (x1 - x0) * t
                cy, side = (y0 - 0.3, "s") if k < 2 else (y1 + 0.3, "n")
            else:
                cy = y0 + (y1 - y0) * t
                cx, side = (x0 - 0.3, "w") if k < 2 else (x1 + 0.3, "e")
            crect = (cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2)
            if not room.contains(crect[0], crect[1], WALL_T) or not room.contains(crect[2], crect[3], WALL_T):
                continue
            self.footprints.append(crect)
            self._build(kind, room, crect, h, side)


def _overlap(a: tuple, b: tuple, pad: float) -> bool:
    return a[0] < b[2] + pad and b[0] - pad < a[2] and a[1] < b[3] + pad and b[1] - pad < a[3]


def build_structure(plan: FloorPlan, mesh: MeshBuilder, rng: np.random.Generator) -> None:
    """Floors, ceilings, walls with doorway openings and door frames, windows on outside walls."""
    def obj(name: str, room: Room) -> SceneObject:
        cat, ade, color = STRUCTURE[name]
        return mesh.new_object(name, _category(cat), ade, room.index, _jitter(rng, color))

    H = plan.wall_height
    for room in plan.rooms:
        mesh.box(obj("floor", room), (room.x0, room.y0, -0.05), (room.x1, room.y1, 0.0))
        mesh.box(obj("ceiling", room), (room.x0, room.y0, H), (room.x1, room.y1, H + 0.05))
        wall = obj("wall", room)
        for side in ("n", "s", "e", "w"):
            _wall_side(plan, room, side, wall, mesh, rng, obj)


def _wall_side(plan: FloorPlan, room: Room, side: str, wall: SceneObject, mesh: MeshBuilder,
               rng: np.random.Generator, obj) -> None:
    H, t = plan.wall_height, WALL_T
    along_x = side in ("n", "s")
    lo, hi = (room.x0, room.x1) if along_x else (room.y0, room.y1)
    fixed = {"n": room.y1, "s": room.y0, "e": room.x1, "w": room.x0}[side]
    inner = fixed - t if side in ("n", "e") else fixed
    openings = sorted((d.x if along_x else d.y) for d in plan.doors
                      if room.index in (d.a, d.b) and d.axis == ("x" if along_x else "y")
                      and abs((d.y if along_x else d.x) - fixed) < 1e-6 and lo < (d.x if along_x else d.y) < hi)

    def seg(a: float, b: float, z0: float, z1: float, o: SceneObject, depth: float = t, off: float = 0.0) -> None:
        w0 = inner + off
        if along_x:
            mesh.box(o, (a, w0, z0), (b, w0 + depth, z1))
        else:
            mesh.box(o, (w0, a, z0), (w0 + depth, b, z1))

    cur = lo
    for c in openings:
        # wall faces end inside the door frame, so no wall face is coplanar with a frame face
        seg(cur, c - DOOR_W / 2 - 0.03, 0, H, wall)
        seg(c - DOOR_W / 2 - 0.03, c + DOOR_W / 2 + 0.03, DOOR_H + 0.03, H, wall)
        door = obj("door", room)
        # the frame stands 1 cm proud of the wall on both faces: no coplanar faces to fight over
        for a, b, z0, z1 in ((c - DOOR_W / 2 - 0.06, c - DOOR_W / 2, 0, DOOR_H),
                             (c + DOOR_W / 2, c + DOOR_W / 2 + 0.06, 0, DOOR_H),
                             (c - DOOR_W / 2 - 0.06, c + DOOR_W / 2 + 0.06, DOOR_H, DOOR_H + 0.06)):
            seg(a, b, z0, z1, door, depth=t + 0.02, off=-0.01)
        cur = c + DOOR_W / 2 + 0.03
    seg(cur, hi, 0, H, wall)
    exterior = (side == "s" and room.y0 == 0) or (side == "w" and room.x0 == 0) or \
               (side == "n" and abs(room.y1 - plan.depth) < 1e-6) or (side == "e" and abs(room.x1 - plan.width) < 1e-6)
    if exterior and not openings and hi - lo > 2.0 and rng.random() < 0.8:
        c = float(rng.uniform(lo + 0.9, hi - 0.9))
        win = obj("window", room)
        off = -0.015 if side in ("n", "e") else t
        seg(c - 0.6, c + 0.6, 0.9, 2.1, win, depth=0.015, off=off)
