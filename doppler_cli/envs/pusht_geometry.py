"""Planar geometry of the PushT block, without shapely.

The T is Diffusion Policy's ``add_tee`` with scale 30 (*ref* ``pusht_env.py``): in the block's
local frame the bar is x in [-60, 60], y in [0, 30] and the stem x in [-15, 15], y in [30, 120].
The two rectangles share the edge y = 30 and do not overlap, so the area of the intersection
of two T's is the sum of the four rectangle-rectangle intersections (each pair of pieces is
interior-disjoint, so no inclusion-exclusion terms are needed). Each of those is a convex-convex
intersection, computed by Sutherland-Hodgman clipping.

The block's pose (x, y, angle) is DP's: (x, y) is the world position of the local origin (the
middle of the bar's stem-side edge) and a local point v maps to R(angle) v + (x, y).
"""

from __future__ import annotations

import math

import numpy as np

SCALE = 30.0
BAR = ((-2 * SCALE, 0.0), (2 * SCALE, 0.0), (2 * SCALE, SCALE), (-2 * SCALE, SCALE))
STEM = ((-SCALE / 2, SCALE), (SCALE / 2, SCALE), (SCALE / 2, 4 * SCALE), (-SCALE / 2, 4 * SCALE))
# Counter-clockwise (in x-right, y-up axes) outline of the union, for drawing and for the
# collector's contact candidates.
OUTLINE = np.array(
    [(-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30)],
    dtype=np.float64,
)
# Local axis-aligned boxes (x0, x1, y0, y1) of the two pieces.
BOXES = ((-60.0, 60.0, 0.0, 30.0), (-15.0, 15.0, 30.0, 120.0))
AREA = 120.0 * 30.0 + 30.0 * 90.0  # 6300
# Body-local centre of gravity as DP sets it: the mean of the two pieces' centroids.
COG = (0.0, 45.0)
# Farthest outline point from the centre of gravity (a stem-bottom corner), for quick rejects.
RADIUS_FROM_COG = float(np.max(np.hypot(OUTLINE[:, 0] - COG[0], OUTLINE[:, 1] - COG[1])))

Poly = list[tuple[float, float]]


def transform(points: np.ndarray | tuple, pose: np.ndarray | tuple) -> np.ndarray:
    """Local points (K, 2) to world coordinates for a block pose (x, y, angle)."""
    p = np.asarray(points, dtype=np.float64)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([c * p[:, 0] - s * p[:, 1] + pose[0], s * p[:, 0] + c * p[:, 1] + pose[1]],
                    axis=1)


def pieces(pose: np.ndarray | tuple) -> list[Poly]:
    """The bar and the stem in world coordinates, each a counter-clockwise list of vertices."""
    x, y, a = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(a), math.sin(a)
    return [[(c * u - s * v + x, s * u + c * v + y) for u, v in piece] for piece in (BAR, STEM)]


def outline(pose: np.ndarray | tuple) -> np.ndarray:
    """The T's 8-vertex outline (8, 2) in world coordinates."""
    return transform(OUTLINE, pose)


def cog_world(pose: np.ndarray | tuple) -> np.ndarray:
    """World position of the block's centre of gravity."""
    return transform(np.array([COG]), pose)[0]


def polygon_area(poly: Poly) -> float:
    """Signed area (shoelace; positive for counter-clockwise)."""
    n = len(poly)
    if n < 3:
        return 0.0
    acc = 0.0
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        acc += x0 * y1 - x1 * y0
    return 0.5 * acc


def clip_convex(subject: Poly, clip: Poly) -> Poly:
    """Sutherland-Hodgman: the part of convex ``subject`` inside the convex, counter-clockwise
    polygon ``clip`` (possibly empty)."""
    out = subject
    n = len(clip)
    for i in range(n):
        if not out:
            break
        ax, ay = clip[i]
        bx, by = clip[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        inp = out
        out = []
        m = len(inp)
        px, py = inp[-1]
        pd = ex * (py - ay) - ey * (px - ax)  # > 0: left of the edge, i.e. inside
        for j in range(m):
            qx, qy = inp[j]
            qd = ex * (qy - ay) - ey * (qx - ax)
            if qd >= 0.0:
                if pd < 0.0:
                    t = pd / (pd - qd)
                    out.append((px + t * (qx - px), py + t * (qy - py)))
                out.append((qx, qy))
            elif pd >= 0.0:
                t = pd / (pd - qd)
                out.append((px + t * (qx - px), py + t * (qy - py)))
            px, py, pd = qx, qy, qd
    return out


def intersection_area(pose_a: np.ndarray | tuple, pose_b: np.ndarray | tuple) -> float:
    """Area of the intersection of the T at ``pose_a`` and the T at ``pose_b``."""
    # Quick reject on the centres of gravity (plain math: this runs every env step).
    ax = pose_a[0] - math.sin(pose_a[2]) * COG[1]
    ay = pose_a[1] + math.cos(pose_a[2]) * COG[1]
    bx = pose_b[0] - math.sin(pose_b[2]) * COG[1]
    by = pose_b[1] + math.cos(pose_b[2]) * COG[1]
    if math.hypot(ax - bx, ay - by) > 2.0 * RADIUS_FROM_COG:
        return 0.0
    total = 0.0
    for pa in pieces(pose_a):
        for pb in pieces(pose_b):
            total += polygon_area(clip_convex(pa, pb))
    return total


def coverage(block_pose: np.ndarray | tuple, goal_pose: np.ndarray | tuple) -> float:
    """DP's coverage: area(goal T intersected with block T) / area(goal T), in [0, 1]."""
    return min(max(intersection_area(block_pose, goal_pose) / AREA, 0.0), 1.0)


def to_local(points: np.ndarray, pose: np.ndarray | tuple) -> np.ndarray:
    """World points (N, 2) in the block's local frame."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2) - np.array([pose[0], pose[1]])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]], axis=1)


def distance_to_t(points: np.ndarray, pose: np.ndarray | tuple) -> np.ndarray:
    """Distance (N,) from world points to the T (0 inside). A disc of radius r centred at a
    point overlaps the block exactly when this distance is below r."""
    q = to_local(points, pose)
    best = np.full(q.shape[0], np.inf)
    for x0, x1, y0, y1 in BOXES:
        dx = np.maximum(np.maximum(x0 - q[:, 0], q[:, 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - q[:, 1], q[:, 1] - y1), 0.0)
        best = np.minimum(best, np.hypot(dx, dy))
    return best


def inside_t(points: np.ndarray, pose: np.ndarray | tuple) -> np.ndarray:
    """Boolean mask (N,) of world points inside the T (boundary included)."""
    return distance_to_t(points, pose) <= 0.0


def surface_samples(spacing: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Points along the T's outline (M, 2) and their outward unit normals (M, 2), block frame.

    Points sit every ``spacing`` along each edge, half a spacing in from the corners, so a
    normal is never ambiguous. The outline is counter-clockwise, so the outward normal of an
    edge a -> b is (dy, -dx) / |b - a|.
    """
    pts, nrm = [], []
    for i in range(len(OUTLINE)):
        a, b = OUTLINE[i], OUTLINE[(i + 1) % len(OUTLINE)]
        d = b - a
        length = float(np.hypot(*d))
        k = max(1, int(round(length / spacing)))
        t = (np.arange(k) + 0.5) / k
        pts.append(a + t[:, None] * d)
        nrm.append(np.repeat([[d[1] / length, -d[0] / length]], k, axis=0))
    return np.concatenate(pts), np.concatenate(nrm)


# -- vectorized coverage (training rewards over every dataset row) -------------------------------
def _clip_halfplane(poly: np.ndarray, count: np.ndarray, axis: int, sign: float, bound: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman step for N polygons at once: keep the part with
    ``sign * (x[axis] - bound) >= 0``. ``poly`` (N, V, 2) holds ``count`` (N,) vertices each
    (the rest is padding); returns (N, V + 1, 2) and the new counts."""
    n, v, _ = poly.shape
    j = np.arange(v)
    valid_j = j[None, :] < count[:, None]
    prev_idx = np.where(j[None, :] == 0, np.maximum(count[:, None] - 1, 0), j[None, :] - 1)
    prev = np.take_along_axis(poly, prev_idx[:, :, None], axis=1)
    d_cur = sign * (poly[:, :, axis] - bound)
    d_prev = sign * (prev[:, :, axis] - bound)
    cur_in, prev_in = d_cur >= 0.0, d_prev >= 0.0
    crossing = valid_j & (cur_in != prev_in)
    denom = np.where(crossing, d_prev - d_cur, 1.0)
    t = np.where(crossing, d_prev / denom, 0.0)
    inter = prev + t[:, :, None] * (poly - prev)
    # Each input edge (prev -> cur) emits its crossing point, then cur if cur is inside: the
    # same order as the scalar clip_convex, so the output stays a simple convex polygon.
    cand = np.stack([inter, poly], axis=2).reshape(n, 2 * v, 2)
    keep = np.stack([crossing, valid_j & cur_in], axis=2).reshape(n, 2 * v)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :v + 1]
    out = np.take_along_axis(cand, order[:, :, None], axis=1)
    return out, keep.sum(axis=1)


def _area(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Shoelace area (N,) of padded polygons (absolute value: orientation-free)."""
    v = poly.shape[1]
    j = np.arange(v)
    nxt_idx = np.where(j[None, :] + 1 < count[:, None], j[None, :] + 1, 0)
    nxt = np.take_along_axis(poly, nxt_idx[:, :, None], axis=1)
    cross = poly[:, :, 0] * nxt[:, :, 1] - nxt[:, :, 0] * poly[:, :, 1]
    cross = np.where(j[None, :] < count[:, None], cross, 0.0)
    area = 0.5 * cross.sum(axis=1)
    return np.where(count >= 3, np.abs(area), 0.0)


def coverage_batch(block_poses: np.ndarray, goal_pose: np.ndarray | tuple) -> np.ndarray:
    """:func:`coverage` for N block poses (N, 3) at once, float64 (N,), vectorized in numpy.

    The block's pieces are expressed in the goal's frame, where the goal's two pieces are
    axis-aligned boxes, so each of the four piece-piece intersections is a clip of a convex
    quad by four axis-aligned half-planes (equal to the scalar version to rounding)."""
    p = np.asarray(block_poses, dtype=np.float64).reshape(-1, 3)
    gx, gy, ga = float(goal_pose[0]), float(goal_pose[1]), float(goal_pose[2])
    # Block pose relative to the goal frame: position R(-ga)(xy - g), angle a - ga.
    c, s = math.cos(ga), math.sin(ga)
    dx, dy = p[:, 0] - gx, p[:, 1] - gy
    rx, ry = c * dx + s * dy, -s * dx + c * dy
    ra = p[:, 2] - ga
    cr, sr = np.cos(ra)[:, None], np.sin(ra)[:, None]
    total = np.zeros(len(p))
    for piece in (BAR, STEM):
        q = np.asarray(piece, dtype=np.float64)
        wx = cr * q[None, :, 0] - sr * q[None, :, 1] + rx[:, None]
        wy = sr * q[None, :, 0] + cr * q[None, :, 1] + ry[:, None]
        quad = np.stack([wx, wy], axis=2)  # (N, 4, 2) in the goal frame
        for x0, x1, y0, y1 in BOXES:
            poly, count = quad, np.full(len(p), 4)
            for axis, sign, bound in ((0, 1.0, x0), (0, -1.0, x1), (1, 1.0, y0),
                                      (1, -1.0, y1)):
                poly, count = _clip_halfplane(poly, count, axis, sign, bound)
            total += _area(poly, count)
    return np.clip(total / AREA, 0.0, 1.0)
