"""Unicycle model, eq (1), and the formation controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from world_test_city import grid_city

from world.camera import NONE_LABEL, CameraRenderer
from world.config import FormationConfig, WorldConfig
from world.default_map import default_city
from world.formation import FormationController
from world.geometry import wrap_angle
from world.robots import unicycle_step


def test_eq1_uses_the_new_heading():
    pose = np.array([[1.0, 2.0, 0.0]])
    out = unicycle_step(pose, np.array([1.0]), np.array([math.pi / 2]), 0.5)
    phi = math.pi / 4  # 0 + 0.5 * pi/2
    expected = [1.0 + 0.5 * math.cos(phi), 2.0 + 0.5 * math.sin(phi), phi]
    np.testing.assert_allclose(out[0], expected, atol=1e-12)


def test_eq1_vectorised_and_pure():
    poses = np.array([[0.0, 0.0, math.pi / 2], [3.0, -1.0, -math.pi / 4]])
    before = poses.copy()
    out = unicycle_step(poses, np.array([2.0, 0.0]), np.array([0.0, 1.0]), 0.25)
    np.testing.assert_allclose(out[0], [0.0, 0.5, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(out[1], [3.0, -1.0, -math.pi / 4 + 0.25], atol=1e-12)
    np.testing.assert_array_equal(poses, before)


def test_yaw_wraps_across_pi():
    pose = np.array([[0.0, 0.0, math.pi - 0.1]])
    out = unicycle_step(pose, np.array([1.0]), np.array([0.4]), 1.0)  # phi = pi + 0.3
    assert out[0, 2] == pytest.approx(-math.pi + 0.3)
    assert out[0, 0] == pytest.approx(math.cos(math.pi + 0.3))  # moved with the new heading
    back = unicycle_step(out, np.array([0.0]), np.array([-0.4]), 1.0)
    assert back[0, 2] == pytest.approx(math.pi - 0.1)


def test_wrap_angle_range():
    angles = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 7.0, -7.0])
    wrapped = wrap_angle(angles)
    np.testing.assert_allclose(wrapped[:4], math.pi)
    assert np.all((wrapped > -math.pi) & (wrapped <= math.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-12)


def test_wrap_angle_of_a_float_is_the_array_rule_bit_for_bit():
    rng = np.random.default_rng(3)
    special = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-300, 5e-324]
    special += [math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 1e17, -1e17]
    angles = special + rng.uniform(-50.0, 50.0, 2000).tolist() + rng.normal(0.0, 1e6, 200).tolist()
    scalar = [wrap_angle(a) for a in angles]  # Python floats: the float path
    array = wrap_angle(np.array(angles))
    assert all(type(w) is float for w in scalar)
    assert np.array(scalar).tobytes() == array.tobytes()
    assert wrap_angle(np.float64(7.0)) == wrap_angle(7.0) and wrap_angle(7) == wrap_angle(7.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(poses=np.zeros((2, 2)), v=np.zeros(2), eta=np.zeros(2), dt=0.5), "shape"),
        (dict(poses=np.zeros((2, 3)), v=np.zeros(3), eta=np.zeros(2), dt=0.5), "v_mps"),
        (
            dict(poses=np.zeros((2, 3)), v=np.zeros(2), eta=np.array([0.0, np.nan]), dt=0.5),
            "eta_radps",
        ),
        (dict(poses=np.zeros((2, 3)), v=np.zeros(2), eta=np.zeros(2), dt=0.0), "dt_s"),
    ],
)
def test_unicycle_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        unicycle_step(kwargs["poses"], kwargs["v"], kwargs["eta"], kwargs["dt"])


def _run(city, n_robots, steps, dt_s=0.5):
    controller = FormationController(city, FormationConfig(), n_robots)
    poses = controller.initial_poses()
    trajectory = [poses]
    for _ in range(steps):
        v, eta = controller.command(poses, dt_s)
        assert np.all(np.abs(v) <= FormationConfig().max_speed_mps + 1e-12)
        assert np.all(np.abs(eta) <= FormationConfig().max_turn_rate_radps + 1e-12)
        poses = unicycle_step(poses, v, eta, dt_s)
        trajectory.append(poses)
    return controller, np.stack(trajectory)


@pytest.mark.slow
def test_formation_stays_free_on_default_map_and_looks_at_facades():
    city = default_city()
    controller, trajectory = _run(city, 5, 3000)
    points = trajectory[:, :, :2].reshape(-1, 2)
    assert city.is_free(points).all()
    assert controller.progress_m > 0.8 * controller.route_length_m  # it really goes round
    labels = CameraRenderer(city, WorldConfig().camera).labels(trajectory[1:].reshape(-1, 3))
    seen = labels != NONE_LABEL
    assert seen.mean() > 0.40
    assert len(np.unique(labels[seen])) >= 12  # many different landmarks
    # roughly a line: robots stay near their slots
    targets, _ = controller.slot_targets(controller.progress_m)
    assert np.max(np.hypot(*(targets - trajectory[-1, :, :2]).T)) < 2.5


def test_formation_stays_free_in_narrow_streets_with_many_robots():
    city = grid_city("figure")  # 10 m streets, six corners
    controller, trajectory = _run(city, 50, 1200)
    assert city.is_free(trajectory[:, :, :2].reshape(-1, 2)).all()
    assert controller.progress_m > 0.5 * controller.route_length_m


def test_initial_formation_is_a_line_across_the_route():
    grid = grid_city("outer")
    # mid-street, east
    route = np.array([[38.0, 5.0], [71.0, 5.0], [71.0, 71.0], [5.0, 71.0], [5.0, 5.0]])
    city = type(grid)(grid.name, grid.buildings, grid.bounds, route)
    poses = FormationController(city, FormationConfig(spacing_m=2.0), 3).initial_poses()
    np.testing.assert_allclose(
        poses, [[38.0, 3.0, 0.0], [38.0, 5.0, 0.0], [38.0, 7.0, 0.0]], atol=1e-9
    )


def test_rows_are_shrunk_to_fit_the_street():
    city = grid_city("inner")  # 10 m streets: free half-width 5 m
    controller = FormationController(city, FormationConfig(spacing_m=3.0), 5)  # nominal +-6 m
    targets, tangents = controller.slot_targets(11.0)  # mid-street on y = 27 heading east
    np.testing.assert_allclose(tangents, [[1.0, 0.0]] * 5, atol=1e-9)
    np.testing.assert_allclose(targets[:, 0], 27.0 + 11.0)
    np.testing.assert_allclose(targets[:, 1], 27.0 + np.array([-3.5, -1.75, 0.0, 1.75, 3.5]))


def test_formation_is_deterministic():
    city = grid_city("inner")
    _, first = _run(city, 4, 50)
    _, second = _run(city, 4, 50)
    np.testing.assert_array_equal(first, second)


def test_route_through_a_building_is_rejected():
    city = grid_city("inner")
    bad = type(city)(
        city.name, city.buildings, city.bounds, np.array([[27.0, 27.0], [49.0, 27.0], [16.0, 16.0]])
    )
    with pytest.raises(ValueError, match="route"):
        FormationController(bad, FormationConfig(), 3)


def test_heading_sweep_phase_step_makes_neighbours_sweep_opposite_ways():
    city = default_city()
    headings = {}
    for step_rad in (0.0, math.pi):
        cfg = FormationConfig(heading_sweep_phase_step_rad=step_rad)
        controller = FormationController(city, cfg, 2)
        poses = controller.initial_poses()
        for _ in range(3):  # drive phase: t = 0.5 .. 1.5 s of 12 s
            v, eta = controller.command(poses, 0.5)
            poses = unicycle_step(poses, v, eta, 0.5)
        headings[step_rad] = eta
    assert np.sign(headings[0.0][0]) == np.sign(headings[0.0][1])
    assert np.sign(headings[math.pi][0]) == -np.sign(headings[math.pi][1])
    with pytest.raises(ValueError, match="heading_sweep_phase_step_rad"):
        FormationController(city, FormationConfig(heading_sweep_phase_step_rad=math.inf), 2)
    with pytest.raises(ValueError, match="look_amplitude_rad"):
        FormationController(city, FormationConfig(look_amplitude_rad=4.0), 2)


def test_look_phase_pans_instead_of_holding():
    """In the stop-and-look phase the heading keeps changing (no hold), peaking near
    look_amplitude_rad."""
    city = default_city()
    cfg = FormationConfig()
    controller = FormationController(city, cfg, 1)
    poses = controller.initial_poses()
    path_yaw = float(poses[0, 2])
    yaws = []
    for _ in range(24):  # one 12 s sweep period at T = 0.5 s
        looking = controller.is_looking(controller.time_s + 0.5)
        v, eta = controller.command(poses, 0.5)
        poses = unicycle_step(poses, v, eta, 0.5)
        if looking:
            yaws.append(float(wrap_angle(poses[0, 2] - path_yaw)))
    offsets = np.abs(np.array(yaws))
    assert offsets.max() == pytest.approx(cfg.look_amplitude_rad, abs=0.15)
    assert np.all(np.abs(np.diff(yaws)) > 1e-3)  # every look step sees from a new angle
