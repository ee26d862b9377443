"""D4RL maze2d layouts, their grid geometry, and the grid planner of D4RL's data collector.

Grid conventions are D4RL's: a layout string has rows separated by a backslash; cell (i, j) is
row i, column j; '#' is a wall, 'O' free, 'G' the goal (free). Obs coordinates (x, y) are the
point's slide-joint positions and the particle body sits at world (1.2, 1.2), while wall cell
(i, j) is a box of half-size 0.5 at world (i + 1, j + 1). Hence, in obs coordinates:

- wall cell (i, j) covers [i - 0.7, i + 0.3] x [j - 0.7, j + 0.3] (centre (i - 0.2, j - 0.2));
- D4RL's own code (resets, the waypoint controller, the goal) treats cell (i, j) as the point
  (i, j), i.e. 0.2 off the geometric centre toward +x/+y. We keep that quirk on purpose, so
  datasets, regions and published numbers stay comparable with D4RL's.

Everything here is pure numpy (no MuJoCo) so tests and the schematic can use it cheaply.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Exactly D4RL's strings (d4rl/pointmaze/maze_model.py); '\\' in source is one backslash.
MEDIUM_MAZE = (
    "########\\"
    "#OO##OO#\\"
    "#OO#OOO#\\"
    "##OOO###\\"
    "#OO#OOO#\\"
    "#O#OO#O#\\"
    "#OOO#OG#\\"
    "########"
)

LARGE_MAZE = (
    "############\\"
    "#OOOO#OOOOO#\\"
    "#O##O#O#O#O#\\"
    "#OOOOOO#OOO#\\"
    "#O####O###O#\\"
    "#OO#O#OOOOO#\\"
    "##O#O#O#O###\\"
    "#OO#OOO#OGO#\\"
    "############"
)

LAYOUTS: dict[str, str] = {"medium": MEDIUM_MAZE, "large": LARGE_MAZE}

# D4RL's registered episode lengths (maze2d-medium-v1: 600, maze2d-large-v1: 800).
MAX_EPISODE_STEPS: dict[str, int] = {"medium": 600, "large": 800}

# DESIGN §5.3: p0..p5 in obs coordinates (square centres, half-width).
REGION_CENTERS: dict[str, list[tuple[float, float]]] = {
    "medium": [(1.95, 1.15), (2.65, 3.15), (1.95, 4.45), (3.45, 1.95), (4.15, 3.65),
               (3.65, 4.45)],
    "large": [(3.0, 2.0), (2.0, 4.0), (2.0, 6.0), (6.0, 6.0), (5.0, 7.0), (5.0, 9.0)],
}
REGION_HALF: dict[str, float] = {"medium": 0.25, "large": 0.5}

# Offsets between obs and world coordinates (see the module docstring).
PARTICLE_OFFSET = 1.2  # world = obs + 1.2 (the particle body's position)
WALL_OFFSET = 1.0  # wall cell (i, j) sits at world (i + 1, j + 1)
OBS_WALL_SHIFT = PARTICLE_OFFSET - WALL_OFFSET  # wall cell (i, j) centre in obs = (i, j) - 0.2
CELL_HALF = 0.5

# D4RL gridcraft actions as (d_row, d_col): NOOP, UP, DOWN, LEFT, RIGHT. The order matters:
# np.argmax breaks ties toward the first action, and we reproduce D4RL's greedy choices.
_ACTIONS = np.array([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int64)


def parse_layout(layout: str) -> np.ndarray:
    """Layout string -> (rows, cols) bool array, True where a wall is."""
    rows = layout.strip().rstrip("\\").split("\\")
    if len({len(r) for r in rows}) != 1:
        raise ValueError("maze layout rows differ in length")
    bad = set("".join(rows)) - set("#OG0 ")
    if bad:
        raise ValueError(f"unknown maze tile(s) {sorted(bad)}")
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def goal_cell(layout: str) -> tuple[int, int] | None:
    """The 'G' cell of a layout, if it has one."""
    rows = layout.strip().rstrip("\\").split("\\")
    for i, r in enumerate(rows):
        j = r.find("G")
        if j >= 0:
            return (i, j)
    return None


def free_cells(layout: str) -> list[tuple[int, int]]:
    """Free cells in D4RL's order: the empty cells sorted, then the goal cell (this is
    ``MazeEnv.empty_and_goal_locations``, which D4RL's reset samples from by index)."""
    walls = parse_layout(layout)
    g = goal_cell(layout)
    empty = sorted((int(i), int(j)) for i, j in zip(*np.nonzero(~walls), strict=True)
                   if (int(i), int(j)) != g)
    return empty + ([g] if g is not None else [])


def wall_cells(layout: str) -> list[tuple[int, int]]:
    """Wall cells (i, j), row-major."""
    walls = parse_layout(layout)
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(walls), strict=True)]


def wall_boxes_obs(layout: str) -> np.ndarray:
    """(N, 4) wall boxes (cx, cy, hx, hy) in obs coordinates."""
    cells = np.asarray(wall_cells(layout), dtype=np.float64).reshape(-1, 2)
    out = np.empty((cells.shape[0], 4))
    out[:, :2] = cells - OBS_WALL_SHIFT
    out[:, 2:] = CELL_HALF
    return out


def obs_bounds(layout: str) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of the whole maze (outer walls included), obs coordinates."""
    walls = parse_layout(layout)
    n, m = walls.shape
    lo = -OBS_WALL_SHIFT - CELL_HALF
    return (lo, lo + n, lo, lo + m)


def cell_of(xy: np.ndarray) -> np.ndarray:
    """Geometric grid cell (i, j) containing obs positions ``xy`` (N, 2) -> (N, 2) int."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.floor(xy + OBS_WALL_SHIFT + CELL_HALF).astype(np.int64)


def wall_distance(xy: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) from obs positions to the nearest wall box (0 inside one)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if boxes.shape[0] == 0:
        return np.full(xy.shape[0], np.inf)
    d = np.abs(xy[:, None, :] - boxes[None, :, :2]) - boxes[None, :, 2:]
    d = np.maximum(d, 0.0)
    return np.sqrt(np.min(np.einsum("nbk,nbk->nb", d, d), axis=1))


@lru_cache(maxsize=256)
def greedy_next_state(layout: str, goal: tuple[int, int]) -> tuple[int, ...]:
    """D4RL's Q-iteration policy toward ``goal``, as a successor table over grid states.

    Reproduces ``q_iteration(env, num_itrs=50, discount=0.99)`` on D4RL's deterministic
    gridworld (teps=0): reward 1 in the goal state, illegal moves (walls, out of bounds)
    become NOOP, and every state, walls included, has a row (the controller can gridify a
    position into a wall cell, because D4RL rounds positions 0.2 off the cell centres). States
    are indexed like D4RL's GridSpec: idx = row + col * rows. Cached per (layout, goal) so the
    collector plans a new goal by table lookup.
    """
    walls = parse_layout(layout)
    n, m = walls.shape
    rows, cols = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    succ = np.empty((n, m, len(_ACTIONS)), dtype=np.int64)
    for a, (dr, dc) in enumerate(_ACTIONS):
        r2, c2 = rows + dr, cols + dc
        ok = (r2 >= 0) & (r2 < n) & (c2 >= 0) & (c2 < m)
        r2c, c2c = np.clip(r2, 0, n - 1), np.clip(c2, 0, m - 1)
        ok &= ~walls[r2c, c2c]
        succ[:, :, a] = np.where(ok, r2c + c2c * n, rows + cols * n)
    # Flatten in D4RL's index order (idx = row + col * rows).
    succ_flat = np.empty((n * m, len(_ACTIONS)), dtype=np.int64)
    succ_flat[(rows + cols * n).ravel()] = succ.reshape(-1, len(_ACTIONS))
    reward = np.zeros(n * m)
    reward[goal[0] + goal[1] * n] = 1.0
    q = np.zeros((n * m, len(_ACTIONS)))
    for _ in range(50):
        v = q.max(axis=1)
        q = reward[:, None] + 0.99 * v[succ_flat]
    best = np.argmax(q, axis=1)
    return tuple(int(s) for s in succ_flat[np.arange(n * m), best])


def state_index(cell: tuple[int, int], n_rows: int) -> int:
    """D4RL GridSpec index of a cell."""
    return cell[0] + cell[1] * n_rows


def index_cell(idx: int, n_rows: int) -> tuple[int, int]:
    """Inverse of state_index."""
    return (idx % n_rows, idx // n_rows)
