"""2.5-D ray-cast camera: the image ``z_i(k)`` a robot's CNN classifies, and its ground-truth label.

Model. A pinhole camera at ``(x, y, mount_height_m)`` looking along ``yaw`` (ENU, CCW from +x),
pitched up by ``pitch_rad``. Pitch is a lens shift (the horizon row moves down, verticals stay
vertical), the standard 2.5-D ray-caster approximation. One horizontal ray per image column is
intersected with every facade segment and every clutter primitive; the nearest facade gives the
distance ``t``, the facade and the coordinate ``u`` along it. Per row, the row's elevation slope
gives the height ``h = mount + t_perp * tan(elevation)`` at that distance, so heights scale with
1 / distance. A layer (clutter or facade) covers a pixel if ``h`` lies in its height band; the
nearest covering layer wins, otherwise sky (above the horizon) or ground (below). Nothing beyond
``range_m`` is drawn; objects fade into the haze colour over the last quarter of the range.

Clutter: trees are a thin trunk cylinder plus a crown (ellipsoid: the height band narrows towards
the crown's silhouette); cars are oriented boxes of height ``height_m``.

Labels. ``label(pose)`` is the building whose facade the optical axis (the ray at ``yaw``) hits
first within ``range_m``, else ``NONE_LABEL``. Clutter never changes the label: trees and cars are
small, the building behind them is still the landmark the robot faces. A building behind another
is never the label (the nearest hit wins).

Poses inside a building footprint: the image is that building's wall, unlit, filling the frame
(the camera is pressed against it), and the label is that building (its own wall is the nearest
hit from inside). Non-finite poses raise ``ValueError``.

All randomness (exposure gain, sensor noise) comes from the ``rng`` passed to ``render``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import math
import os
import tempfile
import warnings
from pathlib import Path

import cv2
import numpy as np

from world.city_map import NONE_LABEL, Appearance, CityMap
from world.config import CameraConfig
from world.geometry import oriented_box_segments, ray_circle_hits, ray_segment_hits, unit_directions
from world.textures import FacadeTextures, hash01

SKY_ZENITH_RGB = (88, 136, 204)  # sky colour ~35 deg above the horizon
ASPHALT_RGB = (84, 84, 88)
SIDEWALK_RGB = (150, 146, 138)
SIDEWALK_WIDTH_M = 2.5  # pale strip in front of every facade
TRUNK_RGB = (86, 64, 46)
TRUNK_RADIUS_FRAC = 0.12  # trunk radius / crown radius
CROWN_BOTTOM_FRAC = 0.35  # crown starts at this fraction of the tree height
TRUNK_TOP_FRAC = 0.5
CAR_HALF_WIDTH_FRAC = 0.45  # car half width / half length
CLUTTER_LAYERS = 4  # nearest clutter primitives kept per column
INSIDE_WALL_GAIN = 0.35  # brightness of the wall filling the frame from inside
RANGE_FADE_FRAC = 0.25  # objects fade fully into haze over the last quarter of range_m
_LABEL_CHUNK = 4096
_FACADE_CULL_MARGIN_M = 1.0  # compiled kernel: skip facades farther than range_m + this

_KIND_BUILDING, _KIND_CAR, _KIND_TRUNK, _KIND_CROWN = 0, 1, 2, 3
RENDER_KERNELS = ("aot", "numba", "numpy")


def _check_pose(pose: np.ndarray) -> np.ndarray:
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"pose must be (x, y, yaw), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be finite, got {p.tolist()}")
    return p


@contextlib.contextmanager
def _kernel_lock():
    """Held while the kernels are loaded or compiled. A lock file that cannot be made (a full or
    read-only temporary directory) is said in a warning, and the kernels load without it (each
    process that finds no cache then compiles on its own, as numba does by itself)."""
    path = _kernel_lock_path()
    with contextlib.ExitStack() as stack:
        try:
            lock = stack.enter_context(open(path, "w"))
        except OSError as error:
            warnings.warn(
                f"camera kernels: no compile lock at {path} ({error.strerror}); loading them "
                "without it",
                RuntimeWarning,
                stacklevel=3,
            )
        else:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be compiling them right now
        yield


def _kernel_lock_path() -> Path:
    """The lock of the compiled camera kernels: one per user and source tree (in the temporary
    directory, which is writable where an installed tree's __pycache__ may not be)."""
    source = Path(__file__).resolve().with_name("camera_kernels.py")
    tag = hashlib.sha256(str(source).encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"swarm-camera-kernels-{os.getuid()}-{tag}.lock"


class CameraRenderer:
    """Renders ``(H, W, 3)`` uint8 images and ground-truth labels for poses in one city."""

    def __init__(self, city: CityMap, config: CameraConfig, kernel: str = "aot") -> None:
        """``kernel``: "aot" (the compiled layout and shading of world/camera_kernels.py, built
        ahead of time: world/camera_aot.py, no numba in memory), "numba" (the same source, JIT in
        this process) or "numpy" (the plain twin, the reference): bit-identical images."""
        if kernel not in RENDER_KERNELS:
            raise ValueError(f"camera kernel must be one of {RENDER_KERNELS}, got {kernel!r}")
        self.kernel = kernel
        self._compiled = None  # the kernels' module, once loaded (kernels "aot" and "numba")
        if not city.buildings:
            raise ValueError(f"map {city.name!r}: the camera needs at least one building")
        self.city = city
        self.config = config
        self.textures = FacadeTextures(city)
        width, height = config.width_px, config.height_px
        self.focal_px = 0.5 * width / math.tan(0.5 * config.horizontal_fov_rad)
        x_px = np.arange(width) + 0.5 - 0.5 * width  # right of the principal point
        self._column_angle_rad = -np.arctan(x_px / self.focal_px)  # CCW positive: left columns > 0
        self._column_cos = np.cos(self._column_angle_rad)
        horizon_row = 0.5 * height + self.focal_px * math.tan(config.pitch_rad)
        self._row_slope = (
            horizon_row - (np.arange(height) + 0.5)
        ) / self.focal_px  # tan(elevation)
        self._sun = np.array([math.cos(config.sun_azimuth_rad), math.sin(config.sun_azimuth_rad)])
        self._facade_height_m = np.array([b.height_m for b in city.buildings], dtype=float)[
            city.facade_building
        ]
        self._facade_shade = self._lambert(city.facade_normal)
        self._build_clutter()
        if kernel != "numpy":
            self._warm_up_kernels()

    def _kernels(self):
        """The compiled kernels: the ahead-of-time build ("aot", built on first use under its own
        lock) or numba's JIT ("numba")."""
        if self._compiled is None:
            if self.kernel == "aot":
                from world import camera_aot  # lazy: kernel "aot" only

                self._compiled = camera_aot.load()
            else:
                from world import camera_kernels  # lazy: numba (kernel "numba" only)

                self._compiled = camera_kernels
        return self._compiled

    def _warm_up_kernels(self) -> None:
        """Build or load the compiled kernels now, at set-up, so the first world step is not the
        one that pays for it: the first time for this source the build takes 20-40 s.

        The JIT kernels (the tests and the benchmarks ask for them) compile under a file lock:
        processes that start together compile once; the others wait and load numba's cache. The
        "aot" build has a lock of its own (world/aot_kernels.py)."""
        if self.kernel == "aot":
            self._kernels()
            return
        with _kernel_lock():
            xmin, ymin, _, _ = self.city.bounds
            self._render_compiled(np.array([[xmin, ymin, 0.0]]))
            self._kernels().sensor_kernel(
                np.zeros((1, 1, 1, 3), dtype=np.float32),
                np.ones(1, dtype=np.float32),
                np.zeros((1, 1, 1, 3)),
            )

    # ---- setup --------------------------------------------------------------------------------
    def _lambert(self, normals: np.ndarray) -> np.ndarray:
        """Brightness factor of surfaces with the given horizontal unit normals (..., 2)."""
        ambient = self.config.ambient_fraction
        return ambient + (1.0 - ambient) * np.maximum(normals @ self._sun, 0.0)

    def _build_clutter(self) -> None:
        """Clutter as primitives: car box sides (segments) first, then tree trunks and crowns
        (circles).

        Per primitive: kind, colour, height band (mid +- half; crowns shrink it towards their
        silhouette), a centre and reach for range culling, and the outward normal of car sides.
        """
        cars = [c for c in self.city.clutter if c.kind == "car"]
        trees = [c for c in self.city.clutter if c.kind == "tree"]
        unknown = {c.kind for c in self.city.clutter} - {"car", "tree"}
        if unknown:
            raise ValueError(f"clutter: unknown kind(s) {sorted(unknown)}")
        car_centers = np.array([c.center for c in cars], dtype=float).reshape(-1, 2)
        car_half_len = np.array([c.radius_m for c in cars], dtype=float)
        starts, ends, owners = oriented_box_segments(
            car_centers,
            car_half_len,
            CAR_HALF_WIDTH_FRAC * car_half_len,
            np.array([c.yaw_rad for c in cars], dtype=float),
        )
        delta = ends - starts
        length = np.maximum(np.hypot(delta[:, 0], delta[:, 1]), 1e-12)
        self._car_start, self._car_end = starts, ends
        car_height = np.array([c.height_m for c in cars], dtype=float)[owners]
        tree_centers = np.array([c.center for c in trees], dtype=float).reshape(-1, 2)
        crown_r = np.array([c.radius_m for c in trees], dtype=float)
        tree_h = np.array([c.height_m for c in trees], dtype=float)
        crown_lo = CROWN_BOTTOM_FRAC * tree_h
        self._circle_center = np.concatenate([tree_centers, tree_centers])  # trunks, crowns
        self._circle_radius = np.concatenate(
            [np.maximum(TRUNK_RADIUS_FRAC * crown_r, 0.1), crown_r]
        )
        n_seg, n_tree = len(starts), len(trees)
        self._n_car_segments = n_seg
        self._prim_kind = np.concatenate(
            [np.full(n_seg, _KIND_CAR), np.full(n_tree, _KIND_TRUNK), np.full(n_tree, _KIND_CROWN)]
        ).astype(np.int64)
        self._prim_rgb = np.concatenate(
            [
                np.array([c.rgb for c in cars], dtype=float).reshape(-1, 3)[owners],
                np.tile(np.asarray(TRUNK_RGB, dtype=float), (n_tree, 1)),
                np.array([c.rgb for c in trees], dtype=float).reshape(-1, 3),
            ]
        )
        self._prim_mid_m = np.concatenate(
            [0.5 * car_height, 0.5 * TRUNK_TOP_FRAC * tree_h, 0.5 * (crown_lo + tree_h)]
        )
        self._prim_half_m = np.concatenate(
            [0.5 * car_height, 0.5 * TRUNK_TOP_FRAC * tree_h, 0.5 * (tree_h - crown_lo)]
        )
        self._prim_center = np.concatenate([car_centers[owners], self._circle_center])
        self._prim_reach_m = np.concatenate(
            [car_half_len[owners] * math.hypot(1.0, CAR_HALF_WIDTH_FRAC), self._circle_radius]
        )
        self._prim_normal = np.concatenate(
            [
                np.stack([delta[:, 1], -delta[:, 0]], axis=1) / length[:, None],
                np.zeros((2 * n_tree, 2)),
            ]
        )

    # ---- labels -------------------------------------------------------------------------------
    def _nearest_facade(self, origins: np.ndarray, directions: np.ndarray):
        """(N,) distance [m] (inf: nothing), facade index, segment parameter of the nearest facade
        hit."""
        n = len(origins)
        t, s = ray_segment_hits(origins, directions, self.city.facade_start, self.city.facade_end)
        facade = np.argmin(t, axis=1)
        rows = np.arange(n)
        return t[rows, facade], facade, s[rows, facade]

    def labels(self, poses: np.ndarray) -> np.ndarray:
        """(N,) landmark class hit first by each pose's optical axis within range_m, else NONE_LABEL
        (also when the first facade hit belongs to a non-landmark building)."""
        p = np.asarray(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses must be (N, 3) rows of (x, y, yaw), got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("poses must be finite")
        out = np.full(len(p), NONE_LABEL, dtype=np.int64)
        for start in range(0, len(p), _LABEL_CHUNK):
            chunk = p[start : start + _LABEL_CHUNK]
            distance_m, facade, _ = self._nearest_facade(chunk[:, :2], unit_directions(chunk[:, 2]))
            seen = distance_m <= self.config.range_m
            out[start : start + len(chunk)] = np.where(
                seen, self.city.facade_landmark[facade], NONE_LABEL
            )
        return out

    def label(self, pose: np.ndarray) -> int:
        """Landmark class the optical axis hits first within range_m, or NONE_LABEL (clutter
        ignored)."""
        return int(self.labels(_check_pose(pose)[None, :])[0])

    # ---- rendering ----------------------------------------------------------------------------
    def render(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) uint8 RGB image seen from ``pose``; noise and exposure drawn from ``rng``."""
        return self.render_batch(_check_pose(pose)[None, :], [rng])[0]

    def render_batch(self, poses: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        """(R, H, W, 3) uint8: every robot's view in one pass, image i bit-identical to
        ``render(poses[i], rngs[i])`` (per-pixel work -- facade textures, clutter colours, haze --
        runs once over all robots' pixels; the sensor draws from each robot's own generator)."""
        p = np.asarray(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(rngs) != len(p):
            raise ValueError(
                f"poses must be (R, 3) with one generator each, got {p.shape} and {len(rngs)}"
            )
        for pose in p:
            _check_pose(pose)
        cfg = self.config
        inside = self.city.inside_building(p[:, :2]) if len(p) else np.zeros(0, dtype=bool)
        outside = np.flatnonzero(~inside)
        if self.kernel != "numpy":
            shaded = self._render_compiled(p[outside])
        else:
            scenes = [self._scene_layout(p[i, :2], p[i, 2]) for i in outside]
            self._shade_batch(scenes)
            shaded = [scene["rgb"] for scene in scenes]
        # the sensor's input
        rgb = np.empty((len(p), cfg.height_px, cfg.width_px, 3), dtype=np.float32)
        if len(outside):
            rgb[outside] = shaded
        for i in np.flatnonzero(inside):
            distance_m, facade, _ = self._nearest_facade(
                p[i : i + 1, :2], unit_directions(p[i, 2:3])
            )
            building = (
                int(self.city.facade_building[facade[0]]) if distance_m[0] <= cfg.range_m else -1
            )
            colour = self.textures.base_rgb[building] if building >= 0 else np.zeros(3)
            rgb[i] = colour * INSIDE_WALL_GAIN
        return self._sensor(rgb, rngs)

    def _render_compiled(self, poses: np.ndarray) -> np.ndarray:
        """(R, H, W, 3) float32 RGB before the sensor (float64 rounded, as the sensor does) for
        poses outside buildings: the numba twin of _scene_layout + _shade_batch
        (world/camera_kernels.py), the same numbers bit for bit."""
        kernels = self._kernels()

        cfg = self.config
        if len(poses) == 0:
            return np.zeros((0, cfg.height_px, cfg.width_px, 3))
        origins = np.ascontiguousarray(poses[:, :2])
        dirs = unit_directions(poses[:, 2:3] + self._column_angle_rad[None, :])  # (R, W, 2)
        if len(self._prim_center):
            offset = self._prim_center[None, :, :] - origins[:, None, :]
            # (R, P)
            near = np.hypot(offset[..., 0], offset[..., 1]) <= cfg.range_m + self._prim_reach_m
        else:
            near = np.zeros((len(poses), 0), dtype=bool)
        city = self.city
        facade_vec = city.facade_end - city.facade_start
        to_start = origins[:, None, :] - city.facade_start[None, :, :]  # (R, F, 2)
        along = np.clip(
            np.sum(to_start * facade_vec, axis=-1)
            / np.maximum(np.sum(facade_vec * facade_vec, axis=-1), 1e-12),
            0.0,
            1.0,
        )
        gap = to_start - along[..., None] * facade_vec
        facade_near = np.hypot(gap[..., 0], gap[..., 1]) <= cfg.range_m + _FACADE_CULL_MARGIN_M
        t_b, facade, s_b, t_c, prim_c, along_c, hi_c, normal_c, layer = kernels.layout_kernel(
            origins,
            dirs,
            self._column_cos,
            self._row_slope,
            cfg.mount_height_m,
            cfg.range_m,
            city.facade_start,
            facade_vec,
            self._facade_height_m,
            facade_near,
            near,
            self._n_car_segments,
            self._car_start,
            self._car_end - self._car_start,
            self._circle_center,
            self._circle_radius,
            self._prim_kind,
            self._prim_mid_m,
            self._prim_half_m,
            self._prim_center,
            self._prim_reach_m,
            self._prim_normal,
            CLUTTER_LAYERS,
        )
        # Lambert factor of the clutter pixels by numpy, robot by robot, on the same arrays as
        # _scene_layout
        lights, light_start = [], np.zeros(len(poses), dtype=np.int64)
        is_clutter = (layer >= 0) & (layer < CLUTTER_LAYERS)
        n_clutter = is_clutter.sum(axis=(1, 2))
        light_start[1:] = np.cumsum(n_clutter)[:-1]
        for r in np.flatnonzero(n_clutter):
            rows, pix_cols = np.nonzero(is_clutter[r])
            lights.append(self._lambert(normal_c[r, pix_cols, layer[r, rows, pix_cols]]))
        light = np.concatenate(lights) if lights else np.zeros(0)
        sky, ground_rows, t_ground, speckle_fade, darken, keep, haze_add = (
            self._background_constants()
        )
        ground_row_of = np.full(cfg.height_px, -1, dtype=np.int64)
        ground_row_of[ground_rows] = np.arange(len(ground_rows))
        return kernels.shade_kernel(
            origins,
            dirs,
            self._column_cos,
            self._row_slope,
            cfg.mount_height_m,
            self.focal_px,
            layer,
            t_b,
            facade,
            s_b,
            self._haze_keep(t_b),
            t_c,
            prim_c,
            along_c,
            hi_c,
            self._haze_keep(t_c),
            light,
            light_start,
            city.facade_building,
            city.facade_length,
            city.facade_normal,
            self._facade_shade,
            *self._texture_tables(),
            self._prim_kind,
            self._prim_rgb,
            sky,
            ground_row_of,
            t_ground,
            speckle_fade,
            darken,
            keep,
            haze_add,
            np.asarray(cfg.haze_rgb, dtype=float),
            np.asarray(SIDEWALK_RGB, float),
            np.asarray(ASPHALT_RGB, float),
            SIDEWALK_WIDTH_M,
        )

    def _texture_tables(self):
        """FacadeTextures' per-building tables in the kernel's layout: (B, 5) floats, (B,) pattern,
        (B, 4, 3) RGB."""
        if getattr(self, "_texture_cache", None) is None:
            tex = self.textures
            order = [Appearance.PATTERNS.index(k) for k in ("grid", "bands", "plain", "columns")]
            pattern = np.array([order.index(p) for p in tex.pattern], dtype=np.int64).reshape(-1)
            self._texture_cache = (
                np.ascontiguousarray(
                    np.stack(
                        [tex.spacing_m, tex.floor_m, tex.window_w, tex.window_h, tex.height_m],
                        axis=1,
                    )
                ),
                pattern,
                np.ascontiguousarray(
                    np.stack([tex.base_rgb, tex.window_rgb, tex.door_rgb, tex.band_rgb], axis=1)
                ),
            )
        return self._texture_cache

    def _sensor(self, rgb: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        """Optics blur, exposure gain and Gaussian sensor noise; float RGB (R, H, W, 3) -> uint8.
        Image i draws its gain, then its noise, from rngs[i]; the arithmetic runs on all images at
        once."""
        cfg = self.config
        image = np.asarray(rgb, dtype=np.float32)  # render_batch's own array
        if cfg.blur_sigma_px > 0.0:
            for i in range(len(image)):
                image[i] = cv2.GaussianBlur(
                    image[i], (0, 0), cfg.blur_sigma_px, borderType=cv2.BORDER_REPLICATE
                )
        gain = np.empty(len(image), dtype=np.float32)
        noise = np.empty(image.shape) if cfg.pixel_noise_std > 0 else 0.0
        for i, rng in enumerate(rngs):
            # float32, as image * gain
            gain[i] = rng.uniform(1.0 - cfg.exposure_jitter, 1.0 + cfg.exposure_jitter)
            if cfg.pixel_noise_std > 0:
                noise[i] = rng.normal(0.0, cfg.pixel_noise_std, size=image.shape[1:])
        if self.kernel != "numpy" and cfg.pixel_noise_std > 0:
            return self._kernels().sensor_kernel(image, gain, noise)
        image = image * gain[:, None, None, None] + noise
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)

    def _haze(self, rgb: np.ndarray, distance_m: np.ndarray) -> np.ndarray:
        """Fade towards haze_rgb: exp(-d / haze_distance_m), and fully hazed at range_m (no
        pop-in)."""
        keep = self._haze_keep(distance_m)[..., None]
        return rgb * keep + np.asarray(self.config.haze_rgb, dtype=float) * (1.0 - keep)

    def _haze_keep(self, distance_m: np.ndarray) -> np.ndarray:
        """Fraction of an object's own colour left at ``distance_m`` (0 at and beyond range_m)."""
        cfg = self.config
        edge = np.clip((cfg.range_m - distance_m) / (RANGE_FADE_FRAC * cfg.range_m), 0.0, 1.0)
        return np.exp(-distance_m / cfg.haze_distance_m) * edge

    def _clutter_layers(self, origin: np.ndarray, dirs: np.ndarray, t_limit_m: np.ndarray):
        """The CLUTTER_LAYERS nearest clutter hits per column closer than ``t_limit_m`` (W,) and
        range_m.

        Returns None (no clutter in range) or (t, lo, hi, kind, along) of shape (W, K), rgb and
        normal (W, K, 3 / 2); ``along`` is 0..1 along a car side, or the relative offset in a
        circle.
        """
        cfg = self.config
        distance = (
            np.hypot(*(self._prim_center - origin).T) if len(self._prim_center) else np.zeros(0)
        )
        near = np.flatnonzero(distance <= cfg.range_m + self._prim_reach_m)
        if len(near) == 0:
            return None
        origins = np.broadcast_to(origin, dirs.shape)
        segments = near[near < self._n_car_segments]
        circles = near[near >= self._n_car_segments]
        t_seg, s_seg = ray_segment_hits(
            origins, dirs, self._car_start[segments], self._car_end[segments]
        )
        circle_local = circles - self._n_car_segments
        t_circ, offset = ray_circle_hits(
            origins, dirs, self._circle_center[circle_local], self._circle_radius[circle_local]
        )
        t = np.concatenate([t_seg, t_circ], axis=1)
        along = np.concatenate(
            [s_seg, np.clip(offset / self._circle_radius[circle_local], 0.0, 1.0)], axis=1
        )
        t = np.where((t < t_limit_m[:, None]) & (t <= cfg.range_m), t, np.inf)
        order = np.argsort(t, axis=1)[:, :CLUTTER_LAYERS]  # (W, K) local index
        t, along = np.take_along_axis(t, order, axis=1), np.take_along_axis(along, order, axis=1)
        prim = np.concatenate([segments, circles])[order]  # (W, K) primitive index
        kind = self._prim_kind[prim]
        # Crowns are ellipsoids: the band narrows towards the silhouette; trunks, cars: full band.
        shrink = np.where(kind == _KIND_CROWN, np.sqrt(1.0 - along * along), 1.0)
        lo = self._prim_mid_m[prim] - self._prim_half_m[prim] * shrink
        hi = self._prim_mid_m[prim] + self._prim_half_m[prim] * shrink
        hit = origin + np.where(np.isfinite(t), t, 0.0)[..., None] * dirs[:, None, :]
        radius = np.maximum(self._prim_reach_m[prim], 1e-9)[..., None]
        normal = np.where(
            (kind == _KIND_CAR)[..., None],
            self._prim_normal[prim],
            (hit - self._prim_center[prim]) / radius,
        )
        return t, lo, hi, kind, along, self._prim_rgb[prim], normal

    def _scene_layout(self, origin: np.ndarray, yaw_rad: float) -> dict:
        """One robot's view up to the per-pixel colours: the background image and, for the building
        and clutter pixels, the inputs of their colour (shaded for all robots by _shade_batch)."""
        cfg = self.config
        width = cfg.width_px
        dirs = unit_directions(yaw_rad + self._column_angle_rad)  # (W, 2)
        origins = np.broadcast_to(origin, (width, 2))
        t_b, facade, s_b = self._nearest_facade(origins, dirs)  # (W,)
        t_b = np.where(t_b <= cfg.range_m, t_b, np.inf)
        building = self.city.facade_building[facade]
        b_hi = np.where(np.isfinite(t_b), self._facade_height_m[facade], 0.0)

        # Layers per column, nearest first: up to CLUTTER_LAYERS clutter primitives, then the
        # facade.
        clutter = self._clutter_layers(origin, dirs, t_b)
        k = 0 if clutter is None else clutter[0].shape[1]
        if k:
            t_c, lo_c, hi_c, kind_c, along_c, rgb_c, normal_c = clutter
        t_layers = np.concatenate([t_c.T, t_b[None]], axis=0) if k else t_b[None]  # (L, W)
        lo_layers = (
            np.concatenate([lo_c.T, np.zeros((1, width))], axis=0) if k else np.zeros((1, width))
        )
        hi_layers = np.concatenate([hi_c.T, b_hi[None]], axis=0) if k else b_hi[None]
        t_perp = np.where(np.isfinite(t_layers), t_layers, 0.0) * self._column_cos  # (L, W)
        h = cfg.mount_height_m + t_perp[:, None, :] * self._row_slope[None, :, None]  # (L, H, W)
        covered = (
            np.isfinite(t_layers)[:, None, :]
            & (h >= lo_layers[:, None, :])
            & (h <= hi_layers[:, None, :])
        )
        first = np.argmax(covered, axis=0)  # (H, W)
        any_cover = covered.any(axis=0)
        is_building = any_cover & (first == k)
        is_clutter = any_cover & (first < k)

        scene = {"rgb": self._background(origin, dirs, t_b)}  # (H, W, 3)
        rows, pix_cols = np.nonzero(is_building)
        f = facade[pix_cols]
        d_perp = t_perp[k, pix_cols]
        incidence = np.maximum(
            np.abs(np.sum(dirs[pix_cols] * self.city.facade_normal[f], axis=1)), 0.15
        )
        scene["building"] = (
            rows,
            pix_cols,
            building[pix_cols],
            s_b[pix_cols] * self.city.facade_length[f],
            h[k, rows, pix_cols],
            d_perp * self._column_cos[pix_cols] / (self.focal_px * incidence),
            d_perp / self.focal_px,
            self._facade_shade[f],
            t_b[pix_cols],
        )
        rows, pix_cols = np.nonzero(is_clutter)
        if len(rows):
            layer = first[rows, pix_cols]
            scene["clutter"] = (
                rows,
                pix_cols,
                rgb_c[pix_cols, layer],
                kind_c[pix_cols, layer],
                h[layer, rows, pix_cols],
                hi_c[pix_cols, layer],
                along_c[pix_cols, layer],
                self._lambert(normal_c[pix_cols, layer]),
                t_c[pix_cols, layer],
            )
        return scene

    def _shade_batch(self, scenes: list[dict]) -> None:
        """Facade texture, clutter colour and haze of every robot's building / clutter pixels, in
        one call each over all robots (elementwise, so each pixel gets exactly its single-image
        value); written into each scene's "rgb"."""
        parts = [s["building"] for s in scenes]
        if parts and sum(len(part[0]) for part in parts):
            column = [np.concatenate([part[j] for part in parts]) for j in range(2, 9)]
            building, u_m, h_m, footprint_u_m, footprint_h_m, shade, distance_m = column
            tex = self.textures(
                building, u_m, h_m, footprint_u_m=footprint_u_m, footprint_h_m=footprint_h_m
            )
            colour = self._haze(tex * shade[:, None], distance_m)
            self._scatter(scenes, "building", colour)
        parts = [s["clutter"] for s in scenes if "clutter" in s]
        if parts:
            base, kind, h_m, top_m, along, light, distance_m = [
                np.concatenate([part[j] for part in parts]) for j in range(2, 9)
            ]
            colour = self._clutter_colour(base, kind, h_m, top_m, along) * light[:, None]
            self._scatter(scenes, "clutter", self._haze(colour, distance_m))

    def _render_scene(self, origin: np.ndarray, yaw_rad: float) -> np.ndarray:
        """(H, W, 3) float RGB before the sensor, one robot (render_batch does many at once)."""
        scene = self._scene_layout(origin, yaw_rad)
        self._shade_batch([scene])
        return scene["rgb"]

    @staticmethod
    def _scatter(scenes: list[dict], key: str, colour: np.ndarray) -> None:
        start = 0
        for scene in scenes:
            if key not in scene:
                continue
            rows, pix_cols = scene[key][0], scene[key][1]
            scene["rgb"][rows, pix_cols] = colour[start : start + len(rows)]
            start += len(rows)

    def _clutter_colour(self, base, kind, h_m, top_m, along) -> np.ndarray:
        """Cars: dark wheels, body, dark glass; crowns: mottled leaves; trunks: plain bark."""
        rel = h_m / np.maximum(top_m, 1e-9)
        car = kind == _KIND_CAR
        colour = base.copy()
        wheel_zone = ((along > 0.12) & (along < 0.3)) | ((along > 0.7) & (along < 0.88))
        wheels = car & (((rel < 0.32) & wheel_zone) | (rel < 0.1))
        glass = car & (rel > 0.62) & (rel < 0.95)
        colour[wheels] = (38.0, 38.0, 40.0)
        colour[glass] = 0.35 * colour[glass] + 0.65 * np.array([52.0, 60.0, 70.0])
        crown = kind == _KIND_CROWN
        mottle = 0.8 + 0.4 * hash01(
            np.floor(h_m / 0.3), np.floor(along * 5.0), np.floor(top_m * 10.0)
        )
        colour[crown] *= mottle[crown, None]
        return colour

    def _background(
        self, origin: np.ndarray, dirs: np.ndarray, t_building_m: np.ndarray
    ) -> np.ndarray:
        """Sky gradient above the horizon; asphalt / sidewalk below, darkening and hazing with
        distance. Everything that depends on the pixel only (sky, ground distance, darkening, haze)
        is computed once per camera (_background_constants): the same values, not recomputed per
        image."""
        sky, ground_rows, t_ground, speckle_fade, darken, keep, haze_add = (
            self._background_constants()
        )
        rgb = sky.copy()
        if len(ground_rows) == 0:
            return rgb
        point = origin + t_ground[..., None] * dirs[None, :, :]  # (G, W, 2)
        sidewalk = (t_building_m[None, :] - t_ground) < SIDEWALK_WIDTH_M
        base = np.where(
            sidewalk[..., None], np.asarray(SIDEWALK_RGB, float), np.asarray(ASPHALT_RGB, float)
        )
        cell = np.floor(point / 0.4).astype(np.int64)
        speckle = (hash01(cell[..., 0], cell[..., 1]) - 0.5) * 30.0 * speckle_fade
        ground = (base + speckle[..., None]) * darken[..., None]
        rgb[ground_rows] = ground * keep + haze_add  # _haze at the ground distance
        return rgb

    def _background_constants(self):
        if getattr(self, "_background_cache", None) is None:
            cfg = self.config
            height, width = cfg.height_px, cfg.width_px
            haze = np.asarray(cfg.haze_rgb, dtype=float)
            slope = self._row_slope  # (H,)
            elevation = np.arctan(np.maximum(slope, 0.0))
            sky_frac = np.clip(elevation / math.radians(35.0), 0.0, 1.0) ** 0.7
            sky = haze + sky_frac[:, None] * (np.asarray(SKY_ZENITH_RGB, float) - haze)  # (H, 3)
            sky = np.broadcast_to(sky[:, None, :], (height, width, 3)).copy()
            ground_rows = np.flatnonzero(slope < 0.0)
            t_perp = cfg.mount_height_m / -slope[ground_rows]  # (G,)
            t_ground = t_perp[:, None] / self._column_cos[None, :]  # (G, W)
            distance_m = np.minimum(t_ground, 2.0 * cfg.range_m)
            keep = self._haze_keep(distance_m)[..., None]  # as _haze
            self._background_cache = (
                sky,
                ground_rows,
                t_ground,
                np.exp(-t_ground / 6.0),
                1.0 - 0.3 * np.clip(t_ground / cfg.range_m, 0.0, 1.0),
                keep,
                haze * (1.0 - keep),
            )
        return self._background_cache
