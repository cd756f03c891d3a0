"""What a robot knows at the start: the prior of its particle filter (beyond the paper, as AMCL's
initial pose).

`StartPrior` has one job: draw the initial cloud. Its kinds (agent.config.StartConfig):
  - ``global``: uniform over the map's free space, uniform yaw (the paper's global localization;
    with the magnetometer the first measured yaw then replaces the yaw, agent/particle_filter.py);
  - ``pose``: x, y ~ N(pose, sigma_xy^2 I) in free space, yaw ~ N(pose yaw, sigma_yaw^2): what a
    user states about where the robot (or its formation) starts;
  - ``region``: uniform over the free space of a box or polygon, uniform yaw (then as global).

`check_start` is the one check of a StartConfig against a map (a pose off the map or inside a
building, a spread wider than the map, a region without free space): one line naming the option
and the value, raised before anything starts.
"""

from __future__ import annotations

import math

import numpy as np

from agent.config import StartConfig
from world.city_map import CityMap, MapError
from world.geometry import wrap_angle

_MAX_REJECTION_ROUNDS = 100
_REGION_PROBE_CELLS = 200  # a region is probed for free space on a grid of up to 200 x 200 points


def _polygon(region: tuple[float, ...]) -> np.ndarray:
    """(K, 2) vertices of a region: a box's four corners or the polygon as given."""
    if len(region) == 4:
        x0, y0, x1, y1 = region
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
    return np.asarray(region, dtype=np.float64).reshape(-1, 2)


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(N,) bool: even-odd rule, points (N, 2) against the closed polygon (K, 2)."""
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    a, b = polygon, np.roll(polygon, -1, axis=0)
    straddle = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.sum(straddle & (x < x_cross), axis=1) % 2 == 1


class StartPrior:
    """Robot `robot_id`'s initial cloud from a StartConfig (module docstring)."""

    def __init__(self, config: StartConfig, robot_id: int = 0) -> None:
        self.kind = config.kind
        self.sigma_xy_m = float(config.sigma_xy_m)
        self.sigma_yaw_rad = float(config.sigma_yaw_rad)
        self.pose: np.ndarray | None = None
        self.polygon: np.ndarray | None = None
        if self.kind == "pose":
            if config.pose_source != "given":
                raise ValueError(
                    "StartConfig.pose_source 'formation' is worked out per run "
                    "(deploy.run_setup.resolve_start) before a robot is built"
                )
            chosen = config.poses[robot_id] if robot_id < len(config.poses) else config.pose
            if chosen is None:
                raise ValueError(f"robot {robot_id}: no initial pose (agent.start.poses)")
            self.pose = np.array(chosen, dtype=np.float64)
            self.pose[2] = wrap_angle(self.pose[2])
        elif self.kind == "region":
            self.polygon = _polygon(config.region)

    @property
    def yaw_known(self) -> bool:
        """True when the start states a yaw (kind "pose"); else the yaw is uniform."""
        return self.kind == "pose"

    def describe(self) -> str:
        """One line for status and logs: which start the robot has."""
        if self.kind == "pose":
            x, y, yaw = self.pose
            return (
                f"initial pose ({x:.1f}, {y:.1f}, {yaw:.2f}) +- ({self.sigma_xy_m:g} m, "
                f"{self.sigma_yaw_rad:g} rad)"
            )
        if self.kind == "region":
            lo, hi = self.polygon.min(axis=0), self.polygon.max(axis=0)
            return (
                f"start region {len(self.polygon)} vertices in [{lo[0]:.0f}, {hi[0]:.0f}] x "
                f"[{lo[1]:.0f}, {hi[1]:.0f}] m"
            )
        return "global"

    def sample(self, n: int, rng: np.random.Generator, city: CityMap, is_free) -> np.ndarray:
        """(n, 3) initial particles; `is_free(points (N, 2)) -> (N,) bool` (the filter's own
        free-space test)."""
        if self.kind == "pose":
            return self._sample_pose(n, rng, city, is_free)
        if self.kind == "region":
            return sample_free_poses(n, rng, city, is_free, self.polygon)
        return sample_free_poses(n, rng, city, is_free)

    def _sample_pose(self, n: int, rng: np.random.Generator, city: CityMap, is_free):
        xy = draw_free_xy(
            n, lambda batch: self.pose[:2] + rng.normal(0.0, self.sigma_xy_m, (batch, 2)), is_free
        )
        if xy is None:
            raise MapError(
                f"map {city.name!r}: too little free space within {self.sigma_xy_m:g} m of the "
                f"initial pose {self.pose.tolist()} to draw {n} particles"
            )
        yaw = wrap_angle(self.pose[2] + rng.normal(0.0, self.sigma_yaw_rad, n))
        return np.column_stack([xy, yaw])


def draw_free_xy(n: int, draw, accept) -> np.ndarray | None:
    """(n, 2) points of `draw(batch) -> (batch, 2)` that `accept` (N,) keeps, by rejection in
    rounds of twice the missing count (at least 64); None if too few after
    _MAX_REJECTION_ROUNDS."""
    accepted: list[np.ndarray] = []
    total = 0
    for _ in range(_MAX_REJECTION_ROUNDS):
        if total >= n:
            break
        xy = draw(max(2 * (n - total), 64))
        keep = xy[accept(xy)]
        accepted.append(keep)
        total += len(keep)
    return np.concatenate(accepted)[:n] if total >= n else None


def sample_free_poses(
    n: int,
    rng: np.random.Generator,
    city: CityMap,
    is_free,
    polygon: np.ndarray | None = None,
) -> np.ndarray:
    """(n, 3) poses uniform over free space (bounds minus buildings, inside `polygon` if given),
    uniform yaw."""
    xmin, ymin, xmax, ymax = city.bounds
    accept = is_free
    if polygon is not None:
        lo, hi = polygon.min(axis=0), polygon.max(axis=0)
        xmin, ymin = max(xmin, lo[0]), max(ymin, lo[1])
        xmax, ymax = min(xmax, hi[0]), min(ymax, hi[1])

        def accept(xy):
            return is_free(xy) & inside_polygon(xy, polygon)

    xy = draw_free_xy(
        n,
        lambda batch: np.column_stack(
            [rng.uniform(xmin, xmax, batch), rng.uniform(ymin, ymax, batch)]
        ),
        accept,
    )
    if xy is None:
        where = "" if polygon is None else " in the start region"
        raise MapError(f"map {city.name!r}: too little free space{where} to sample {n} particles")
    yaw = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([xy, yaw])


def check_start(config: StartConfig, city: CityMap, n_robots: int) -> None:
    """ValueError (one line naming the option and the value) unless `config` can start on `city`
    with `n_robots` robots."""
    xmin, ymin, xmax, ymax = city.bounds
    diagonal_m = math.hypot(xmax - xmin, ymax - ymin)
    if config.kind == "pose":
        if config.sigma_xy_m > diagonal_m:
            raise ValueError(
                f"--initial-sigma / agent.start.sigma_xy_m {config.sigma_xy_m:g} m is wider than "
                f"the map {city.name!r} ({diagonal_m:.0f} m across): use the global start"
            )
        if config.poses and len(config.poses) != n_robots:
            raise ValueError(
                f"--initial-pose / agent.start.poses: {len(config.poses)} poses for {n_robots} "
                "robots (give one pose for the formation, or one per robot)"
            )
        named = [("agent.start.pose", config.pose)] if config.pose is not None else []
        named += [(f"agent.start.poses[{i}]", p) for i, p in enumerate(config.poses)]
        for name, pose in named:
            xy = np.array([pose[:2]], dtype=np.float64)
            if not city.in_bounds(xy)[0]:
                raise ValueError(
                    f"--initial-pose / {name} {list(pose)} is off the map {city.name!r} (bounds "
                    f"{[round(v, 1) for v in city.bounds]})"
                )
            inside = city.inside_building(xy)[0]
            if inside:
                raise ValueError(
                    f"--initial-pose / {name} {list(pose)} is inside a building of map "
                    f"{city.name!r}"
                )
    if config.kind == "region":
        polygon = _polygon(config.region)
        lo, hi = polygon.min(axis=0), polygon.max(axis=0)
        x0, y0 = max(xmin, lo[0]), max(ymin, lo[1])
        x1, y1 = min(xmax, hi[0]), min(ymax, hi[1])
        free = np.zeros(0, dtype=bool)
        if x0 < x1 and y0 < y1:
            gx, gy = np.meshgrid(
                np.linspace(x0, x1, _REGION_PROBE_CELLS), np.linspace(y0, y1, _REGION_PROBE_CELLS)
            )
            probe = np.column_stack([gx.ravel(), gy.ravel()])
            free = city.is_free(probe) & inside_polygon(probe, polygon)
        if not free.any():
            raise ValueError(
                f"--start-region / agent.start.region {list(config.region)} has no free space on "
                f"the map {city.name!r} (bounds {[round(v, 1) for v in city.bounds]})"
            )
