"""Regions and the labeler: named areas of the position space that make propositions true.

A region spec is plain JSON so users can define their own propositions (`label --regions`).
Regions must be disjoint: the closure's default `exclusive` assignments assume at most one
proposition holds at a step, and overlapping regions would silently break that.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

REGION_KINDS = ("box", "circle")
_REGION_FIELDS = {"name", "kind", "center", "half", "radius", "role"}
_SPEC_FIELDS = {"propositions", "regions", "position_dims", "schema"}
SPEC_SCHEMA = "doppler.regions/1"


@dataclass(frozen=True)
class Region:
    """One proposition's area: an axis-aligned box (half-widths) or a circle (radius)."""

    name: str
    kind: str
    center: tuple[float, float]
    half: tuple[float, float] | None = None
    radius: float | None = None

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask of the rows of ``xy`` (N, 2) inside the region (boundary included)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d = xy - np.asarray(self.center)
        if self.kind == "box":
            assert self.half is not None
            return (np.abs(d[:, 0]) <= self.half[0]) & (np.abs(d[:, 1]) <= self.half[1])
        assert self.radius is not None
        return np.einsum("ij,ij->i", d, d) <= self.radius**2

    def signed_margin(self, xy: np.ndarray) -> np.ndarray:
        """Positive inside, negative outside, in position units (smooth LTL semantics use it)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d = xy - np.asarray(self.center)
        if self.kind == "box":
            assert self.half is not None
            return np.min(np.asarray(self.half) - np.abs(d), axis=1)
        assert self.radius is not None
        return self.radius - np.linalg.norm(d, axis=1)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the region."""
        hx, hy = self.half if self.kind == "box" else (self.radius, self.radius)  # type: ignore[misc]
        return (self.center[0] - hx, self.center[0] + hx, self.center[1] - hy, self.center[1] + hy)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "kind": self.kind, "center": list(self.center)}
        if self.kind == "box":
            d["half"] = list(self.half or ())
        else:
            d["radius"] = self.radius
        return d


def _overlap(a: Region, b: Region) -> bool:
    ax0, ax1, ay0, ay1 = a.bounds()
    bx0, bx1, by0, by1 = b.bounds()
    # Touching (zero-area contact) is allowed: no state is in both interiors, and the D4RL
    # maze2d-large squares p3 and p4 share a corner (inside a wall).
    if ax1 <= bx0 or bx1 <= ax0 or ay1 <= by0 or by1 <= ay0:
        return False
    if a.kind == "circle" and b.kind == "circle":
        return float(np.hypot(*(np.subtract(a.center, b.center)))) < a.radius + b.radius  # type: ignore[operator]
    if a.kind == "box" and b.kind == "box":
        return True
    box, circ = (a, b) if a.kind == "box" else (b, a)
    # Distance from the circle's centre to the box, clamped per axis.
    c = np.asarray(circ.center)
    lo = np.asarray(box.center) - np.asarray(box.half)
    hi = np.asarray(box.center) + np.asarray(box.half)
    return float(np.linalg.norm(c - np.clip(c, lo, hi))) < circ.radius  # type: ignore[operator]


@dataclass(frozen=True)
class RegionSpec:
    """The labeler: propositions in order, one region each, and which obs dims hold the position."""

    regions: tuple[Region, ...]
    position_dims: tuple[int, int] = (0, 1)
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def propositions(self) -> list[str]:
        return [r.name for r in self.regions]

    def label(self, obs: np.ndarray) -> np.ndarray:
        """Truth assignments (T, P) uint8 for observations (T, obs_dim) or positions (T, 2)."""
        obs = np.asarray(obs)
        xy = obs[..., list(self.position_dims)] if obs.shape[-1] != 2 else obs
        xy = xy.reshape(-1, 2)
        out = np.zeros((xy.shape[0], len(self.regions)), dtype=np.uint8)
        for j, r in enumerate(self.regions):
            out[:, j] = r.contains(xy)
        return out

    def margins(self, xy: np.ndarray) -> np.ndarray:
        """Signed margins (N, P) of positions to each region (positive inside)."""
        return np.stack([r.signed_margin(xy) for r in self.regions], axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SPEC_SCHEMA,
            "propositions": self.propositions,
            "position_dims": list(self.position_dims),
            "regions": [r.to_dict() for r in self.regions],
        }

    @classmethod
    def from_dict(cls, d: Any, *, source: str = "<regions>") -> RegionSpec:
        """Validate and build a spec; every problem is an InputError naming the field."""
        if not isinstance(d, dict):
            raise InputError("region spec must be a JSON object", path=source)
        unknown = set(d) - _SPEC_FIELDS
        if unknown:
            raise InputError(f"unknown field(s) {sorted(unknown)} in region spec", path=source)
        raw = d.get("regions")
        if not isinstance(raw, list) or not raw:
            raise InputError("field 'regions' must be a non-empty list", path=source)
        regions = [_region_from_dict(r, i, source) for i, r in enumerate(raw)]
        names = [r.name for r in regions]
        if len(set(names)) != len(names):
            raise InputError(f"duplicate region names in {names}", path=source)
        if "propositions" in d and list(d["propositions"]) != names:
            raise InputError(
                f"field 'propositions' {d['propositions']} does not match region names {names}",
                path=source,
            )
        for i in range(len(regions)):
            for j in range(i + 1, len(regions)):
                if _overlap(regions[i], regions[j]):
                    raise InputError(
                        f"regions '{regions[i].name}' and '{regions[j].name}' overlap "
                        "(regions must be disjoint: at most one proposition per step)",
                        path=source,
                    )
        dims = d.get("position_dims", [0, 1])
        ok = isinstance(dims, list) and len(dims) == 2 and all(isinstance(x, int) for x in dims)
        if not ok:
            raise InputError("field 'position_dims' must be a list of two ints", path=source)
        return cls(regions=tuple(regions), position_dims=(dims[0], dims[1]))

    @classmethod
    def load(cls, path: str | Path) -> RegionSpec:
        """Read a region spec JSON file."""
        try:
            d = json.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as e:
            raise InputError(f"cannot read region file ({e.strerror})", path=str(path)) from e
        except json.JSONDecodeError as e:
            raise InputError(f"invalid JSON: {e.msg}", path=str(path), line=e.lineno,
                             col=e.colno) from e
        return cls.from_dict(d, source=str(path))


def _region_from_dict(r: Any, i: int, source: str) -> Region:
    where = f"regions[{i}]"
    if not isinstance(r, dict):
        raise InputError(f"{where} must be an object", path=source)
    unknown = set(r) - _REGION_FIELDS
    if unknown:
        raise InputError(f"unknown field(s) {sorted(unknown)} in {where}", path=source)
    name = r.get("name")
    if not isinstance(name, str) or not name:
        raise InputError(f"{where}.name must be a non-empty string", path=source)
    kind = r.get("kind", "box" if "half" in r else "circle")
    if kind not in REGION_KINDS:
        raise InputError(f"{where}.kind must be one of {REGION_KINDS}, got {kind!r}", path=source)
    c = r.get("center")
    if not (isinstance(c, list | tuple) and len(c) == 2):
        raise InputError(f"{where}.center must be [x, y]", path=source)
    if kind == "box":
        h = r.get("half")
        if not (isinstance(h, list | tuple) and len(h) == 2 and min(h) > 0):
            raise InputError(f"{where}.half must be [hx, hy] with positive values", path=source)
        return Region(name, "box", (float(c[0]), float(c[1])), half=(float(h[0]), float(h[1])))
    rad = r.get("radius")
    if not (isinstance(rad, int | float) and rad > 0):
        raise InputError(f"{where}.radius must be a positive number", path=source)
    return Region(name, "circle", (float(c[0]), float(c[1])), radius=float(rad))


def boxes(names: list[str], centers: list[tuple[float, float]], half: float) -> RegionSpec:
    """Square regions of one half-width (the Maze2d layouts)."""
    return RegionSpec(
        tuple(Region(n, "box", (float(x), float(y)), half=(half, half)) for n, (x, y) in
              zip(names, centers, strict=True))
    )


def circles(names: list[str], centers: list[tuple[float, float]], radii: list[float]) -> RegionSpec:
    """Circular regions (PushT, quadruped rooms)."""
    return RegionSpec(
        tuple(Region(n, "circle", (float(x), float(y)), radius=float(r)) for n, (x, y), r in
              zip(names, centers, radii, strict=True))
    )
