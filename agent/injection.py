"""Augmented MCL random-particle injection (Thrun, Burgard & Fox, Probabilistic Robotics 8.3.5; as
nav2_amcl).

w_slow / w_fast are slow / fast averages of the measurement likelihood relative to that of random
free-space poses (the filter's view log-ratio), and at resampling a fraction
max(0, 1 - w_fast / max(w_slow, min_score)) (capped at max_fraction) of the particles is replaced by
uniform free-space poses. See agent/particle_filter.py for why it is gentle by default.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agent.config import InjectionConfig


class AugmentedMCLInjector:
    """Tracks w_slow / w_fast and replaces a random subset of particles by free-space poses."""

    def __init__(self, config: InjectionConfig) -> None:
        self.alpha_slow = config.alpha_slow
        self.alpha_fast = config.alpha_fast
        self.max_fraction = config.max_fraction
        self.min_score = config.min_score
        self.skip_none_views = config.skip_none_views
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.max_fraction > 0

    def reset(self) -> None:
        # likelihood relative to random poses: 1 = no better than random
        self.w_slow = self.w_fast = 1.0

    def track(self, view_log_ratio: float) -> None:
        """Update the averages with one view's log(likelihood of the cloud / likelihood of random
        poses)."""
        score = float(np.exp(np.clip(view_log_ratio, -50.0, 50.0)))
        self.w_slow += self.alpha_slow * (score - self.w_slow)
        self.w_fast += self.alpha_fast * (score - self.w_fast)

    def fraction(self) -> float:
        """max(0, 1 - w_fast / max(w_slow, min_score)), capped at max_fraction.

        w_* are relative to random poses, so min_score > 1 also injects when the filter has never
        explained the views clearly better than random guessing (wrong from the start).
        """
        reference = max(self.w_slow, self.min_score)
        return float(min(max(0.0, 1.0 - self.w_fast / reference), self.max_fraction))

    def inject(
        self,
        particles: np.ndarray,
        fraction: float,
        rng: np.random.Generator,
        sample_free_poses: Callable[[int], np.ndarray],
    ) -> int:
        """Replace Binomial(N, fraction) randomly chosen rows of `particles` (in place) by
        free-space poses; returns how many."""
        n = len(particles)
        n_inject = int(rng.binomial(n, fraction)) if fraction > 0 else 0
        if n_inject:
            slots = rng.choice(n, n_inject, replace=False)
            particles[slots] = sample_free_poses(n_inject)
        return n_inject
