"""A line formation of unicycles driving along the city's closed route, sweeping their cameras.

Slots: robots fill rows of at most ``max_per_row`` robots; a row is a line perpendicular to the
direction of travel with ``spacing_m`` between neighbours (robot 0 rightmost), rows follow each
other ``spacing_m`` apart along the route. The formation centre moves along ``city.route`` (closed
loop, arc-length parametrised) at ``speed_mps``, slowed down while robots lag behind their slots.
Each row is shrunk so that its slots keep ``slot_clearance_m`` from every facade and from the bounds
(ray cast along the row), and every target is checked with ``city.is_free``.

Tracking with a unicycle: the desired velocity is the slot's velocity plus a proportional pull
towards the slot; the linear speed is that velocity projected on the new heading. A unicycle
moves where it faces, so "look at the facades" and "follow the street" share the heading; each
``heading_sweep_period_s`` is split in two phases:
- drive (``1 - look_fraction`` of the period): the formation advances; the heading is the
  tracking direction plus one full sinusoid of ``heading_sweep_amplitude_rad`` (faded while a robot
  is far from its slot), so the row weaves a little and the cameras swing to both sides; robot i's
  sinusoid is shifted by ``i * heading_sweep_phase_step_rad`` (0 by default: all sweep together), so
  with a step neighbours look different ways at the same time;
- look (``look_fraction``): the formation centre stops; each robot turns in place towards the
  side of the street whose facade is nearer (ray cast along the row), panning smoothly out to
  ``look_amplitude_rad`` and back (no hold: every step views the facades from a new angle, and a
  landmark label cannot tell positions apart along the viewing ray, so many angles pin the
  position). Robots still more than ``look_tolerance_m`` from their slot keep catching up.
The mean speed of the formation is thus ``speed_mps * (1 - look_fraction)``. A safety check stops
the linear motion of any robot whose commanded step would end in (or within
``safety_clearance_m`` of) a building or the bounds, or cross a facade; turning in place is always
allowed. Everything is deterministic.

Split (``split_lag_m`` > 0, the ``split`` preset): group B (ids >= ceil(n / 2)) gets slots that fall
behind group A's along the route by up to ``split_lag_m`` and then close up again (``split_lag_m``
docstring). On a closed route that starts near a corner (the default city: start (20, 0), the
route's last leg comes down the x = 0 street), B turns round and drives back up the other street
while A drives on, so the two groups are out of radio range for a while, then B catches up.
"""

from __future__ import annotations

import math

import numpy as np

from world.city_map import CityMap
from world.config import FormationConfig
from world.geometry import first_ray_segment_hit, wrap_angle
from world.robots import unicycle_step


class FormationController:
    """Commands (v [m/s], eta [rad/s]) for n robots; call ``command`` once per world step."""

    def __init__(self, city: CityMap, formation_config: FormationConfig, n_robots: int) -> None:
        """formation_config checks itself (world/config.py); n_robots > 0 is WorldConfig's check."""
        if int(n_robots) != n_robots or n_robots < 1:
            raise ValueError(f"n_robots must be a positive integer, got {n_robots}")
        cfg = formation_config
        max_per_row = cfg.max_per_row
        self.city = city
        self.config = cfg
        self.n_robots = int(n_robots)
        self.slot_clearance_m = float(cfg.slot_clearance_m)
        self.safety_clearance_m = float(cfg.safety_clearance_m)
        self.tracking_gain_per_s = float(cfg.tracking_gain_per_s)
        self.corner_smoothing_m = float(cfg.corner_smoothing_m)
        self.look_fraction = float(cfg.look_fraction)
        self.look_tolerance_m = float(cfg.look_tolerance_m)
        self._route = _closed_route(city)
        seg = np.roll(self._route, -1, axis=0) - self._route
        self._seg_length_m = np.hypot(seg[:, 0], seg[:, 1])
        self._cum_length_m = np.concatenate([[0.0], np.cumsum(self._seg_length_m)])
        self.route_length_m = float(self._cum_length_m[-1])
        _check_route_free(city, self._route)
        # Slot layout: row index and centred lateral offset of each robot.
        per_row = min(self.n_robots, int(max_per_row))
        ids = np.arange(self.n_robots)
        self._row = ids // per_row
        column = ids % per_row
        row_sizes = np.bincount(self._row)
        self._nominal_offset_m = (column - (row_sizes[self._row] - 1) / 2.0) * cfg.spacing_m
        self.n_rows = int(row_sizes.size)
        self._split_group = ids >= (self.n_robots + 1) // 2  # group B of the split formation
        self._last_slots = None  # ((progress, time), targets, tangents) of slot_targets
        self.reset()

    # ---- state ----------------------------------------------------------------------------
    def reset(self, start_progress_m: float = 0.0) -> None:
        """Back to time 0, the formation centre at arc length ``start_progress_m`` of the route."""
        if not np.isfinite(start_progress_m):
            raise ValueError(f"start_progress_m must be finite, got {start_progress_m}")
        self.time_s = 0.0
        self.progress_m = float(np.mod(start_progress_m, self.route_length_m))
        self._was_looking = False
        self._look_side = np.ones(self.n_robots)

    def initial_poses(self) -> np.ndarray:
        """(n, 3) start formation: every robot on its slot, facing along the route."""
        targets, tangents = self.slot_targets(self.progress_m, self.time_s)
        return np.column_stack([targets, np.arctan2(tangents[:, 1], tangents[:, 0])])

    def centre_pose(self) -> np.ndarray:
        """(3,) the formation centre now: its route point, facing along the route."""
        tangent = self.route_tangent(self.progress_m)
        x, y = self.route_point(self.progress_m)
        return np.array([x, y, np.arctan2(tangent[1], tangent[0])])

    # ---- geometry -------------------------------------------------------------------------
    def route_point(self, s_m: np.ndarray) -> np.ndarray:
        """(..., 2) point of the closed route at arc length s_m (wrapped)."""
        s = np.mod(np.asarray(s_m, dtype=float), self.route_length_m)
        seg = np.clip(
            np.searchsorted(self._cum_length_m, s, side="right") - 1, 0, len(self._seg_length_m) - 1
        )
        frac = (s - self._cum_length_m[seg]) / self._seg_length_m[seg]
        start = self._route[seg]
        end = self._route[(seg + 1) % len(self._route)]
        return start + frac[..., None] * (end - start)

    def route_tangent(self, s_m: np.ndarray) -> np.ndarray:
        """(..., 2) unit direction of travel, smoothed over corner_smoothing_m around corners."""
        s = np.asarray(s_m, dtype=float)
        delta = self.route_point(s + self.corner_smoothing_m) - self.route_point(
            s - self.corner_smoothing_m
        )
        norm = np.hypot(delta[..., 0], delta[..., 1])
        if np.any(norm < 1e-9):
            raise ValueError(
                "route doubles back on itself within corner_smoothing_m; cannot define a direction"
            )
        return delta / norm[..., None]

    def split_lag_m(self, time_s: float) -> np.ndarray:
        """(n,) how far [m] each robot's slot falls behind the formation centre along the route
        (split).

        Group B (ids >= ceil(n / 2)) lags by split_lag_m * ramp(t): a half-cosine up over
        split_ramp_s from split_start_s, held for split_hold_s, and back down over split_ramp_s;
        group A never lags.
        """
        cfg = self.config
        lag = np.zeros(self.n_robots)
        if cfg.split_lag_m == 0.0 or self.n_robots < 2:
            return lag
        t = time_s - cfg.split_start_s
        ramp = cfg.split_ramp_s
        if t <= 0.0 or t >= 2.0 * ramp + cfg.split_hold_s:
            return lag
        if t < ramp:
            level = 0.5 - 0.5 * math.cos(math.pi * t / ramp)
        elif t <= ramp + cfg.split_hold_s:
            level = 1.0
        else:
            level = 0.5 + 0.5 * math.cos(math.pi * (t - ramp - cfg.split_hold_s) / ramp)
        lag[self._split_group] = cfg.split_lag_m * level
        return lag

    def slot_targets(
        self, progress_m: float, time_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Slot positions (n, 2) and route tangents (n, 2) for the formation centre at progress_m.

        ``time_s`` (default: the controller's time) sets the split lag of group B. The last result
        is kept: command() asks for this step's slots, which the step before computed as its next
        ones.
        """
        time_s = self.time_s if time_s is None else float(time_s)
        key = (float(progress_m), time_s)
        if self._last_slots is not None and self._last_slots[0] == key:
            return self._last_slots[1].copy(), self._last_slots[2].copy()
        lag = self.split_lag_m(time_s)
        row = self._row
        robot_s = progress_m - row * self.config.spacing_m - lag  # (n,) arc length of each slot
        centre = self.route_point(robot_s)  # (n, 2)
        tangent = self.route_tangent(robot_s)  # (n, 2)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])  # left of travel
        free_left = _ray_free_distance(self.city, centre, normal)  # (n,)
        free_right = _ray_free_distance(self.city, centre, -normal)
        hi = free_left - self.slot_clearance_m  # allowed offsets [lo, hi]
        lo = -(free_right - self.slot_clearance_m)
        nominal = self._nominal_offset_m
        max_pos = np.zeros(self.n_rows)
        max_neg = np.zeros(self.n_rows)
        np.maximum.at(max_pos, row, np.maximum(nominal, 0.0))
        np.maximum.at(max_neg, row, np.maximum(-nominal, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            robot_scale = np.minimum(
                np.where(max_pos[row] > 0, np.maximum(hi, 0.0) / max_pos[row], 1.0),
                np.where(max_neg[row] > 0, np.maximum(-lo, 0.0) / max_neg[row], 1.0),
            )
        scale = np.ones(self.n_rows)
        np.minimum.at(scale, row, np.clip(robot_scale, 0.0, 1.0))  # the whole row shrinks alike
        offset = nominal * scale[row]
        narrow = lo > hi  # street narrower than two clearances: keep to its middle
        offset = np.where(narrow, 0.5 * (lo + hi), np.clip(offset, lo, hi))
        targets = centre + offset[:, None] * normal
        blocked = ~self.city.is_free(targets)
        targets[blocked] = centre[blocked]  # the route itself is free (checked at construction)
        self._last_slots = (key, targets.copy(), tangent.copy())
        return targets, tangent

    # ---- control --------------------------------------------------------------------------
    def is_looking(self, time_s: float) -> bool:
        """True in the stop-and-look part of the sweep period that contains time_s."""
        period_s = self.config.heading_sweep_period_s
        return math.fmod(time_s, period_s) >= (1.0 - self.look_fraction) * period_s

    def command(
        self, poses: np.ndarray, dt_s: float, active: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v [m/s], eta [rad/s]) for every robot from the true poses; advances the formation by
        dt_s.

        ``active`` (n,) bool: robots still driving; the others get zero commands and are not waited
        for.
        """
        p = np.asarray(poses, dtype=float)
        if p.shape != (self.n_robots, 3):
            raise ValueError(f"poses must have shape ({self.n_robots}, 3), got {p.shape}")
        if not np.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
        alive = (
            np.ones(self.n_robots, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        )
        if alive.shape != (self.n_robots,):
            raise ValueError(f"active must have shape ({self.n_robots},), got {alive.shape}")
        cfg = self.config
        next_time = self.time_s + dt_s
        looking = self.is_looking(next_time)
        targets_now, _ = self.slot_targets(self.progress_m, self.time_s)
        worst_lag_m = (
            float(np.hypot(*(targets_now - p[:, :2]).T)[alive].max()) if alive.any() else 0.0
        )
        pace = float(np.clip(1.0 - (worst_lag_m - 2.0) / 4.0, 0.25, 1.0))  # wait for stragglers
        next_progress = self.progress_m + (0.0 if looking else pace * cfg.speed_mps * dt_s)
        targets_next, tangents_next = self.slot_targets(next_progress, next_time)
        # Desired velocity: slot velocity (feed-forward) + pull towards the slot.
        error = targets_next - p[:, :2]
        error_m = np.hypot(error[:, 0], error[:, 1])
        desired = (targets_next - targets_now) / dt_s + self.tracking_gain_per_s * error
        path_heading = np.arctan2(tangents_next[:, 1], tangents_next[:, 0])
        track_heading = np.where(
            np.hypot(desired[:, 0], desired[:, 1]) > 1e-6,
            np.arctan2(desired[:, 1], desired[:, 0]),
            path_heading,
        )
        amplitude = cfg.heading_sweep_amplitude_rad
        if looking:
            # Stopped (unless still catching up): turn towards the nearer facades, hold, turn back.
            if not self._was_looking:
                self._look_side = self._facade_side(targets_next, tangents_next)
            period_s = cfg.heading_sweep_period_s
            u = (math.fmod(next_time, period_s) - (1.0 - self.look_fraction) * period_s) / (
                self.look_fraction * period_s
            )
            look = math.sin(math.pi * u)  # pan out to look_amplitude_rad and back, no hold
            catching_up = error_m > self.look_tolerance_m
            heading_wanted = np.where(
                catching_up,
                track_heading,
                path_heading + self._look_side * cfg.look_amplitude_rad * look,
            )
        else:
            # Driving: track the slot while a full sinusoid sweeps the heading to both sides.
            drive_s = (1.0 - self.look_fraction) * cfg.heading_sweep_period_s
            # robot i: i x step
            phase_rad = np.arange(self.n_robots) * cfg.heading_sweep_phase_step_rad
            sweep = amplitude * np.sin(
                2.0 * math.pi * math.fmod(next_time, cfg.heading_sweep_period_s) / drive_s
                + phase_rad
            )
            catching_up = np.zeros(self.n_robots, dtype=bool)
            # sweep fades when far off
            heading_wanted = track_heading + sweep / (1.0 + (error_m / 2.0) ** 2)
        self._was_looking = looking
        eta = np.clip(
            wrap_angle(heading_wanted - p[:, 2]) / dt_s,
            -cfg.max_turn_rate_radps,
            cfg.max_turn_rate_radps,
        )
        new_yaw = p[:, 2] + dt_s * eta
        v = np.clip(
            desired[:, 0] * np.cos(new_yaw) + desired[:, 1] * np.sin(new_yaw),
            0.0,
            cfg.max_speed_mps,
        )
        if looking:
            v = np.where(catching_up, v, 0.0)
        v = np.where(alive, v, 0.0)
        eta = np.where(alive, eta, 0.0)
        v = np.where(self.motion_is_safe(p, v, eta, dt_s), v, 0.0)
        self.progress_m = next_progress
        self.time_s = next_time
        return v, eta

    def _facade_side(self, points: np.ndarray, tangents: np.ndarray) -> np.ndarray:
        """(n,) +1 where the nearest facade across the street is on the left of travel, else -1."""
        normal = np.column_stack([-tangents[:, 1], tangents[:, 0]])
        left = _ray_facade_distance(self.city, points, normal)
        right = _ray_facade_distance(self.city, points, -normal)
        return np.where(left <= right, 1.0, -1.0)

    def motion_is_safe(
        self, poses: np.ndarray, v: np.ndarray, eta: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """(n,) bool: the eq (1) step ends free with safety clearance and crosses no facade."""
        start = poses[:, :2]
        end = unicycle_step(poses, v, eta, dt_s)[:, :2]
        return (
            self.city.is_free(end)
            & (_clearance_m(self.city, end) >= self.safety_clearance_m)
            & ~_segments_cross_facades(self.city, start, end)
        )


# ---- geometry helpers (vectorised over points x facades) --------------------------------------
def _closed_route(city: CityMap) -> np.ndarray:
    route = np.asarray(city.route, dtype=float)
    if route.ndim != 2 or route.shape[1] != 2 or len(route) < 3:
        raise ValueError(
            f"city.route must be a (P >= 3, 2) closed loop of waypoints, got shape {route.shape}"
        )
    if not np.all(np.isfinite(route)):
        raise ValueError("city.route contains NaN or infinite values")
    if np.allclose(route[0], route[-1]):
        route = route[:-1]
    seg = np.roll(route, -1, axis=0) - route
    if np.any(np.hypot(seg[:, 0], seg[:, 1]) < 1e-9):
        raise ValueError("city.route has repeated consecutive waypoints")
    return route


def _check_route_free(city: CityMap, route: np.ndarray) -> None:
    bad = np.flatnonzero(~city.is_free(route))
    if bad.size:
        raise ValueError(
            f"city.route waypoint {bad[0]} at {route[bad[0]].tolist()} is inside a building or out "
            "of bounds"
        )
    crossing = np.flatnonzero(_segments_cross_facades(city, route, np.roll(route, -1, axis=0)))
    if crossing.size:
        raise ValueError(f"city.route segment {crossing[0]} crosses a building facade")


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _ray_free_distance(city: CityMap, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(R,) distance from each origin along its unit direction to the first facade or the bounds."""
    xmin, ymin, xmax, ymax = city.bounds
    o, d = origins, directions
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(
            d[:, 0] > 0,
            (xmax - o[:, 0]) / d[:, 0],
            np.where(d[:, 0] < 0, (xmin - o[:, 0]) / d[:, 0], np.inf),
        )
        ty = np.where(
            d[:, 1] > 0,
            (ymax - o[:, 1]) / d[:, 1],
            np.where(d[:, 1] < 0, (ymin - o[:, 1]) / d[:, 1], np.inf),
        )
    return np.minimum(
        np.maximum(np.minimum(tx, ty), 0.0), _ray_facade_distance(city, origins, directions)
    )


def _ray_facade_distance(city: CityMap, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(R,) distance along each ray to the first facade (inf if none)."""
    return first_ray_segment_hit(origins, directions, city.facade_start, city.facade_end)[0]


def _segments_cross_facades(city: CityMap, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(N,) bool: segment start -> end intersects some facade."""
    if len(city.facade_start) == 0:
        return np.zeros(len(start), dtype=bool)
    d = (end - start)[:, None, :]  # (N, 1, 2)
    e = (city.facade_end - city.facade_start)[None, :, :]
    rel = city.facade_start[None, :, :] - start[:, None, :]
    denom = _cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(rel, e) / denom
        u = _cross(rel, d) / denom
    hit = (np.abs(denom) > 1e-12) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
    return hit.any(axis=1)


def _clearance_m(city: CityMap, points: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the nearest facade segment or bound."""
    xmin, ymin, xmax, ymax = city.bounds
    to_bounds = np.minimum.reduce(
        [points[:, 0] - xmin, xmax - points[:, 0], points[:, 1] - ymin, ymax - points[:, 1]]
    )
    if len(city.facade_start) == 0:
        return to_bounds
    a = city.facade_start[None, :, :]
    e = (city.facade_end - city.facade_start)[None, :, :]
    rel = points[:, None, :] - a  # (N, F, 2)
    length_sq = np.maximum(np.einsum("nfk,nfk->nf", e, e), 1e-12)
    frac = np.clip(np.einsum("nfk,nfk->nf", rel, e) / length_sq, 0.0, 1.0)
    closest = a + frac[..., None] * e
    gap = points[:, None, :] - closest
    return np.minimum(to_bounds, np.sqrt(np.einsum("nfk,nfk->nf", gap, gap)).min(axis=1))
