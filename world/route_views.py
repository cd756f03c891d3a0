"""The views robots actually get: camera poses along the routes the formations drive.

The robots' paths do not depend on noise or on their estimates (the formation controller steers
from the true poses), so a run's true trajectory is a function of the map, the world config and
the seed's start point alone: `formation_trajectory` replays it without rendering. The classifier's
route dataset (`swarm classifier dataset`, views "route") draws its camera poses from such
trajectories of dataset seeds (disjoint from evaluation seeds), slightly perturbed so that the
corridor around the driven paths is covered, and labels them by the camera's axis rule -- the rule
the particle filter's expected measurement uses (eqs 18-19).

Sampling (`route_view_poses`): every `stride`-th step of every robot of every (formation, seed);
each base pose gives `copies` poses jittered by N(0, position_jitter_m) per axis and
N(0, yaw_jitter_rad); a pose is kept only in free space. Views near a label change (the axis label
differs within +-edge_window_rad) and rare classes are drawn more often: a candidate's draw weight
is count(label) ** -class_balance (times edge_weight near an edge). Each kept view carries the
importance weight 1 / (its draw probability), normalised to mean 1, so that a weighted statistic
over the sample estimates the same statistic over the robots' own views (the class shares the
filter's likelihood divides by, the view calibration).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from world.checks import check_number
from world.city_map import CityMap
from world.config import WorldConfig, formation_preset
from world.env import formation_start_progress_m
from world.formation import FormationController
from world.robots import unicycle_step


def formation_trajectory(
    city: CityMap, world_config: WorldConfig, seed: int, steps: int
) -> np.ndarray:
    """(steps, n, 3) true poses of every robot of a run (all alive, no link events, no actions):
    what `SwarmWorld.reset(seed)` + `step()` give, without sensing."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    cfg = world_config
    controller = FormationController(city, cfg.formation, cfg.n_robots)
    controller.reset(formation_start_progress_m(seed, cfg, controller.route_length_m))
    poses = controller.initial_poses()
    out = np.empty((steps, cfg.n_robots, 3))
    out[0] = poses
    alive = np.ones(cfg.n_robots, dtype=bool)
    for k in range(1, steps):
        v, eta = controller.command(poses, cfg.time_step_s, active=alive)
        poses = unicycle_step(poses, v, eta, cfg.time_step_s)  # eq (1)
        out[k] = poses
    return out


@dataclass(frozen=True)
class RouteViewConfig:
    """How route views are drawn (module docstring); the defaults make the shipped model's data."""

    steps: int = 400  # steps per run (as `swarm experiment`)
    stride: int = 2  # every stride-th step of a run
    copies: int = 2  # jittered poses per base pose
    position_jitter_m: float = 0.4
    yaw_jitter_rad: float = math.radians(4.0)
    edge_window_rad: float = math.radians(10.0)  # "near an edge": a label change within +-this
    edge_weight: float = 2.0
    class_balance: float = 0.5  # draw weight count(label) ** -class_balance

    def __post_init__(self) -> None:
        for name in ("steps", "stride", "copies"):
            check_number(self, name, low=1, integer=True)
        for name in ("position_jitter_m", "yaw_jitter_rad", "edge_window_rad", "class_balance"):
            check_number(self, name, low=0.0)
        check_number(self, "edge_weight", low=0.0, low_open=True)


def near_edge(labeller, poses: np.ndarray, window_rad: float, probes: int = 4) -> np.ndarray:
    """(N,) bool: the axis label changes within +-window_rad of the pose's yaw (`probes` rays
    per side); `labeller(poses) -> labels` is the camera's axis rule."""
    poses = np.asarray(poses, dtype=np.float64)
    labels = np.asarray(labeller(poses))
    if window_rad <= 0:
        return np.zeros(len(poses), dtype=bool)
    offsets = np.concatenate(
        [
            np.linspace(-window_rad, 0.0, probes, endpoint=False),
            np.linspace(window_rad, 0.0, probes, endpoint=False),
        ]
    )
    turned = np.repeat(poses[:, None, :], len(offsets), axis=1)
    turned[:, :, 2] += offsets
    around = np.asarray(labeller(turned.reshape(-1, 3))).reshape(len(poses), len(offsets))
    return np.any(around != labels[:, None], axis=1)


def route_view_poses(
    city: CityMap,
    world_config: WorldConfig,
    formations: list[str],
    seeds: list[int],
    n_views: int,
    labeller,
    rng: np.random.Generator,
    config: RouteViewConfig = RouteViewConfig(),
) -> dict:
    """`n_views` camera poses drawn from the routes of `formations` x `seeds` (module docstring).

    Returns {"poses" (n, 3), "labels" (n,) (-1 = none), "groups" (n,) the dataset seed of each
    view, "near_edge" (n,) bool, "weights" (n,) importance weights (mean 1), "candidates": how many
    poses were drawn from, "candidate_label_counts": {label: count} over all candidates}."""
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    base, groups = [], []
    for name in formations:
        world = replace(
            world_config, formation=formation_preset(name, start=world_config.formation.start)
        )
        for seed in seeds:
            trajectory = formation_trajectory(city, world, seed, config.steps)[:: config.stride]
            base.append(trajectory.reshape(-1, 3))
            groups.append(np.full(trajectory.shape[0] * trajectory.shape[1], seed, dtype=np.int64))
    base_poses = np.concatenate(base)
    base_groups = np.concatenate(groups)
    candidates = np.repeat(base_poses, config.copies, axis=0)
    candidate_groups = np.repeat(base_groups, config.copies)
    candidates[:, :2] += rng.normal(0.0, config.position_jitter_m, (len(candidates), 2))
    candidates[:, 2] = np.angle(
        np.exp(1j * (candidates[:, 2] + rng.normal(0.0, config.yaw_jitter_rad, len(candidates))))
    )
    free = city.is_free(candidates[:, :2])
    candidates, candidate_groups = candidates[free], candidate_groups[free]
    labels = np.asarray(labeller(candidates), dtype=np.int64)
    edge = near_edge(labeller, candidates, config.edge_window_rad)
    values, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    weight = counts[inverse].astype(np.float64) ** -config.class_balance
    weight = np.where(edge, weight * config.edge_weight, weight)
    if n_views > len(candidates):
        raise ValueError(
            f"asked for {n_views} route views, the routes give only {len(candidates)} candidates: "
            f"more seeds or copies"
        )
    probability = weight / weight.sum()
    chosen = np.sort(rng.choice(len(candidates), size=n_views, replace=False, p=probability))
    importance = 1.0 / probability[chosen]
    return {
        "poses": candidates[chosen],
        "labels": labels[chosen],
        "groups": candidate_groups[chosen],
        "near_edge": edge[chosen],
        "weights": importance / importance.mean(),
        "candidates": int(len(candidates)),
        "candidate_label_counts": {int(v): int(c) for v, c in zip(values, counts)},
        "config": asdict(config),
    }
