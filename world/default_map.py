"""The default city: 17 landmark buildings in a 3 x 3 grid of blocks, in the spirit of the paper's
Gazebo city (section 4, Fig. 2).

Layout (ENU, metres): street centre lines at x, y in {0, 40, 80, 120}; streets are 14 m wide, so
blocks are the 26 m squares [7 + 40 i, 33 + 40 i] x [7 + 40 j, 33 + 40 j]. Each block has a 3 m
sidewalk band along its edges; buildings stand in the inner 20 m x 20 m, so every facade is at
least 10 m from every street centre line. Trees and parked cars stand on the sidewalk band.

The route is a closed loop along street centre lines (a Hamiltonian cycle of the 4 x 4
intersections) that passes every block; the last waypoint connects back to the first.

Three pairs are deliberately alike (same colour family, different window grid) so the landmark
classifier has something to confuse: red_office / brick_house, blue_tower / navy_police,
cream_villa / beige_library.

Deterministic: no randomness at all.
"""

from __future__ import annotations

import numpy as np

from world.city_map import Appearance, Building, CityMap, Clutter, polygon_area

STREET_PITCH_M = 40.0  # distance between parallel street centre lines
STREET_WIDTH_M = 14.0
SIDEWALK_M = 3.0  # band between the street edge and the building zone
BLOCK_SIZE_M = STREET_PITCH_M - STREET_WIDTH_M  # 26 m
BUILDING_ZONE_M = BLOCK_SIZE_M - 2 * SIDEWALK_M  # 20 m
BOUNDS_MARGIN_M = 3.0  # beyond the outer street edges

# Route as intersection indices (i, j) -> (40 i, 40 j); starts mid-block on the south street.
_ROUTE_NODES = [(0.5, 0), (3, 0), (3, 1), (1, 1), (1, 2), (3, 2), (3, 3), (0, 3), (0, 0)]


def _rect(u0: float, v0: float, u1: float, v1: float) -> list[tuple[float, float]]:
    return [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]


def _chamfered(u0: float, v0: float, u1: float, v1: float, c: float) -> list[tuple[float, float]]:
    return [
        (u0 + c, v0),
        (u1 - c, v0),
        (u1, v0 + c),
        (u1, v1 - c),
        (u1 - c, v1),
        (u0 + c, v1),
        (u0, v1 - c),
        (u0, v0 + c),
    ]


def _app(
    base, window, door, spacing, floor, w_frac, h_frac, pattern, band=(90, 90, 90)
) -> Appearance:
    return Appearance(
        base_rgb=base,
        window_rgb=window,
        door_rgb=door,
        window_spacing_m=spacing,
        floor_height_m=floor,
        window_width_frac=w_frac,
        window_height_frac=h_frac,
        pattern=pattern,
        band_rgb=band,
    )


# (name, block (i, j), footprint in the block's building zone [0, 20]^2 (CCW), height [m],
# appearance)
_BUILDINGS = [
    (
        "red_office",
        (0, 0),
        _rect(0, 0, 9, 13),
        16.0,
        _app(
            (178, 34, 34),
            (200, 225, 240),
            (60, 30, 20),
            3.0,
            3.2,
            0.55,
            0.55,
            "grid",
            (120, 20, 20),
        ),
    ),
    (
        "black_bank",
        (0, 0),
        _rect(12, 0, 20, 9),
        11.0,
        _app(
            (40, 40, 45),
            (230, 200, 90),
            (150, 120, 40),
            2.5,
            3.7,
            0.35,
            0.6,
            "columns",
            (200, 200, 195),
        ),
    ),
    (
        "yellow_school",
        (1, 0),
        [(0, 0), (12, 0), (12, 6), (6, 6), (6, 14), (0, 14)],
        8.0,
        _app(
            (235, 200, 60),
            (70, 90, 120),
            (30, 80, 160),
            2.5,
            3.5,
            0.6,
            0.45,
            "grid",
            (200, 160, 40),
        ),
    ),
    (
        "green_shop",
        (1, 0),
        _rect(14, 8, 20, 20),
        5.0,
        _app(
            (60, 150, 70),
            (240, 240, 220),
            (250, 250, 250),
            3.0,
            5.0,
            0.8,
            0.5,
            "bands",
            (245, 245, 240),
        ),
    ),
    (
        "blue_tower",
        (2, 0),
        _rect(0, 0, 10, 10),
        25.0,
        _app(
            (40, 80, 170), (170, 210, 240), (30, 30, 40), 2.0, 3.0, 0.7, 0.65, "grid", (20, 40, 90)
        ),
    ),
    (
        "orange_apartments",
        (2, 0),
        _rect(13, 3, 20, 20),
        12.0,
        _app(
            (230, 130, 40), (60, 60, 70), (90, 50, 20), 3.5, 3.0, 0.4, 0.5, "bands", (250, 230, 200)
        ),
    ),
    (
        "cream_villa",
        (0, 1),
        _rect(0, 4, 9, 13),
        7.0,
        _app(
            (240, 220, 170),
            (80, 110, 100),
            (110, 60, 30),
            3.0,
            3.5,
            0.4,
            0.45,
            "grid",
            (150, 80, 60),
        ),
    ),
    (
        "grey_warehouse",
        (0, 1),
        [(11, 0), (20, 0), (20, 20), (15, 20), (15, 8), (11, 8)],
        9.0,
        _app(
            (140, 140, 140),
            (60, 70, 80),
            (200, 120, 30),
            6.0,
            4.5,
            0.3,
            0.3,
            "bands",
            (200, 120, 30),
        ),
    ),
    (
        "purple_theatre",
        (1, 1),
        _chamfered(0, 2, 20, 18, 3.0),
        13.0,
        _app(
            (110, 50, 140),
            (250, 215, 120),
            (200, 30, 40),
            4.0,
            4.5,
            0.3,
            0.7,
            "columns",
            (235, 200, 80),
        ),
    ),
    (
        "brick_house",
        (2, 1),
        _rect(0, 0, 9, 8),
        6.0,
        _app(
            (160, 55, 40),
            (230, 230, 225),
            (40, 60, 40),
            2.0,
            2.8,
            0.35,
            0.4,
            "grid",
            (230, 230, 225),
        ),
    ),
    (
        "teal_hotel",
        (2, 1),
        _chamfered(11, 0, 20, 20, 2.0),
        20.0,
        _app(
            (30, 140, 140),
            (220, 240, 240),
            (240, 240, 240),
            2.5,
            3.0,
            0.6,
            0.6,
            "bands",
            (220, 240, 240),
        ),
    ),
    (
        "pink_cafe",
        (0, 2),
        _rect(0, 13, 7, 20),
        4.0,
        _app(
            (235, 120, 170),
            (255, 255, 255),
            (120, 60, 90),
            2.5,
            4.0,
            0.7,
            0.55,
            "plain",
            (255, 255, 255),
        ),
    ),
    (
        "beige_library",
        (0, 2),
        [(10, 6), (20, 6), (20, 20), (14, 20), (14, 12), (10, 12)],
        10.0,
        _app(
            (215, 195, 155),
            (90, 70, 50),
            (90, 70, 50),
            2.0,
            5.0,
            0.3,
            0.7,
            "columns",
            (240, 235, 220),
        ),
    ),
    (
        "navy_police",
        (1, 2),
        _rect(0, 0, 10, 9),
        9.0,
        _app(
            (30, 60, 140),
            (240, 240, 255),
            (230, 230, 235),
            4.0,
            3.0,
            0.45,
            0.4,
            "bands",
            (240, 240, 250),
        ),
    ),
    (
        "lime_gym",
        (1, 2),
        _rect(12, 6, 20, 20),
        7.0,
        _app((160, 210, 50), (40, 40, 40), (40, 40, 40), 5.0, 3.5, 0.75, 0.5, "grid", (60, 60, 60)),
    ),
    (
        "white_church",
        (2, 2),
        [
            (3, 0),
            (9, 0),
            (9, 10),
            (12, 10),
            (12, 15),
            (9, 15),
            (9, 20),
            (3, 20),
            (3, 15),
            (0, 15),
            (0, 10),
            (3, 10),
        ],
        15.0,
        _app(
            (245, 245, 240),
            (70, 50, 120),
            (100, 60, 30),
            3.0,
            6.0,
            0.3,
            0.6,
            "plain",
            (170, 170, 160),
        ),
    ),
    (
        "sand_museum",
        (2, 2),
        [(14, 0), (20, 0), (20, 20), (14, 16)],
        8.0,
        _app(
            (190, 160, 90),
            (60, 50, 40),
            (60, 50, 40),
            4.0,
            4.0,
            0.5,
            0.5,
            "columns",
            (150, 120, 70),
        ),
    ),
]


def _zone_origin(block: tuple[int, int]) -> np.ndarray:
    """South-west corner of a block's building zone [m]."""
    offset = STREET_WIDTH_M / 2 + SIDEWALK_M
    return np.array([offset + STREET_PITCH_M * block[0], offset + STREET_PITCH_M * block[1]])


def _buildings() -> tuple[Building, ...]:
    out = []
    for index, (name, block, local, height_m, appearance) in enumerate(_BUILDINGS):
        footprint = np.asarray(local, dtype=float) + _zone_origin(block)
        assert polygon_area(footprint) > 0, name  # literal table above is CCW
        out.append(
            Building(
                id=index, name=name, footprint=footprint, height_m=height_m, appearance=appearance
            )
        )
    return tuple(out)


def _route() -> np.ndarray:
    return np.asarray(_ROUTE_NODES, dtype=float) * STREET_PITCH_M


def _clutter() -> tuple[Clutter, ...]:
    """Trees and parked cars in the middle of the sidewalk band, along every block edge.

    Positions follow a fixed pattern per block edge (no randomness); kinds, sizes and colours
    alternate so neighbouring blocks do not look identical.
    """
    band_m = STREET_WIDTH_M / 2 + SIDEWALK_M / 2  # 8.5 m from the street centre line
    tree_greens = [(60, 120, 50), (45, 100, 45), (80, 135, 60)]
    car_colours = [(200, 30, 30), (30, 60, 180), (220, 220, 220), (30, 30, 30), (230, 190, 40)]
    items = []
    counter = 0
    for i in range(3):
        for j in range(3):
            cx, cy = STREET_PITCH_M * (i + 0.5), STREET_PITCH_M * (j + 0.5)  # block centre
            half = STREET_PITCH_M / 2 - band_m  # 11.5 m
            # (edge direction, outward offset) for S, E, N, W edges of the block
            edges = [
                ((1.0, 0.0), (0.0, -half)),
                ((0.0, 1.0), (half, 0.0)),
                ((-1.0, 0.0), (0.0, half)),
                ((0.0, -1.0), (-half, 0.0)),
            ]
            for e, ((dx, dy), (ox, oy)) in enumerate(edges):
                for s, along_m in enumerate((-8.0, 0.5, 8.0)):
                    counter += 1
                    x, y = cx + ox + dx * along_m, cy + oy + dy * along_m
                    if (i + j + e + s) % 3 == 1:
                        yaw = float(np.arctan2(dy, dx))
                        items.append(
                            Clutter(
                                kind="car",
                                center=(x, y),
                                radius_m=2.1,
                                height_m=1.5,
                                yaw_rad=yaw,
                                rgb=car_colours[counter % 5],
                            )
                        )
                    elif (i + 2 * j + e + s) % 4 != 0:
                        radius_m = 1.0 + 0.1 * ((i + j + s) % 3)
                        height_m = 4.0 + 0.6 * ((i + 2 * j + e) % 4)
                        items.append(
                            Clutter(
                                kind="tree",
                                center=(x, y),
                                radius_m=radius_m,
                                height_m=height_m,
                                rgb=tree_greens[counter % 3],
                            )
                        )
    return tuple(items)


def default_city() -> CityMap:
    """The project's default city (17 landmarks, route, clutter); also in
    world/maps/default.json."""
    outer_m = STREET_WIDTH_M / 2 + BOUNDS_MARGIN_M
    extent_m = 3 * STREET_PITCH_M
    return CityMap(
        name="default_city",
        buildings=_buildings(),
        bounds=(-outer_m, -outer_m, extent_m + outer_m, extent_m + outer_m),
        route=_route(),
        clutter=_clutter(),
    )
