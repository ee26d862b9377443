"""Occupancy grid of a room and shortest paths on it (the collector's planner, the tests' oracle).

Cells are ``res`` metres wide; a cell is free when its centre is at least ``clearance`` from
every obstacle box (walls and furniture footprints), i.e. the grid is the room inflated by the
robot's footprint. Paths are 8-connected without cutting corners; distances are geodesic
(Dijkstra from the goal), so following ``toward`` from any free cell reaches the goal.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import numpy as np

_NEIGHBOURS = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
               (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)),
               (1, 1, math.sqrt(2))]


def box_distance(xy: np.ndarray, boxes: Sequence[tuple[float, float, float, float]]) -> np.ndarray:
    """Euclidean distance (N,) from points (N, 2) to the nearest of the boxes (cx, cy, hx, hy);
    zero inside a box."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    dx = np.maximum(np.abs(xy[:, None, 0] - b[None, :, 0]) - b[None, :, 2], 0.0)
    dy = np.maximum(np.abs(xy[:, None, 1] - b[None, :, 1]) - b[None, :, 3], 0.0)
    return np.min(np.hypot(dx, dy), axis=1)


def rectangle_overlaps(center: Sequence[float], half: Sequence[float], yaw: float,
                       boxes: Sequence[tuple[float, float, float, float]]) -> bool:
    """Whether the rectangle (centre, half sizes) turned by ``yaw`` overlaps any axis-aligned
    box (cx, cy, hx, hy) with positive area (separating axes: world x, y and the rectangle's
    own two; touching is not overlapping)."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    u = np.array([math.cos(yaw), math.sin(yaw)])
    v = np.array([-u[1], u[0]])
    hx, hy = float(half[0]), float(half[1])
    for bx, by, bhx, bhy in boxes:
        d = np.array([bx - center[0], by - center[1]])
        if (abs(d[0]) < hx * c + hy * s + bhx and abs(d[1]) < hx * s + hy * c + bhy
                and abs(d @ u) < hx + bhx * c + bhy * s
                and abs(d @ v) < hy + bhx * s + bhy * c):
            return True
    return False


class OccupancyGrid:
    """A room's free space for a robot that keeps ``clearance`` from every box."""

    def __init__(
        self,
        bounds: tuple[float, float, float, float],
        boxes: Sequence[tuple[float, float, float, float]],
        clearance: float,
        res: float = 0.1,
    ) -> None:
        self.bounds = bounds
        self.boxes = list(boxes)
        self.clearance = float(clearance)
        self.res = float(res)
        x0, x1, y0, y1 = bounds
        self.nx = int(round((x1 - x0) / res))
        self.ny = int(round((y1 - y0) / res))
        xs = x0 + (np.arange(self.nx) + 0.5) * res
        ys = y0 + (np.arange(self.ny) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        self.centers = np.stack([gx, gy], axis=-1)  # (nx, ny, 2)
        dist = box_distance(self.centers.reshape(-1, 2), self.boxes).reshape(self.nx, self.ny)
        self.free = dist >= self.clearance
        self._free_idx = np.flatnonzero(self.free.ravel())

    # ---- cells
    def cell(self, xy: Sequence[float]) -> tuple[int, int]:
        """The cell containing ``xy`` (clipped to the grid)."""
        i = int((xy[0] - self.bounds[0]) / self.res)
        j = int((xy[1] - self.bounds[2]) / self.res)
        return min(max(i, 0), self.nx - 1), min(max(j, 0), self.ny - 1)

    def center(self, c: tuple[int, int]) -> np.ndarray:
        return self.centers[c[0], c[1]].copy()

    def nearest_free(self, xy: Sequence[float]) -> tuple[int, int]:
        """The free cell nearest to ``xy`` (its own cell when that is free)."""
        c = self.cell(xy)
        if self.free[c]:
            return c
        pts = self.centers.reshape(-1, 2)[self._free_idx]
        k = int(np.argmin(np.sum((pts - np.asarray(xy[:2])) ** 2, axis=1)))
        flat = int(self._free_idx[k])
        return flat // self.ny, flat % self.ny

    def circle_mask(self, center: Sequence[float], radius: float) -> np.ndarray:
        """Cells whose centre lies within ``radius`` of ``center`` (to block a region)."""
        d = self.centers - np.asarray(center, dtype=np.float64)
        return np.einsum("ijk,ijk->ij", d, d) <= radius**2

    # ---- search
    def distance_field(
        self, goal: Sequence[float], blocked: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Geodesic distance (metres) from every cell to ``goal`` and, per cell, the flat index
        of the next cell toward it (-1 at the goal and where unreachable)."""
        free = self.free if blocked is None else (self.free & ~blocked)
        nx, ny = self.nx, self.ny
        dist = np.full(nx * ny, np.inf)
        toward = np.full(nx * ny, -1, dtype=np.int64)
        gi, gj = self.nearest_free(goal)
        start = gi * ny + gj
        dist[start] = 0.0
        heap = [(0.0, start)]
        free_flat = free.ravel()
        res = self.res
        while heap:
            d, c = heapq.heappop(heap)
            if d > dist[c]:
                continue
            ci, cj = divmod(c, ny)
            for di, dj, cost in _NEIGHBOURS:
                ni, nj = ci + di, cj + dj
                if not (0 <= ni < nx and 0 <= nj < ny):
                    continue
                n = ni * ny + nj
                if not free_flat[n]:
                    continue
                # No corner cutting: a diagonal move needs both side cells free.
                if di and dj and not (free_flat[ci * ny + nj] and free_flat[ni * ny + cj]):
                    continue
                nd = d + cost * res
                if nd < dist[n]:
                    dist[n] = nd
                    toward[n] = c
                    heapq.heappush(heap, (nd, n))
        return dist.reshape(nx, ny), toward

    def path(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        avoid: Sequence[tuple[Sequence[float], float]] = (),
    ) -> np.ndarray | None:
        """Cell-centre path (K, 2) from ``start`` to ``goal`` keeping out of the ``avoid``
        circles (centre, radius), or None when there is none."""
        blocked = np.zeros_like(self.free)
        for c, r in avoid:
            blocked |= self.circle_mask(c, r)
        _, toward = self.distance_field(goal, blocked)
        gi, gj = self.nearest_free(goal)
        goal_flat = gi * self.ny + gj
        si, sj = self.nearest_free(start)
        c = si * self.ny + sj
        if blocked[si, sj]:
            return None
        out = [c]
        while c != goal_flat:
            c = int(toward[c])
            if c < 0:
                return None
            out.append(c)
        pts = self.centers.reshape(-1, 2)[out]
        return pts

    def components(self) -> np.ndarray:
        """Connected-component labels (nx, ny) of the free cells (0 = occupied)."""
        labels = np.zeros((self.nx, self.ny), dtype=np.int64)
        nxt = 0
        for i0, j0 in zip(*np.nonzero(self.free), strict=True):
            if labels[i0, j0]:
                continue
            nxt += 1
            labels[i0, j0] = nxt
            stack = [(int(i0), int(j0))]
            while stack:
                ci, cj = stack.pop()
                for di, dj, _ in _NEIGHBOURS[:4]:
                    ni, nj = ci + di, cj + dj
                    if 0 <= ni < self.nx and 0 <= nj < self.ny and self.free[ni, nj] \
                            and not labels[ni, nj]:
                        labels[ni, nj] = nxt
                        stack.append((ni, nj))
        return labels

    def keep_largest_component(self) -> None:
        """Mark free only the largest connected part of the free space (a pocket the robot
        cannot walk to is no place to start or to be carried to)."""
        labels = self.components()
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        self.free &= labels == int(np.argmax(sizes))
        self._free_idx = np.flatnonzero(self.free.ravel())
