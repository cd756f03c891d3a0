"""Landmark-conditioned sensor resetting (agent/landmark_injection.py) on hand-built maps."""

import numpy as np
import pytest

from agent.config import FilterConfig, InjectionConfig, LandmarkInjectionConfig, StartConfig
from agent.landmark_injection import LandmarkConditionedInjector
from agent.particle_filter import ParticleFilter
from agent.start import StartPrior


def _filter(city, **landmark):
    config = FilterConfig(n_particles=500, landmark_injection=LandmarkInjectionConfig(**landmark))
    pf = ParticleFilter.from_config(city, config, np.random.default_rng(4))
    pf.initialize_global()
    return pf


def _poses(pf, landmark, n, yaw):
    return pf.landmark_injector.poses(
        landmark,
        n,
        yaw,
        lambda m: pf.yaw_proposal.sample(yaw, m, pf.rng),
        pf.measurement_model.view,
        pf.rng,
    )


def test_drawn_poses_see_the_landmark_behind_the_occluder(row_city):
    """Building 1 stands right behind building 0 (row_city): facing +x, its west facade is seen
    only from the 5 m gap between them (or from beside building 0), never through building 0."""
    pf = _filter(row_city)
    poses = _poses(pf, 1, 300, 0.0)
    # most candidates fall behind building 0 (occluded) or off the map: up to 300, not always
    assert 150 <= len(poses) <= 300
    seen, free, _ = pf.measurement_model.view(poses)
    assert np.all(seen == 1) and np.all(free)
    behind_row = (poses[:, 0] < 10.0) & (np.abs(poses[:, 1]) < 4.9)
    assert not behind_row.any()  # occluded by building 0: never drawn there
    in_gap = (poses[:, 0] > 20.0) & (poses[:, 0] < 25.0)
    assert in_gap.mean() > 0.2
    assert np.all(np.abs(np.angle(np.exp(1j * poses[:, 2]))) < 0.4)  # about the measured yaw


def test_facades_turned_away_are_never_chosen(row_city):
    """Facing -x, building 0's west facade (x = 10) faces away: only its east face, seen from the
    gap, and its north / south faces at grazing angles are left; none of the poses sees it from
    the west."""
    pf = _filter(row_city)
    poses = _poses(pf, 0, 200, np.pi)
    seen = pf.measurement_model.view(poses).building
    assert np.all(seen == 0)
    assert not np.any(poses[:, 0] < 10.0)


def test_fraction_and_naming(row_city):
    injector = LandmarkConditionedInjector(
        row_city, LandmarkInjectionConfig(max_fraction=0.2, support_mass=0.1), 40.0
    )
    assert injector.fraction(0.0) == pytest.approx(0.2)
    assert injector.fraction(0.05) == pytest.approx(0.1)
    assert injector.fraction(0.1) == 0.0 and injector.fraction(0.9) == 0.0
    assert injector.named_landmark(np.array([0.3, 0.7])) == 1
    assert injector.named_landmark(np.array([0.55, 0.45])) == 0
    assert injector.named_landmark(np.array([0.4, 0.3, 0.3])) is None  # not confident
    off = LandmarkConditionedInjector(row_city, LandmarkInjectionConfig(max_fraction=0.0), 40.0)
    assert off.named_landmark(np.array([0.0, 1.0])) is None and off.fraction(0.0) == 0.0


def test_a_cloud_that_explains_the_view_is_not_reset(row_city):
    pf = _filter(row_city)
    pf.particles = np.tile([22.0, 0.0, 0.0], (len(pf.particles), 1))  # in the gap, facing 1
    pf.log_weights = np.full(len(pf.particles), -np.log(len(pf.particles)))
    pf.start_yaw_pending = False
    pf.update({"landmark": np.array([0.02, 0.98]), "magnetometer": 0.0})
    assert pf.stats["landmark_injected"] == 0


def test_a_cloud_elsewhere_is_reset_towards_the_named_landmark(row_city):
    pf = _filter(row_city, max_fraction=0.3)
    n = len(pf.particles)
    pf.particles = np.tile([-15.0, 15.0, 0.0], (n, 1))  # a corner that sees nothing at +x
    pf.log_weights = np.full(n, -np.log(n))
    pf.start_yaw_pending = False
    pf.update({"landmark": np.array([0.02, 0.98]), "magnetometer": 0.0})
    injected = pf.stats["landmark_injected"]
    after = len(pf.particles)  # KLD-sampling keeps n_particles of a one-pose cloud
    assert after == 500 and 0.15 * after < injected <= 0.4 * after
    # particles not merely roughened: the reset ones (and the few uniform augmented-MCL ones)
    moved = np.hypot(pf.particles[:, 0] + 15.0, pf.particles[:, 1] - 15.0) > 2.0
    seen = pf.measurement_model.view(pf.particles[moved]).building
    assert injected <= np.sum(seen == 1) <= moved.sum() <= injected + pf.stats["injected"]


@pytest.mark.parametrize("skip", [True, False])
def test_a_stretch_of_none_views_injects_nothing(row_city, skip):
    """Augmented MCL after landmark views: 40 "none" views in a row look like a divergence to
    w_fast / w_slow (the none views' score is lower), unless none views are skipped."""
    config = FilterConfig(n_particles=300, injection=InjectionConfig(skip_none_views=skip))
    pf = ParticleFilter.from_config(row_city, config, np.random.default_rng(1))
    start = StartConfig(kind="pose", pose=(22.0, 0.0, 0.0), sigma_xy_m=0.5, sigma_yaw_rad=0.05)
    pf.initialize(StartPrior(start))  # in the gap, facing building 1
    landmark, none = np.array([0.01, 0.97, 0.02]), np.array([0.01, 0.01, 0.98])
    for _ in range(20):
        pf.update({"landmark": landmark, "magnetometer": 0.0})
    before = pf.stats["injected"]
    for _ in range(40):
        pf.update({"landmark": none, "magnetometer": 0.0})
    assert (pf.stats["injected"] == before) == skip


@pytest.mark.parametrize(
    "start, status, allowed",
    [
        (StartConfig(), "global", True),
        (StartConfig(), "tracking", False),
        (StartConfig(), "lost", True),
        (StartConfig(kind="pose", pose=(-15.0, 15.0, 0.0)), "global", False),
        (StartConfig(kind="pose", pose=(-15.0, 15.0, 0.0)), "lost", True),
    ],
)
def test_the_pipeline_resets_only_while_global_or_lost(row_city, start, status, allowed):
    """Resetting ignores the start prior, so a robot given an initial pose resets only once
    lost; no robot resets while tracking."""
    from fakes import FakeClassifier

    from agent.config import AgentConfig
    from agent.robot import RobotPipeline
    from world.env import Observation

    config = AgentConfig(filter=FilterConfig(n_particles=50), start=start)
    pipeline = RobotPipeline(0, row_city, config, FakeClassifier(n_classes=3), 0, 0.5, 6.0)
    seen = []
    update = pipeline.filter.update
    pipeline.filter.update = lambda *a, **k: (seen.append(k["resetting"]), update(*a, **k))
    pipeline.monitor.status = status
    image = np.zeros((48, 64, 3), dtype=np.uint8)
    state = pipeline.begin_step(Observation(0, 0, 0.0, image, 0.0, 0.0, 0.0, ()))
    pipeline.finish_step(state)
    assert seen == [allowed]
