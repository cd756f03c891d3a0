"""The city map: buildings (polygons with facades), the landmark classes among them, clutter,
bounds and a route.

Frame: ENU, metres (REP-103): x east, y north, yaw counter-clockwise from +x.
Footprints are stored counter-clockwise, so the outward normal of the edge a -> b is the
right-hand normal ``(dy, -dx) / |d|``. Every polygon edge is one facade segment
(a_ls, a_lf) of section 3.3.2.

Landmarks: `landmark_ids` lists the building indices that are the classifier's classes, in class
order (None: every building, class == building index). Every other building is a non-landmark
occluder: it blocks rays and its views are the "none" class. `facade_landmark` maps each facade
to its landmark class or -1; the camera's labels and the measurement model use it.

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


_DENSE_MAX_FACADES = 2048  # inside_building: dense even-odd test up to this many facades
_DENSE_ELEMENTS = 1 << 21  # (points x facades) pairs per dense chunk (~16 MiB of float64)


# The label of a view whose optical axis hits no landmark building (within range): "none".
NONE_LABEL = -1


@dataclass(frozen=True)
class Appearance:
    """Procedural facade texture parameters (the renderer turns them into pixels)."""

    base_rgb: tuple[int, int, int]
    window_rgb: tuple[int, int, int]
    door_rgb: tuple[int, int, int]
    window_spacing_m: float = 3.0  # horizontal period of the window grid
    floor_height_m: float = 3.0  # vertical period of the window grid
    window_width_frac: float = 0.5  # window width / spacing
    window_height_frac: float = 0.5  # window height / floor height
    pattern: str = "grid"  # grid | bands | plain | columns
    band_rgb: tuple[int, int, int] = (90, 90, 90)  # second colour for bands/columns/roof trim

    PATTERNS = ("grid", "bands", "plain", "columns")


@dataclass(frozen=True)
class Building:
    id: int  # building index, 0..B-1 (== landmark class if all are landmarks)
    name: str
    footprint: np.ndarray  # (K, 2) counter-clockwise, metres ENU
    height_m: float
    appearance: Appearance


@dataclass(frozen=True)
class Clutter:
    """Small non-landmark object the camera sees but the robots' map does not list."""

    kind: str  # "tree" | "car"
    center: tuple[float, float]
    radius_m: float  # trees: crown radius; cars: half length
    height_m: float
    yaw_rad: float = 0.0  # cars only
    rgb: tuple[int, int, int] = (60, 120, 50)

    KINDS = ("tree", "car")


@dataclass(frozen=True)
class CityMap:
    name: str
    buildings: tuple[Building, ...]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]
    route: np.ndarray  # (P, 2) waypoints of the formation route [m]
    clutter: tuple[Clutter, ...] = ()
    # building indices of the classes, in class order; None = all
    landmark_ids: tuple[int, ...] | None = None
    # JSON-safe (e.g. the import summary)
    metadata: dict = field(default_factory=dict, compare=False)
    # Derived facade arrays, filled in __post_init__.
    facade_start: np.ndarray = field(init=False, repr=False)  # (F, 2) a_ls
    facade_end: np.ndarray = field(init=False, repr=False)  # (F, 2) a_lf
    facade_normal: np.ndarray = field(init=False, repr=False)  # (F, 2) outward unit normal
    facade_building: np.ndarray = field(init=False, repr=False)  # (F,) index into buildings
    facade_length: np.ndarray = field(init=False, repr=False)  # (F,) [m]
    building_landmark: np.ndarray = field(init=False, repr=False)  # (B,) landmark class or -1
    facade_landmark: np.ndarray = field(init=False, repr=False)  # (F,) landmark class or -1
    _footprint_index: object = field(init=False, repr=False, compare=False, default=None)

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
        object.__setattr__(
            self, "facade_building", np.concatenate(owners) if owners else np.zeros(0, np.int64)
        )
        object.__setattr__(self, "facade_length", length)
        n = len(self.buildings)
        ids = None if self.landmark_ids is None else tuple(int(i) for i in self.landmark_ids)
        if ids == tuple(range(n)):
            ids = None  # every building, in order: the plain case
        object.__setattr__(self, "landmark_ids", ids)
        classes = np.arange(n, dtype=np.int64)
        if ids is not None:
            classes = np.full(n, -1, dtype=np.int64)
            valid = [i for i in ids if 0 <= i < n]
            classes[valid] = np.flatnonzero(np.isin(ids, valid))  # validate_city rejects bad ids
        object.__setattr__(self, "building_landmark", classes)
        object.__setattr__(self, "facade_landmark", classes[self.facade_building])

    # ---- identity -------------------------------------------------------------------------
    @property
    def landmark_buildings(self) -> tuple[int, ...]:
        """Building index of each landmark class, in class order."""
        return tuple(range(len(self.buildings))) if self.landmark_ids is None else self.landmark_ids

    @property
    def n_landmarks(self) -> int:
        return len(self.landmark_buildings)

    @property
    def landmark_names(self) -> list[str]:
        return [self.buildings[i].name for i in self.landmark_buildings]

    @property
    def mean_building_size_m(self) -> float:
        """H of eq (14): mean of sqrt(footprint area) over the landmarks."""
        return float(
            np.mean(
                [
                    np.sqrt(polygon_area(self.buildings[i].footprint))
                    for i in self.landmark_buildings
                ]
            )
        )

    @property
    def map_id(self) -> str:
        """Content hash of the city's appearance (buildings, bounds, clutter); models are tied to
        it.

        Clutter is included because it changes what the camera sees (a classifier trained with one
        set of trees and cars is another model); the route is not, it only steers simulated robots.
        """
        payload = {
            "bounds": [round(v, 6) for v in self.bounds],
            "buildings": [
                [
                    b.id,
                    b.name,
                    round(b.height_m, 6),
                    np.round(b.footprint, 6).tolist(),
                    sorted(vars(b.appearance).items()),
                ]
                for b in self.buildings
            ],
            "clutter": [sorted(vars(c).items()) for c in self.clutter],
        }
        if self.landmark_ids is not None:  # absent for all-landmark maps: ids unchanged
            payload["landmarks"] = list(self.landmark_ids)
        text = json.dumps(payload, sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # ---- free space -----------------------------------------------------------------------
    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        xmin, ymin, xmax, ymax = self.bounds
        return (p[..., 0] >= xmin) & (p[..., 0] <= xmax) & (p[..., 1] >= ymin) & (p[..., 1] <= ymax)

    def inside_building(
        self, points: np.ndarray, chunk: int = 65536, method: str = "auto"
    ) -> np.ndarray:
        """(N,) bool: point lies inside some building footprint (even-odd rule per building).

        Bounded memory either way. method "tree": an STRtree of footprint bounding boxes gives the
        (point, building) pairs whose boxes contain the point; only those pairs' facades are tested,
        `chunk` points at a time. "dense": every facade against points in chunks of at most
        _DENSE_ELEMENTS pairs (no shapely: an agent on a small map does not load it, issue 9's RSS
        budget). "auto": dense up to _DENSE_MAX_FACADES facades, else tree. Same answers (tested).
        """
        if method not in ("auto", "tree", "dense"):
            raise ValueError(f"method must be auto, tree or dense, got {method!r}")
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.zeros(len(p), dtype=bool)
        n_facades = len(self.facade_start)
        if n_facades == 0 or len(p) == 0:
            return out
        if method == "dense" or (method == "auto" and n_facades <= _DENSE_MAX_FACADES):
            return self._inside_dense(p, out)
        tree, first, count = self._footprint_tree()
        for lo in range(0, len(p), chunk):
            q = p[lo : lo + chunk]
            # here, not at module level: agents load maps but not shapely (RSS, issue 9)
            import shapely

            point_idx, building = tree.query(shapely.points(q))  # bbox pairs (K,), (K,)
            if len(point_idx) == 0:
                continue
            n_fac = count[building]
            pair = np.repeat(np.arange(len(point_idx)), n_fac)  # (E,) pair of each entry
            facade = first[building][pair] + (
                np.arange(len(pair)) - np.repeat(np.cumsum(n_fac) - n_fac, n_fac)
            )
            a, b = self.facade_start[facade], self.facade_end[facade]
            px, py = q[point_idx[pair], 0], q[point_idx[pair], 1]
            crosses = (a[:, 1] > py) != (b[:, 1] > py)
            dy = np.where(b[:, 1] == a[:, 1], 1e-300, b[:, 1] - a[:, 1])
            x_at = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
            hits = np.bincount(pair, weights=crosses & (px < x_at), minlength=len(point_idx))
            odd = (hits.astype(np.int64) % 2) == 1
            out[lo + point_idx[odd]] = True
        return out

    def _inside_dense(self, p: np.ndarray, out: np.ndarray) -> np.ndarray:
        """inside_building by the dense (points x facades) even-odd rule, in bounded chunks."""
        a, b = self.facade_start, self.facade_end
        dy = np.where(b[:, 1] == a[:, 1], 1e-300, b[:, 1] - a[:, 1])
        # first facade per building
        offsets = np.flatnonzero(np.r_[True, np.diff(self.facade_building) != 0])
        step = max(1, _DENSE_ELEMENTS // len(a))
        for lo in range(0, len(p), step):
            px, py = p[lo : lo + step, 0:1], p[lo : lo + step, 1:2]
            crosses = (a[:, 1] > py) != (b[:, 1] > py)
            hit = crosses & (px < a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy)
            out[lo : lo + step] = np.any(
                np.add.reduceat(hit.astype(np.int64), offsets, axis=1) % 2 == 1, axis=1
            )
        return out

    def _footprint_tree(self):
        """(STRtree of footprint bounding boxes, first facade (B,), facade count (B,)), built
        once."""
        if self._footprint_index is None:
            import shapely

            boxes = [
                shapely.box(*np.min(b.footprint, axis=0), *np.max(b.footprint, axis=0))
                for b in self.buildings
            ]
            count = np.array([len(b.footprint) for b in self.buildings], dtype=np.int64)
            first = np.cumsum(count) - count
            object.__setattr__(self, "_footprint_index", (shapely.STRtree(boxes), first, count))
        return self._footprint_index

    def is_free(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return self.in_bounds(p) & ~self.inside_building(p)


def polygon_area(poly: np.ndarray) -> float:
    """Signed area (shoelace); positive for counter-clockwise polygons."""
    p = np.asarray(poly, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
