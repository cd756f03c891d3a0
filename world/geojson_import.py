"""Import building footprints from RFC 7946 GeoJSON (e.g. an OpenStreetMap export) as a CityMap.

Input: a FeatureCollection; features with Polygon or MultiPolygon geometry in WGS84
longitude/latitude degrees become buildings, in file order (id 0..m-1). Other geometries (and
null geometries) are skipped and counted; if no polygon is left, MapError.

- Frame: local ENU tangent plane at the origin (geodetic -> ECEF -> ENU on the WGS84
  ellipsoid, height 0, the up component dropped). Origin: `origin_lonlat`, or the area-weighted
  centroid of all footprints.
- Holes (inner rings) are dropped: a landmark is its outer wall. A MultiPolygon keeps its largest
  part only (one landmark per feature). Repeated consecutive vertices are merged; clockwise rings
  are reversed to counter-clockwise.
- Name: property "name"; else "<building>_<id>" when "building" is a type such as "church";
  else "building_<id>", with <id> the feature id ("id", "@id") or its index. Repeated names
  get a suffix "_2", "_3", ...
- Height: property "height" (number or "12", "12 m"), else "building:levels" * 3 m, else
  `default_height_m`.
- Appearance: drawn from a Generator seeded by a hash of the feature id (deterministic).
- Bounds: footprint bounding box + `margin_m`. Route: `world.route_planner.plan_route`.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from world.city_map import Appearance, Building, CityMap, MapError, polygon_area
from world.map_validation import clean_footprint, fail, validate_city
from world.route_planner import plan_route

WGS84_A_M = 6378137.0                       # semi-major axis
WGS84_F = 1.0 / 298.257223563               # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)        # first eccentricity squared
METRES_PER_LEVEL = 3.0


@dataclass(frozen=True)
class ImportReport:
    n_features: int
    n_buildings: int
    n_skipped: int                 # features without (Multi)Polygon geometry
    n_holes_dropped: int
    n_parts_dropped: int           # MultiPolygon parts other than the largest
    origin_lonlat: tuple[float, float]


# ---- geodesy ---------------------------------------------------------------------------------
def geodetic_to_ecef(lon_deg: np.ndarray, lat_deg: np.ndarray, height_m: float = 0.0) -> np.ndarray:
    lon, lat = np.radians(lon_deg), np.radians(lat_deg)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)       # prime-vertical radius
    return np.stack([(n + height_m) * np.cos(lat) * np.cos(lon),
                     (n + height_m) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + height_m) * np.sin(lat)], axis=-1)


def lonlat_to_enu(lonlat_deg: np.ndarray, origin_lonlat: tuple[float, float]) -> np.ndarray:
    """(..., 2) lon/lat degrees -> (..., 2) east/north metres in the tangent plane at the origin."""
    lonlat = np.asarray(lonlat_deg, dtype=float)
    lon0, lat0 = np.radians(origin_lonlat[0]), np.radians(origin_lonlat[1])
    delta = geodetic_to_ecef(lonlat[..., 0], lonlat[..., 1]) - geodetic_to_ecef(*origin_lonlat)
    east = np.array([-np.sin(lon0), np.cos(lon0), 0.0])
    north = np.array([-np.sin(lat0) * np.cos(lon0), -np.sin(lat0) * np.sin(lon0), np.cos(lat0)])
    return np.stack([delta @ east, delta @ north], axis=-1)


# ---- parsing ---------------------------------------------------------------------------------
def _ring(raw: object, source: str, what: str) -> np.ndarray:
    ok = isinstance(raw, list) and all(
        isinstance(p, list) and 2 <= len(p) <= 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in raw)
    if not ok:
        raise fail(source, f"{what}: a ring must be a list of [lon, lat] positions")
    ring = np.array([p[:2] for p in raw], dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(ring)):
        raise fail(source, f"{what}: non-finite coordinate")
    bad_lon = np.abs(ring[:, 0]) > 180.0
    bad_lat = np.abs(ring[:, 1]) > 90.0
    if np.any(bad_lon):
        raise fail(source, f"{what}: longitude {ring[np.argmax(bad_lon), 0]:g} outside [-180, 180]")
    if np.any(bad_lat):
        raise fail(source, f"{what}: latitude {ring[np.argmax(bad_lat), 1]:g} outside [-90, 90]")
    keep = np.r_[True, np.any(np.diff(ring, axis=0) != 0, axis=1)]      # merge repeated vertices
    return ring[keep]


def _polygon_rings(coords: object, source: str, what: str) -> list[np.ndarray]:
    if not isinstance(coords, list) or not coords:
        raise fail(source, f"{what}: Polygon coordinates must be a non-empty list of rings")
    return [_ring(r, source, f"{what} ring {k}") for k, r in enumerate(coords)]


def _feature_id(feature: dict, props: dict, index: int) -> str:
    for value in (feature.get("id"), props.get("@id"), props.get("id")):
        if isinstance(value, (str, int)) and not isinstance(value, bool) and str(value):
            return str(value)
    return str(index)


def _height_m(props: dict, default_height_m: float, source: str, what: str) -> float:
    def number(key: str) -> float | None:
        value = props.get(key)
        if value is None:
            return None
        text = str(value).strip().lower().removesuffix("m").strip()
        try:
            out = float(text)
        except ValueError:
            raise fail(source, f"{what}: property {key!r} = {value!r} is not a number") from None
        if not math.isfinite(out) or out <= 0:
            raise fail(source, f"{what}: property {key!r} = {value!r} must be positive")
        return out

    height = number("height")
    if height is not None:
        return height
    levels = number("building:levels")
    return levels * METRES_PER_LEVEL if levels is not None else default_height_m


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
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}_{seen[name]}")
    return out


def appearance_from_id(feature_id: str) -> Appearance:
    """Deterministic random facade look for one building, seeded by a hash of its id."""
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
    reference = np.mean(np.concatenate(rings), axis=0)             # shoelace on small numbers
    scale = np.array([math.cos(math.radians(reference[1])), 1.0])
    total_area, moment = 0.0, np.zeros(2)
    for ring in rings:
        p = (ring - reference) * scale
        q = np.roll(p, -1, axis=0)
        cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        sign = 1.0 if cross.sum() >= 0 else -1.0                      # clockwise rings count positive
        moment += sign * ((p + q) * cross[:, None]).sum(axis=0) / 6.0
        total_area += sign * 0.5 * cross.sum()
    if total_area == 0.0:
        return tuple(float(v) for v in np.mean(np.concatenate(rings), axis=0))
    centre = moment / total_area / scale + reference
    return float(centre[0]), float(centre[1])


# ---- import ----------------------------------------------------------------------------------
def city_from_geojson(data: object, source: str, *, origin_lonlat: tuple[float, float] | None = None,
                      name: str | None = None, default_height_m: float = 10.0, margin_m: float = 20.0,
                      clearance_m: float = 8.0) -> CityMap:
    return city_and_report_from_geojson(data, source, origin_lonlat=origin_lonlat, name=name,
                                        default_height_m=default_height_m, margin_m=margin_m,
                                        clearance_m=clearance_m)[0]


def city_and_report_from_geojson(data: object, source: str, *, origin_lonlat=None, name=None,
                                 default_height_m: float = 10.0, margin_m: float = 20.0,
                                 clearance_m: float = 8.0) -> tuple[CityMap, ImportReport]:
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise fail(source, "GeoJSON must be a FeatureCollection")
    features = data.get("features")
    if not isinstance(features, list):
        raise fail(source, "FeatureCollection has no 'features' list")
    outers, props_list, ids = [], [], []
    skipped = holes = parts_dropped = 0
    for index, feature in enumerate(features):
        what = f"feature {index}"
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise fail(source, f"{what}: not a GeoJSON Feature")
        geometry = feature.get("geometry")
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise fail(source, f"{what}: properties must be an object")
        gtype = geometry.get("type") if isinstance(geometry, dict) else None
        if gtype == "Polygon":
            polygons = [_polygon_rings(geometry.get("coordinates"), source, what)]
        elif gtype == "MultiPolygon":
            coords = geometry.get("coordinates")
            if not isinstance(coords, list) or not coords:
                raise fail(source, f"{what}: MultiPolygon coordinates must be a non-empty list")
            polygons = [_polygon_rings(c, source, f"{what} part {k}") for k, c in enumerate(coords)]
        else:
            skipped += 1
            continue
        holes += sum(len(rings) - 1 for rings in polygons)
        parts_dropped += len(polygons) - 1
        outers.append([rings[0] for rings in polygons])
        props_list.append(props)
        ids.append(_feature_id(feature, props, index))
    if not outers:
        raise fail(source, f"no Polygon or MultiPolygon buildings ({skipped} other features skipped)")
    all_rings = [r for parts in outers for r in parts]
    if np.ptp(np.concatenate(all_rings)[:, 0]) > 180.0:
        raise fail(source, "footprints span more than 180 degrees of longitude (antimeridian not supported)")
    if origin_lonlat is None:
        origin_lonlat = _centroid_lonlat(all_rings)
    else:
        lon0, lat0 = (float(v) for v in origin_lonlat)
        if not (math.isfinite(lon0) and -180.0 <= lon0 <= 180.0):
            raise fail(source, f"origin longitude {lon0:g} outside [-180, 180]")
        if not (math.isfinite(lat0) and -90.0 <= lat0 <= 90.0):
            raise fail(source, f"origin latitude {lat0:g} outside [-90, 90]")
        origin_lonlat = (lon0, lat0)

    names = _unique([_name(p, i) for p, i in zip(props_list, ids)])
    buildings = []
    for k, (parts, props, fid) in enumerate(zip(outers, props_list, ids)):
        what = f"building {k} ({names[k]})"
        enu_parts = [lonlat_to_enu(r, origin_lonlat) for r in parts]
        largest = max(enu_parts, key=lambda p: abs(polygon_area(p)) if len(p) >= 3 else 0.0)
        buildings.append(Building(id=k, name=names[k], footprint=clean_footprint(largest, source, what),
                                  height_m=_height_m(props, default_height_m, source, what),
                                  appearance=appearance_from_id(fid)))
    points = np.concatenate([b.footprint for b in buildings])
    lo, hi = points.min(axis=0) - margin_m, points.max(axis=0) + margin_m
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    try:
        route = plan_route([b.footprint for b in buildings], bounds, clearance_m=clearance_m,
                           border_clearance_m=min(margin_m / 2.0, clearance_m / 2.0))
    except MapError as exc:
        raise fail(source, f"route planning failed: {exc}") from None
    city = CityMap(name=name or Path(source).stem, buildings=tuple(buildings), bounds=bounds,
                   route=route, clutter=())
    report = ImportReport(n_features=len(features), n_buildings=len(buildings), n_skipped=skipped,
                          n_holes_dropped=holes, n_parts_dropped=parts_dropped,
                          origin_lonlat=(float(origin_lonlat[0]), float(origin_lonlat[1])))
    return validate_city(city, source), report


def import_geojson_with_report(path: str | os.PathLike, *, origin_lonlat=None,
                               **options) -> tuple[CityMap, ImportReport]:
    from world.map_file import read_json
    path = Path(path)
    if path.suffix.lower() not in (".geojson", ".json"):
        raise fail(str(path), f"unknown GeoJSON extension {path.suffix!r} (expected .geojson or .json)")
    return city_and_report_from_geojson(read_json(path), str(path), origin_lonlat=origin_lonlat, **options)


def import_geojson(path: str | os.PathLike, *, origin_lonlat: tuple[float, float] | None = None,
                   **options) -> CityMap:
    """Read a GeoJSON FeatureCollection of building footprints as a CityMap (see module docstring)."""
    return import_geojson_with_report(path, origin_lonlat=origin_lonlat, **options)[0]
