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
