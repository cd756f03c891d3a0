"""Filter benchmark: `python -m deploy.bench.filter [--repeats R] [--seed S]`.

Prints (1) one filter step (predict + update + estimate) for 1k, 10k, 100k particles on the default
map, and (2) the measurement-update time vs number of buildings (17, 500, 5000 synthetic grid
cities), brute force vs the uniform-grid facade index.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from agent.config import FilterConfig
from agent.particle_filter import ParticleFilter
from deploy.bench.synthetic_city import grid_city


def _best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_filter_step(city, n_particles: int, repeats: int, rng: np.random.Generator) -> float:
    pf = ParticleFilter(city, FilterConfig(n_particles=n_particles), rng)
    pf.initialize_global()
    probs = rng.dirichlet(np.ones(city.n_landmarks + 1))

    def step() -> None:
        pf.predict(0.8, 0.1, 0.5)
        pf.update(probs)
        pf.estimate()
    return _best_of(step, repeats)


def bench_measurement(city, n_particles: int, index: str, repeats: int, rng: np.random.Generator) -> float:
    config = replace(FilterConfig(n_particles=n_particles), facade_index=index)
    pf = ParticleFilter(city, config, rng)
    pf.initialize_global()
    probs = rng.dirichlet(np.ones(city.n_landmarks + 1))
    return _best_of(lambda: pf.measurement_model.log_likelihood(pf.particles, probs), repeats)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    try:
        from world.default_map import default_city
        city, city_name = default_city(), "default map"
    except ImportError:                                       # world helper not there yet: say so
        city, city_name = grid_city(17), "grid17 (world.default_map missing)"
    print(f"filter step (predict + update + estimate), {city_name}, {city.n_landmarks} buildings:")
    for n in (1_000, 10_000, 100_000):
        print(f"  {n:>7} particles: {1e3 * bench_filter_step(city, n, args.repeats, rng):8.1f} ms")
    n_particles = 10_000
    print(f"measurement update (log-likelihood) vs buildings, {n_particles} particles:")
    for n_buildings in (17, 500, 5000):
        grid_map = grid_city(n_buildings)
        brute_ms = 1e3 * bench_measurement(grid_map, n_particles, "brute", args.repeats, rng)
        grid_ms = 1e3 * bench_measurement(grid_map, n_particles, "grid", args.repeats, rng)
        print(f"  {n_buildings:>5} buildings ({len(grid_map.facade_start):>5} facades): "
              f"brute {brute_ms:8.1f} ms   grid {grid_ms:8.1f} ms")


if __name__ == "__main__":
    main()
