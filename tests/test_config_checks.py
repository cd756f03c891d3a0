"""Configs check themselves once (__post_init__): a bad value is one ValueError naming the field and
what is allowed; defaults and good values pass."""

from __future__ import annotations

import dataclasses
import math

import pytest

from agent.config import (
    AgentConfig,
    CooperationConfig,
    EstimatorConfig,
    FilterConfig,
    FusionConfig,
    InjectionConfig,
    MeasurementConfig,
    MotionConfig,
    RayCastConfig,
    RecoveryConfig,
    ResamplingConfig,
    RougheningConfig,
)
from world.config import CameraConfig, FormationConfig, NoiseConfig, WorldConfig, formation_preset

ALL = [
    FusionConfig,
    MotionConfig,
    MeasurementConfig,
    RayCastConfig,
    ResamplingConfig,
    RougheningConfig,
    InjectionConfig,
    EstimatorConfig,
    FilterConfig,
    CooperationConfig,
    RecoveryConfig,
    AgentConfig,
    CameraConfig,
    NoiseConfig,
    FormationConfig,
    WorldConfig,
]


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_defaults_pass_and_configs_stay_frozen(cls):
    config = cls()
    field = dataclasses.fields(config)[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, field.name, getattr(config, field.name))


@pytest.mark.parametrize(
    "build, message",
    [
        (
            lambda: FusionConfig(mode="magic"),
            "FusionConfig.mode must be one of 'single', 'nbc', 'wnbc', 'oracle', 'coop'; "
            "got 'magic'",
        ),
        (
            lambda: FusionConfig(hop_relevance="linear"),
            "FusionConfig.hop_relevance must be one of 'power', 'exp'",
        ),
        (
            lambda: EstimatorConfig(kind="median"),
            "EstimatorConfig.kind must be one of 'cluster', 'mean'",
        ),
        (
            lambda: RayCastConfig(facade_index="kd"),
            "RayCastConfig.facade_index must be one of 'auto', 'grid', 'brute'",
        ),
        (
            lambda: RayCastConfig(backend="cuda"),
            "RayCastConfig.backend must be one of 'aot', 'numba', 'numpy'",
        ),
        (
            lambda: MotionConfig(heading_rule="end"),
            "MotionConfig.heading_rule must be one of 'new', 'mid'",
        ),
        (
            lambda: FormationConfig(preset="circle"),
            "FormationConfig.preset must be one of 'line', 'spread', 'split'",
        ),
    ],
)
def test_modes_name_the_field_and_the_allowed_values(build, message):
    with pytest.raises(ValueError) as caught:
        build()
    assert message in str(caught.value)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: FilterConfig(n_particles=0), "FilterConfig.n_particles must be >= 1, got 0"),
        (lambda: FilterConfig(n_particles=2.5), "FilterConfig.n_particles must be an integer"),
        (
            lambda: MeasurementConfig(camera_range_m=0.0),
            "MeasurementConfig.camera_range_m must be > 0",
        ),
        (
            lambda: MeasurementConfig(likelihood_floor=1.0),
            "MeasurementConfig.likelihood_floor must be in [0.0, 1.0)",
        ),
        (
            lambda: ResamplingConfig(kld_max_factor=0.5),
            "ResamplingConfig.kld_max_factor must be >= 1.0",
        ),
        (
            lambda: ResamplingConfig(ess_fraction=math.nan),
            "ResamplingConfig.ess_fraction must be in [0.0, 1.0]",
        ),
        (
            lambda: EstimatorConfig(cluster_radius_m=-1.0),
            "EstimatorConfig.cluster_radius_m must be > 0",
        ),
        (
            lambda: RecoveryConfig(view_score_alpha=0.0),
            "RecoveryConfig.view_score_alpha must be in (0.0, 1.0]",
        ),
        (lambda: WorldConfig(comm_range_m=0.0), "WorldConfig.comm_range_m must be > 0"),
        (lambda: WorldConfig(n_robots=0), "WorldConfig.n_robots must be >= 1"),
        (
            lambda: CameraConfig(haze_rgb=(1, 2)),
            "CameraConfig.haze_rgb must be a tuple of 3 integers",
        ),
        (
            lambda: CameraConfig(exposure_jitter=1.0),
            "CameraConfig.exposure_jitter must be in [0.0, 1.0)",
        ),
        (
            lambda: NoiseConfig(odometry_v_std_mps=-0.1),
            "NoiseConfig.odometry_v_std_mps must be >= 0.0",
        ),
        (
            lambda: FormationConfig(speed_mps=2.0),
            "FormationConfig.speed_mps (2.0) must be below max_speed_mps",
        ),
        (lambda: FormationConfig(max_per_row=0), "FormationConfig.max_per_row must be >= 1"),
        (
            lambda: FormationConfig(look_fraction=1.0),
            "FormationConfig.look_fraction must be in [0.0, 1.0)",
        ),
        (
            lambda: FilterConfig(motion={"heading_rule": "new"}),
            "FilterConfig.motion must be a MotionConfig, got dict",
        ),
    ],
)
def test_out_of_range_values_name_the_field(build, message):
    with pytest.raises(ValueError) as caught:
        build()
    assert message in str(caught.value)


def test_nested_filter_parts_and_formation_tuning_keep_their_defaults():
    config = FilterConfig()
    assert (
        config.n_particles,
        config.resampling.kld_max_factor,
        config.measurement.likelihood_exponent,
        config.estimator.kind,
        config.ray_cast.backend,
    ) == (2000, 10.0, 0.3, "cluster", "aot")
    formation = formation_preset("spread", slot_clearance_m=2.0)
    assert (
        formation.preset == "spread"
        and formation.spacing_m == 4.5
        and formation.slot_clearance_m == 2.0
    )
    assert (FormationConfig().max_per_row, FormationConfig().look_tolerance_m) == (5, 0.5)
