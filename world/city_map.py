"""The city map: landmark buildings (polygons with facades), clutter, bounds and a route.

Frame: ENU, metres (REP-103): x east, y north, yaw counter-clockwise from +x.
Footprints are stored counter-clockwise, so the outward normal of the edge a -> b is the
right-hand normal ``(dy, -dx) / |d|``. Every polygon edge is one facade segment
(a_ls, a_lf) of section 3.3.2.

Robots know this map (it is not ground truth); the world also places clutter that robots
do not know about but that the camera sees.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np


class MapError(ValueError):
    """A map that cannot be used; the message names the source and the problem."""


@dataclass(frozen=True)
class Appearance:
    """Procedural facade texture parameters (the renderer turns them into pixels)."""

    base_rgb: tuple[int, int, int]
    window_rgb: tuple[int, int, int]
    door_rgb: tuple[int, int, int]
    window_spacing_m: float = 3.0        # horizontal period of the window grid
    floor_height_m: float = 3.0          # vertical period of the window grid
    window_width_frac: float = 0.5       # window width / spacing
    window_height_frac: float = 0.5      # window height / floor height
    pattern: str = "grid"                # grid | bands | plain | columns
    band_rgb: tuple[int, int, int] = (90, 90, 90)  # second colour for bands/columns/roof trim

    PATTERNS = ("grid", "bands", "plain", "columns")


@dataclass(frozen=True)
class Building:
    id: int                              # landmark class index, 0..m-1
    name: str
    footprint: np.ndarray                # (K, 2) counter-clockwise, metres ENU
    height_m: float
    appearance: Appearance


@dataclass(frozen=True)
class Clutter:
    """Small non-landmark object the camera sees but the robots' map does not list."""

    kind: str                            # "tree" | "car"
    center: tuple[float, float]
    radius_m: float                      # trees: crown radius; cars: half length
    height_m: float
    yaw_rad: float = 0.0                 # cars only
    rgb: tuple[int, int, int] = (60, 120, 50)

    KINDS = ("tree", "car")


@dataclass(frozen=True)
class CityMap:
    name: str
    buildings: tuple[Building, ...]
    bounds: tuple[float, float, float, float]   # xmin, ymin, xmax, ymax [m]
    route: np.ndarray                            # (P, 2) waypoints of the formation route [m]
    clutter: tuple[Clutter, ...] = ()
    # Derived facade arrays, filled in __post_init__.
    facade_start: np.ndarray = field(init=False, repr=False)    # (F, 2) a_ls
    facade_end: np.ndarray = field(init=False, repr=False)      # (F, 2) a_lf
    facade_normal: np.ndarray = field(init=False, repr=False)   # (F, 2) outward unit normal
    facade_building: np.ndarray = field(init=False, repr=False)  # (F,) index into buildings
    facade_length: np.ndarray = field(init=False, repr=False)   # (F,) [m]

    def __post_init__(self) -> None:
        starts, ends, owners = [], [], []
        for index, building in enumerate(self.buildings):
            poly = np.asarray(building.footprint, dtype=float)
            starts.append(poly)
            ends.append(np.roll(poly, -1, axis=0))
            owners.append(np.full(len(poly), index, dtype=np.int64))
        start = np.concatenate(starts) if starts else np.zeros((0, 2))
        end = np.concatenate(ends) if ends else np.zeros((0, 2))
        delta = end - start
        length = np.hypot(delta[:, 0], delta[:, 1])
        normal = np.stack([delta[:, 1], -delta[:, 0]], axis=1) / np.maximum(length, 1e-12)[:, None]
        object.__setattr__(self, "facade_start", start)
        object.__setattr__(self, "facade_end", end)
        object.__setattr__(self, "facade_normal", normal)
        object.__setattr__(self, "facade_building", np.concatenate(owners) if owners else np.zeros(0, np.int64))
        object.__setattr__(self, "facade_length", length)

    # ---- identity -------------------------------------------------------------------------
    @property
    def n_landmarks(self) -> int:
        return len(self.buildings)

    @property
    def landmark_names(self) -> list[str]:
        return [b.name for b in self.buildings]

    @property
    def mean_building_size_m(self) -> float:
        """H of eq (14): mean of sqrt(footprint area)."""
        return float(np.mean([np.sqrt(polygon_area(b.footprint)) for b in self.buildings]))

    @property
    def map_id(self) -> str:
        """Content hash of the city's appearance (buildings, bounds, clutter); models are tied to it.

        Clutter is included because it changes what the camera sees (a classifier trained with one
        set of trees and cars is another model); the route is not, it only steers simulated robots.
        """
        payload = {
            "bounds": [round(v, 6) for v in self.bounds],
            "buildings": [
                [b.id, b.name, round(b.height_m, 6), np.round(b.footprint, 6).tolist(),
                 sorted(vars(b.appearance).items())]
                for b in self.buildings
            ],
            "clutter": [sorted(vars(c).items()) for c in self.clutter],
        }
        text = json.dumps(payload, sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # ---- free space -----------------------------------------------------------------------
    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        xmin, ymin, xmax, ymax = self.bounds
        return (p[..., 0] >= xmin) & (p[..., 0] <= xmax) & (p[..., 1] >= ymin) & (p[..., 1] <= ymax)

    def inside_building(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: point lies inside some building footprint (even-odd rule, vectorised)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(self.facade_start) == 0:
            return np.zeros(len(p), dtype=bool)
        a, b = self.facade_start, self.facade_end                       # (F, 2)
        px, py = p[:, 0:1], p[:, 1:2]                                   # (N, 1)
        crosses = (a[:, 1] > py) != (b[:, 1] > py)                      # (N, F)
        dy = np.where(b[:, 1] == a[:, 1], 1e-300, b[:, 1] - a[:, 1])
        x_at = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
        hit = crosses & (px < x_at)
        # Facades are contiguous per building: parity of crossings per building.
        offsets = np.flatnonzero(np.r_[True, np.diff(self.facade_building) != 0])
        counts = np.add.reduceat(hit.astype(np.int64), offsets, axis=1)
        return np.any(counts % 2 == 1, axis=1)

    def is_free(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return self.in_bounds(p) & ~self.inside_building(p)


def polygon_area(poly: np.ndarray) -> float:
    """Signed area (shoelace); positive for counter-clockwise polygons."""
    p = np.asarray(poly, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
