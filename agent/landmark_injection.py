"""Landmark-conditioned sensor resetting (beyond the paper; Lenser & Veloso 2000, "Sensor
resetting localization", with the proposal of Thrun et al.'s Mixture MCL): particles drawn where
the evidence says, not uniformly.

A uniform cloud cannot cover a real district (2000-20,000 particles over 0.5 km^2 is one per
25-250 m^2, while a view pins the pose to a strip of a few m^2 per metre of facade). When the
fused vector confidently names a landmark l (its probability >= min_probability) and the cloud
gives little weight to poses that would see l (less than support_mass), a fraction of the
particles is replaced, at resampling, by poses from which l is what the camera axis shows:

  1. yaw ~ the measured yaw's density (magnetometer, von Mises) -- or uniform without one;
  2. a facade f of l, with probability ~ its length x how squarely it faces the measured heading
     (|cos| of the angle between the heading and the facade's inward normal; facades turned away
     are never chosen), and a point on it uniform along its length;
  3. the camera distance d ~ U(min_distance_m, camera range), the pose = point - d (cos, sin)(yaw);
  4. kept only if the filter's own ray cast (the compiled kernel of eqs 18-19, occlusion
     included) gives landmark l from that pose in free space.

Steps 2-3 draw uniformly over the area from which l's facades are in front of the camera at
range <= R, so the kept poses are uniform over {x : the axis at yaw first hits l}: the sensor
model p(x | "I see l") up to its constant. The fraction is
max_fraction * (1 - mass_l / support_mass): none once the cloud already explains the view
(a converged robot looking at l is never reset), all of max_fraction when no particle sees l.
Resetting acts while the robot is lost, or global without an initial pose (the pipeline's rule,
agent/robot.py): reset poses ignore the prior, so a robot told where it starts is reset only once
it is lost, and a robot that is tracking never. "None" views are evidence in the measurement
model itself (agent/measurement_model.py: a particle expecting a landmark is weighted by
p(none)), not a reason to reset.
"""

from __future__ import annotations

import numpy as np

from agent.config import LandmarkInjectionConfig
from world.city_map import CityMap
from world.geometry import wrap_angle

_CANDIDATES_PER_POSE = 4  # candidates drawn per wanted pose and round (most pass the ray check)
_ROUNDS = 3


class LandmarkConditionedInjector:
    """Which landmark a vector names, how many particles to reset, and poses that see it."""

    def __init__(
        self, city: CityMap, config: LandmarkInjectionConfig, camera_range_m: float
    ) -> None:
        self.config = config
        self.n_landmarks = city.n_landmarks
        self.camera_range_m = float(camera_range_m)
        self.min_distance_m = min(float(config.min_distance_m), 0.5 * self.camera_range_m)
        landmark = city.facade_landmark
        self._facades = [np.flatnonzero(landmark == c) for c in range(city.n_landmarks)]
        self._start, self._end = city.facade_start, city.facade_end
        self._normal, self._length = city.facade_normal, city.facade_length

    @property
    def enabled(self) -> bool:
        return self.config.max_fraction > 0

    def named_landmark(self, probs: np.ndarray) -> int | None:
        """The landmark class the vector names with probability >= min_probability, else None."""
        if not self.enabled:
            return None
        landmarks = np.asarray(probs, dtype=np.float64)[: self.n_landmarks]
        best = int(np.argmax(landmarks))
        return best if landmarks[best] >= self.config.min_probability else None

    def fraction(self, mass_seeing: float) -> float:
        """Share of the particles to reset, given the cloud's weight on poses that see the
        landmark."""
        support = self.config.support_mass
        if not self.enabled or mass_seeing >= support:
            return 0.0
        return self.config.max_fraction * (1.0 - mass_seeing / support)

    def poses(
        self,
        landmark: int,
        n: int,
        yaw_rad: float | None,
        sample_yaw,
        view,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Up to n (M, 3) poses from which `landmark` is first on the camera axis (module
        docstring). ``sample_yaw(m) -> (m,)`` draws yaws about the measured one (None: uniform);
        ``view(poses)`` is the measurement model's ray cast (a View: ``building`` the class on
        the axis or -1, ``free``)."""
        facades = self._facades[landmark]
        if n < 1 or not len(facades):
            return np.zeros((0, 3))
        if yaw_rad is None:
            weight = self._length[facades].copy()
        else:
            heading = np.array([np.cos(yaw_rad), np.sin(yaw_rad)])
            # a facade is seen from its outward side: its normal points back at the camera
            weight = self._length[facades] * np.maximum(-(self._normal[facades] @ heading), 0.0)
        if not weight.sum() > 0:
            return np.zeros((0, 3))
        chosen_probability = weight / weight.sum()
        kept: list[np.ndarray] = []
        total = 0
        for _ in range(_ROUNDS):
            m = _CANDIDATES_PER_POSE * (n - total)
            f = facades[rng.choice(len(facades), m, p=chosen_probability)]
            t = rng.uniform(0.0, 1.0, m)[:, None]
            point = self._start[f] + t * (self._end[f] - self._start[f])
            yaw = sample_yaw(m) if yaw_rad is not None else rng.uniform(-np.pi, np.pi, m)
            distance = rng.uniform(self.min_distance_m, self.camera_range_m, m)[:, None]
            xy = point - distance * np.column_stack([np.cos(yaw), np.sin(yaw)])
            candidates = np.column_stack([xy, wrap_angle(yaw)])
            seen = view(candidates)
            good = candidates[(seen.building == landmark) & seen.free]
            kept.append(good[: n - total])
            total += len(kept[-1])
            if total >= n:
                break
        return np.concatenate(kept)
