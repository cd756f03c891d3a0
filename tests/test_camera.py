"""Camera renderer: images, labels against a brute-force ray test, occlusion, noise, shading,
CLI."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from world import camera
from world.camera import NONE_LABEL, CameraRenderer
from world.city_map import Appearance, Building, CityMap, Clutter
from world.config import CameraConfig
from world.geometry import ray_circle_hits, ray_segment_hits

ROOT = Path(__file__).resolve().parents[1]
CLEAN = CameraConfig(pixel_noise_std=0.0, exposure_jitter=0.0, blur_sigma_px=0.0)
LOOK = Appearance(base_rgb=(180, 60, 50), window_rgb=(200, 220, 240), door_rgb=(60, 40, 30))


def box(
    index: int,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    height_m: float = 10.0,
    look: Appearance = LOOK,
) -> Building:
    footprint = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)  # CCW
    return Building(
        id=index, name=f"b{index}", footprint=footprint, height_m=height_m, appearance=look
    )


def city(buildings, clutter=(), bounds=(-50.0, -50.0, 50.0, 50.0)) -> CityMap:
    return CityMap(
        name="test",
        buildings=tuple(buildings),
        bounds=bounds,
        route=np.array([[0.0, 0.0], [1.0, 0.0]]),
        clutter=tuple(clutter),
    )


def block_city() -> CityMap:
    """Nine boxes of different sizes and heights, one L-shaped building."""
    looks = [dataclasses.replace(LOOK, pattern=p) for p in Appearance.PATTERNS]
    buildings = []
    for i, (cx, cy) in enumerate(
        [(-25, -25), (0, -25), (25, -25), (-25, 0), (25, 0), (-25, 25), (0, 25), (25, 25)]
    ):
        half = 3.0 + i % 3
        buildings.append(
            box(i, cx - half, cy - half, cx + half, cy + half, 6.0 + 2 * i, looks[i % 4])
        )
    l_shape = np.array([[-4, -4], [4, -4], [4, -1], [-1, -1], [-1, 4], [-4, 4]], dtype=float)
    buildings.append(Building(id=8, name="L", footprint=l_shape, height_m=12.0, appearance=LOOK))
    return city(buildings)


def brute_force_label(c: CityMap, pose, range_m: float) -> int:
    """Textbook parametric ray/segment intersection, one facade at a time."""
    x, y, yaw = pose
    dx, dy = math.cos(yaw), math.sin(yaw)
    best_t, best = math.inf, NONE_LABEL
    for b in c.buildings:
        poly = b.footprint
        for k in range(len(poly)):
            (ax, ay), (bx, by) = poly[k], poly[(k + 1) % len(poly)]
            ex, ey = bx - ax, by - ay
            denom = dx * ey - dy * ex
            if abs(denom) < 1e-12:
                continue
            t = ((ax - x) * ey - (ay - y) * ex) / denom  # along the ray
            s = ((ax - x) * dy - (ay - y) * dx) / denom  # along the segment
            if t > 1e-9 and 0.0 <= s <= 1.0 and t < best_t:
                best_t, best = t, b.id
    return best if best_t <= range_m else NONE_LABEL


def random_free_poses(c: CityMap, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = c.bounds
    pts = rng.uniform([xmin, ymin], [xmax, ymax], size=(4 * n, 2))
    pts = pts[c.is_free(pts)][:n]
    return np.column_stack([pts, rng.uniform(-math.pi, math.pi, len(pts))])


# ---- geometry ----------------------------------------------------------------------------------
def test_ray_segment_and_circle_known_hits():
    t, s = ray_segment_hits(
        np.array([[0.0, 0.0]]),
        np.array([[1.0, 0.0]]),
        np.array([[5.0, -1.0], [-5.0, -1.0]]),
        np.array([[5.0, 3.0], [-5.0, 1.0]]),
    )
    assert t[0, 0] == pytest.approx(5.0) and s[0, 0] == pytest.approx(0.25)
    assert np.isinf(t[0, 1])  # behind the ray
    t, offset = ray_circle_hits(
        np.array([[0.0, 0.0], [0.0, 0.0]]),
        np.array([[1.0, 0.0], [0.0, 1.0]]),
        np.array([[10.0, 1.0]]),
        np.array([2.0]),
    )
    assert t[0, 0] == pytest.approx(10.0 - math.sqrt(3.0)) and offset[0, 0] == pytest.approx(1.0)
    assert np.isinf(t[1, 0])


# ---- images ------------------------------------------------------------------------------------
def test_render_shape_dtype_and_range_everywhere():
    c = block_city()
    renderer = CameraRenderer(c, CameraConfig())
    rng = np.random.default_rng(1)
    # inside L, inside box, far out
    poses = np.vstack(
        [random_free_poses(c, 20, 2), [[0.0, -2.5, 0.3], [-25.0, -25.0, 1.0], [200.0, 200.0, 0.0]]]
    )
    for pose in poses:
        image = renderer.render(pose, rng)
        assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    scene = renderer._render_scene(poses[0][:2], poses[0][2])
    assert np.all(np.isfinite(scene)) and scene.min() >= 0.0 and scene.max() <= 255.0


def test_same_seed_same_image_different_seed_different_noise():
    c = block_city()
    renderer = CameraRenderer(c, CameraConfig())
    pose = np.array([0.0, -12.0, -math.pi / 2])
    a = renderer.render(pose, np.random.default_rng(7))
    b = renderer.render(pose, np.random.default_rng(7))
    d = renderer.render(pose, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, d)
    assert np.abs(a.astype(int) - d.astype(int)).mean() < 40  # same scene, only noise / gain differ


def test_building_top_edge_scales_with_inverse_distance():
    c = city([box(0, 10.0, -20.0, 12.0, 20.0, height_m=6.0)])
    config = dataclasses.replace(CLEAN, pitch_rad=0.0, width_px=65, height_px=81)
    renderer = CameraRenderer(c, config)
    sky_blue = renderer._render_scene(np.array([-100.0, 0.0]), 0.0)[:, 32]
    for distance_m in (12.0, 20.0, 30.0):
        column = renderer._render_scene(np.array([10.0 - distance_m, 0.0]), 0.0)[:, 32]
        changed = np.flatnonzero(np.abs(column - sky_blue).sum(axis=1) > 1.0)
        top_row = changed.min()
        expected = 40.5 - renderer.focal_px * (6.0 - config.mount_height_m) / distance_m
        assert abs(top_row + 0.5 - expected) <= 1.0


def test_facades_of_different_orientation_are_shaded_differently():
    c = city([box(0, -5.0, -5.0, 5.0, 5.0)])
    renderer = CameraRenderer(c, dataclasses.replace(CLEAN, sun_azimuth_rad=0.0))  # sun in the east
    # sees the +x facade
    east = renderer.render(np.array([15.0, 0.0, math.pi]), np.random.default_rng(0))
    # sees the -x facade
    west = renderer.render(np.array([-15.0, 0.0, 0.0]), np.random.default_rng(0))
    assert east[5:30].mean() > west[5:30].mean() + 20


# ---- labels ------------------------------------------------------------------------------------
def test_label_matches_brute_force_on_random_poses():
    c = block_city()
    renderer = CameraRenderer(c, CameraConfig())
    poses = random_free_poses(c, 300, 3)
    expected = np.array([brute_force_label(c, p, renderer.config.range_m) for p in poses])
    assert np.array_equal(renderer.labels(poses), expected)
    assert all(renderer.label(p) == e for p, e in zip(poses[:30], expected[:30]))
    assert len(set(expected)) >= 8  # the test covers many buildings and "none"


def test_label_matches_brute_force_on_default_city():
    from world.default_map import default_city

    c = default_city()
    renderer = CameraRenderer(c, CameraConfig())
    poses = random_free_poses(c, 200, 4)
    expected = np.array([brute_force_label(c, p, renderer.config.range_m) for p in poses])
    assert np.array_equal(renderer.labels(poses), expected)


def test_building_behind_another_is_never_the_label():
    c = city(
        [
            box(0, 10.0, -5.0, 14.0, 5.0, height_m=4.0),
            box(1, 20.0, -15.0, 30.0, 15.0, height_m=30.0),
        ]
    )
    renderer = CameraRenderer(c, CameraConfig())
    yaws = np.linspace(-0.4, 0.4, 41)  # all these rays cross the front box
    poses = np.column_stack([np.zeros_like(yaws), np.zeros_like(yaws), yaws])
    assert np.all(renderer.labels(poses) == 0)
    assert renderer.label(np.array([0.0, 10.0, 0.0])) == 1  # past the front box: the rear one


def test_empty_space_and_out_of_range_give_none():
    c = city([box(0, 10.0, -5.0, 14.0, 5.0)])
    renderer = CameraRenderer(c, CameraConfig())
    assert renderer.label(np.array([0.0, 0.0, math.pi])) == NONE_LABEL  # looking away
    assert renderer.label(np.array([-35.0, 0.0, 0.0])) == NONE_LABEL  # facade 45 m > range
    assert renderer.label(np.array([-25.0, 0.0, 0.0])) == 0


def test_clutter_changes_pixels_below_its_top_but_not_the_label():
    building = box(0, 10.0, -10.0, 12.0, 10.0, height_m=12.0)
    car = Clutter(
        kind="car",
        center=(5.0, 0.0),
        radius_m=2.0,
        height_m=1.5,
        yaw_rad=math.pi / 2,
        rgb=(20, 20, 200),
    )
    bare = CameraRenderer(city([building]), CLEAN)
    cluttered = CameraRenderer(city([building], [car]), CLEAN)
    pose = np.array([0.0, 0.0, 0.0])
    a = bare.render(pose, np.random.default_rng(0)).astype(int)
    b = cluttered.render(pose, np.random.default_rng(0)).astype(int)
    assert bare.label(pose) == cluttered.label(pose) == 0
    changed_rows = np.flatnonzero(np.abs(a - b).sum(axis=(1, 2)) > 0)
    assert len(changed_rows) > 0
    # The car (1.5 m at 3 m) hides only rows below its top; the upper facade is untouched.
    top_row = (
        0.5 * 48
        + cluttered.focal_px * math.tan(CLEAN.pitch_rad)
        - cluttered.focal_px * (1.5 - 0.3) / 3.0
    )
    assert changed_rows.min() >= math.floor(top_row) - 1
    assert np.array_equal(a[: int(top_row) - 2], b[: int(top_row) - 2])


def test_pose_inside_building_and_bad_poses():
    c = city([box(0, -5.0, -5.0, 5.0, 5.0)])
    renderer = CameraRenderer(c, CameraConfig())
    image = renderer.render(np.array([0.0, 0.0, 0.7]), np.random.default_rng(0))
    assert image.shape == (48, 64, 3)
    assert renderer.label(np.array([0.0, 0.0, 0.7])) == 0
    for bad in ([0.0, math.nan, 0.0], [math.inf, 0.0, 0.0], [1.0, 2.0]):
        with pytest.raises(ValueError):
            renderer.label(np.array(bad))
        with pytest.raises(ValueError):
            renderer.render(np.array(bad), np.random.default_rng(0))
    with pytest.raises(ValueError):
        CameraRenderer(c, dataclasses.replace(CLEAN, horizontal_fov_rad=4.0))


# ---- CLI ---------------------------------------------------------------------------------------
def test_cli_renders_one_view_and_rejects_bad_arguments(tmp_path):
    from deploy.cli.app import app

    runner = CliRunner()
    out = tmp_path / "view.png"
    result = runner.invoke(
        app, ["camera", "--pose", "14.5", "-3", "1.5708", "--out", str(out), "--scale", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "label 0 red_office" in result.output and out.stat().st_size > 0
    result = runner.invoke(app, ["camera", "--out", str(out)])
    assert result.exit_code != 0 and "exactly one of" in result.output
    result = runner.invoke(app, ["camera", "--pose", "1", "nan", "0", "--out", str(out)])
    assert result.exit_code != 0 and "finite" in result.output


def test_contact_sheet_views_see_their_building(tmp_path):
    from deploy.cli.app import app
    from deploy.runs.camera_sheet import building_viewpoints
    from world.default_map import default_city

    c = default_city()
    renderer = CameraRenderer(c, CameraConfig())
    for index in (0, 8, 15):
        poses = np.array(building_viewpoints(c, renderer, index))
        assert len(poses) == 4 and np.all(c.is_free(poses[:, :2]))
        assert np.all(renderer.labels(poses) == index)
    out = tmp_path / "sheet.png"
    result = CliRunner().invoke(app, ["camera", "--sheet", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 10_000


def test_batched_render_equals_one_image_at_a_time():
    """render_batch shades all robots' pixels in one pass; each image stays bit for bit its own."""
    from world.default_map import default_city

    renderer = CameraRenderer(default_city(), CameraConfig())
    rng = np.random.default_rng(8)
    poses = np.column_stack(
        [rng.uniform(-5, 125, 7), rng.uniform(-5, 125, 7), rng.uniform(-math.pi, math.pi, 7)]
    )
    building = default_city().buildings[0].footprint.mean(axis=0)
    poses[0, :2] = building  # one camera inside a building
    batch = renderer.render_batch(poses, [np.random.default_rng(i) for i in range(7)])
    singles = np.stack([renderer.render(p, np.random.default_rng(i)) for i, p in enumerate(poses)])
    assert batch.dtype == np.uint8 and np.array_equal(batch, singles)
    assert len({image.tobytes() for image in batch}) == 7
    with pytest.raises(ValueError, match="one generator each"):
        renderer.render_batch(poses, [rng])


# ---- compiled twin -----------------------------------------------------------------------------
def _both_kernels(c: CityMap, config: CameraConfig | None = None, kernel: str = "aot"):
    config = CameraConfig() if config is None else config
    return CameraRenderer(c, config, kernel="numpy"), CameraRenderer(c, config, kernel=kernel)


@pytest.mark.parametrize("kernel", ["aot", "numba"])
def test_compiled_kernels_equal_numpy_on_random_poses_of_default_city(kernel):
    """world/camera_kernels.py, ahead of time and JIT: the scene before the sensor and the final
    image, bit for bit."""
    from world.default_map import default_city

    c = default_city()
    plain, compiled = _both_kernels(c, kernel=kernel)
    poses = random_free_poses(c, 160, 11)
    poses[0, :2] = c.buildings[2].footprint.mean(axis=0)  # inside a building
    poses[1] = [1e4, -1e4, 0.3]  # far off the map: sky and ground
    scenes = np.stack([plain._render_scene(p[:2], p[2]) for p in poses[1:]]).astype(np.float32)
    assert np.array_equal(compiled._render_compiled(poses[1:]), scenes)
    rngs = [np.random.default_rng(50 + i) for i in range(len(poses))]
    images = compiled.render_batch(poses, rngs)
    assert np.array_equal(
        images,
        plain.render_batch(poses, [np.random.default_rng(50 + i) for i in range(len(poses))]),
    )
    assert np.array_equal(images[3], compiled.render(poses[3], np.random.default_rng(53)))
    clutter_pixels = sum(
        np.count_nonzero((layer >= 0) & (layer < 4))
        for layer in [_layers(compiled, p) for p in poses[1:40]]
    )
    assert clutter_pixels > 500  # the poses see trees and cars


def _layers(renderer: CameraRenderer, pose) -> np.ndarray:
    from world import camera_kernels
    from world.camera import CLUTTER_LAYERS

    p = np.asarray(pose, dtype=float)[None, :]
    dirs = np.stack(
        [
            np.cos(p[:, 2:3] + renderer._column_angle_rad),
            np.sin(p[:, 2:3] + renderer._column_angle_rad),
        ],
        -1,
    )
    near = np.ones((1, len(renderer._prim_center)), dtype=bool)
    c = renderer.city
    return camera_kernels.layout_kernel(
        p[:, :2].copy(),
        dirs,
        renderer._column_cos,
        renderer._row_slope,
        renderer.config.mount_height_m,
        renderer.config.range_m,
        c.facade_start,
        c.facade_end - c.facade_start,
        renderer._facade_height_m,
        np.ones((1, len(c.facade_start)), dtype=bool),
        near,
        renderer._n_car_segments,
        renderer._car_start,
        renderer._car_end - renderer._car_start,
        renderer._circle_center,
        renderer._circle_radius,
        renderer._prim_kind,
        renderer._prim_mid_m,
        renderer._prim_half_m,
        renderer._prim_center,
        renderer._prim_reach_m,
        renderer._prim_normal,
        CLUTTER_LAYERS,
    )[-1][0]


@pytest.mark.parametrize("kernel", ["aot", "numba"])
def test_compiled_kernels_equal_numpy_on_hand_made_scenes(kernel):
    """Every facade pattern head-on, at grazing angles and at the range edge; a row of cars and
    trees in front (more than CLUTTER_LAYERS per column); a map without clutter; no blur, no
    noise."""
    trees = [
        Clutter(
            kind="tree",
            center=(3.0 + 1.5 * k, 0.4 * (-1) ** k),
            radius_m=0.8,
            height_m=4.0,
            rgb=(40, 120, 50),
        )
        for k in range(6)
    ]
    cars = [
        Clutter(
            kind="car",
            center=(6.0, -3.0),
            radius_m=2.0,
            height_m=1.5,
            yaw_rad=0.3,
            rgb=(200, 30, 30),
        )
    ]
    hand_poses = np.array(
        [
            [0.0, -12.0, -math.pi / 2],
            [-12.0, 0.0, 0.0],
            [12.0, 3.0, math.pi - 0.05],
            [-13.0, -13.0, math.pi / 4],
            [0.0, 0.0, 0.0],
            [-6.5, -40.0, math.pi / 2],
            [9.5, -9.5, -1.3],
            [0.0, -12.0, 0.2],
        ]
    )
    for clutter in ((), tuple(trees + cars)):
        c = city([box(0, 10.0, -10.0, 12.0, 10.0, height_m=12.0), *block_city().buildings], clutter)
        for config in (CLEAN, CameraConfig()):
            plain, compiled = _both_kernels(c, config, kernel)
            poses = np.vstack([hand_poses, random_free_poses(c, 20, 5)])
            poses = poses[c.is_free(poses[:, :2])]
            image_a = plain.render_batch(
                poses, [np.random.default_rng(i) for i in range(len(poses))]
            )
            image_b = compiled.render_batch(
                poses, [np.random.default_rng(i) for i in range(len(poses))]
            )
            assert np.array_equal(image_a, image_b)
    assert (
        np.count_nonzero(
            (_layers(compiled, [0.0, 0.0, 0.0]) >= 0) & (_layers(compiled, [0.0, 0.0, 0.0]) < 4)
        )
        > 50
    )


def test_unknown_kernel_is_one_clear_error():
    with pytest.raises(ValueError, match="camera kernel must be one of"):
        CameraRenderer(block_city(), CameraConfig(), kernel="cuda")


def test_kernel_lock_makes_a_second_holder_wait_and_a_missing_lock_is_a_warning(
    monkeypatch, tmp_path
):
    monkeypatch.setattr(camera.tempfile, "gettempdir", lambda: str(tmp_path))
    order = []

    def second():
        with camera._kernel_lock():
            order.append("second")

    with camera._kernel_lock():
        other = threading.Thread(target=second)
        other.start()  # its own open file: flock blocks it until the first holder is done
        other.join(timeout=0.5)
        assert other.is_alive() and order == []
        order.append("first")
    other.join(timeout=10)
    assert order == ["first", "second"]

    monkeypatch.setattr(camera.tempfile, "gettempdir", lambda: str(tmp_path / "gone"))
    warned = pytest.warns(RuntimeWarning, match="no compile lock at .*gone.*No such file")
    with warned, camera._kernel_lock():
        order.append("unlocked")
    assert order[-1] == "unlocked"


def test_aot_signatures_and_argument_checks():
    from world import camera_aot

    assert camera_aot.numba_type("float64:3") == "float64[:, :, ::1]"
    assert camera_aot.numba_type("bool:1") == "boolean[::1]"
    assert camera_aot.numba_type("int64") == "int64"
    assert camera_aot.numba_signature("sensor_kernel") == (
        "uint8[:, :, :, ::1](float32[:, :, :, ::1], float32[::1], float64[:, :, :, ::1])"
    )
    assert camera_aot.numba_signature("layout_kernel").startswith("Tuple((float64[:, ::1], ")
    kernels = camera_aot.load()
    image = np.zeros((1, 2, 2, 3), dtype=np.float32)
    noise = np.full((1, 2, 2, 3), 0.6)
    out = kernels.sensor_kernel(image, np.ones(1, dtype=np.float32), noise)
    assert out.dtype == np.uint8 and (out == 1).all()
    with pytest.raises(TypeError, match="sensor_kernel argument 1: expected float32 1-d"):
        kernels.sensor_kernel(image, np.ones(1), noise)  # float64 gain
    with pytest.raises(TypeError, match=r"argument 2: .*C-contiguous: False"):
        kernels.sensor_kernel(
            image, np.ones(1, dtype=np.float32), np.zeros((1, 2, 4, 3))[:, :, ::2]
        )
    with pytest.raises(TypeError, match="takes 3 arguments, got 2"):
        kernels.sensor_kernel(image, noise)
    with pytest.raises(TypeError, match="layout_kernel argument 4: expected float64, got str"):
        kernels.layout_kernel(
            np.zeros((1, 2)), np.zeros((1, 1, 2)), np.zeros(1), np.zeros(1), "1.0", *[0] * 18
        )


def test_the_default_camera_renders_without_numba_in_memory():
    code = (
        "import sys; from world.default_map import default_city; "
        "from world.camera import CameraRenderer; from world.config import CameraConfig; "
        "import numpy as np; r = CameraRenderer(default_city(), CameraConfig()); "
        "r.render(np.array([60.0, 40.0, 0.3]), np.random.default_rng(0)); "
        "print(r.kernel, 'numba' in sys.modules, 'llvmlite' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.stdout.split() == ["aot", "False", "False"], done.stderr[-2000:]


def test_the_aot_builder_called_wrongly_prints_one_usage_line():
    for args in ([], ["name", str(ROOT / "no-such-dir")]):
        done = subprocess.run(
            [sys.executable, "-m", "world.camera_aot", *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        assert done.returncode == 2 and done.stdout == "", done.stderr
        assert done.stderr.startswith("usage: python -m world.camera_aot NAME OUT_DIR")
        assert len(done.stderr.splitlines()) == 1 and "Traceback" not in done.stderr
