"""``SwarmWorld``: the simulated swarm as a parallel multi-agent environment (PettingZoo-style).

One step k: formation commands -> true motion, eq (1) -> noisy odometry u_i(k) and magnetometer
yaw -> camera images z_i(k) -> communication graph G(k) (range r, then link overrides, then dead
robots removed) -> one ``Observation`` per alive robot. Observations carry no ground truth;
``ground_truth()`` is the separate view for the recorder and the metrics.

Randomness: ``reset(seed)`` spawns independent streams from ``numpy.random.SeedSequence(seed)``:
child 0 odometry noise, child 1 magnetometer noise, child 2 + i robot i's camera noise. Noise is
drawn for every robot (alive or not), so results never depend on iteration order or on removals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from world import sensors
from world.camera import CameraRenderer
from world.city_map import CityMap
from world.comm_graph import LinkOverrides, adjacency_from_positions, connected_components
from world.config import WorldConfig
from world.formation import FormationController
from world.robots import unicycle_step


@dataclass(frozen=True)
class Observation:
    """What robot ``robot_id`` senses at step k (no pose, no label)."""

    robot_id: int
    step: int
    time_s: float
    image: np.ndarray  # (H, W, 3) uint8, read-only
    odometry_v_mps: float  # v_bar_i(k)
    odometry_eta_radps: float  # eta_bar_i(k)
    yaw_rad: float  # phi_bar_i(k), magnetometer
    neighbours: tuple[int, ...]  # sorted ids of the robots it can talk to in G(k)


@dataclass(frozen=True)
class GroundTruth:
    """The world's view at step k; robots never receive it."""

    step: int
    time_s: float
    poses: np.ndarray  # (n, 3) true (x_m, y_m, yaw_rad) of every robot (dead ones frozen)
    labels: np.ndarray  # (n,) building id each camera sees, or NONE_LABEL
    adjacency: np.ndarray  # (n, n) bool G(k) after overrides; dead robots have no links
    components: list[list[int]]  # connected components of the alive robots
    alive: np.ndarray  # (n,) bool


def formation_start_progress_m(
    seed: int, world_config: WorldConfig, route_length_m: float
) -> float:
    """Arc length of the route where the formation starts: drawn from the seed ("seeded", a stream
    of its own, spawned after the odometry, magnetometer and camera streams, which it leaves
    unchanged), or 0 ("route")."""
    if world_config.formation.start != "seeded":
        return 0.0
    children = np.random.SeedSequence(int(seed)).spawn(3 + int(world_config.n_robots))
    return float(np.random.default_rng(children[-1]).uniform(0.0, route_length_m))


class SwarmWorld:
    """Robots driving in formation through ``city``; see the module docstring for one step."""

    def __init__(self, city: CityMap, world_config: WorldConfig, renderer=None) -> None:
        cfg = world_config
        if renderer is None:
            renderer = CameraRenderer(city, cfg.camera)
        self.city = city
        self.config = cfg
        self.renderer = renderer
        self.n_robots = int(cfg.n_robots)
        self.possible_agents: list[int] = list(range(self.n_robots))
        self.agents: list[int] = []
        self.links = LinkOverrides(self.n_robots)
        self.controller = FormationController(city, cfg.formation, self.n_robots)
        self._step: int | None = None

    # ---- environment API ------------------------------------------------------------------
    def reset(self, seed: int) -> dict[int, Observation]:
        """Start formation at step 0 (zero odometry), fresh noise streams, all robots alive, links
        healed."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        seed_sequence = np.random.SeedSequence(int(seed))
        children = seed_sequence.spawn(2 + self.n_robots)
        self._odometry_rng = np.random.default_rng(children[0])
        self._magnetometer_rng = np.random.default_rng(children[1])
        self._camera_rngs = [np.random.default_rng(child) for child in children[2:]]
        start_progress_m = formation_start_progress_m(
            int(seed), self.config, self.controller.route_length_m
        )
        self._alive = np.ones(self.n_robots, dtype=bool)
        self.agents = list(self.possible_agents)
        self.links.heal()
        self.controller.reset(start_progress_m)
        self._poses = self.controller.initial_poses()
        self._step = 0
        zero = np.zeros(self.n_robots)
        return self._sense(zero, zero)

    def step(self, actions: dict[int, tuple[float, float]] | None = None) -> dict[int, Observation]:
        """Advance one time step T; returns observations of the alive robots.

        ``actions`` (optional): ``{robot_id: (v_mps, eta_radps)}`` replaces the formation's command
        for those robots (the safety check still stops motion into buildings). None: the formation
        drives.
        """
        if self._step is None:
            raise RuntimeError("call reset(seed) before step()")
        dt_s = self.config.time_step_s
        v, eta = self.controller.command(self._poses, dt_s, active=self._alive)
        if actions:
            v, eta = self._override(actions, v, eta, dt_s)
        self._poses = unicycle_step(self._poses, v, eta, dt_s)  # eq (1)
        self._step += 1
        v_bar, eta_bar = sensors.odometry(v, eta, self.config.noise, self._odometry_rng)
        return self._sense(v_bar, eta_bar)

    def _check_robot_id(self, robot_id: int, caller: str) -> None:
        """After reset(), an int id in 0..n-1, else one clear error (remove_agent,
        readmit_agent)."""
        if self._step is None:
            raise RuntimeError(f"call reset(seed) before {caller}()")
        if (
            isinstance(robot_id, bool)
            or not isinstance(robot_id, (int, np.integer))
            or not 0 <= robot_id < self.n_robots
        ):
            raise ValueError(f"robot id {robot_id!r} is outside the swarm (0..{self.n_robots - 1})")

    def remove_agent(self, robot_id: int) -> None:
        """Robot dies now: no more observations, no links (from the next step), it stops moving."""
        self._check_robot_id(robot_id, "remove_agent")
        if not self._alive[robot_id]:
            raise ValueError(f"robot {robot_id} was already removed")
        self._alive[robot_id] = False
        self.agents = [i for i in self.possible_agents if self._alive[i]]

    def readmit_agent(self, robot_id: int) -> None:
        """A removed robot is back (its process restarted): observations and links from the next
        step."""
        self._check_robot_id(robot_id, "readmit_agent")
        if self._alive[robot_id]:
            raise ValueError(f"robot {robot_id} is in the world already")
        self._alive[robot_id] = True
        self.agents = [i for i in self.possible_agents if self._alive[i]]

    def ground_truth(self) -> GroundTruth:
        """True poses, labels, graph and components of the current step."""
        if self._step is None:
            raise RuntimeError("call reset(seed) before ground_truth()")
        if self._labels is None:
            self._labels = np.asarray(self.renderer.labels(self._poses), dtype=np.int64)
        return GroundTruth(
            step=self._step,
            time_s=self._time_s(),
            poses=self._poses.copy(),
            labels=self._labels.copy(),
            adjacency=self._adjacency.copy(),
            components=[list(c) for c in self._components],
            alive=self._alive.copy(),
        )

    # ---- internals ------------------------------------------------------------------------
    def _time_s(self) -> float:
        return self._step * self.config.time_step_s

    def _sense(self, v_bar: np.ndarray, eta_bar: np.ndarray) -> dict[int, Observation]:
        yaw_bar = sensors.magnetometer(self._poses[:, 2], self.config.noise, self._magnetometer_rng)
        range_graph = adjacency_from_positions(self._poses[:, :2], self.config.comm_range_m)
        adjacency = self.links.apply(range_graph)
        adjacency[~self._alive, :] = False
        adjacency[:, ~self._alive] = False
        self._adjacency = adjacency
        alive_ids = np.flatnonzero(self._alive)
        self._components = [
            [int(alive_ids[m]) for m in c]
            for c in connected_components(adjacency[np.ix_(alive_ids, alive_ids)])
        ]
        self._labels = None
        time_s = self._time_s()
        observations = {}
        images = self.renderer.render_batch(
            self._poses[alive_ids], [self._camera_rngs[i] for i in alive_ids]
        )
        for slot, i in enumerate(alive_ids.tolist()):
            image = np.array(images[slot])  # its own (read-only) buffer per observation
            image.setflags(write=False)
            observations[i] = Observation(
                robot_id=i,
                step=self._step,
                time_s=time_s,
                image=image,
                odometry_v_mps=float(v_bar[i]),
                odometry_eta_radps=float(eta_bar[i]),
                yaw_rad=float(yaw_bar[i]),
                neighbours=tuple(np.flatnonzero(adjacency[i]).tolist()),
            )
        return observations

    def _override(
        self, actions, v: np.ndarray, eta: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        v, eta = v.copy(), eta.copy()
        for robot_id, command in actions.items():
            if robot_id not in self.agents:
                raise ValueError(
                    f"action for robot {robot_id!r}, which is not an alive agent {self.agents}"
                )
            try:
                values = np.asarray(command, dtype=float)
            except (TypeError, ValueError):
                values = np.full(1, np.nan)
            if values.shape != (2,) or not np.all(np.isfinite(values)):
                raise ValueError(
                    f"action for robot {robot_id} must be finite (v_mps, eta_radps), got "
                    f"{command!r}"
                )
            v[robot_id], eta[robot_id] = values
        safe = self.controller.motion_is_safe(self._poses, v, eta, dt_s)
        return np.where(safe, v, 0.0), eta
