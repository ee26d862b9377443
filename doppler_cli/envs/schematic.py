"""Top-down schematic drawings of any env's scene (OpenCV), for reports and videos.

Public API (every image is **RGB** uint8 (H, W, 3), like ``Env.render()``):

``draw_schematic(sch, *, trajectories=(), size=512, roles=None, highlight=None, title=None,
points=(), alpha=REGION_ALPHA) -> np.ndarray``
    Draws ``sch`` (a ``base.Schematic``): background, extra polygons, the regions (filled
    translucent by role, outlined), walls filled dark over them (so only the reachable part of
    a region shows), region labels (proposition names), then trajectories and points on top,
    and an optional title strip above the scene.

    - ``size``: pixels of the scene's longer side (the title strip adds height).
    - ``roles``: ``{proposition: role}`` with role in ``ROLE_COLORS`` ("goal", "avoid", "next",
      "done", "neutral"); propositions not named are "neutral". ``roles=None`` colours each
      region from ``REGION_PALETTE`` by index (the colours ``Maze2dEnv.render()`` uses too).
    - ``highlight``: a proposition name or an iterable of names drawn with a thick outline
      (e.g. the proposition true at the current step).
    - ``trajectories``: items ``xy`` or ``(xy, rgb)``; ``xy`` is (K, 2) positions or (K, D)
      observations (the region spec's ``position_dims`` are taken). Drawn as polylines with a
      hollow circle at the start and a filled one at the end; colours default to
      ``TRAJECTORY_PALETTE`` in order.
    - ``points``: items ``xy`` or ``(xy, rgb)``, drawn as crosses (e.g. perturbation sites).
    - ``title``: text (newlines allowed, long lines wrapped) in a strip above the scene.
    - Colours are RGB everywhere, ``Schematic.polygons`` included.

``compose(frames, *, height=None, gap=4) -> np.ndarray``
    Frames side by side (e.g. schematic + camera view), each resized to a common height (the
    first frame's unless ``height``) keeping its aspect ratio; grey frames become RGB.

``world_to_pixel(sch, xy, size) -> (N, 2) float`` gives pixel (col, row) of positions in the
scene part of a ``draw_schematic`` image of that ``size`` (title strip excluded), so callers
can annotate drawings.

``lit_fill_rgba(rgb, light_gain)`` is the MuJoCo rgba a lit camera shows as that fill.
``region_colors(regions, roles=None) -> [RGB per region]`` is the one role/index -> colour
mapping: the colour ``draw_schematic`` gives each region of a ``RegionSpec`` (in region
order), which the envs' ``render(roles=...)`` use too, so a region has one colour in both
halves of a video frame. Unknown roles raise ``InputError`` naming them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from doppler_cli.envs.base import Schematic
from doppler_cli.envs.regions import RegionSpec
from doppler_cli.errors import InputError

RGB = tuple[int, int, int]

ROLE_COLORS: dict[str, RGB] = {
    "goal": (46, 160, 67),  # green: a proposition the task wants reached
    "next": (255, 165, 0),  # amber: the goal currently pursued (stands out among goals)
    "avoid": (214, 39, 40),  # red: must stay false now
    "done": (70, 110, 200),  # blue: already achieved
    "neutral": (150, 150, 150),  # grey: irrelevant to the task
}
# Distinct colours per region index (tab10 order, minus grey and the role green/red) so a plain
# drawing tells p0..p5 apart.
REGION_PALETTE: tuple[RGB, ...] = (
    (31, 119, 180), (255, 127, 14), (148, 103, 189), (23, 190, 207), (227, 119, 194),
    (188, 189, 34), (140, 86, 75), (44, 160, 44), (214, 39, 40), (127, 127, 127),
)
TRAJECTORY_PALETTE: tuple[RGB, ...] = (
    (20, 20, 20), (0, 90, 200), (200, 0, 120), (0, 140, 70), (230, 100, 0), (90, 0, 160),
)
BACKGROUND: RGB = (246, 244, 238)
WALL_COLOR: RGB = (55, 58, 64)
TITLE_BG: RGB = (255, 255, 255)
TEXT_COLOR: RGB = (20, 20, 20)
REGION_ALPHA = 0.45
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SHIFT = 4  # sub-pixel bits for cv2 drawing: trajectories are drawn at float precision
_SCALE = float(1 << _SHIFT)


def region_colors(regions: RegionSpec, roles: Mapping[str, str] | None = None) -> list[RGB]:
    """Each region's colour (RGB 0-255), a list in region order, as ``draw_schematic`` fills it: by
    role (``ROLE_COLORS``; a proposition not named is "neutral") when ``roles`` is given, else
    by region index (``REGION_PALETTE``). Unknown roles raise ``InputError`` naming them."""
    regs = regions.regions
    if roles is None:
        return [REGION_PALETTE[k % len(REGION_PALETTE)] for k in range(len(regs))]
    unknown = {str(v) for v in roles.values() if v not in ROLE_COLORS}
    if unknown:
        raise InputError(f"unknown region role(s) {sorted(unknown)}; use {list(ROLE_COLORS)}")
    return [ROLE_COLORS[roles.get(r.name, "neutral")] for r in regs]


def lit_fill_rgba(rgb: RGB, light_gain: float) -> tuple[float, float, float, float]:
    """The opaque MuJoCo rgba (0-1) of a surface that a camera whose lights multiply its colour
    by ``light_gain`` shows in the colour ``draw_schematic`` fills a region of colour ``rgb``
    with (``rgb`` blended at ``REGION_ALPHA`` over ``BACKGROUND``): the lit surface, not its
    material, gets the schematic's colour."""
    c = [(REGION_ALPHA * v + (1 - REGION_ALPHA) * b) / 255 / light_gain
         for v, b in zip(rgb, BACKGROUND, strict=True)]
    return (min(c[0], 1.0), min(c[1], 1.0), min(c[2], 1.0), 1.0)


def _extent(sch: Schematic) -> tuple[float, float]:
    """(vertical, horizontal) extent of the scene in position units."""
    xmin, xmax, ymin, ymax = sch.bounds
    if sch.x_down:
        return (xmax - xmin, ymax - ymin)
    return (ymax - ymin, xmax - xmin)


def _scene_shape(sch: Schematic, size: int) -> tuple[int, int, float]:
    """(height, width, pixels per unit) of the scene part of a drawing."""
    vert, horiz = _extent(sch)
    if vert <= 0 or horiz <= 0:
        raise ValueError(f"schematic bounds {sch.bounds} are empty")
    ppu = size / max(vert, horiz)
    return (max(1, round(vert * ppu)), max(1, round(horiz * ppu)), ppu)


def world_to_pixel(sch: Schematic, xy: np.ndarray, size: int) -> np.ndarray:
    """Positions (N, 2) -> pixel (col, row) floats in a drawing of ``size`` (scene part)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    _, _, ppu = _scene_shape(sch, size)
    xmin, _, ymin, ymax = sch.bounds
    out = np.empty_like(xy)
    if sch.x_down:  # x grows downwards (row), y to the right (col): D4RL's picture of a maze
        out[:, 0] = (xy[:, 1] - ymin) * ppu
        out[:, 1] = (xy[:, 0] - xmin) * ppu
    elif sch.y_down:  # x to the right, y down: image coordinates (PushT, as pygame draws it)
        out[:, 0] = (xy[:, 0] - xmin) * ppu
        out[:, 1] = (xy[:, 1] - ymin) * ppu
    else:  # usual plot: x to the right, y up
        out[:, 0] = (xy[:, 0] - xmin) * ppu
        out[:, 1] = (ymax - xy[:, 1]) * ppu
    return out


def _fixed(px: np.ndarray) -> np.ndarray:
    """Float pixels -> cv2 fixed-point int32 points (with ``_SHIFT`` fractional bits)."""
    return np.round(np.asarray(px) * _SCALE).astype(np.int32)


def _rect_px(sch: Schematic, cx: float, cy: float, hx: float, hy: float, size: int):
    corners = world_to_pixel(sch, np.array([[cx - hx, cy - hy], [cx + hx, cy + hy]]), size)
    (c0, r0), (c1, r1) = corners
    return (round(min(c0, c1)), round(min(r0, r1))), (round(max(c0, c1)) - 1,
                                                      round(max(r0, r1)) - 1)


def _blend(roi: np.ndarray, color: RGB, alpha: float, mask: np.ndarray | None = None) -> None:
    """Alpha-blend ``color`` into the image view ``roi`` (where ``mask`` is set), in place."""
    mixed = (alpha * np.asarray(color, np.float64) + (1 - alpha) * roi).astype(np.uint8)
    if mask is None:
        roi[:] = mixed
    else:
        sel = mask.astype(bool)
        roi[sel] = mixed[sel]


def _blend_rect(img: np.ndarray, p0: tuple[int, int], p1: tuple[int, int], color: RGB,
                alpha: float) -> None:
    h, w = img.shape[:2]
    c0, r0, c1, r1 = max(p0[0], 0), max(p0[1], 0), min(p1[0], w - 1), min(p1[1], h - 1)
    if c1 >= c0 and r1 >= r0:
        _blend(img[r0:r1 + 1, c0:c1 + 1], color, alpha)


def _blend_poly(img: np.ndarray, poly: np.ndarray, color: RGB, alpha: float) -> None:
    """Blend a filled polygon given in fixed-point pixels; only its bounding box is touched
    (a full-image mask per polygon would make every drawing pay for the whole image)."""
    h, w = img.shape[:2]
    pts = poly.reshape(-1, 2)
    c0, r0 = np.maximum((pts.min(0) >> _SHIFT) - 1, 0)
    c1, r1 = np.minimum((pts.max(0) >> _SHIFT) + 1, (w - 1, h - 1))
    if c1 < c0 or r1 < r0:
        return
    mask = np.zeros((r1 - r0 + 1, c1 - c0 + 1), np.uint8)
    off = np.array([c0, r0], np.int32) << _SHIFT
    cv2.fillPoly(mask, [(pts - off).reshape(-1, 1, 2)], 1, cv2.LINE_8, _SHIFT)
    _blend(img[r0:r1 + 1, c0:c1 + 1], color, alpha, mask)


def put_label(img: np.ndarray, text: str, center_px: tuple[float, float], *, scale: float = 0.5,
              color: RGB = TEXT_COLOR, outline: RGB | None = (255, 255, 255)) -> None:
    """Text centred at pixel (col, row), with a light outline so it reads on any colour."""
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    org = (round(center_px[0] - w / 2), round(center_px[1] + h / 2))
    if outline is not None:
        cv2.putText(img, text, org, _FONT, scale, outline, 3, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, color, 1, cv2.LINE_AA)


def _wrap(title: str, width_px: int, scale: float) -> list[str]:
    lines: list[str] = []
    for para in title.split("\n"):
        words, cur = para.split(" "), ""
        for w in words:
            cand = w if not cur else f"{cur} {w}"
            if cur and cv2.getTextSize(cand, _FONT, scale, 1)[0][0] > width_px:
                lines.append(cur)
                cur = w
            else:
                cur = cand
        lines.append(cur)
    return lines


def _title_strip(title: str, width: int) -> np.ndarray:
    scale = 0.5 if width >= 360 else 0.4
    lines = _wrap(title, width - 12, scale)
    line_h = cv2.getTextSize("Ag", _FONT, scale, 1)[0][1] + 8
    strip = np.full((line_h * len(lines) + 8, width, 3), TITLE_BG, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(strip, line, (6, 4 + line_h * (k + 1) - 4), _FONT, scale, TEXT_COLOR, 1,
                    cv2.LINE_AA)
    return strip


def _as_positions(sch: Schematic, xy: Any) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.shape[-1] != 2:
        arr = arr[:, list(sch.regions.position_dims)]
    return arr


def _split_items(items: Iterable[Any], sch: Schematic) -> list[tuple[np.ndarray, RGB | None]]:
    """Items ``xy`` or ``(xy, colour)`` -> [(positions, colour or None)]."""
    out: list[tuple[np.ndarray, RGB | None]] = []
    for it in items:
        # A colour is exactly three numbers; positions have two (or obs_dim) columns.
        if (isinstance(it, tuple) and len(it) == 2 and np.ndim(it[0]) >= 1
                and np.ndim(it[1]) == 1 and len(it[1]) == 3):
            xy, color = it
            out.append((_as_positions(sch, xy), tuple(int(c) for c in color)))  # type: ignore[misc]
        else:
            out.append((_as_positions(sch, it), None))
    return out


def draw_schematic(
    sch: Schematic,
    *,
    trajectories: Iterable[Any] = (),
    size: int = 512,
    roles: Mapping[str, str] | None = None,
    highlight: str | Iterable[str] | None = None,
    title: str | None = None,
    points: Iterable[Any] = (),
    alpha: float = REGION_ALPHA,
) -> np.ndarray:
    """Draw the scene; see the module docstring for every argument. Returns RGB uint8."""
    h, w, ppu = _scene_shape(sch, size)
    img = np.full((h, w, 3), BACKGROUND, np.uint8)

    for _name, pts, colour, filled in sch.polygons:
        poly = _fixed(world_to_pixel(sch, np.asarray(pts, np.float64), size)).reshape(-1, 1, 2)
        rgb = (int(colour[0]), int(colour[1]), int(colour[2]))
        if filled:
            _blend_poly(img, poly, rgb, alpha)
        cv2.polylines(img, [poly], True, rgb, 2, cv2.LINE_AA, _SHIFT)

    if roles is not None:
        unknown = {r for r in roles.values() if r not in ROLE_COLORS}
        if unknown:
            raise ValueError(f"unknown region role(s) {sorted(unknown)}; use {list(ROLE_COLORS)}")
    hl = {highlight} if isinstance(highlight, str) else set(highlight or ())
    thick = max(2, round(ppu * 0.05))
    labels: list[tuple[str, tuple[float, float], float]] = []
    for reg, color in zip(sch.regions.regions, region_colors(sch.regions, roles), strict=True):
        c = world_to_pixel(sch, np.array([reg.center]), size)[0]
        if reg.kind == "box":
            assert reg.half is not None
            p0, p1 = _rect_px(sch, reg.center[0], reg.center[1], reg.half[0], reg.half[1], size)
            _blend_rect(img, p0, p1, color, alpha)
            cv2.rectangle(img, p0, p1, color, 1 if reg.name not in hl else thick + 1)
            if reg.name in hl:
                cv2.rectangle(img, p0, p1, TEXT_COLOR, 1)
            extent = min(p1[0] - p0[0], p1[1] - p0[1])
        else:
            assert reg.radius is not None
            r = reg.radius * ppu
            center = (int(round(c[0] * _SCALE)), int(round(c[1] * _SCALE)))
            ang = np.linspace(0.0, 2 * np.pi, max(24, int(r)), endpoint=False)
            disc = np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)])
            _blend_poly(img, _fixed(disc), color, alpha)
            cv2.circle(img, center, int(round(r * _SCALE)), color,
                       1 if reg.name not in hl else thick + 1, cv2.LINE_AA, _SHIFT)
            extent = int(2 * r)
        labels.append((reg.name, (float(c[0]), float(c[1])),
                       float(np.clip(extent / 60.0, 0.35, 0.6))))

    # Walls after the regions: a region's part inside a wall is unreachable, so the drawing
    # shows only the part a robot can be in (Maze2d-large's regions reach 0.2 into walls).
    for cx, cy, hx, hy in sch.walls:
        p0, p1 = _rect_px(sch, cx, cy, hx, hy, size)
        cv2.rectangle(img, p0, p1, WALL_COLOR, thickness=-1)
    for name, center, scale in labels:
        put_label(img, name, center, scale=scale)

    line_w = max(1, round(size / 256))
    marker = max(3, round(size / 110))
    for k, (xy, color) in enumerate(_split_items(trajectories, sch)):
        col = color or TRAJECTORY_PALETTE[k % len(TRAJECTORY_PALETTE)]
        px = world_to_pixel(sch, xy, size)
        if len(px) >= 2:
            cv2.polylines(img, [_fixed(px).reshape(-1, 1, 2)], False, col, line_w, cv2.LINE_AA,
                          _SHIFT)
        if len(px) >= 1:
            s, e = _fixed(px[0]), _fixed(px[-1])
            cv2.circle(img, (int(s[0]), int(s[1])), int(marker * _SCALE), col, line_w,
                       cv2.LINE_AA, _SHIFT)
            cv2.circle(img, (int(e[0]), int(e[1])), int(marker * _SCALE), col, -1, cv2.LINE_AA,
                       _SHIFT)

    for xy, color in _split_items(points, sch):
        for c in world_to_pixel(sch, xy, size):
            cv2.drawMarker(img, (round(c[0]), round(c[1])), color or (200, 0, 0),
                           cv2.MARKER_TILTED_CROSS, 2 * marker + 2, line_w + 1, cv2.LINE_AA)

    if title:
        img = np.concatenate([_title_strip(title, w), img], axis=0)
    return img


def _to_rgb(frame: np.ndarray) -> np.ndarray:
    f = np.asarray(frame)
    if f.dtype != np.uint8:
        raise ValueError(f"frames must be uint8, got {f.dtype}")
    if f.ndim == 2:
        return np.repeat(f[:, :, None], 3, axis=2)
    if f.ndim == 3 and f.shape[2] == 4:
        return f[:, :, :3]
    if f.ndim == 3 and f.shape[2] == 3:
        return f
    raise ValueError(f"frames must be (H, W) or (H, W, 3), got shape {f.shape}")


def compose(frames: Sequence[np.ndarray], *, height: int | None = None, gap: int = 4,
            gap_color: RGB = (255, 255, 255)) -> np.ndarray:
    """Frames side by side at one height (default: the first frame's), keeping aspect ratios."""
    if not frames:
        raise ValueError("compose needs at least one frame")
    rgb = [_to_rgb(f) for f in frames]
    h = int(height or rgb[0].shape[0])
    parts: list[np.ndarray] = []
    for k, f in enumerate(rgb):
        if f.shape[0] != h:
            w = max(1, round(f.shape[1] * h / f.shape[0]))
            interp = cv2.INTER_AREA if f.shape[0] > h else cv2.INTER_LINEAR
            f = cv2.resize(f, (w, h), interpolation=interp)
        if k and gap > 0:
            parts.append(np.full((h, gap, 3), gap_color, np.uint8))
        parts.append(f)
    return np.ascontiguousarray(np.concatenate(parts, axis=1))
