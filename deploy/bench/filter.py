"""Filter benchmark: `python -m deploy.bench.filter [--particles N] [--repeats R] [--seed S]
[--json]`.

Measures, in one run (so ratios hold on a shared machine; best of R repeats, perf_counter):
  - `step_ms`: one filter step (predict + update (+ magnetometer term) + estimate) with exactly N
    particles (kld_max_factor = 1, so `particles` is the real count) on the default map;
    `step_cpu_ms`: the same step's CPU time of this thread (less sensitive to other processes on a
    shared machine);
  - `global_start_step_ms`: the first step of the default configuration's global start
    (kld_max_factor * N particles, `global_start_particles`; with the magnetometer its update
    draws the cloud's yaws), while `step_ms` times a later step;
  - `rays_per_s` / `reference_rays_per_s`: first-facade ray casts (measurement-model view) per
  second
    on the same N particles, compiled kernel (ahead-of-time build, the agents' default) vs the
    pure-numpy path, and `speedup` = their ratio; `jit_rays_per_s`: the same kernel JIT-compiled;
  - `rays_per_s_large_map`: the kernel on a 10,000-building synthetic city (grid index), N
  particles;
  - `step_profile_ms`: where a step's time goes (predict, view, rest of update, estimate);
  - `range_term_ms`: mode coop's range likelihood (agent.cooperation.range_log_likelihood) on the
    N particles for 4, 19 and 49 confident neighbour summaries at 1-5 hops (the summaries of a 5,
    20 and 50-robot swarm);
  - with --busy-other-core: `global_start_step_ms_by_blas_threads`, the global-start step with
    BLAS limited to 1 and to 2 threads while a busy loop runs beside it (an agent's pinning).
Without --json it prints the same numbers as text.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from agent.config import FilterConfig, ResamplingConfig
from agent.facade_index import make_facade_index
from agent.particle_filter import ParticleFilter
from deploy.bench.synthetic_city import grid_city
from world.default_map import default_city


def _best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def _filter(city, config: FilterConfig, seed: int) -> tuple[ParticleFilter, np.ndarray]:
    rng = np.random.default_rng(seed)
    pf = ParticleFilter.from_config(city, config, rng)
    pf.initialize_global()
    probs = rng.dirichlet(np.ones(city.n_landmarks + 1))
    return pf, probs


def bench_step(
    city,
    config: FilterConfig,
    repeats: int,
    seed: int,
    clock=time.perf_counter,
    first_step: bool = False,
) -> tuple[float, int]:
    """Best time of predict + update + estimate from a fresh global start (each repeat its own
    filter, so every repeat times the same step), and the particle count it ran on.

    With the magnetometer on (the default) a global start's first update draws the cloud's yaws
    from the measured yaw instead of weighting them; `first_step` times that first step, otherwise
    one untimed update comes first and the timed step is a steady one (von Mises weight)."""
    times, count = [], 0
    yaw_rad = 0.5
    for r in range(repeats):
        pf, probs = _filter(city, config, seed + r)
        if not first_step:
            pf.update({"landmark": probs, "magnetometer": yaw_rad})  # untimed
        count = len(pf.particles)
        start = clock()
        pf.predict(0.8, 0.1, 0.5)
        pf.update({"landmark": probs, "magnetometer": yaw_rad})
        pf.estimate()
        times.append(clock() - start)
    return min(times), count


def bench_rays(
    city, config: FilterConfig, particles: np.ndarray, backend: str, repeats: int
) -> float:
    ray_cast, range_m = config.ray_cast, config.measurement.camera_range_m
    cell_m = ray_cast.grid_cell_size_m or range_m / 4.0
    index = make_facade_index(
        city, ray_cast.facade_index, ray_cast.facade_index_min_facades, cell_m, backend
    )
    index.view(particles[:8], range_m)  # compile / load the kernel first
    return len(particles) / _best_of(lambda: index.view(particles, range_m), repeats)


def step_profile(city, config: FilterConfig, repeats: int, seed: int) -> dict:
    pf, _probs = _filter(city, config, seed)
    model = pf.measurement_model
    pf.predict(0.8, 0.1, 0.5)
    view_s = _best_of(lambda: model.view(pf.particles), repeats)
    predict_s = _best_of(
        lambda: pf.motion_model.predict(pf.particles, 0.8, 0.1, 0.5, pf.rng), repeats
    )
    estimate_s = _best_of(pf.estimate, repeats)
    step_s, _ = bench_step(city, config, repeats, seed)
    return {
        "predict": 1e3 * predict_s,
        "view": 1e3 * view_s,
        "estimate": 1e3 * estimate_s,
        "update_rest": 1e3 * max(step_s - predict_s - view_s - estimate_s, 0.0),
    }


def bench_range_term(particles: np.ndarray, counts, repeats: int, seed: int) -> dict:
    """Best time [ms] of range_log_likelihood on `particles` for each count of summaries, drawn
    (seeded) about the cloud's centre (8 m standard deviation) at 1-5 hops."""
    from agent.config import CooperationConfig
    from agent.cooperation import BeliefSummary, RangeNeighbour, range_log_likelihood

    rng = np.random.default_rng(seed)
    config = CooperationConfig()
    centre = particles[:, :2].mean(axis=0)
    out = {}
    for count in counts:
        neighbours = sorted(
            (
                RangeNeighbour(
                    owner,
                    int(rng.integers(1, 6)),
                    BeliefSummary(
                        rng.normal(centre, 8.0),
                        np.eye(2) * rng.uniform(0.1, 4.0),
                        rng.uniform(0.5, 1.0),
                    ),
                )
                for owner in range(count)
            ),
            key=lambda n: (n.hops, n.owner),
        )
        out[str(count)] = 1e3 * _best_of(
            lambda n=neighbours: range_log_likelihood(particles, n, 6.0, config), repeats
        )
    return out


def run(n_particles: int, repeats: int, seed: int) -> dict:
    city = default_city()
    fixed = FilterConfig(n_particles=n_particles, resampling=ResamplingConfig(kld_max_factor=1.0))
    step_s, count = bench_step(city, fixed, repeats, seed)
    step_cpu_s, _ = bench_step(city, fixed, repeats, seed, clock=time.thread_time)
    global_s, global_count = bench_step(
        city, FilterConfig(n_particles=n_particles), repeats, seed, first_step=True
    )
    pf, _ = _filter(city, fixed, seed)
    particles = pf.particles
    rays = bench_rays(city, fixed, particles, "aot", repeats)
    jit_rays = bench_rays(city, fixed, particles, "numba", repeats)
    reference = bench_rays(city, fixed, particles, "numpy", repeats)
    big = grid_city(10_000)
    big_pf, _ = _filter(big, fixed, seed)
    big_rays = bench_rays(big, fixed, big_pf.particles, "aot", repeats)
    import os

    return {
        "map": city.name,
        "particles": count,
        "step_ms": 1e3 * step_s,
        "step_cpu_ms": 1e3 * step_cpu_s,
        "global_start_particles": global_count,
        "global_start_step_ms": 1e3 * global_s,
        "rays_per_s": rays,
        "reference_rays_per_s": reference,
        "speedup": rays / reference,
        "jit_rays_per_s": jit_rays,
        "large_map_buildings": big.n_landmarks,
        "rays_per_s_large_map": big_rays,
        "step_profile_ms": step_profile(city, fixed, repeats, seed),
        "range_term_ms": bench_range_term(particles, (4, 19, 49), repeats, seed),
        "repeats": repeats,
        "load_average_1min": os.getloadavg()[0],
    }


def _spin() -> None:
    while True:
        pass


def threads_under_load(n_particles: int, repeats: int, seed: int) -> dict:
    """Global-start step with 1 and 2 BLAS threads while another process keeps a core busy."""
    import multiprocessing

    from threadpoolctl import threadpool_limits

    city = default_city()
    busy = multiprocessing.get_context("spawn").Process(target=_spin, daemon=True)
    busy.start()
    try:
        result = {}
        for threads in (2, 1):
            with threadpool_limits(limits=threads):
                result[str(threads)] = (
                    1e3 * bench_step(city, FilterConfig(n_particles=n_particles), repeats, seed)[0]
                )
        return result
    finally:
        busy.terminate()
        busy.join()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--busy-other-core", action="store_true", help="also time 1 vs 2 BLAS threads under load"
    )
    args = parser.parse_args(argv)
    if args.particles < 1 or args.repeats < 1:
        parser.error("--particles and --repeats must be >= 1")
    result = run(args.particles, args.repeats, args.seed)
    if args.busy_other_core:
        result["global_start_step_ms_by_blas_threads"] = threads_under_load(
            args.particles, args.repeats, args.seed
        )
    if args.json:
        print(json.dumps(result))
        return
    for key, value in result.items():
        print(f"{key:>24}: {value:.4g}" if isinstance(value, float) else f"{key:>24}: {value}")


if __name__ == "__main__":
    main()
