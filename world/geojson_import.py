"""Import building footprints from RFC 7946 GeoJSON (e.g. an OpenStreetMap export) as a CityMap.

Input: a FeatureCollection in WGS84 longitude/latitude degrees. Real OSM data has defects; the
importer repairs what it can, drops what it cannot use (each with a counted reason, see
`ImportReport`), and fails only when the file is not GeoJSON, is in another coordinate system
(a coordinate outside lon/lat range), is too large for the memory budget, or has no usable
building left.

- Frame: local ENU tangent plane at the origin (pymap3d `geodetic2enu` on the WGS84 ellipsoid,
  height 0, the up component dropped). Origin: `origin_lonlat`, or the area-weighted centroid of
  all outer rings.
- Geometry (shapely, in metres): an invalid ring (bow-tie, self-touching) is repaired with
  `make_valid`; a MultiPolygon, or a repair that splits a ring, gives one building per part;
  holes (courtyards) are filled -- the map model is one outer wall per building, and a courtyard
  is not reachable from the street -- and counted; vertices closer than 1 cm are merged; rings
  are made counter-clockwise. Dropped: features without polygon geometry, malformed coordinate
  lists, parts with fewer than 3 distinct vertices, slivers (area < 0.5 m^2 or mean width
  2 A / P < 0.5 m), parts still not simple after repair, and duplicates (a part >= 90 % covered
  by an earlier kept part).
- Name: property "name"; else "<building>_<id>" when "building" is a type such as "church";
  else "building_<id>", with <id> the feature id ("id", "@id") or its index. Repeated names
  get a suffix "_2", "_3", ...
- Height: property "height" ("12", "12 m", "12.5;14" -> first number), else "building:levels"
  * 3 m, else `default_height_m`; an unreadable tag falls back to the next source and is counted.
- Landmarks: `landmarks` (a count) or `landmark_ids` (feature ids or names) choose the classes;
  see `choose_landmarks`. Default: every building if there are at most DEFAULT_LANDMARKS, else
  DEFAULT_LANDMARKS chosen. Landmarks get a distinct random appearance (seeded by a hash of the
  feature id); every other building a plain look-alike one (`world.textures.occluder_appearance`).
- Route: `world.route_planner.plan_route` in a district: `area` (xmin, ymin, xmax, ymax in ENU
  metres), or a square of side `route_length_m` / 4 around the median building centroid, or the
  whole map when it is at most AUTO_DISTRICT_MAX_M across (else a AUTO_DISTRICT_M square). Goals
  are the landmarks in the district.
- Crop: `crop` (xmin, ymin, xmax, ymax in ENU metres of the origin above) keeps only buildings
  whose centroid is inside (a district of a big extract: the robots' map, and so the particle
  filter's search space, is then the district).
- Bounds: footprint bounding box + `margin_m`.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pymap3d
import shapely

from world.city_map import Appearance, Building, CityMap, MapError
from world.config import CameraConfig, WorldConfig
from world.map_validation import MIN_AREA_M2, fail, read_json, validate_city
from world.route_planner import plan_route
from world.textures import occluder_appearance

METRES_PER_LEVEL = 3.0
MIN_MEAN_WIDTH_M = 0.5  # 2 * area / perimeter below this: a sliver
MERGE_VERTICES_M = 0.01  # vertices closer than this are one vertex
DUPLICATE_COVER = 0.9  # a part this much inside an earlier part is a duplicate
DEFAULT_LANDMARKS = 30
AUTO_DISTRICT_MAX_M = 1800.0  # maps at most this wide get a route over the whole map
AUTO_DISTRICT_M = 1000.0  # else the route covers a square district of this side
MAX_FILE_BYTES = 300_000_000  # JSON parsing takes ~10x the file size in memory
MAX_BUILDINGS = 200_000  # memory budget of the import (~2 GB at ~30 vertices each)
MAX_VERTICES = 6_000_000


@dataclass
class ImportReport:
    """What the importer kept, repaired and dropped (also stored in the map's metadata)."""

    source: str
    n_features: int = 0
    n_buildings: int = 0  # buildings in the map (after splitting and dropping)
    n_repaired: int = 0  # features whose geometry make_valid repaired
    n_parts_split: int = 0  # extra buildings from MultiPolygons / split repairs
    n_holes_filled: int = 0  # inner rings (courtyards) filled in
    dropped: dict = field(default_factory=dict)  # reason -> count (features or parts)
    notes: dict = field(default_factory=dict)  # e.g. unreadable height tags -> count
    origin_lonlat: tuple[float, float] = (0.0, 0.0)
    extent_m: tuple[float, float] = (0.0, 0.0)
    n_landmarks: int = 0
    landmarks: list = field(default_factory=list)  # names, in class order
    route_area_m: tuple = ()  # (xmin, ymin, xmax, ymax) of the route district
    route_length_m: float = 0.0
    landmarks_near_route: int = 0  # landmarks within the camera's range of the route
    route_gap_m: float = 0.0  # longest stretch of route with no landmark within that range

    # Backward-compatible counters of the first importer.
    @property
    def n_skipped(self) -> int:
        return int(self.dropped.get(DROP_NOT_POLYGON, 0))

    @property
    def n_holes_dropped(self) -> int:
        return self.n_holes_filled

    def drop(self, reason: str, count: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + count

    def note(self, what: str, count: int = 1) -> None:
        self.notes[what] = self.notes.get(what, 0) + count

    def to_dict(self) -> dict:
        out = asdict(self)
        out["source"] = Path(self.source).name  # not the importing machine's path
        out["origin_lonlat"] = list(self.origin_lonlat)
        out["extent_m"] = [round(v, 1) for v in self.extent_m]
        out["route_area_m"] = [round(v, 1) for v in self.route_area_m]
        out["route_length_m"] = round(self.route_length_m, 1)
        out["route_gap_m"] = round(self.route_gap_m, 1)
        return out

    def table(self) -> str:
        """Plain-text summary table (what `swarm map import` prints)."""
        rows = [
            ("features read", self.n_features),
            ("buildings kept", self.n_buildings),
            ("  repaired (make_valid)", self.n_repaired),
            ("  extra parts split off", self.n_parts_split),
            ("  holes filled", self.n_holes_filled),
        ]
        rows += [(f"dropped: {reason}", count) for reason, count in sorted(self.dropped.items())]
        rows += [(f"note: {what}", count) for what, count in sorted(self.notes.items())]
        rows += [
            ("extent [m]", f"{self.extent_m[0]:.0f} x {self.extent_m[1]:.0f}"),
            ("origin lon, lat [deg]", f"{self.origin_lonlat[0]:.6f}, {self.origin_lonlat[1]:.6f}"),
            ("route district [m]", ", ".join(f"{v:.0f}" for v in self.route_area_m)),
            ("route length [m]", f"{self.route_length_m:.0f}"),
            ("landmarks", self.n_landmarks),
            (f"  within {CameraConfig().range_m:g} m of the route", self.landmarks_near_route),
            ("  longest stretch of route with none in range [m]", f"{self.route_gap_m:.0f}"),
        ]
        width = max(len(name) for name, _ in rows)
        lines = [f"{name:<{width}}  {value}" for name, value in rows]
        shown = ", ".join(self.landmarks[:12]) + (", ..." if len(self.landmarks) > 12 else "")
        lines.append(f"{'':<{width}}  {shown}")
        return "\n".join(lines)


DROP_NOT_FEATURE = "not a GeoJSON Feature"
DROP_NOT_POLYGON = "no Polygon/MultiPolygon geometry"
DROP_MALFORMED = "malformed coordinates"
DROP_DEGENERATE = "degenerate (< 3 distinct vertices)"
DROP_SLIVER_AREA = f"sliver (area < {MIN_AREA_M2:g} m^2)"
DROP_SLIVER_WIDTH = f"sliver (mean width < {MIN_MEAN_WIDTH_M:g} m)"
DROP_UNREPAIRABLE = "not repairable to a simple polygon"
DROP_DUPLICATE = f"duplicate (>= {DUPLICATE_COVER:.0%} inside an earlier building)"
DROP_OUTSIDE_CROP = "centroid outside --crop"


# ---- geodesy ---------------------------------------------------------------------------------
def lonlat_to_enu(lonlat_deg: np.ndarray, origin_lonlat: tuple[float, float]) -> np.ndarray:
    """(..., 2) lon/lat degrees -> (..., 2) east/north metres in the tangent plane at the origin."""
    lonlat = np.asarray(lonlat_deg, dtype=float)
    east, north, _ = pymap3d.geodetic2enu(
        lonlat[..., 1], lonlat[..., 0], 0.0, origin_lonlat[1], origin_lonlat[0], 0.0
    )
    return np.stack([np.asarray(east, dtype=float), np.asarray(north, dtype=float)], axis=-1)


# ---- parsing ---------------------------------------------------------------------------------
def _ring(raw: object) -> np.ndarray | None:
    """(K, 2) lon/lat of one ring, or None if it is not a list of numeric positions."""
    if not isinstance(raw, list):
        return None
    try:
        ring = np.array(raw)  # fast path: one C call per ring
    except (ValueError, TypeError):  # ragged positions
        return None
    if ring.dtype.kind not in "if" or ring.ndim != 2 or not 2 <= ring.shape[1] <= 3:
        return None  # strings, nested lists, bools
    return ring[:, :2].astype(float)


def _polygon_rings(coords: object) -> list[np.ndarray] | None:
    if not isinstance(coords, list) or not coords:
        return None
    rings = [_ring(r) for r in coords]
    return None if any(r is None for r in rings) else rings


def _check_lonlat(ring: np.ndarray, source: str, what: str) -> None:
    bad_lon = ~(np.abs(ring[:, 0]) <= 180.0)
    bad_lat = ~(np.abs(ring[:, 1]) <= 90.0)
    hint = " (GeoJSON must be WGS84 lon/lat degrees; is the file in a projected CRS?)"
    if np.any(bad_lon):
        raise fail(
            source, f"{what}: longitude {ring[np.argmax(bad_lon), 0]:g} outside [-180, 180]{hint}"
        )
    if np.any(bad_lat):
        raise fail(
            source, f"{what}: latitude {ring[np.argmax(bad_lat), 1]:g} outside [-90, 90]{hint}"
        )


def _feature_id(feature: dict, props: dict, index: int) -> str:
    for value in (feature.get("id"), props.get("@id"), props.get("id")):
        if isinstance(value, (str, int)) and not isinstance(value, bool) and str(value):
            return str(value)
    return str(index)


_NUMBER = re.compile(
    r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|meters?|metres?)?\s*(?:;.*)?$", re.IGNORECASE
)


def _tag_number(props: dict, key: str) -> tuple[float | None, bool]:
    """(positive value or None, the tag was present but unreadable)."""
    value = props.get(key)
    if value is None:
        return None, False
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        number = float(value)
    else:
        match = _NUMBER.match(str(value))
        if not match:
            return None, True
        number = float(match.group(1).replace(",", "."))
    return (number, False) if math.isfinite(number) and 0 < number <= 1000 else (None, True)


def _height_m(props: dict, default_height_m: float, report: ImportReport) -> float:
    height, bad = _tag_number(props, "height")
    if bad:
        report.note("unreadable 'height' tag (used levels or default)")
    if height is not None:
        return height
    levels, bad = _tag_number(props, "building:levels")
    if bad:
        report.note("unreadable 'building:levels' tag (used default)")
    if levels is not None:
        return min(levels * METRES_PER_LEVEL, 1000.0)
    report.note(f"no height tag (default {default_height_m:g} m)")
    return default_height_m


def _name(props: dict, feature_id: str) -> str:
    name = props.get("name")
    if isinstance(name, str) and name.strip():
        return name.strip()
    kind = props.get("building")
    if isinstance(kind, str) and kind.strip() and kind.strip().lower() not in ("yes", "true"):
        return f"{kind.strip()}_{feature_id}"
    return f"building_{feature_id}"


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    taken = set(names)
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        if seen[name] == 1:
            out.append(name)
            continue
        k = seen[name]
        while f"{name}_{k}" in taken:
            k += 1
        seen[name] = k
        taken.add(f"{name}_{k}")
        out.append(f"{name}_{k}")
    return out


def appearance_from_id(feature_id: str) -> Appearance:
    """Deterministic random facade look for one landmark, seeded by a hash of its id."""
    seed = int.from_bytes(hashlib.sha256(f"swarm-map:{feature_id}".encode()).digest()[:8], "little")
    rng = np.random.default_rng(seed)

    def hsv(h: float, s: float, v: float) -> tuple[int, int, int]:
        k = (np.array([5.0, 3.0, 1.0]) + h * 6.0) % 6.0
        rgb = v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
        return tuple(int(c) for c in np.rint(rgb * 255.0))

    hue = rng.uniform(0.0, 1.0)
    value = rng.uniform(0.35, 0.95)
    window_value = 0.2 if value > 0.6 else 0.9
    return Appearance(
        base_rgb=hsv(hue, rng.uniform(0.15, 0.8), value),
        window_rgb=hsv(rng.uniform(0.5, 0.7), rng.uniform(0.0, 0.3), window_value),
        door_rgb=hsv(rng.uniform(0.0, 1.0), rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.7)),
        window_spacing_m=float(np.round(rng.uniform(2.0, 5.0), 2)),
        floor_height_m=float(np.round(rng.uniform(2.8, 4.5), 2)),
        window_width_frac=float(np.round(rng.uniform(0.3, 0.75), 2)),
        window_height_frac=float(np.round(rng.uniform(0.3, 0.7), 2)),
        pattern=str(rng.choice(Appearance.PATTERNS)),
        band_rgb=hsv((hue + 0.5) % 1.0, rng.uniform(0.0, 0.5), rng.uniform(0.3, 0.9)),
    )


def _centroid_lonlat(rings: list[np.ndarray]) -> tuple[float, float]:
    """Area-weighted centroid of exterior rings (planar in lon * cos(lat), lat; city scale)."""
    points = np.concatenate(rings)
    reference = np.mean(points, axis=0)  # shoelace on small numbers
    scale = np.array([math.cos(math.radians(reference[1])), 1.0])
    sizes = np.array([len(r) for r in rings])
    starts = np.cumsum(sizes) - sizes
    p = (points - reference) * scale
    following = np.arange(len(p)) + 1
    following[starts + sizes - 1] = starts  # wrap within each ring
    q = p[following]
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    ring_cross = np.add.reduceat(cross, starts)
    sign = np.where(ring_cross >= 0, 1.0, -1.0)  # clockwise rings count positive
    weight = np.repeat(sign, sizes)
    total_area = float(np.sum(0.5 * ring_cross * sign))
    if total_area == 0.0:
        return float(reference[0]), float(reference[1])
    moment = np.sum(((p + q) * (cross * weight)[:, None]), axis=0) / 6.0
    centre = moment / total_area / scale + reference
    return float(centre[0]), float(centre[1])


# ---- geometry --------------------------------------------------------------------------------
def _polygonal_parts(geometry) -> list:
    """Polygons of a (repaired) shapely geometry; lines and points of a repair are left out."""
    if isinstance(geometry, shapely.Polygon):
        return [] if geometry.is_empty else [geometry]
    if isinstance(geometry, (shapely.MultiPolygon, shapely.GeometryCollection)):
        return [p for g in geometry.geoms for p in _polygonal_parts(g)]
    return []


def clean_parts(rings_enu: list[np.ndarray], report: ImportReport) -> list[np.ndarray]:
    """Simple counter-clockwise (K, 2) footprints [m] from one polygon's rings (outer, holes...)."""
    shell, holes = rings_enu[0], [h for h in rings_enu[1:] if len(h) >= 4]
    if len(shell) < 3:
        report.drop(DROP_DEGENERATE)
        return []
    polygon = shapely.Polygon(shell, holes)
    if polygon.area <= 0.0 and polygon.is_valid:
        report.drop(DROP_DEGENERATE)
        return []
    parts = [polygon]
    if not polygon.is_valid:
        parts = _polygonal_parts(shapely.make_valid(polygon))
        report.n_repaired += 1
        if not parts:
            report.drop(DROP_DEGENERATE)
            return []
    out = []
    for part in parts:
        if part.interiors:
            report.n_holes_filled += len(part.interiors)
            part = shapely.Polygon(part.exterior)
        part = shapely.remove_repeated_points(part, MERGE_VERTICES_M)
        if part.is_empty or len(part.exterior.coords) < 4:
            report.drop(DROP_DEGENERATE)
            continue
        area_m2 = part.area
        if area_m2 < MIN_AREA_M2:
            report.drop(DROP_SLIVER_AREA)
            continue
        if 2.0 * area_m2 / part.length < MIN_MEAN_WIDTH_M:
            report.drop(DROP_SLIVER_WIDTH)
            continue
        ring = np.asarray(part.exterior.coords, dtype=float)[:-1]
        if not shapely.is_simple(shapely.linearrings(ring)):
            report.drop(DROP_UNREPAIRABLE)
            continue
        if not part.exterior.is_ccw:
            ring = ring[::-1].copy()
        out.append(ring)
    return out


def _polygons(footprints: list[np.ndarray]) -> np.ndarray:
    """(n,) shapely Polygons of (K_i, 2) rings of different lengths (one vectorised call)."""
    sizes = [len(f) for f in footprints]
    return shapely.polygons(
        shapely.linearrings(
            np.concatenate(footprints), indices=np.repeat(np.arange(len(footprints)), sizes)
        )
    )


def drop_duplicates(footprints: list[np.ndarray], report: ImportReport) -> np.ndarray:
    """(n,) bool keep-mask: False for a footprint >= DUPLICATE_COVER inside an earlier kept one."""
    polygons = _polygons(footprints)
    areas = shapely.area(polygons)
    tree = shapely.STRtree(polygons)
    left, right = tree.query(polygons, predicate="intersects")
    pairs = left > right  # (later, earlier)
    later, earlier = left[pairs], right[pairs]
    keep = np.ones(len(footprints), dtype=bool)
    if len(later):
        overlap = shapely.area(shapely.intersection(polygons[later], polygons[earlier]))
        cover = overlap / np.maximum(np.minimum(areas[later], areas[earlier]), 1e-12)
        for j, i in zip(later[cover >= DUPLICATE_COVER], earlier[cover >= DUPLICATE_COVER]):
            if keep[i] and keep[j]:  # in index order: the later one goes
                keep[j] = False
    if np.any(~keep):
        report.drop(DROP_DUPLICATE, int(np.sum(~keep)))
    return keep


# ---- landmarks -------------------------------------------------------------------------------
DISTINCTIVE_TAGS = ("amenity", "tourism", "historic", "shop", "office")


def landmark_scores(
    props_list: list[dict], footprints: list[np.ndarray], heights_m: np.ndarray
) -> np.ndarray:
    """(B,) distinctiveness: named (+2), tagged (+1: a building type or an amenity/tourism/... tag),
    height and footprint area as percentile ranks (+0..1 each)."""
    named = np.array(
        [isinstance(p.get("name"), str) and bool(p["name"].strip()) for p in props_list], float
    )
    tagged = np.array(
        [
            (str(p.get("building", "yes")).lower() not in ("yes", "true"))
            or any(k in p for k in DISTINCTIVE_TAGS)
            for p in props_list
        ],
        float,
    )
    area = shapely.area(_polygons(footprints))

    def rank(v: np.ndarray) -> np.ndarray:  # percentile rank, ties share their mean rank
        ordered = np.sort(v)
        low, high = np.searchsorted(ordered, v, "left"), np.searchsorted(ordered, v, "right") - 1
        return 0.5 * (low + high) / max(len(v) - 1, 1)

    return 2.0 * named + tagged + rank(np.asarray(heights_m, float)) + rank(area)


def choose_landmarks(
    scores: np.ndarray,
    centroids: np.ndarray,
    n: int,
    candidates: np.ndarray,
    min_area_ok: np.ndarray,
) -> list[int]:
    """Greedy choice of `n` distinctive buildings spread over the candidates' extent.

    Each step takes the candidate maximising score * min(1, d / spacing), with d its distance to
    the nearest chosen landmark and spacing = sqrt(extent area / n): a high score wins unless it
    stands next to a landmark already chosen. Deterministic (ties: lowest index). Returned sorted.
    """
    pool = np.flatnonzero(candidates & min_area_ok)
    if len(pool) < n:
        pool = np.flatnonzero(candidates)
    n = min(n, len(pool))
    if n == 0:
        return []
    xy = centroids[pool]
    extent = np.ptp(xy, axis=0)
    spacing_m = max(math.sqrt(max(extent[0], 1.0) * max(extent[1], 1.0) / n), 1.0)
    nearest_m = np.full(len(pool), np.inf)
    chosen: list[int] = []
    available = np.ones(len(pool), dtype=bool)
    for _ in range(n):
        gain = np.where(
            available, (scores[pool] + 1e-3) * np.minimum(1.0, nearest_m / spacing_m), -np.inf
        )
        k = int(np.argmax(gain))
        chosen.append(int(pool[k]))
        available[k] = False
        nearest_m = np.minimum(nearest_m, np.hypot(*(xy - xy[k]).T))
    return sorted(chosen)


def landmark_coverage(
    footprints: list[np.ndarray], chosen: list[int], route: np.ndarray, step_m: float = 2.0
) -> tuple[int, float]:
    """How the chosen landmarks cover the closed route: how many come within the camera's range
    of it, and the longest stretch of route [m] along which none is within that range (a robot
    driving only that stretch has nothing to identify; the whole loop if no landmark is near)."""
    loop = np.vstack([route, route[:1]])
    legs = np.diff(loop, axis=0)
    leg_m = np.hypot(*legs.T)
    total_m = float(leg_m.sum())
    if not chosen or total_m == 0.0:
        return 0, total_m
    # points every <= step_m along the loop (each leg split evenly, its end left to the next leg)
    counts = np.maximum(np.ceil(leg_m / step_m).astype(int), 1)
    fractions = [np.arange(c) / c for c in counts]
    starts_m = np.cumsum(leg_m) - leg_m
    points = np.concatenate([loop[i] + legs[i] * f[:, None] for i, f in enumerate(fractions)])
    arc_m = np.concatenate([starts_m[i] + leg_m[i] * f for i, f in enumerate(fractions)])
    polygons = _polygons([footprints[k] for k in chosen])
    range_m = CameraConfig().range_m
    # (points, landmarks): the landmark is within the camera's range of the route point
    near = shapely.distance(polygons[None, :], shapely.points(points)[:, None]) <= range_m
    n_near = int(np.sum(near.any(axis=0)))
    seen_m = arc_m[near.any(axis=1)]
    if len(seen_m) == 0:
        return n_near, total_m
    # longest stretch between consecutive points with a landmark in range (round the loop), less
    # the sampling step: 0 when every point has one
    between_m = np.diff(np.append(seen_m, seen_m[0] + total_m))
    return n_near, float(max(between_m.max() - step_m, 0.0))


def route_m_per_run(steps: int) -> float:
    """Route a run of `steps` world steps drives with the default formation: the formation
    centre's cruise speed in the drive phases only (it stops in the look phases)."""
    world = WorldConfig()
    formation = world.formation
    return steps * world.time_step_s * formation.speed_mps * (1.0 - formation.look_fraction)


# ---- import ----------------------------------------------------------------------------------
def city_from_geojson(data: object, source: str, **options) -> CityMap:
    return city_and_report_from_geojson(data, source, **options)[0]


def _district(centroids: np.ndarray, bounds: tuple, area, route_length_m, source: str) -> tuple:
    xmin, ymin, xmax, ymax = bounds
    if area is not None:
        ax0, ay0, ax1, ay1 = (float(v) for v in area)
        if not (all(math.isfinite(v) for v in area) and ax0 < ax1 and ay0 < ay1):
            raise fail(
                source,
                f"--area {list(area)} must be xmin,ymin,xmax,ymax with xmin < xmax, ymin < ymax",
            )
        box = (max(ax0, xmin), max(ay0, ymin), min(ax1, xmax), min(ay1, ymax))
        if not (box[0] < box[2] and box[1] < box[3]):
            raise fail(
                source,
                f"--area {list(area)} does not overlap the map bounds "
                f"{[round(v, 1) for v in bounds]}",
            )
        return box
    if route_length_m is None and max(xmax - xmin, ymax - ymin) <= AUTO_DISTRICT_MAX_M:
        return tuple(bounds)
    side = AUTO_DISTRICT_M if route_length_m is None else float(route_length_m) / 4.0
    if not (math.isfinite(side) and side > 0):
        raise fail(source, f"--route-length-m must be a positive number, got {route_length_m!r}")
    width, height = xmax - xmin, ymax - ymin
    if route_length_m is not None and side > max(width, height):
        raise fail(
            source,
            f"--route-length-m {route_length_m:g} asks for a district of side {side:.0f} m "
            f"(L / 4), wider than the whole map ({width:.0f} x {height:.0f} m): at most "
            f"{4.0 * max(width, height):.0f}, or leave it out for a route over the whole map",
        )
    cx, cy = np.median(centroids, axis=0)
    half = side / 2.0
    cx = min(max(cx, xmin + half), xmax - half) if width > side else 0.5 * (xmin + xmax)
    cy = min(max(cy, ymin + half), ymax - half) if height > side else 0.5 * (ymin + ymax)
    return (max(xmin, cx - half), max(ymin, cy - half), min(xmax, cx + half), min(ymax, cy + half))


def city_and_report_from_geojson(
    data: object,
    source: str,
    *,
    origin_lonlat=None,
    name: str | None = None,
    default_height_m: float = 10.0,
    margin_m: float = 20.0,
    clearance_m: float = 8.0,
    landmarks: int | None = None,
    landmark_ids: list[str] | None = None,
    area: tuple[float, float, float, float] | None = None,
    route_length_m: float | None = None,
    crop: tuple[float, float, float, float] | None = None,
) -> tuple[CityMap, ImportReport]:
    """The CityMap of a parsed GeoJSON document and what was repaired / dropped (module
    docstring)."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise fail(
            source, 'GeoJSON must be a FeatureCollection (top-level "type": "FeatureCollection")'
        )
    features = data.get("features")
    if not isinstance(features, list):
        raise fail(source, "FeatureCollection has no 'features' list")
    if landmarks is not None and landmarks < 1:
        raise fail(source, f"--landmarks must be >= 1, got {landmarks}")
    report = ImportReport(source=source, n_features=len(features))

    # 1. Parse: polygon rings in lon/lat per feature (malformed features are dropped).
    parsed = []  # (feature id, props, [rings per polygon])
    n_vertices = 0
    for index, feature in enumerate(features):
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            report.drop(DROP_NOT_FEATURE)
            continue
        geometry = feature.get("geometry")
        props = feature.get("properties")
        props = props if isinstance(props, dict) else {}
        gtype = geometry.get("type") if isinstance(geometry, dict) else None
        coords = geometry.get("coordinates") if isinstance(geometry, dict) else None
        if gtype == "Polygon":
            polygons = [_polygon_rings(coords)]
        elif gtype == "MultiPolygon" and isinstance(coords, list) and coords:
            polygons = [_polygon_rings(c) for c in coords]
        elif gtype == "MultiPolygon":
            polygons = [None]
        else:
            report.drop(DROP_NOT_POLYGON)
            continue
        if any(p is None for p in polygons) or any(len(r) == 0 for p in polygons for r in p):
            report.drop(DROP_MALFORMED)
            continue
        for rings in polygons:
            for ring in rings:
                _check_lonlat(ring, source, f"feature {index}")
                n_vertices += len(ring)
        parsed.append((_feature_id(feature, props, index), props, polygons))
        if len(parsed) > MAX_BUILDINGS or n_vertices > MAX_VERTICES:
            raise fail(
                source,
                f"too large for the memory budget: more than {MAX_BUILDINGS} buildings "
                f"or {MAX_VERTICES} vertices; import a smaller extract",
            )
    if not parsed:
        raise fail(
            source,
            f"no usable building: no Polygon or MultiPolygon features ({_dropped_text(report)})",
        )
    outers = [rings[0] for _, _, polygons in parsed for rings in polygons]
    if np.ptp(np.concatenate(outers)[:, 0]) > 180.0:
        raise fail(
            source,
            "footprints span more than 180 degrees of longitude (antimeridian not supported)",
        )
    if origin_lonlat is None:
        origin_lonlat = _centroid_lonlat(outers)
    else:
        lon0, lat0 = (float(v) for v in origin_lonlat)
        if not (math.isfinite(lon0) and -180.0 <= lon0 <= 180.0):
            raise fail(source, f"origin longitude {lon0:g} outside [-180, 180]")
        if not (math.isfinite(lat0) and -90.0 <= lat0 <= 90.0):
            raise fail(source, f"origin latitude {lat0:g} outside [-90, 90]")
        origin_lonlat = (lon0, lat0)
    report.origin_lonlat = (float(origin_lonlat[0]), float(origin_lonlat[1]))

    # 2. Project every vertex at once, then repair / split / drop per polygon (metres).
    all_rings = [ring for _, _, polygons in parsed for rings in polygons for ring in rings]
    sizes = np.array([len(r) for r in all_rings])
    enu = np.split(lonlat_to_enu(np.concatenate(all_rings), origin_lonlat), np.cumsum(sizes)[:-1])
    footprints, owners = [], []  # per part: (K, 2), index into parsed
    cursor = 0
    for k, (_, _, polygons) in enumerate(parsed):
        parts = []
        for rings in polygons:
            try:
                parts += clean_parts(enu[cursor : cursor + len(rings)], report)
            except (ValueError, shapely.errors.GEOSException):  # geometry GEOS cannot build
                report.drop(DROP_UNREPAIRABLE)
            cursor += len(rings)
        report.n_parts_split += max(len(parts) - 1, 0)
        footprints += parts
        owners += [k] * len(parts)
    if not footprints:
        raise fail(source, f"no usable building left ({_dropped_text(report)})")
    keep = drop_duplicates(footprints, report)
    if crop is not None:  # keep one district of a big extract
        x0, y0, x1, y1 = (float(v) for v in crop)
        if not (all(math.isfinite(v) for v in (x0, y0, x1, y1)) and x0 < x1 and y0 < y1):
            raise fail(
                source,
                f"--crop {list(crop)} must be xmin,ymin,xmax,ymax with xmin < xmax, ymin < ymax",
            )
        middle = shapely.get_coordinates(shapely.centroid(_polygons(footprints)))
        inside = (
            (middle[:, 0] >= x0)
            & (middle[:, 0] <= x1)
            & (middle[:, 1] >= y0)
            & (middle[:, 1] <= y1)
        )
        if np.any(keep & ~inside):
            report.drop(DROP_OUTSIDE_CROP, int(np.sum(keep & ~inside)))
        keep &= inside
        if not np.any(keep):
            raise fail(source, f"no building has its centroid inside --crop {list(crop)}")
    footprints = [f for f, ok in zip(footprints, keep) if ok]
    owners = [o for o, ok in zip(owners, keep) if ok]

    # 3. Names, heights, landmarks, appearance.
    part_number = np.zeros(len(parsed), dtype=int)
    base_names = []
    for owner in owners:
        part_number[owner] += 1
        fid, props, _ = parsed[owner]
        base_names.append(
            _name(props, fid) + ("" if part_number[owner] == 1 else f" (part {part_number[owner]})")
        )
    names = _unique(base_names)
    heights = np.array([_height_m(parsed[o][1], default_height_m, report) for o in owners])
    points = np.concatenate(footprints)
    lo, hi = points.min(axis=0) - margin_m, points.max(axis=0) + margin_m
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    report.extent_m = (float(hi[0] - lo[0] - 2 * margin_m), float(hi[1] - lo[1] - 2 * margin_m))
    centroids = np.array(shapely.get_coordinates(shapely.centroid(_polygons(footprints))))
    district = _district(centroids, bounds, area, route_length_m, source)
    in_district = (
        (centroids[:, 0] >= district[0])
        & (centroids[:, 0] <= district[2])
        & (centroids[:, 1] >= district[1])
        & (centroids[:, 1] <= district[3])
    )
    props_list = [parsed[o][1] for o in owners]
    if landmark_ids is not None:
        wanted = [str(v) for v in landmark_ids]
        lookup = {}
        for k, owner in enumerate(owners):
            lookup.setdefault(parsed[owner][0], k)
            lookup.setdefault(names[k], k)
        missing = [w for w in wanted if w not in lookup]
        if missing:
            raise fail(source, f"--landmark-ids: no kept building has id or name {missing[:5]}")
        chosen = sorted(set(lookup[w] for w in wanted))
    else:
        count = landmarks if landmarks is not None else min(DEFAULT_LANDMARKS, len(footprints))
        if landmarks is None and len(footprints) <= DEFAULT_LANDMARKS:
            chosen = list(range(len(footprints)))
        else:
            area_m2 = shapely.area(_polygons(footprints))
            chosen = choose_landmarks(
                landmark_scores(props_list, footprints, heights),
                centroids,
                count,
                in_district,
                area_m2 >= 50.0,
            )
            if len(chosen) < count:
                report.note(
                    f"only {len(chosen)} buildings in the route district for {count} landmarks"
                )
    is_landmark = np.zeros(len(footprints), dtype=bool)
    is_landmark[chosen] = True
    buildings = tuple(
        Building(
            id=k,
            name=names[k],
            footprint=footprints[k],
            height_m=float(heights[k]),
            appearance=(
                appearance_from_id(parsed[owners[k]][0])
                if is_landmark[k]
                else occluder_appearance(parsed[owners[k]][0])
            ),
        )
        for k in range(len(footprints))
    )
    report.n_buildings = len(buildings)
    report.n_landmarks = len(chosen)
    report.landmarks = [names[k] for k in chosen]

    # 4. Route through the district's free space, past the landmarks in it.
    goals = centroids[[k for k in chosen if in_district[k]]]
    try:
        route = plan_route(
            footprints,
            bounds,
            clearance_m=clearance_m,
            border_clearance_m=min(margin_m / 2.0, clearance_m / 2.0),
            area=district,
            goals=goals if len(goals) >= 2 else None,
        )
    except MapError as exc:
        raise fail(source, f"route planning failed: {exc}") from None
    report.route_area_m = tuple(float(v) for v in district)
    report.route_length_m = float(np.sum(np.hypot(*(np.roll(route, -1, axis=0) - route).T)))
    report.landmarks_near_route, report.route_gap_m = landmark_coverage(footprints, chosen, route)
    city = CityMap(
        name=name or Path(source).stem,
        buildings=buildings,
        bounds=bounds,
        route=route,
        clutter=(),
        landmark_ids=tuple(chosen),
        metadata={"import": report.to_dict()},
    )
    return validate_city(city, source), report


def _dropped_text(report: ImportReport) -> str:
    if not report.dropped:
        return "the feature list is empty" if report.n_features == 0 else "nothing dropped"
    return "dropped: " + ", ".join(
        f"{count} {reason}" for reason, count in sorted(report.dropped.items())
    )


def import_geojson_with_report(path: str | os.PathLike, **options) -> tuple[CityMap, ImportReport]:
    path = Path(path)
    if path.suffix.lower() not in (".geojson", ".json"):
        raise fail(
            str(path), f"unknown GeoJSON extension {path.suffix!r} (expected .geojson or .json)"
        )
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise fail(str(path), "file not found") from None
    except OSError as exc:
        raise fail(str(path), f"cannot read file ({exc})") from None
    if size > MAX_FILE_BYTES:
        raise fail(
            str(path),
            f"too large for the memory budget: {size / 1e6:.0f} MB > "
            f"{MAX_FILE_BYTES / 1e6:.0f} MB of GeoJSON; import a smaller extract",
        )
    return city_and_report_from_geojson(read_json(path), str(path), **options)


def import_geojson(path: str | os.PathLike, **options) -> CityMap:
    """Read a GeoJSON FeatureCollection of building footprints as a CityMap (see module
    docstring)."""
    return import_geojson_with_report(path, **options)[0]
