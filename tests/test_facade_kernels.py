"""The compiled ray-cast kernel (agent/facade_kernels.py, JIT and ahead-of-time builds) gives
exactly the numpy twin's answers; an agent-side index never imports numba."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config import MeasurementConfig, RayCastConfig
from agent.facade_index import BruteForceFacadeIndex, GridFacadeIndex, first_hits
from agent.measurement_model import FacadeMeasurementModel
from deploy.bench.synthetic_city import grid_city
from world.city_map import MapError
from world.default_map import default_city
from world.geometry import first_ray_segment_hit, unit_directions


def _index(kind: str, city, backend: str, cell_m: float):
    return (
        BruteForceFacadeIndex(city, backend, kernel_cell_m=cell_m)
        if kind == "brute"
        else GridFacadeIndex(city, cell_m, backend)
    )


def _hard_poses(city, rng: np.random.Generator, n: int, cell_m: float) -> np.ndarray:
    """Random poses plus the degenerate ones: axis-aligned and diagonal rays, poses on facade end
    points, on facades, on grid lines and grid vertices (the cell walk's corner cases), rays aimed
    at corners."""
    xmin, ymin, xmax, ymax = city.bounds
    poses = [
        np.column_stack(
            [
                rng.uniform(xmin - 15, xmax + 15, n),
                rng.uniform(ymin - 15, ymax + 15, n),
                rng.uniform(-math.pi, math.pi, n),
            ]
        )
    ]
    k = len(city.facade_start)
    special_yaw = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4, -3 * math.pi / 4])
    corners = city.facade_start
    poses.append(np.column_stack([corners, rng.choice(special_yaw, k)]))  # on vertices
    mid = 0.5 * (city.facade_start + city.facade_end)
    poses.append(np.column_stack([mid, rng.uniform(-math.pi, math.pi, k)]))  # on facades
    origin = np.array([xmin, ymin])
    lattice = origin + cell_m * rng.integers(-2, int((xmax - xmin) / cell_m) + 3, (n // 4, 2))
    poses.append(np.column_stack([lattice, rng.choice(special_yaw, n // 4)]))  # grid vertices
    start = np.column_stack([rng.uniform(xmin, xmax, k), rng.uniform(ymin, ymax, k)])
    aim = corners - start
    poses.append(np.column_stack([start, np.arctan2(aim[:, 1], aim[:, 0])]))  # at corners
    axis = np.column_stack(
        [
            rng.uniform(xmin, xmax, n // 4),
            rng.uniform(ymin, ymax, n // 4),
            rng.choice(special_yaw, n // 4),
        ]
    )
    poses.append(axis)
    return np.concatenate(poses)


@pytest.mark.parametrize("kind", ["brute", "grid"])
@pytest.mark.parametrize(
    "city_name, cell_m", [("default", 10.0), ("grid60", 7.0), ("grid200", 25.0)]
)
def test_kernel_equals_numpy_on_random_and_degenerate_poses(kind, city_name, cell_m):
    city = default_city() if city_name == "default" else grid_city(int(city_name[4:]))
    particles = _hard_poses(city, np.random.default_rng(len(city.facade_start)), 1500, cell_m)
    plain = _index(kind, city, "numpy", cell_m)
    for backend in ("aot", "numba"):
        compiled = _index(kind, city, backend, cell_m)
        for range_m in (5.0, 40.0):
            for got, want in zip(compiled.view(particles, range_m), plain.view(particles, range_m)):
                assert got.dtype == want.dtype and np.array_equal(got, want)
            for got, want in zip(
                compiled.nearest_facade(particles, range_m),
                plain.nearest_facade(particles, range_m),
            ):
                assert np.array_equal(got, want)
    facade, front, inside = plain.view(particles, 40.0)
    # all cases seen
    assert (facade >= 0).mean() > 0.3 and front.any() and inside.any() and (~inside).any()


@pytest.mark.parametrize("backend", ["aot", "numba", "numpy"])
@pytest.mark.parametrize("index", ["brute", "grid"])
def test_hand_cases_on_both_backends(backend, index, row_city):
    # building 0 = [10, 20] x [-5, 5]; building 1 = [25, 35] x [-5, 5] right behind it
    city = row_city
    model = FacadeMeasurementModel(
        city,
        MeasurementConfig(camera_range_m=40.0),
        RayCastConfig(facade_index=index, grid_cell_size_m=4.0, backend=backend),
    )
    particles = np.array(
        [
            [0.0, 0.0, 0.0],  # faces building 0's west facade
            [0.0, 0.0, math.pi],  # facing away
            [22.5, 0.0, math.pi],  # between the two, facing building 0's east facade
            [22.5, 0.0, 0.0],  # between, facing building 1
            [40.0, 0.0, math.pi],  # behind building 1: building 0 occluded
            [15.0, 0.0, 0.0],  # inside building 0 (first hit is a back facade)
            [0.0, 10.0, 0.0],  # passes above both
            [0.0, 5.0, 0.0],  # along the top facades' line (parallel): hits the west one's end
            [-19.0, 0.0, 0.0],  # 29 m to building 0
            [60.0, 0.0, math.pi],  # off the map, still sees building 1 at 25 m
        ]
    )
    building, free, _ = model.view(particles)
    assert list(building) == [0, -1, 0, 1, 1, -1, -1, 0, 0, 1]
    assert list(free) == [True, True, True, True, True, False, True, True, True, False]


def test_unknown_backend_and_grid_over_memory_budget_are_clear_errors():
    city = grid_city(4)
    with pytest.raises(ValueError, match="ray-cast backend 'cuda'"):
        BruteForceFacadeIndex(city, "cuda")
    with pytest.raises(MapError, match=r"map 'grid4'.*MiB budget"):
        GridFacadeIndex(city, 1e-3)  # 1 mm cells: ~1e11 cells


def test_ahead_of_time_kernel_runs_without_numba_in_the_process():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from agent.config import MeasurementConfig; "
        "from agent.measurement_model import FacadeMeasurementModel; "
        "from world.default_map import default_city; "
        "m = FacadeMeasurementModel(default_city(), MeasurementConfig()); "
        "b, f, _ = m.view(np.array([[0.0, 0.0, 0.3]])); "
        "print(int(b[0]), bool(f[0]), 'numba' in sys.modules, 'llvmlite' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[2:] == ["False", "False"]


def _geometry_first_facade(
    city, particles: np.ndarray, range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The particle ray cast's answer from world.geometry: nearest facade within range_m (-1 if
    none)."""
    distance, facade = first_ray_segment_hit(
        particles[:, :2], unit_directions(particles[:, 2]), city.facade_start, city.facade_end
    )
    return np.where(distance <= range_m, facade, -1), np.where(
        distance <= range_m, distance, np.inf
    )


def test_particle_ray_cast_equals_the_geometry_module_by_hand(row_city):
    city = row_city
    particles = np.array(
        [
            [0.0, 0.0, 0.0],
            [22.5, 0.0, math.pi],
            [22.5, 0.0, 0.0],
            [0.0, 10.0, 0.0],
            [10.0, 0.0, 0.0],
            [0.0, 5.0, 0.0],
        ]
    )  # on a facade: t = 0 is no hit; along an edge
    facade, distance = _geometry_first_facade(city, particles, 40.0)
    assert list(distance[:3]) == [10.0, 2.5, 2.5] and distance[3] == np.inf
    west = int(facade[0])
    assert np.allclose(city.facade_start[west][0], 10.0) and np.allclose(
        city.facade_end[west][0], 10.0
    )
    for backend in ("numpy", "aot"):
        got, _ = BruteForceFacadeIndex(city, backend).nearest_facade(particles, 40.0)
        assert np.array_equal(got, facade)


@pytest.mark.parametrize("city_name, cell_m", [("default", 10.0), ("grid60", 7.0)])
def test_particle_ray_cast_equals_the_geometry_module_on_random_rays(city_name, cell_m):
    city = default_city() if city_name == "default" else grid_city(int(city_name[4:]))
    particles = _hard_poses(city, np.random.default_rng(7), 600, cell_m)
    for range_m in (5.0, 40.0):
        want_facade, want_distance = _geometry_first_facade(city, particles, range_m)
        facade, _, distance = first_hits(
            particles[:, 0],
            particles[:, 1],
            particles[:, 2],
            None,
            city.facade_start,
            city.facade_end,
            range_m,
        )
        assert np.array_equal(facade, want_facade) and np.array_equal(distance, want_distance)
        for kind in ("brute", "grid"):
            for backend in ("numpy", "aot"):
                got, _ = _index(kind, city, backend, cell_m).nearest_facade(particles, range_m)
                assert np.array_equal(got, want_facade), (kind, backend)
