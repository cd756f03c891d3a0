"""deploy.bench.filter runs on the default filter configuration (no timing is checked: benchmarks
are scripts; this only keeps them runnable)."""

import pytest

from agent.config import FilterConfig, MeasurementConfig, ResamplingConfig
from deploy.bench.filter import bench_step
from deploy.bench.synthetic_city import grid_city


@pytest.mark.parametrize("use_magnetometer", [True, False])
@pytest.mark.parametrize("first_step", [True, False])
def test_bench_step_times_a_step_of_the_configured_filter(use_magnetometer, first_step):
    config = FilterConfig(
        n_particles=300,
        measurement=MeasurementConfig(use_magnetometer=use_magnetometer),
        resampling=ResamplingConfig(kld_max_factor=1.0),
    )
    seconds, particles = bench_step(grid_city(9), config, 2, 3, first_step=first_step)
    assert seconds > 0.0 and particles == 300


def test_bench_range_term_times_each_count_of_summaries():
    import numpy as np

    from deploy.bench.filter import bench_range_term

    particles = np.column_stack(
        [np.random.default_rng(0).normal(0.0, 3.0, (200, 2)), np.zeros(200)]
    )
    times = bench_range_term(particles, (0, 3, 17), 2, 1)
    assert list(times) == ["0", "3", "17"] and all(t > 0.0 for t in times.values())
