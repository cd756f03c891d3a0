"""Checks that turn a bad map into one clear `MapError` ("<source>: <problem>").

`clean_footprint` checks one polygon and returns it counter-clockwise (clockwise input is
reversed, a repeated closing vertex is dropped); `validate_city` checks a whole `CityMap`
(ids, names, heights, appearance, bounds, landmarks, clutter, route). Polygon checks use shapely
(`is_simple` of the ring); the whole-city checks are vectorised over all buildings and the route
check queries an STRtree of footprints, so memory stays bounded on maps of 10,000+ buildings.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from world.city_map import Appearance, CityMap, Clutter, MapError, polygon_area

MAX_ABS_COORD_M = 1e6  # |x|, |y| beyond this is not a city in a local ENU frame
MIN_AREA_M2 = 0.5  # footprints smaller than this are degenerate
MIN_EDGE_M = 1e-3  # shorter facades are duplicate vertices
MAX_HEIGHT_M = 1000.0


def fail(source: str, problem: str) -> MapError:
    """The one error type of map handling; raise the result."""
    return MapError(f"{source}: {problem}")


def read_json(path: Path) -> object:
    """The parsed JSON document at `path`; MapError (naming the file) if unreadable, invalid or
    non-finite."""
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise fail(source, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise fail(source, f"cannot read file ({exc.__class__.__name__}: {exc})") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise fail(
            source, f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None
    except ValueError as exc:
        raise fail(source, str(exc)) from None


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} in JSON")


def clean_footprint(points: np.ndarray, source: str, what: str) -> np.ndarray:
    """(K, 2) float footprint, counter-clockwise; MapError if it is not a simple polygon."""
    import shapely  # here, not at module level: an agent loading the default city never needs it

    poly = np.asarray(points, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise fail(
            source, f"{what}: footprint must be a list of [x, y] pairs, got shape {poly.shape}"
        )
    if len(poly) >= 2 and np.array_equal(poly[0], poly[-1]):
        poly = poly[:-1]  # closed ring as in GeoJSON
    if len(poly) < 3:
        raise fail(source, f"{what}: footprint has {len(poly)} vertices, needs at least 3")
    check_coordinates(poly, source, f"{what} footprint")
    edge = np.roll(poly, -1, axis=0) - poly
    edge_len = np.hypot(edge[:, 0], edge[:, 1])
    if np.any(edge_len < MIN_EDGE_M):
        k = int(np.argmin(edge_len))
        raise fail(source, f"{what}: footprint vertices {k} and {(k + 1) % len(poly)} coincide")
    if not shapely.is_simple(shapely.linearrings(poly)):
        raise fail(source, f"{what}: footprint is self-intersecting")
    area = polygon_area(poly)
    if abs(area) < MIN_AREA_M2:
        raise fail(source, f"{what}: footprint area {abs(area):.3g} m^2 is below {MIN_AREA_M2} m^2")
    return poly if area > 0 else poly[::-1].copy()


def check_coordinates(points: np.ndarray, source: str, what: str) -> None:
    p = np.asarray(points, dtype=float)
    if not np.all(np.isfinite(p)):
        raise fail(source, f"{what}: non-finite coordinate")
    if np.any(np.abs(p) > MAX_ABS_COORD_M):
        raise fail(
            source,
            f"{what}: coordinate beyond +-{MAX_ABS_COORD_M:g} m "
            f"(max |value| {np.max(np.abs(p)):.6g})",
        )


def _check_rgb(value, source: str, what: str) -> None:
    ok = (
        isinstance(value, tuple)
        and len(value) == 3
        and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value)
    )
    if not ok:
        raise fail(source, f"{what}: colour must be 3 integers 0..255, got {value!r}")


def _check_positive(value, source: str, what: str, upper: float = math.inf) -> None:
    if not (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and 0 < value <= upper
    ):
        raise fail(source, f"{what} must be a finite number in (0, {upper:g}], got {value!r}")


def check_appearance(app: Appearance, source: str, what: str) -> None:
    if app.pattern not in Appearance.PATTERNS:
        raise fail(
            source,
            f"{what}: unknown appearance pattern {app.pattern!r} "
            f"(known: {', '.join(Appearance.PATTERNS)})",
        )
    for name in ("base_rgb", "window_rgb", "door_rgb", "band_rgb"):
        _check_rgb(getattr(app, name), source, f"{what} {name}")
    _check_positive(app.window_spacing_m, source, f"{what} window_spacing_m", 100.0)
    _check_positive(app.floor_height_m, source, f"{what} floor_height_m", 100.0)
    _check_positive(app.window_width_frac, source, f"{what} window_width_frac", 1.0)
    _check_positive(app.window_height_frac, source, f"{what} window_height_frac", 1.0)


def check_clutter(item: Clutter, source: str, what: str) -> None:
    if item.kind not in Clutter.KINDS:
        raise fail(
            source,
            f"{what}: unknown clutter kind {item.kind!r} (known: {', '.join(Clutter.KINDS)})",
        )
    check_coordinates(np.asarray(item.center, dtype=float), source, f"{what} center")
    _check_positive(item.radius_m, source, f"{what} radius_m", 100.0)
    _check_positive(item.height_m, source, f"{what} height_m", MAX_HEIGHT_M)
    if not math.isfinite(item.yaw_rad):
        raise fail(source, f"{what}: yaw_rad must be finite")
    _check_rgb(item.rgb, source, f"{what} rgb")


def validate_city(city: CityMap, source: str | None = None) -> CityMap:
    """Return `city` unchanged if it is usable, else raise MapError naming `source` and the
    problem."""
    source = source or f"map {city.name!r}"
    if not city.buildings:
        raise fail(source, "map has no buildings (landmarks)")
    ids = [b.id for b in city.buildings]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise fail(source, f"duplicate building ids {dup}")
    if ids != list(range(len(ids))):
        raise fail(source, f"building ids must be 0..{len(ids) - 1} in order, got {ids}")
    names = [b.name for b in city.buildings]
    if any(not isinstance(n, str) or not n.strip() for n in names):
        raise fail(source, "every building needs a non-empty name")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise fail(source, f"duplicate building names {dup}")
    bounds = np.asarray(city.bounds, dtype=float)
    if bounds.shape != (4,):
        raise fail(source, "bounds must be [xmin, ymin, xmax, ymax]")
    check_coordinates(bounds, source, "bounds")
    if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise fail(source, f"bounds {bounds.tolist()} must have xmin < xmax and ymin < ymax")
    _check_footprints(city, source)
    for b in city.buildings:
        what = f"building {b.id} ({b.name})"
        _check_positive(b.height_m, source, f"{what} height_m", MAX_HEIGHT_M)
        check_appearance(b.appearance, source, what)
    _check_landmarks(city, source)
    for index, item in enumerate(city.clutter):
        check_clutter(item, source, f"clutter {index}")
        if not city.in_bounds(np.asarray(item.center, dtype=float)):
            raise fail(source, f"clutter {index}: center {item.center} outside bounds")
    _check_route(city, source)
    return city


def _check_footprints(city: CityMap, source: str) -> None:
    """Every footprint as `clean_footprint` would accept it, already counter-clockwise and in
    bounds; vectorised over all buildings (the first bad building gets the one-building message)."""
    import shapely  # here, not at module level: an agent loading the default city never needs it

    counts = np.array(
        [np.shape(b.footprint)[0] if np.ndim(b.footprint) == 2 else 0 for b in city.buildings]
    )
    bad = [
        k
        for k, b in enumerate(city.buildings)
        if np.ndim(b.footprint) != 2 or np.shape(b.footprint)[1] != 2 or len(b.footprint) < 3
    ]
    if not bad:
        start, end = city.facade_start, city.facade_end
        check_coordinates(start, source, "footprints")
        edge_short = np.hypot(*(end - start).T) < MIN_EDGE_M
        owner = city.facade_building
        x, y = start[:, 0] - start[0, 0], start[:, 1] - start[0, 1]  # shoelace, shifted
        xe, ye = end[:, 0] - start[0, 0], end[:, 1] - start[0, 1]
        area = 0.5 * np.bincount(owner, weights=x * ye - xe * y, minlength=len(counts))
        rings = shapely.linearrings(start, indices=owner)
        simple = shapely.is_simple(rings)
        outside = np.bincount(owner, weights=~city.in_bounds(start), minlength=len(counts)) > 0
        closed = np.array([np.array_equal(b.footprint[0], b.footprint[-1]) for b in city.buildings])
        flags = (
            (np.bincount(owner, weights=edge_short, minlength=len(counts)) > 0)
            | ~simple
            | (area < MIN_AREA_M2)
            | outside
            | closed
        )
        bad = np.flatnonzero(flags).tolist()
    if bad:
        b = city.buildings[bad[0]]
        what = f"building {b.id} ({b.name})"
        poly = clean_footprint(b.footprint, source, what)  # raises the specific problem
        if len(poly) != len(b.footprint) or polygon_area(b.footprint) <= 0:
            raise fail(
                source, f"{what}: footprint must be counter-clockwise without a closing vertex"
            )
        raise fail(source, f"{what}: footprint outside bounds {list(city.bounds)}")


def _check_landmarks(city: CityMap, source: str) -> None:
    ids = city.landmark_ids
    if ids is None:
        return
    if len(ids) == 0:
        raise fail(source, "landmarks: the list is empty (a map needs at least one landmark)")
    bad = [i for i in ids if not 0 <= i < len(city.buildings)]
    if bad:
        raise fail(
            source, f"landmarks: building ids {bad[:5]} do not exist (0..{len(city.buildings) - 1})"
        )
    if len(set(ids)) != len(ids):
        raise fail(
            source,
            f"landmarks: duplicate building ids {sorted({i for i in ids if ids.count(i) > 1})[:5]}",
        )


def _check_route(city: CityMap, source: str) -> None:
    import shapely  # here, not at module level: an agent loading the default city never needs it

    route = np.asarray(city.route, dtype=float)
    if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2:
        raise fail(source, f"route must be at least 2 [x, y] waypoints, got shape {route.shape}")
    check_coordinates(route, source, "route")
    step_m = np.hypot(*(np.roll(route, -1, axis=0) - route).T)
    if np.any(step_m < MIN_EDGE_M):
        k = int(np.argmin(step_m))
        raise fail(source, f"route waypoints {k} and {(k + 1) % len(route)} coincide")
    outside = ~city.in_bounds(route)
    if np.any(outside):
        k = int(np.argmax(outside))
        raise fail(
            source, f"route waypoint {k} {route[k].tolist()} is outside bounds {list(city.bounds)}"
        )
    inside = city.inside_building(route)
    if np.any(inside):
        k = int(np.argmax(inside))
        raise fail(source, f"route waypoint {k} {route[k].tolist()} is inside a building")
    # Closed loop: every segment, including the last -> first, against an STRtree of footprints.
    end = np.roll(route, -1, axis=0)
    segments = shapely.linestrings(
        np.stack([route, end], axis=1).reshape(-1, 2), indices=np.repeat(np.arange(len(route)), 2)
    )
    tree = shapely.STRtree(
        shapely.polygons(shapely.linearrings(city.facade_start, indices=city.facade_building))
    )
    segment, _ = tree.query(segments, predicate="intersects")
    if len(segment):
        k = int(segment.min())
        raise fail(source, f"route segment {k} -> {(k + 1) % len(route)} passes through a building")
