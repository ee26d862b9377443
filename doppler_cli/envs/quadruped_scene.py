"""The quadruped's rooms (furniture footprints, doors, key locations) and their MJCF scenes.

Each room is an 8 m x 6 m box, x in [0, 8], y in [0, 6], closed by walls just outside that
rectangle. Every piece of furniture is an axis-aligned footprint box: that box is what the
robot collides with (an invisible collision box from the floor up), what the occupancy grid
and the free-space sampler check, and what the schematic draws; the visible geometry (table
tops and legs, shelves, a screen on a stand ...) is decoration inside the footprint.

The layouts are made for the paper's tasks (both satisfiable, both easy to violate):
- lab ``~table U (screen & (~kitchen U door))``: the table region lies on the north side of
  the central lab table, on the way from the east half of the room round the table to the
  screen (west wall); the kitchen region lies on the straight line from the screen to the door
  (east wall), with a free detour between it and the lab table.
- office ``~door U (corridor & (~table U seat))``: a partition wall forms a corridor along the
  north wall, open to the east; the door is in the north wall just east of the corridor's
  mouth, so a robot coming round from the east end of the room passes it unless it keeps
  close to the partition's end; the table region (south of the meeting table) lies on the
  short way from the corridor's mouth to the seat (a sofa on the west wall), with free
  detours along the partition or north of the meeting table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from doppler_cli.envs.quadruped_gait import (
    BASE_Z,
    FOOT_RADIUS,
    HIP_X,
    HIP_Y,
    L_CALF,
    L_THIGH,
    LEG_NAMES,
    THIGH_OFFSET,
    TRUNK_HALF,
)
from doppler_cli.envs.regions import RegionSpec, circles

ROOM_SIZE = (8.0, 6.0)
WALL_THICKNESS = 0.1
WALL_HEIGHT = 1.0
# The south wall faces the overview camera: drawn low (a cutaway) so it hides no floor. It still
# rises above the robot's collision box, so it stops the robot like the others.
NEAR_WALL_HEIGHT = 0.4
# The robot's collision box (half sizes): covers the trunk and the feet's swing footprint.
FOOTPRINT_HALF = (0.32, 0.17)
FOOTPRINT_Z = (0.15, 0.35)  # world heights the collision box spans
# A yaw-free bound on the footprint (its circumradius, 0.362 m) plus a safety margin: the
# occupancy grid and the free-space sampler keep the base centre this far from any box.
CLEARANCE = 0.42
REGION_RADIUS = 0.5
DOOR_X = 6.0  # the office door, in the north wall just east of the corridor's mouth


@dataclass(frozen=True)
class Item:
    """One piece of furniture: a footprint box (centre, half sizes) and a visual kind."""

    name: str
    kind: str  # table, desk, counter, fridge, shelf, screen, chair, sofa, partition, cabinet
    center: tuple[float, float]
    half: tuple[float, float]
    height: float
    facing: str = "e"  # where the front of a screen / chair / sofa points: n, s, e, w

    def box(self) -> tuple[float, float, float, float]:
        return (self.center[0], self.center[1], self.half[0], self.half[1])


@dataclass(frozen=True)
class Door:
    """A (closed) door drawn on a wall: which wall, the coordinate along it, its width."""

    wall: str  # n, s, e, w
    at: float
    width: float = 0.9


@dataclass(frozen=True)
class Room:
    """A furnished room with its key locations (circular regions, one per proposition)."""

    name: str
    items: tuple[Item, ...]
    doors: tuple[Door, ...]
    regions: RegionSpec
    next_to: dict[str, str]  # region name -> the furniture (or door) it stands next to
    palette: str  # "lab" or "office": colours of floor and furniture

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (0.0, ROOM_SIZE[0], 0.0, ROOM_SIZE[1])

    def wall_boxes(self) -> list[tuple[float, float, float, float]]:
        """The four walls as (cx, cy, hx, hy), just outside the room rectangle."""
        w, h, t = ROOM_SIZE[0], ROOM_SIZE[1], WALL_THICKNESS
        return [
            (w / 2, -t / 2, w / 2 + t, t / 2),
            (w / 2, h + t / 2, w / 2 + t, t / 2),
            (-t / 2, h / 2, t / 2, h / 2),
            (w + t / 2, h / 2, t / 2, h / 2),
        ]

    def obstacle_boxes(self) -> list[tuple[float, float, float, float]]:
        """Walls and furniture footprints: everything the robot cannot enter."""
        return self.wall_boxes() + [it.box() for it in self.items]

    def layout_dict(self) -> dict:
        return {
            "room": self.name,
            "bounds": list(self.bounds),
            "walls": [list(b) for b in self.wall_boxes()],
            "furniture": [
                {"name": it.name, "kind": it.kind, "box": list(it.box()), "height": it.height}
                for it in self.items
            ],
            "doors": [{"wall": d.wall, "at": d.at, "width": d.width} for d in self.doors],
            "next_to": dict(self.next_to),
        }


def _lab() -> Room:
    items = (
        Item("lab_table", "table", (4.0, 2.6), (1.2, 0.45), 0.76),
        Item("lab_bench", "table", (0.45, 1.5), (0.45, 0.8), 0.76),
        Item("screen", "screen", (0.3, 4.6), (0.15, 0.55), 1.9, facing="e"),
        Item("kitchen_counter", "counter", (4.0, 5.7), (1.1, 0.3), 0.92),
        Item("fridge", "fridge", (5.5, 5.65), (0.35, 0.35), 1.8),
        Item("shelves", "shelf", (6.0, 0.25), (1.4, 0.25), 1.8, facing="n"),
        Item("side_shelf", "shelf", (7.75, 2.2), (0.25, 0.7), 1.6, facing="w"),
    )
    regions = circles(
        ["table", "screen", "kitchen", "door"],
        [(3.0, 3.62), (1.1, 4.6), (4.0, 4.77), (7.35, 4.6)],
        [REGION_RADIUS] * 4,
    )
    next_to = {"table": "lab_table", "screen": "screen", "kitchen": "kitchen_counter",
               "door": "door (east wall)"}
    return Room("lab", items, (Door("e", 4.6),), regions, next_to, "lab")


def _office() -> Room:
    items = (
        # The partition wall that, with the north wall, forms the corridor (open to the east).
        Item("partition", "partition", (2.7, 4.4), (2.7, 0.05), 0.75),
        Item("meeting_table", "table", (3.8, 1.7), (0.9, 0.45), 0.74),
        Item("sofa", "sofa", (0.38, 1.7), (0.38, 0.8), 0.8, facing="e"),
        Item("desk_south", "desk", (5.9, 0.38), (0.75, 0.38), 0.74),
        Item("chair_south", "chair", (5.9, 1.05), (0.25, 0.25), 0.9, facing="s"),
        Item("desk_east", "desk", (7.62, 2.6), (0.38, 0.75), 0.74),
        Item("chair_east", "chair", (6.95, 2.6), (0.25, 0.25), 0.9, facing="e"),
        Item("cabinet", "cabinet", (0.25, 0.42), (0.25, 0.4), 1.1, facing="e"),
        Item("plant", "plant", (7.7, 5.7), (0.25, 0.25), 1.2),
    )
    regions = circles(
        ["door", "corridor", "table", "seat"],
        [(DOOR_X, 5.35), (3.0, 5.2), (3.5, 2.8), (1.25, 1.7)],
        [REGION_RADIUS] * 4,
    )
    next_to = {"door": "door (north wall, corridor mouth)", "corridor": "partition",
               "table": "meeting_table", "seat": "sofa"}
    return Room("office", items, (Door("n", DOOR_X),), regions, next_to, "office")


ROOMS = {"lab": _lab, "office": _office}


def make_room(name: str) -> Room:
    """The room layout by name ('lab' or 'office')."""
    return ROOMS[name]()


# --------------------------------------------------------------------------------------------
# MJCF generation


def _f(*xs: float) -> str:
    return " ".join(f"{x:.4g}" for x in xs)


def _box(pos: tuple[float, ...], half: tuple[float, ...], mat: str, name: str = "") -> str:
    nm = f' name="{name}"' if name else ""
    return (f'<geom{nm} type="box" pos="{_f(*pos)}" size="{_f(*half)}" material="{mat}" '
            'class="visual"/>')


def _cyl(pos: tuple[float, ...], radius: float, half_len: float, mat: str) -> str:
    return (f'<geom type="cylinder" pos="{_f(*pos)}" size="{_f(radius, half_len)}" '
            f'material="{mat}" class="visual"/>')


def _table_xml(it: Item, top_mat: str, leg_mat: str, monitor: bool) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    parts = [_box((cx, cy, h - 0.02), (hx, hy, 0.02), top_mat)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            lx, ly = cx + sx * (hx - 0.06), cy + sy * (hy - 0.06)
            parts.append(_cyl((lx, ly, (h - 0.04) / 2), 0.025, (h - 0.04) / 2, leg_mat))
    if monitor:
        # A monitor and keyboard on the desk, the monitor at the back (the wall side).
        along_x = hx >= hy
        if along_x:
            my = cy + (hy - 0.1) * (1 if cy > 3 else -1)
            parts.append(_box((cx, my, h + 0.22), (0.28, 0.015, 0.17), "dark"))
            parts.append(_box((cx, my, h + 0.03), (0.08, 0.06, 0.03), "dark"))
            parts.append(_box((cx, cy - 0.05 * np.sign(my - cy), h + 0.01),
                              (0.2, 0.07, 0.01), "keyboard"))
        else:
            mx = cx + (hx - 0.1) * (1 if cx > 4 else -1)
            parts.append(_box((mx, cy, h + 0.22), (0.015, 0.28, 0.17), "dark"))
            parts.append(_box((mx, cy, h + 0.03), (0.06, 0.08, 0.03), "dark"))
            parts.append(_box((cx - 0.05 * np.sign(mx - cx), cy, h + 0.01),
                              (0.07, 0.2, 0.01), "keyboard"))
    else:
        # Clutter on lab tables: a couple of instrument boxes and a laptop.
        parts.append(_box((cx - 0.4 * hx, cy, h + 0.08), (0.15, 0.12, 0.08), "instrument"))
        parts.append(_box((cx + 0.3 * hx, cy + 0.2 * hy, h + 0.01), (0.16, 0.11, 0.01),
                          "dark"))
    return "\n".join(parts)


def _shelf_xml(it: Item) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    parts: list[str] = []
    along_x = hx >= hy
    length = hx if along_x else hy
    depth = hy if along_x else hx
    # Side panels, back panel, boards, then books in deterministic colours.
    for s in (-1, 1):
        if along_x:
            parts.append(_box((cx + s * (hx - 0.015), cy, h / 2), (0.015, hy, h / 2), "wood"))
        else:
            parts.append(_box((cx, cy + s * (hy - 0.015), h / 2), (hx, 0.015, h / 2), "wood"))
    # Open shelving (no back panel), so the books show from either side.
    rng = np.random.default_rng(len(it.name) * 7919 + int(cx * 10))
    n_boards = 4
    for k in range(n_boards + 1):
        z = 0.05 + k * (h - 0.08) / n_boards
        parts.append(_box((cx, cy, z), (hx, hy, 0.012), "wood"))
        if k == n_boards:
            break
        t = -length + 0.08
        while t < length - 0.12:
            w = float(rng.uniform(0.02, 0.05))
            bh = float(rng.uniform(0.12, 0.26))
            mat = f"book{int(rng.integers(0, 4))}"
            if rng.random() < 0.2:
                t += 2 * w + 0.05
                continue
            pos = (cx + t + w, cy, z + 0.012 + bh / 2) if along_x else (cx, cy + t + w,
                                                                          z + 0.012 + bh / 2)
            half = (w, depth * 0.7, bh / 2) if along_x else (depth * 0.7, w, bh / 2)
            parts.append(_box(pos, half, mat))
            t += 2 * w + 0.005
    return "\n".join(parts)


_FACING = {"e": (1, 0), "w": (-1, 0), "n": (0, 1), "s": (0, -1)}


def _screen_xml(it: Item) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    fx, fy = _FACING[it.facing]
    parts = [_box((cx, cy, 0.03), (hx, hy, 0.03), "metal"),
             _cyl((cx, cy, 0.75), 0.03, 0.72, "metal")]
    # A large display on top of the stand, its face towards the room.
    if fx:
        parts.append(_box((cx, cy, h - 0.45), (0.04, 0.85, 0.48), "dark"))
        parts.append(_box((cx + fx * 0.045, cy, h - 0.45), (0.004, 0.8, 0.44), "display"))
    else:
        parts.append(_box((cx, cy, h - 0.45), (0.85, 0.04, 0.48), "dark"))
        parts.append(_box((cx, cy + fy * 0.045, h - 0.45), (0.8, 0.004, 0.44), "display"))
    return "\n".join(parts)


def _counter_xml(it: Item) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    parts = [_box((cx, cy, (h - 0.04) / 2), (hx, hy, (h - 0.04) / 2), "cabinet"),
             _box((cx, cy, h - 0.02), (hx + 0.01, hy + 0.01, 0.02), "granite"),
             _box((cx - 0.4 * hx, cy, h - 0.015), (0.25, 0.18, 0.01), "metal"),  # sink
             _cyl((cx + 0.5 * hx, cy, h + 0.1), 0.07, 0.1, "kettle"),
             _box((cx + 0.1 * hx, cy + 0.05, h + 0.12), (0.18, 0.14, 0.12), "dark")]  # microwave
    # Cabinet doors as darker lines on the room side.
    front = cy - hy - 0.002
    for k in range(-2, 3):
        parts.append(_box((cx + k * hx / 2.5, front, (h - 0.04) / 2), (0.005, 0.003, 0.35),
                          "dark"))
    return "\n".join(parts)


def _chair_xml(it: Item) -> str:
    (cx, cy), (hx, hy) = it.center, it.half
    fx, fy = _FACING[it.facing]
    parts = [_cyl((cx, cy, 0.22), 0.03, 0.2, "metal"),
             _box((cx, cy, 0.03), (hx * 0.9, 0.03, 0.02), "metal"),
             _box((cx, cy, 0.03), (0.03, hy * 0.9, 0.02), "metal"),
             _box((cx, cy, 0.46), (hx, hy, 0.04), "fabric")]
    bx, by = cx - fx * (hx - 0.03), cy - fy * (hy - 0.03)
    half = (0.03, hy, 0.22) if fx else (hx, 0.03, 0.22)
    parts.append(_box((bx, by, 0.7), half, "fabric"))
    return "\n".join(parts)


def _sofa_xml(it: Item) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    fx, fy = _FACING[it.facing]
    parts = [_box((cx, cy, 0.2), (hx, hy, 0.2), "fabric"),
             _box((cx + fx * 0.05, cy + fy * 0.05, 0.45), (hx - 0.06, hy - 0.06, 0.06),
                  "cushion")]
    if fx:
        parts.append(_box((cx - fx * (hx - 0.08), cy, h / 2), (0.08, hy, h / 2), "fabric"))
        for s in (-1, 1):
            parts.append(_box((cx, cy + s * (hy - 0.07), 0.32), (hx, 0.07, 0.32), "fabric"))
    else:
        parts.append(_box((cx, cy - fy * (hy - 0.08), h / 2), (hx, 0.08, h / 2), "fabric"))
        for s in (-1, 1):
            parts.append(_box((cx + s * (hx - 0.07), cy, 0.32), (0.07, hy, 0.32), "fabric"))
    return "\n".join(parts)


def _item_xml(it: Item, palette: str) -> str:
    (cx, cy), (hx, hy), h = it.center, it.half, it.height
    if it.kind == "table" and palette == "lab":
        body = _table_xml(it, "labtop", "metal", monitor=False)
    elif it.kind == "table":
        # Meeting table: a pedestal under a wooden top, two laptops on it.
        body = "\n".join([_box((cx, cy, h - 0.02), (hx, hy, 0.02), "wood"),
                          _box((cx, cy, (h - 0.04) / 2), (0.12, 0.12, (h - 0.04) / 2), "metal"),
                          _box((cx, cy, 0.02), (0.45, 0.3, 0.02), "metal"),
                          _box((cx - 0.4, cy + 0.15, h + 0.01), (0.16, 0.11, 0.01), "dark"),
                          _box((cx + 0.35, cy - 0.1, h + 0.01), (0.16, 0.11, 0.01), "dark")])
    elif it.kind == "desk":
        body = _table_xml(it, "wood", "metal", monitor=True)
    elif it.kind == "shelf":
        body = _shelf_xml(it)
    elif it.kind == "screen":
        body = _screen_xml(it)
    elif it.kind == "counter":
        body = _counter_xml(it)
    elif it.kind == "fridge":
        body = "\n".join([_box((cx, cy, h / 2), (hx, hy, h / 2), "fridge"),
                          _box((cx - hx * 0.6, cy - hy - 0.02, h * 0.6), (0.015, 0.02, 0.25),
                               "metal")])
    elif it.kind == "chair":
        body = _chair_xml(it)
    elif it.kind == "sofa":
        body = _sofa_xml(it)
    elif it.kind == "partition":
        body = _box((cx, cy, h / 2), (hx, hy, h / 2), "partition")
        # Posts along the partition, every ~1.2 m, so it reads as office panels.
        n = max(int(2 * max(hx, hy) / 1.2), 1)
        for k in range(n + 1):
            t = -max(hx, hy) + k * 2 * max(hx, hy) / n
            pos = (cx + t, cy, h / 2) if hx >= hy else (cx, cy + t, h / 2)
            half = (0.03, hy + 0.01, h / 2 + 0.01) if hx >= hy else (hx + 0.01, 0.03,
                                                                     h / 2 + 0.01)
            parts_post = _box(pos, half, "metal")
            body = body + "\n" + parts_post
    elif it.kind == "plant":
        body = "\n".join([_cyl((cx, cy, 0.2), 0.18, 0.2, "pot"),
                          f'<geom type="ellipsoid" pos="{_f(cx, cy, 0.75)}" '
                          f'size="{_f(0.26, 0.26, 0.42)}" material="leaves" class="visual"/>'])
    else:  # cabinet and anything plain: a box with the line between its doors in front
        fx, fy = _FACING[it.facing]
        line = (_box((cx + fx * (hx + 0.003), cy, h * 0.55), (0.003, 0.005, h * 0.4), "dark")
                if fx else
                _box((cx, cy + fy * (hy + 0.003), h * 0.55), (0.005, 0.003, h * 0.4), "dark"))
        body = "\n".join([_box((cx, cy, h / 2), (hx, hy, h / 2), "cabinet"), line])
    # The collision box: the whole footprint, from the floor to above the robot.
    ztop = max(h, FOOTPRINT_Z[1] + 0.25)
    coll = (f'<geom name="obst_{it.name}" type="box" pos="{_f(cx, cy, ztop / 2)}" '
            f'size="{_f(hx, hy, ztop / 2)}" class="obstacle"/>')
    return f"<!-- {it.name} -->\n{body}\n{coll}"


def _door_xml(d: Door) -> str:
    w, h = ROOM_SIZE
    depth = 0.012
    if d.wall in ("e", "w"):
        x = (w - depth) if d.wall == "e" else depth
        frame = _box((x, d.at, 1.05 / 2 + 0.0), (depth, d.width / 2 + 0.06, 1.05 / 2), "doorframe")
        panel = _box((x + (-1 if d.wall == "e" else 1) * 0.006, d.at, 0.98 / 2),
                     (depth, d.width / 2, 0.98 / 2), "door")
        handle = _box((x + (-1 if d.wall == "e" else 1) * 0.025, d.at - 0.3 * d.width, 0.55),
                      (0.02, 0.06, 0.012), "metal")
    else:
        y = (h - depth) if d.wall == "n" else depth
        frame = _box((d.at, y, 1.05 / 2), (d.width / 2 + 0.06, depth, 1.05 / 2), "doorframe")
        panel = _box((d.at, y + (-1 if d.wall == "n" else 1) * 0.006, 0.98 / 2),
                     (d.width / 2, depth, 0.98 / 2), "door")
        handle = _box((d.at - 0.3 * d.width, y + (-1 if d.wall == "n" else 1) * 0.025, 0.55),
                      (0.06, 0.02, 0.012), "metal")
    return "\n".join([frame, panel, handle])


# What the scene's lights (headlight, sun, fill) multiply a horizontal floor surface's colour by
# in the overview camera: 1.36-1.45 at the eight key locations (lab, office).
FLOOR_LIGHT_GAIN = 1.39


def region_rgba(rgb: tuple[int, int, int]) -> tuple[float, float, float, float]:
    """The MuJoCo rgba of a region disc that the overview camera shows in the colour the
    schematic draws a region of colour ``rgb`` (0-255) (``schematic.lit_fill_rgba`` at the
    floor's gain; a translucent disc over the grey checker floor, brightened by the lights,
    comes out visibly off the schematic's colour, and another hue for amber)."""
    from doppler_cli.envs.schematic import lit_fill_rgba

    return lit_fill_rgba(rgb, FLOOR_LIGHT_GAIN)


def _region_rgba(i: int) -> tuple[float, float, float, float]:
    # The schematic's palette, so a region has one colour in camera frames and drawings.
    from doppler_cli.envs.schematic import REGION_PALETTE

    return region_rgba(REGION_PALETTE[i % len(REGION_PALETTE)])


def _robot_xml() -> str:
    hx, hy, hz = TRUNK_HALF
    fx, fy = FOOTPRINT_HALF
    fz = (FOOTPRINT_Z[1] - FOOTPRINT_Z[0]) / 2
    fzc = (FOOTPRINT_Z[1] + FOOTPRINT_Z[0]) / 2 - BASE_Z
    legs = []
    for leg in LEG_NAMES:
        sx = 1 if leg[0] == "F" else -1
        sy = 1 if leg[1] == "L" else -1
        legs.append(f"""
      <body name="{leg}_hip" pos="{_f(sx * HIP_X, sy * HIP_Y, 0)}" gravcomp="1">
        <joint name="{leg}_hip" axis="1 0 0" class="leg"/>
        <geom type="cylinder" size="0.046 0.028" pos="{_f(0, sy * 0.035, 0)}"
              euler="1.5708 0 0" mass="0.6" material="robot_dark" class="robot"/>
        <body name="{leg}_thigh" pos="{_f(0, sy * THIGH_OFFSET, 0)}" gravcomp="1">
          <joint name="{leg}_thigh" axis="0 1 0" class="leg"/>
          <geom type="capsule" fromto="0 0 0 0 0 {-L_THIGH + 0.02:.4f}" size="0.027"
                mass="0.8" material="robot_shell" class="robot"/>
          <geom type="cylinder" size="0.04 0.022" euler="1.5708 0 0" mass="0.05"
                material="robot_dark" class="robot"/>
          <body name="{leg}_calf" pos="0 0 {-L_THIGH:.4f}" gravcomp="1">
            <joint name="{leg}_calf" axis="0 1 0" class="leg"/>
            <geom type="capsule" fromto="0 0 0 0 0 {-L_CALF + FOOT_RADIUS:.4f}" size="0.014"
                  mass="0.12" material="robot_dark" class="robot"/>
            <geom name="{leg}_foot" type="sphere" size="{FOOT_RADIUS}"
                  pos="0 0 {-L_CALF:.4f}" mass="0.03" material="robot_foot" class="robot"/>
          </body>
        </body>
      </body>""")
    return f"""
    <body name="base" pos="0 0 {BASE_Z:.4f}">
      <joint name="base_x" type="slide" axis="1 0 0" class="base"/>
      <joint name="base_y" type="slide" axis="0 1 0" class="base"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1" class="base"/>
      <geom name="trunk" type="box" size="{_f(hx, hy, hz)}" mass="8.6" material="robot_shell"
            class="robot"/>
      <geom type="box" size="{_f(hx * 0.8, hy * 0.85, 0.01)}" pos="{_f(-0.02, 0, hz)}"
            mass="0.05" material="robot_dark" class="robot"/>
      <geom name="head" type="box" size="0.04 0.045 0.04" pos="{_f(hx + 0.03, 0, 0.01)}"
            mass="0.2" material="robot_dark" class="robot"/>
      <geom type="cylinder" size="0.03 0.025" pos="{_f(hx + 0.02, 0, hz + 0.02)}"
            mass="0.05" material="robot_foot" class="robot"/>
      <geom name="footprint" type="box" size="{_f(fx, fy, fz)}" pos="0 0 {fzc:.4f}"
            class="footprint"/>
      <site name="base" pos="0 0 0"/>
{''.join(legs)}
    </body>"""


def scene_xml(room: Room, *, show_regions: bool = True, timestep: float = 0.01) -> str:
    """The room and the robot as one MJCF string."""
    w, h = ROOM_SIZE
    lab = room.palette == "lab"
    floor_rgb = ("0.80 0.81 0.80", "0.72 0.73 0.73") if lab else ("0.62 0.50 0.38",
                                                                   "0.56 0.44 0.33")
    heights = [NEAR_WALL_HEIGHT, WALL_HEIGHT, WALL_HEIGHT, WALL_HEIGHT]  # s, n, w, e
    walls = "\n".join(
        f'<geom name="wall_{i}" type="box" pos="{_f(cx, cy, wh / 2)}" '
        f'size="{_f(hx, hy, wh / 2)}" material="wall" class="wall"/>'
        for i, ((cx, cy, hx, hy), wh) in enumerate(zip(room.wall_boxes(), heights, strict=True))
    )
    furniture = "\n".join(_item_xml(it, room.palette) for it in room.items)
    doors = "\n".join(_door_xml(d) for d in room.doors)
    region_geoms = ""
    if show_regions:
        region_geoms = "\n".join(
            f'<geom name="region_{r.name}" type="cylinder" '
            f'pos="{_f(r.center[0], r.center[1], 0.002)}" '
            f'size="{_f(r.radius or 0.5, 0.002)}" rgba="{_f(*_region_rgba(i))}" '
            'class="visual"/>'
            for i, r in enumerate(room.regions.regions)
        )
    return f"""<mujoco model="quadruped-{room.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map znear="0.01"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.93 0.94 0.96" rgb2="0.72 0.76 0.80"
             width="64" height="64"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="{floor_rgb[0]}" rgb2="{floor_rgb[1]}"
             width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="wall" rgba="{'0.90 0.91 0.93 1' if lab else '0.86 0.84 0.78 1'}"/>
    <material name="labtop" rgba="0.93 0.93 0.90 1"/>
    <material name="wood" rgba="0.62 0.45 0.28 1"/>
    <material name="metal" rgba="0.55 0.57 0.60 1" specular="0.6"/>
    <material name="dark" rgba="0.12 0.12 0.14 1"/>
    <material name="display" rgba="0.15 0.35 0.60 1" emission="0.4"/>
    <material name="keyboard" rgba="0.25 0.25 0.27 1"/>
    <material name="instrument" rgba="0.30 0.42 0.55 1"/>
    <material name="cabinet" rgba="0.92 0.92 0.90 1"/>
    <material name="granite" rgba="0.25 0.25 0.26 1"/>
    <material name="kettle" rgba="0.75 0.15 0.12 1"/>
    <material name="fridge" rgba="0.86 0.88 0.90 1" specular="0.5"/>
    <material name="fabric" rgba="0.28 0.36 0.50 1"/>
    <material name="cushion" rgba="0.35 0.45 0.62 1"/>
    <material name="partition" rgba="0.70 0.76 0.80 1"/>
    <material name="pot" rgba="0.55 0.30 0.20 1"/>
    <material name="leaves" rgba="0.20 0.50 0.22 1"/>
    <material name="door" rgba="0.50 0.32 0.18 1"/>
    <material name="doorframe" rgba="0.35 0.35 0.36 1"/>
    <material name="book0" rgba="0.70 0.20 0.18 1"/>
    <material name="book1" rgba="0.20 0.35 0.65 1"/>
    <material name="book2" rgba="0.85 0.70 0.25 1"/>
    <material name="book3" rgba="0.25 0.55 0.35 1"/>
    <material name="robot_shell" rgba="0.78 0.79 0.80 1" specular="0.4"/>
    <material name="robot_dark" rgba="0.16 0.16 0.18 1"/>
    <material name="robot_foot" rgba="0.05 0.05 0.05 1"/>
  </asset>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
    <default class="obstacle">
      <geom contype="0" conaffinity="1" group="3" rgba="1 0 0 0.3" friction="0.3"/>
    </default>
    <default class="wall">
      <geom contype="0" conaffinity="1" group="0" friction="0.3"/>
    </default>
    <default class="robot">
      <geom contype="0" conaffinity="0" group="2"/>
    </default>
    <default class="footprint">
      <geom contype="1" conaffinity="0" group="3" rgba="0 1 0 0.3" mass="0" friction="0.3"
            priority="1"/>
    </default>
    <default class="base">
      <joint damping="0" armature="0"/>
    </default>
    <default class="leg">
      <joint type="hinge" armature="0.01" damping="0"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" directional="true" pos="{_f(w / 2, h / 2, 6)}" dir="0.2 0.3 -1"
           diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1" castshadow="false"/>
    <light name="fill" pos="{_f(w / 2, -2, 4)}" dir="0 0.6 -0.8" diffuse="0.25 0.25 0.25"
           castshadow="false"/>
    <geom name="floor" type="plane" pos="{_f(w / 2, h / 2, 0)}"
          size="{_f(w / 2 + 0.1, h / 2 + 0.1, 0.1)}" material="floor" contype="0" conaffinity="0"/>
{walls}
{doors}
{furniture}
{region_geoms}
{_robot_xml()}
  </worldbody>
  <actuator>
    <velocity name="v_x" joint="base_x" kv="1500" ctrlrange="-3 3" forcerange="-200 200"/>
    <velocity name="v_y" joint="base_y" kv="1500" ctrlrange="-3 3" forcerange="-200 200"/>
    <velocity name="v_yaw" joint="base_yaw" kv="60" ctrlrange="-5 5" forcerange="-40 40"/>
  </actuator>
</mujoco>
"""

