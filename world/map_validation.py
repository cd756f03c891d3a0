"""Checks that turn a bad map into one clear `MapError` ("<source>: <problem>").

`clean_footprint` checks one polygon and returns it counter-clockwise (clockwise input is
reversed, a repeated closing vertex is dropped); `validate_city` checks a whole `CityMap`
(ids, names, heights, appearance, bounds, clutter, route). Both are pure and vectorised.
"""
from __future__ import annotations

import math

import numpy as np

from world.city_map import Appearance, CityMap, Clutter, MapError, polygon_area

MAX_ABS_COORD_M = 1e6          # |x|, |y| beyond this is not a city in a local ENU frame
MIN_AREA_M2 = 0.5              # footprints smaller than this are degenerate
MIN_EDGE_M = 1e-3              # shorter facades are duplicate vertices
MAX_HEIGHT_M = 1000.0
ROUTE_SAMPLE_M = 0.5           # route segments are checked at this spacing


def fail(source: str, problem: str) -> MapError:
    """The one error type of map handling; raise the result."""
    return MapError(f"{source}: {problem}")


def clean_footprint(points: np.ndarray, source: str, what: str) -> np.ndarray:
    """(K, 2) float footprint, counter-clockwise; MapError if it is not a simple polygon."""
    poly = np.asarray(points, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise fail(source, f"{what}: footprint must be a list of [x, y] pairs, got shape {poly.shape}")
    if len(poly) >= 2 and np.array_equal(poly[0], poly[-1]):
        poly = poly[:-1]                                  # closed ring as in GeoJSON
    if len(poly) < 3:
        raise fail(source, f"{what}: footprint has {len(poly)} vertices, needs at least 3")
    check_coordinates(poly, source, f"{what} footprint")
    edge = np.roll(poly, -1, axis=0) - poly
    edge_len = np.hypot(edge[:, 0], edge[:, 1])
    if np.any(edge_len < MIN_EDGE_M):
        k = int(np.argmin(edge_len))
        raise fail(source, f"{what}: footprint vertices {k} and {(k + 1) % len(poly)} coincide")
    if _self_intersects(poly):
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
        raise fail(source, f"{what}: coordinate beyond +-{MAX_ABS_COORD_M:g} m "
                           f"(max |value| {np.max(np.abs(p)):.6g})")


def _self_intersects(poly: np.ndarray) -> bool:
    """True if two non-adjacent edges touch, or two adjacent edges fold back on each other."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    k = len(poly)

    def orient(p, q, r):          # sign of cross((q - p), (r - p)), broadcast (K, K)
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    a1, b1 = a[:, None, :], b[:, None, :]
    a2, b2 = a[None, :, :], b[None, :, :]
    o1, o2 = orient(a1, b1, a2), orient(a1, b1, b2)
    o3, o4 = orient(a2, b2, a1), orient(a2, b2, b1)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)

    def on_segment(p, q, r):      # r on segment pq, given collinear
        return ((np.minimum(p[..., 0], q[..., 0]) <= r[..., 0]) & (r[..., 0] <= np.maximum(p[..., 0], q[..., 0]))
                & (np.minimum(p[..., 1], q[..., 1]) <= r[..., 1]) & (r[..., 1] <= np.maximum(p[..., 1], q[..., 1])))

    touch = (((o1 == 0) & on_segment(a1, b1, a2)) | ((o2 == 0) & on_segment(a1, b1, b2))
             | ((o3 == 0) & on_segment(a2, b2, a1)) | ((o4 == 0) & on_segment(a2, b2, b1)))
    idx = np.arange(k)
    gap = np.abs(idx[:, None] - idx[None, :])
    non_adjacent = (gap > 1) & (gap < k - 1)
    if np.any((proper | touch) & non_adjacent):
        return True
    # Adjacent edges: a fold-back spike (collinear, opposite directions).
    e, e_next = b - a, np.roll(b - a, -1, axis=0)
    cross = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
    dot = np.sum(e * e_next, axis=1)
    scale = np.hypot(e[:, 0], e[:, 1]) * np.hypot(e_next[:, 0], e_next[:, 1])
    return bool(np.any((np.abs(cross) <= 1e-12 * scale) & (dot < 0)))


def _check_rgb(value, source: str, what: str) -> None:
    ok = (isinstance(value, tuple) and len(value) == 3
          and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value))
    if not ok:
        raise fail(source, f"{what}: colour must be 3 integers 0..255, got {value!r}")


def _check_positive(value, source: str, what: str, upper: float = math.inf) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and 0 < value <= upper):
        raise fail(source, f"{what} must be a finite number in (0, {upper:g}], got {value!r}")


def check_appearance(app: Appearance, source: str, what: str) -> None:
    if app.pattern not in Appearance.PATTERNS:
        raise fail(source, f"{what}: unknown appearance pattern {app.pattern!r} "
                           f"(known: {', '.join(Appearance.PATTERNS)})")
    for name in ("base_rgb", "window_rgb", "door_rgb", "band_rgb"):
        _check_rgb(getattr(app, name), source, f"{what} {name}")
    _check_positive(app.window_spacing_m, source, f"{what} window_spacing_m", 100.0)
    _check_positive(app.floor_height_m, source, f"{what} floor_height_m", 100.0)
    _check_positive(app.window_width_frac, source, f"{what} window_width_frac", 1.0)
    _check_positive(app.window_height_frac, source, f"{what} window_height_frac", 1.0)


def check_clutter(item: Clutter, source: str, what: str) -> None:
    if item.kind not in Clutter.KINDS:
        raise fail(source, f"{what}: unknown clutter kind {item.kind!r} (known: {', '.join(Clutter.KINDS)})")
    check_coordinates(np.asarray(item.center, dtype=float), source, f"{what} center")
    _check_positive(item.radius_m, source, f"{what} radius_m", 100.0)
    _check_positive(item.height_m, source, f"{what} height_m", MAX_HEIGHT_M)
    if not math.isfinite(item.yaw_rad):
        raise fail(source, f"{what}: yaw_rad must be finite")
    _check_rgb(item.rgb, source, f"{what} rgb")


def validate_city(city: CityMap, source: str | None = None) -> CityMap:
    """Return `city` unchanged if it is usable, else raise MapError naming `source` and the problem."""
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
    for b in city.buildings:
        what = f"building {b.id} ({b.name})"
        poly = clean_footprint(b.footprint, source, what)
        if len(poly) != len(b.footprint) or polygon_area(b.footprint) <= 0:
            raise fail(source, f"{what}: footprint must be counter-clockwise without a closing vertex")
        _check_positive(b.height_m, source, f"{what} height_m", MAX_HEIGHT_M)
        check_appearance(b.appearance, source, what)
        if not np.all(city.in_bounds(poly)):
            raise fail(source, f"{what}: footprint outside bounds {bounds.tolist()}")
    for index, item in enumerate(city.clutter):
        check_clutter(item, source, f"clutter {index}")
        if not city.in_bounds(np.asarray(item.center, dtype=float)):
            raise fail(source, f"clutter {index}: center {item.center} outside bounds")
    _check_route(city, source)
    return city


def _check_route(city: CityMap, source: str) -> None:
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
        raise fail(source, f"route waypoint {k} {route[k].tolist()} is outside bounds {list(city.bounds)}")
    inside = city.inside_building(route)
    if np.any(inside):
        k = int(np.argmax(inside))
        raise fail(source, f"route waypoint {k} {route[k].tolist()} is inside a building")
    # Closed loop: sample every segment, including the last -> first.
    start, end = route, np.roll(route, -1, axis=0)
    seg_len = np.hypot(*(end - start).T)
    n_samples = int(max(2, np.ceil(seg_len.max() / ROUTE_SAMPLE_M) + 1))
    t = np.linspace(0.0, 1.0, n_samples)
    samples = start[:, None, :] + t[None, :, None] * (end - start)[:, None, :]     # (P, S, 2)
    hit = city.inside_building(samples.reshape(-1, 2)).reshape(len(route), n_samples)
    if np.any(hit):
        k = int(np.argmax(hit.any(axis=1)))
        raise fail(source, f"route segment {k} -> {(k + 1) % len(route)} passes through a building")
