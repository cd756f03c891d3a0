"""Particle filter pieces: eq (17), eqs (18)-(20), grid index, resampling, estimate (eq 21)."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from agent.config import (
    EstimatorConfig,
    FilterConfig,
    InjectionConfig,
    MeasurementConfig,
    MotionConfig,
    ResamplingConfig,
    RougheningConfig,
)
from agent.estimators import ClusterEstimator
from agent.facade_index import BruteForceFacadeIndex, GridFacadeIndex
from agent.injection import AugmentedMCLInjector
from agent.measurement_model import FacadeMeasurementModel
from agent.motion_model import UnicycleMotionModel
from agent.particle_filter import ParticleFilter
from agent.resampling import (
    ESSResampler,
    KLDResampler,
    Roughening,
    SystematicResampler,
    effective_sample_size,
    normalise_log_weights,
)
from deploy.bench.synthetic_city import grid_city


def test_eq17_zero_noise_by_hand():
    model = UnicycleMotionModel(MotionConfig(0.0, 0.0, heading_rule="mid"))
    particles = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, math.pi - 0.05]])
    moved = model.predict(particles, 2.0, 0.2, 0.5, np.random.default_rng(0))
    # yaw += 0.5 * 0.2 = 0.1; step 1 m along the mid-angle yaw_prev + 0.05
    assert moved[0] == pytest.approx([1.0 + math.cos(0.05), 2.0 + math.sin(0.05), 0.1])
    # wrapped
    assert moved[1] == pytest.approx([math.cos(math.pi), math.sin(math.pi), -math.pi + 0.05])
    assert particles[0, 2] == 0.0  # not modified


def test_default_heading_rule_reproduces_the_world_eq1_exactly():
    from world.robots import unicycle_step

    particles = np.array([[1.0, 2.0, 0.3], [-4.0, 0.5, math.pi - 0.05]])
    moved = UnicycleMotionModel(MotionConfig(0.0, 0.0)).predict(
        particles, 0.8, 1.2, 0.5, np.random.default_rng(0)
    )
    assert np.allclose(moved, unicycle_step(particles, 0.8, 1.2, 0.5), atol=1e-12)
    with pytest.raises(ValueError, match="heading_rule"):
        MotionConfig(0.0, 0.0, heading_rule="end")


def test_eq17_noise_statistics():
    model = UnicycleMotionModel(MotionConfig(0.1, 0.0))
    moved = model.predict(np.zeros((20000, 3)), 1.0, 0.0, 1.0, np.random.default_rng(1))
    assert moved[:, 0].mean() == pytest.approx(1.0, abs=0.005)
    assert moved[:, 0].std() == pytest.approx(0.1, rel=0.05)


def test_expected_building_front_behind_away_and_occluded(row_city):
    model = FacadeMeasurementModel(row_city, MeasurementConfig(camera_range_m=40.0))
    particles = np.array(
        [
            [0.0, 0.0, 0.0],  # faces building 0's west facade from the front
            [0.0, 3.0, 0.1],  # slightly up-angled, still hits building 0 (x=10, y=4)
            [0.0, 0.0, math.pi],  # facing away
            [22.5, 0.0, math.pi],  # between the two, facing building 0's east facade
            [22.5, 0.0, 0.0],  # between, facing building 1
            [40.0, 0.0, math.pi],  # behind building 1: sees 1, building 0 occluded
            [-19.0, 0.0, 0.0],  # 29 m away, range 40 -> building 0
            [15.0, 0.0, 0.0],  # inside building 0: the first hit is a back facade -> none
            [0.0, 10.0, 0.0],  # ray passes above both buildings
        ]
    )
    assert list(model.expected_building(particles)) == [0, 0, -1, 0, 1, 1, 0, -1, -1]
    short = FacadeMeasurementModel(row_city, MeasurementConfig(camera_range_m=20.0))
    assert short.expected_building(particles[6:7])[0] == -1  # beyond range


def test_log_likelihood_values(row_city):
    floor = 0.1
    model = FacadeMeasurementModel(
        row_city,
        MeasurementConfig(
            likelihood_floor=floor,
            no_building_likelihood=1e-3,
            outside_free_space_log_likelihood=-30.0,
            likelihood_exponent=1.0,
        ),
    )  # untempered eq (20)
    particles = np.array(
        [
            [0.0, 0.0, 0.0],
            [22.5, 0.0, 0.0],
            [0.0, 0.0, math.pi],
            [15.0, 0.0, 0.0],
            [60.0, 0.0, math.pi],
        ]
    )
    probs = np.array([0.9, 0.1])
    mixed = (1 - floor) * probs + floor / 2
    expected = [math.log(mixed[0]), math.log(mixed[1]), math.log(1e-3), -30.0, -30.0]
    assert model.log_likelihood(particles, probs) == pytest.approx(expected)
    with_none = np.array([0.1, 0.1, 0.8])
    mixed = (1 - floor) * with_none + floor / 3
    assert model.log_likelihood(particles[2:3], with_none)[0] == pytest.approx(math.log(mixed[2]))
    with pytest.raises(ValueError, match="length"):
        model.log_likelihood(particles, np.array([0.2, 0.2, 0.2, 0.4]))


def test_near_miss_expects_the_landmark_beside_an_empty_axis(row_city):
    """Building 0's top facade is y = 5 for x in [10, 20]: from (0, 5.5) facing east the axis passes
    over it, the ray 2.5 deg to the right hits it at x = 11.5; from (0, 8) that ray reaches y = 5
    only beyond the camera range."""
    w, floor = 0.9, 0.1
    config = MeasurementConfig(
        likelihood_floor=floor, likelihood_exponent=1.0, near_miss_deg=2.5, near_miss_weight=w
    )
    model = FacadeMeasurementModel(row_city, config)
    particles = np.array([[0.0, 5.5, 0.0], [0.0, 8.0, 0.0], [0.0, 0.0, 0.0], [15.0, 0.0, 0.0]])
    view = model.view(particles)
    assert list(view.building) == [-1, -1, 0, -1]
    assert list(view.near) == [0, -1, -1, -1]  # only a free particle whose axis sees none
    probs = np.array([0.7, 0.1, 0.2])
    mixed = (1 - floor) * probs + floor / 3
    expected = [
        math.log((1 - w) * mixed[2] + w * mixed[0]),
        math.log(mixed[2]),
        math.log(mixed[0]),
        -30.0,
    ]
    assert model.log_likelihood(particles, probs) == pytest.approx(expected)
    # weight 1: the landmark alone; 0 deg: the axis alone (eqs 18-19 as printed)
    whole = FacadeMeasurementModel(row_city, replace(config, near_miss_weight=1.0))
    assert whole.log_likelihood(particles[:1], probs)[0] == pytest.approx(math.log(mixed[0]))
    axis = FacadeMeasurementModel(row_city, replace(config, near_miss_deg=0.0))
    assert list(axis.view(particles).near) == [-1, -1, -1, -1]
    assert axis.log_likelihood(particles[:1], probs)[0] == pytest.approx(math.log(mixed[2]))
    with pytest.raises(ValueError, match="near_miss_weight"):
        MeasurementConfig(near_miss_weight=1.5)


@pytest.mark.parametrize("n_buildings, cell_m", [(17, 10.0), (60, 7.0), (200, 25.0)])
def test_grid_index_equals_brute_force(n_buildings, cell_m):
    city = grid_city(n_buildings)
    rng = np.random.default_rng(n_buildings)
    xmin, ymin, xmax, ymax = city.bounds
    n = 6000
    particles = np.column_stack(
        [
            rng.uniform(xmin - 10, xmax + 10, n),
            rng.uniform(ymin - 10, ymax + 10, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    # axis-aligned rays
    particles[:50, 2] = rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2], 50)
    brute, grid = BruteForceFacadeIndex(city), GridFacadeIndex(city, cell_m)
    for range_m in (5.0, 40.0):
        facade_b, front_b = brute.nearest_facade(particles, range_m)
        facade_g, front_g = grid.nearest_facade(particles, range_m)
        assert np.array_equal(facade_b, facade_g) and np.array_equal(front_b, front_g)
    assert np.array_equal(
        brute.inside_building(particles[:, :2]), grid.inside_building(particles[:, :2])
    )
    assert 0.1 < brute.inside_building(particles[:, :2]).mean() < 0.6  # the test sees both cases


def test_systematic_single_nonzero_weight():
    particles = np.arange(30.0).reshape(10, 3)
    log_w = np.full(10, -np.inf)
    log_w[6] = 0.0
    out, out_log_w = SystematicResampler().resample(particles, log_w, np.random.default_rng(0))
    assert np.all(out == particles[6])
    assert np.allclose(np.exp(out_log_w), 0.1)


def test_systematic_equal_weights_keep_every_particle():
    particles = np.arange(30.0).reshape(10, 3)
    out, _ = SystematicResampler().resample(particles, np.zeros(10), np.random.default_rng(3))
    assert np.array_equal(out, particles)


def test_ess_resampler_only_below_threshold():
    resampler = ESSResampler(SystematicResampler(), 0.5)
    particles = np.arange(12.0).reshape(4, 3)
    even = np.log(np.full(4, 0.25))
    assert resampler.resample(particles, even, np.random.default_rng(0))[0] is particles
    skewed = np.log([0.97, 0.01, 0.01, 0.01])
    assert effective_sample_size(skewed) < 2
    out, log_w = resampler.resample(particles, skewed, np.random.default_rng(0))
    assert out is not particles and np.allclose(np.exp(log_w).sum(), 1.0)


def test_normalise_all_minus_inf_gives_uniform():
    assert np.allclose(np.exp(normalise_log_weights(np.full(5, -np.inf))), 0.2)
    assert np.allclose(np.exp(normalise_log_weights(np.array([np.nan, 0.0]))), [0.0, 1.0])


def make_filter(city, n=2000, **parts):
    pf = ParticleFilter.from_config(
        city, FilterConfig(n_particles=n, **parts), np.random.default_rng(5)
    )
    pf.initialize_global()
    return pf


def test_initialize_global_uniform_over_free_space(row_city):
    pf = make_filter(row_city, n=5000)
    assert np.all(pf.measurement_model.is_free(pf.particles[:, :2]))
    assert np.all(np.abs(pf.particles[:, 2]) <= math.pi)
    assert abs(pf.particles[:, 2].mean()) < 0.1
    free_area = 70 * 40 - 200
    left = (pf.particles[:, 0] < 10).mean()
    assert left == pytest.approx(30 * 40 / free_area, abs=0.03)


def test_weights_stay_normalised_through_updates_and_resampling(row_city):
    pf = make_filter(row_city)
    rng = np.random.default_rng(2)
    for _ in range(60):
        pf.predict(0.5, 0.1, 0.5)
        pf.update({"landmark": rng.dirichlet(np.ones(2)), "magnetometer": 0.1})
        assert np.exp(pf.log_weights).sum() == pytest.approx(1.0)
        assert np.all(np.isfinite(pf.log_weights))
    assert pf.stats["resampled"] > 0


def test_many_zero_likelihood_updates_leave_finite_normalised_weights(row_city):
    pf = make_filter(row_city, n=500)
    zero_like = np.array([1.0, 0.0, 0.0])  # with none class: "building 0" certain...
    pf.particles[:, :2] = [[60.0, 0.0]]  # ...but every particle is off the map
    for _ in range(1000):
        pf.update({"landmark": zero_like, "magnetometer": 0.0})
    assert np.all(np.isfinite(pf.log_weights))
    assert np.exp(pf.log_weights).sum() == pytest.approx(1.0)
    pose, covariance = pf.estimate()
    assert np.all(np.isfinite(pose)) and np.all(np.isfinite(covariance))


def test_estimate_circular_mean_across_pi(row_city):
    pf = make_filter(row_city, n=2)
    pf.particles = np.array([[0.0, 0.0, math.pi - 0.1], [2.0, 4.0, -math.pi + 0.1]])
    pf.log_weights = np.log([0.5, 0.5])
    pose, covariance = pf.estimate()
    assert abs(abs(pose[2]) - math.pi) < 1e-9
    assert pose[:2] == pytest.approx([1.0, 2.0])
    assert covariance == pytest.approx(
        np.array([[1.0, 2.0, 0.1], [2.0, 4.0, 0.2], [0.1, 0.2, 0.01]])
    )


def test_magnetometer_term_prefers_matching_yaw(row_city):
    pf = make_filter(
        row_city,
        n=2,
        measurement=MeasurementConfig(use_magnetometer=True, magnetometer_yaw_std_rad=0.1),
        resampling=ResamplingConfig(ess_fraction=0.0),
        injection=InjectionConfig(alpha_fast=0.0, alpha_slow=0.0),
    )
    # the global start: yaw drawn, see below
    pf.update({"landmark": np.array([0.5, 0.5]), "magnetometer": 0.0})
    pf.particles = np.array([[0.0, 10.0, 0.0], [0.0, 10.0, 1.0]])  # both see nothing
    pf.log_weights = np.log([0.5, 0.5])
    pf.update({"landmark": np.array([0.5, 0.5]), "magnetometer": 0.0})
    assert pf.weights()[0] > 0.99
    # a step without a yaw measurement: the magnetometer term is not applied (equal weights stay)
    pf.log_weights = np.log([0.5, 0.5])
    pf.update({"landmark": np.array([0.5, 0.5])})
    assert pf.weights() == pytest.approx([0.5, 0.5], abs=1e-12)


def test_global_start_and_injection_face_the_measured_yaw(row_city):
    std = 0.1
    pf = make_filter(
        row_city,
        n=4000,
        measurement=MeasurementConfig(use_magnetometer=True, magnetometer_yaw_std_rad=std),
        resampling=ResamplingConfig(kld_max_factor=1.0, ess_fraction=0.0),
    )
    assert np.abs(pf.particles[:, 2]).max() > 3.0  # uniform yaw before the first measurement
    uninformative = np.full(3, 1.0 / 3.0)  # equal likelihood for every particle
    pf.update({"landmark": uninformative, "magnetometer": 2.0})
    # the first measured yaw is the proposal: von Mises (kappa = 1 / std^2) about 2.0 rad, and no
    # further von Mises weight on that update (the weights stay equal)
    assert np.mean(pf.particles[:, 2]) == pytest.approx(2.0, abs=0.01)
    assert np.std(pf.particles[:, 2]) == pytest.approx(std, rel=0.05)
    assert np.ptp(pf.log_weights) < 1e-9
    # later updates weight by the von Mises term
    pf.update({"landmark": uninformative, "magnetometer": 2.05})
    offset = np.abs(pf.particles[:, 2] - 2.05)
    assert pf.log_weights == pytest.approx(
        (np.cos(offset) - 1.0) / std**2 - np.log(np.sum(np.exp((np.cos(offset) - 1.0) / std**2)))
    )
    pf.update({"landmark": uninformative, "magnetometer": -3.1})
    poses = pf._injection_poses(2000)  # augmented MCL: uniform position, measured yaw
    yaw_offset = np.angle(np.exp(1j * (poses[:, 2] + 3.1)))
    assert np.abs(yaw_offset).max() < 6 * std
    assert np.all(pf.measurement_model.is_free(poses[:, :2]))


# ---- localization-quality additions --------------------------------------------------------
def test_expected_building_matches_camera_label_and_free_space_on_default_city():
    """The expected measurement is the camera's own label rule (same range, nearest hit, clutter
    ignored): a particle at the true pose always expects the true label; free space == is_free."""
    from world.camera import CameraRenderer
    from world.config import CameraConfig
    from world.default_map import default_city

    city = default_city()
    model = FacadeMeasurementModel(city, MeasurementConfig(camera_range_m=CameraConfig().range_m))
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = city.bounds
    poses = np.column_stack(
        [
            rng.uniform(xmin - 5, xmax + 5, 6000),
            rng.uniform(ymin - 5, ymax + 5, 6000),
            rng.uniform(-math.pi, math.pi, 6000),
        ]
    )
    building, free, _ = model.view(poses)
    assert np.array_equal(free, city.is_free(poses[:, :2]))
    labels = CameraRenderer(city, CameraConfig()).labels(poses[free])
    assert np.array_equal(building[free], labels)
    assert (labels >= 0).mean() > 0.2 and (labels < 0).mean() > 0.2  # both cases exercised


def test_kld_sample_size_grows_with_spread():
    from agent.resampling import kld_sample_size

    rng = np.random.default_rng(0)
    tight = np.column_stack([rng.normal(10, 0.1, (5000, 2)), rng.normal(0, 0.01, 5000)])
    wide = np.column_stack([rng.uniform(0, 100, (5000, 2)), rng.uniform(-3, 3, 5000)])
    # few bins -> the minimum
    assert kld_sample_size(tight, (2.0, 2.0, 0.35), 0.05, 2.33, 300) == 300
    # every sample a new bin
    assert kld_sample_size(wide, (2.0, 2.0, 0.35), 0.05, 2.33, 300) == 5000


def test_kld_filter_starts_large_and_shrinks(row_city):
    pf = make_filter(row_city, n=200, resampling=ResamplingConfig(kld_max_factor=20.0))
    pf.initialize_global()
    assert len(pf.particles) == 4000
    # one survivor
    pf.log_weights = normalise_log_weights(np.where(np.arange(4000) == 7, 0.0, -np.inf))
    pf._resample(0.0)
    assert len(pf.particles) == 200 and len(pf.log_weights) == 200


def test_cluster_estimator_picks_the_heavier_mode_mean_lies_between(row_city):
    rng = np.random.default_rng(4)
    heavy = np.column_stack([rng.normal(0.0, 0.3, 600), rng.normal(10.0, 0.3, 600), np.zeros(600)])
    light = np.column_stack([rng.normal(40.0, 0.3, 400), rng.normal(10.0, 0.3, 400), np.zeros(400)])
    estimates = {}
    for estimator in ("cluster", "mean"):
        pf = ParticleFilter.from_config(
            row_city, FilterConfig(n_particles=1000, estimator=EstimatorConfig(estimator)), rng
        )
        pf.particles = np.concatenate([heavy, light])
        pf.log_weights = np.full(1000, -np.log(1000))
        estimates[estimator] = pf.estimate()
    assert estimates["cluster"][0][:2] == pytest.approx(heavy[:, :2].mean(axis=0), abs=1e-9)
    assert estimates["mean"][0][0] == pytest.approx(16.0, abs=0.2)  # eq (21): between the modes
    assert estimates["cluster"][1][0, 0] > 300.0  # covariance shows both modes
    with pytest.raises(
        ValueError, match=re.escape("EstimatorConfig.kind must be one of 'cluster', 'mean'")
    ):
        EstimatorConfig(kind="median")


def test_view_calibration_weights_the_vector_before_eq20(row_city):
    config = MeasurementConfig(likelihood_floor=0.0, likelihood_exponent=1.0)
    particles = np.array([[0.0, 0.0, 0.0], [22.5, 0.0, 0.0], [0.0, 0.0, math.pi]])  # 0, 1, none
    probs = np.array([0.5, 0.3, 0.2])
    log_w = np.array([-1.0, 0.0, 1.0])  # class 0 over-reported, "none" under-reported
    plain = FacadeMeasurementModel(row_city, config).log_likelihood(particles, probs)
    weighted = FacadeMeasurementModel(row_city, config, class_log_weights=log_w)
    got = weighted.log_likelihood(particles, probs)
    corrected = probs * np.exp(log_w) / np.sum(probs * np.exp(log_w))
    assert got == pytest.approx(np.log(corrected))
    assert got[2] - got[0] == pytest.approx(plain[2] - plain[0] + 2.0)  # none gains e^2 on class 0
    with pytest.raises(ValueError, match="class_log_weights"):
        FacadeMeasurementModel(row_city, config, class_log_weights=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="view calibration"):
        weighted.log_likelihood(particles, np.array([0.6, 0.4]))


def test_likelihood_exponent_tempers_free_particles_only(row_city):
    # last: inside building 0
    particles = np.array([[0.0, 0.0, 0.0], [22.5, 0.0, 0.0], [15.0, 0.0, 0.0]])
    probs = np.array([0.9, 0.1])
    full = FacadeMeasurementModel(
        row_city, MeasurementConfig(likelihood_exponent=1.0)
    ).log_likelihood(particles, probs)
    half = FacadeMeasurementModel(
        row_city, MeasurementConfig(likelihood_exponent=0.5)
    ).log_likelihood(particles, probs)
    assert half[:2] == pytest.approx(0.5 * full[:2]) and half[2] == full[2] == -30.0
    with pytest.raises(ValueError, match="likelihood_exponent"):
        MeasurementConfig(likelihood_exponent=0.0)


def test_dominant_cluster_sparse_path_equals_dense(monkeypatch):
    import agent.estimators as estimators

    city = grid_city(17)
    rng = np.random.default_rng(11)
    pf = make_filter(city, n=3000, resampling=ResamplingConfig(kld_max_factor=1.0))
    assert isinstance(pf.estimator, ClusterEstimator)
    modes = np.array([[20.0, 30.0], [80.0, 95.0], [60.0, 10.0]])
    pf.particles[:, :2] = modes[rng.integers(0, 3, 3000)] + rng.normal(0.0, 2.5, (3000, 2))
    pf.log_weights = np.log(rng.dirichlet(np.ones(3000)))
    w = pf.weights() / pf.weights().sum()
    dense_members, dense_estimate = pf.estimator.dominant_cluster(pf.particles, w), pf.estimate()
    monkeypatch.setattr(estimators, "DENSE_CLUSTER_CELLS", 0)
    assert np.array_equal(pf.estimator.dominant_cluster(pf.particles, w), dense_members)
    for got, want in zip(pf.estimate(), dense_estimate):
        assert np.array_equal(got, want)


def test_kld_bin_codes_count_bins_like_rows():
    from agent.resampling import _bin_codes, kld_sample_size

    keys = np.array([[0, 0, 0], [2**40, -(2**40), 5], [0, 0, 0], [1, 0, 0]], dtype=np.int64)
    assert len(np.unique(_bin_codes(keys))) == 3  # huge spans: row view, same answer
    assert len(np.unique(_bin_codes(keys[[0, 2, 3]]))) == 2
    # bins A, B, A, B, ...
    particles = np.tile(np.array([[0.5, 0.5, 0.1], [10.5, 0.5, 0.1]]), (50, 1))
    # k = 2 from n = 2 on: bound = 1 / (2 * 0.05) * (1 - 2/9 + sqrt(2/9) * 2.33) ** 3 = 66.04
    assert kld_sample_size(particles, (2.0, 2.0, 0.35), 0.05, 2.33, 2) == 67


# ---- the parts on their own ------------------------------------------------------------------
def test_ess_resampler_force_resamples_an_even_cloud():
    particles = np.arange(12.0).reshape(4, 3)
    even = np.log(np.full(4, 0.25))
    out, log_w = ESSResampler(SystematicResampler(), 0.5).resample(
        particles, even, np.random.default_rng(0), force=True
    )
    assert (
        out is not particles and np.array_equal(out, particles) and np.allclose(np.exp(log_w), 0.25)
    )


def test_kld_resampler_one_survivor_gives_the_minimum_size():
    particles = np.column_stack([np.arange(50.0), np.zeros(50), np.zeros(50)])
    log_w = np.where(np.arange(50) == 7, 0.0, -np.inf)
    resampler = KLDResampler(SystematicResampler(), 20, 400, ResamplingConfig())
    out, log_w = resampler.resample(particles, log_w, np.random.default_rng(1))
    assert len(out) == 20 and np.all(out == particles[7]) and np.allclose(np.exp(log_w), 1 / 20)


@pytest.mark.parametrize("backend", ["numpy", "numba", "aot"])
@pytest.mark.parametrize("spread_m", [0.3, 8.0, 200.0])
def test_kld_resampler_sizes_from_a_prefix_as_from_all_its_draws(spread_m, backend):
    """The resampler bins a prefix of its max_particles draws first (numpy) or walks them until
    it has its answer (the compiled kernel): the same particles as sizing all of them (draw all,
    shuffle, kld_sample_size), tracking cloud to global spread."""
    from agent.resampling import kld_sample_size

    rng = np.random.default_rng(3)
    particles = np.column_stack(
        [rng.normal(50.0, spread_m, (300, 2)), rng.normal(0.0, min(spread_m / 10, 3.0), 300)]
    )
    log_w = rng.normal(0.0, 1.0, 300)
    config = ResamplingConfig()
    resampler = KLDResampler(SystematicResampler(), 100, 3000, config, backend)
    out, out_log_w = resampler.resample(particles, log_w, np.random.default_rng(11))
    draws = np.random.default_rng(11)
    drawn, _ = SystematicResampler().resample(particles, log_w, draws, n_out=3000)
    drawn = drawn[draws.permutation(3000)]
    bins = (config.kld_bin_m, config.kld_bin_m, config.kld_bin_yaw_rad)
    n = kld_sample_size(drawn, bins, config.kld_epsilon, config.kld_z_quantile, 100)
    assert np.array_equal(out, drawn[:n]) and np.allclose(np.exp(out_log_w), 1 / n)
    assert (n <= 600) == (spread_m < 1)  # the first prefix (2 x 300) was enough, or was not


def test_injector_fraction_by_hand_and_roughening_without_noise():
    injector = AugmentedMCLInjector(
        InjectionConfig(alpha_slow=0.5, alpha_fast=1.0, max_fraction=0.3)
    )
    injector.track(math.log(0.5))  # score 0.5: w_slow 0.75, w_fast 0.5
    assert (injector.w_slow, injector.w_fast) == (0.75, 0.5)
    assert injector.fraction() == pytest.approx(0.3)  # 1 - 0.5 / max(0.75, 1.0) = 0.5, capped
    particles = np.array([[1.0, 2.0, math.pi], [0.0, 0.0, 3 * math.pi]])
    rough = Roughening(RougheningConfig(0.0, 0.0)).roughen(particles, np.random.default_rng(0))
    assert np.allclose(rough, [[1.0, 2.0, math.pi], [0.0, 0.0, math.pi]]) and rough is not particles
