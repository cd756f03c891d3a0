"""Synthetic grid cities for benchmarks and tests (square blocks on a street grid)."""

from __future__ import annotations

import math

import numpy as np

from world.city_map import Appearance, Building, CityMap


def square(center_x: float, center_y: float, half_m: float) -> np.ndarray:
    """Counter-clockwise square footprint."""
    return np.array(
        [
            [center_x - half_m, center_y - half_m],
            [center_x + half_m, center_y - half_m],
            [center_x + half_m, center_y + half_m],
            [center_x - half_m, center_y + half_m],
        ]
    )


def city_from_footprints(
    name: str, footprints: list[np.ndarray], bounds: tuple[float, float, float, float]
) -> CityMap:
    """A CityMap with plain buildings (colours by index) and a straight route across the bounds."""
    buildings = tuple(
        Building(
            i,
            f"b{i}",
            np.asarray(fp, dtype=float),
            10.0,
            Appearance(
                base_rgb=(40 + (37 * i) % 200, 40 + (91 * i) % 200, 40 + (53 * i) % 200),
                window_rgb=(30, 30, 60),
                door_rgb=(80, 40, 20),
            ),
        )
        for i, fp in enumerate(footprints)
    )
    xmin, ymin, xmax, ymax = bounds
    route = np.array([[xmin + 1.0, 0.5 * (ymin + ymax)], [xmax - 1.0, 0.5 * (ymin + ymax)]])
    return CityMap(name, buildings, bounds, route)


def grid_city(n_buildings: int, building_m: float = 15.0, street_m: float = 10.0) -> CityMap:
    """About n_buildings square buildings on a square street grid (exactly n, row by row)."""
    if n_buildings < 1:
        raise ValueError(f"n_buildings must be >= 1, got {n_buildings}")
    per_row = int(math.ceil(math.sqrt(n_buildings)))
    pitch = building_m + street_m
    footprints = [
        square(
            street_m + building_m / 2 + (i % per_row) * pitch,
            street_m + building_m / 2 + (i // per_row) * pitch,
            building_m / 2,
        )
        for i in range(n_buildings)
    ]
    rows = int(math.ceil(n_buildings / per_row))
    return city_from_footprints(
        f"grid{n_buildings}",
        footprints,
        (0.0, 0.0, per_row * pitch + street_m, rows * pitch + street_m),
    )


def wide_city(extent_m: float, per_side: int = 6, building_m: float = 30.0, landmarks: int = 6):
    """A square map `extent_m` across with per_side x per_side square buildings on a regular grid
    (streets ~ extent / per_side wide), the first `landmarks` buildings of the middle rows as the
    classes, and a route around the middle row: a big map with a handful of buildings, for
    tests of what a map's size alone does (a global start on kilometres of free space)."""
    if not (extent_m > 0 and per_side >= 2 and 0 < building_m < extent_m / per_side):
        raise ValueError(
            f"wide_city needs extent_m > 0, per_side >= 2, 0 < building_m < extent / per_side; "
            f"got {extent_m}, {per_side}, {building_m}"
        )
    pitch = extent_m / per_side
    footprints = [
        square((i + 0.5) * pitch, (j + 0.5) * pitch, building_m / 2)
        for i in range(per_side)
        for j in range(per_side)
    ]
    city = city_from_footprints(f"wide{extent_m:g}", footprints, (0.0, 0.0, extent_m, extent_m))
    low, high = pitch * (per_side // 2 - 1), pitch * (per_side // 2)  # two streets
    route = np.array(
        [[pitch, low], [extent_m - pitch, low], [extent_m - pitch, high], [pitch, high]]
    )
    rows = [k for k in range(len(footprints)) if k % per_side in (per_side // 2 - 1, per_side // 2)]
    return CityMap(
        city.name, city.buildings, city.bounds, route, landmark_ids=tuple(rows[:landmarks])
    )
