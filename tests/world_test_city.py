"""Small hand-made cities for the world tests (not a test module)."""

from __future__ import annotations

import numpy as np

from world.city_map import Appearance, Building, CityMap


def square(x0: float, y0: float, size: float) -> np.ndarray:
    """Counter-clockwise square footprint with lower-left corner (x0, y0)."""
    return np.array(
        [[x0, y0], [x0 + size, y0], [x0 + size, y0 + size], [x0, y0 + size]], dtype=float
    )


def grid_city(route: str = "inner") -> CityMap:
    """3 x 3 blocks of 12 m buildings, 10 m streets, bounds [0, 76]^2.

    Street centre lines at x, y in {5, 27, 49, 71}. ``route="inner"`` loops around the centre
    block, ``"outer"`` along the outer ring street, ``"figure"`` an L-shaped loop with six corners.
    """
    buildings = []
    for row in range(3):
        for col in range(3):
            index = 3 * row + col
            appearance = Appearance(
                base_rgb=(100 + 10 * index, 80, 60), window_rgb=(30, 30, 40), door_rgb=(60, 40, 20)
            )
            buildings.append(
                Building(
                    index,
                    f"b{index}",
                    square(10 + 22 * col, 10 + 22 * row, 12.0),
                    10.0 + index,
                    appearance,
                )
            )
    routes = {
        "inner": [[27, 27], [49, 27], [49, 49], [27, 49]],
        "outer": [[5, 5], [71, 5], [71, 71], [5, 71]],
        "figure": [[5, 5], [71, 5], [71, 49], [27, 49], [27, 71], [5, 71]],
    }
    return CityMap(
        "grid", tuple(buildings), (0.0, 0.0, 76.0, 76.0), np.array(routes[route], dtype=float)
    )
