"""Compiled twin of the camera's per-column ray cast and per-pixel shading (world/camera.py).

The numpy renderer (``CameraRenderer(..., kernel="numpy")``) stays the reference; these two numba
kernels give bit-identical images (tests/test_camera.py holds them equal on many random poses):

- ``layout_kernel``: per robot and image column the nearest facade hit (``ray_segment_hits`` +
  ``argmin``: the first minimum wins) and the CLUTTER_LAYERS nearest clutter hits in front of it
  (car sides and tree circles, as ``_clutter_layers``); per pixel the nearest covering layer.
- ``shade_kernel``: per pixel the ground (asphalt / sidewalk speckle), facade texture
  (``FacadeTextures.__call__``, operation for operation) or clutter colour (``_clutter_colour``),
  Lambert shading and haze.

Every float is computed with the numpy path's operations in the same order; no fastmath (no
reassociation, no fused multiply-add). What the kernels do not compute themselves comes from numpy,
so it is the very same number: cos/sin of the column headings, the haze factors exp(-d / haze)
(``CameraRenderer._haze_keep``), the background constants, and the Lambert factor of clutter
pixels (``normals @ sun`` runs on BLAS, whose dgemv may fuse multiply-adds: it is evaluated by numpy
on the same (pixels, 2) array as in the numpy path). Ties between two clutter hits at exactly the
same distance keep the lower primitive index (numpy's argsort leaves them unspecified; a tie needs
two primitives at one distance to the bit, which random poses never produced).

Only the world process imports this module (numba's LLVM costs ~100 MiB; agents never render).
``cache=True`` keeps the machine code in __pycache__, so only the first process compiles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from world.geometry import MIN_HIT_DISTANCE_M, PARALLEL_EPS
from world.textures import (
    DOOR_HEIGHT_M,
    DOOR_PERIOD_BAYS,
    DOOR_WIDTH_FRAC,
    MIN_FOOTPRINT_M,
    PILASTER_WIDTH_FRAC,
    PLINTH_HEIGHT_M,
    ROOF_TRIM_HEIGHT_M,
    SPANDREL_LINE_M,
)

_KIND_CAR, _KIND_CROWN = 1, 3  # as world/camera.py (_KIND_BUILDING 0, _KIND_TRUNK 2)

_U64_MASK24 = np.uint64(0xFFFFFF)
_HASH_MUL = np.uint64(0xBF58476D1CE4E5B9)
_HASH_KEY = (
    np.uint64(0x9E3779B97F4A7C15 + 1),
    np.uint64(0x9E3779B97F4A7C15 + 3),
    np.uint64(0x9E3779B97F4A7C15 + 5),
)
_K0, _K1, _K2 = _HASH_KEY
_S29, _S32 = np.uint64(29), np.uint64(32)


@njit(cache=True, inline="always")
def _mix(h, key, mul):
    h = h ^ (np.uint64(np.int64(key)) * mul)
    return (h ^ (h >> _S29)) * _HASH_MUL


@njit(cache=True, inline="always")
def _hash_out(h):
    h = h ^ (h >> _S32)
    return np.float64(h & _U64_MASK24) / float(0x1000000)


@njit(cache=True, inline="always")
def hash01_2(a, b):
    """world.textures.hash01(a, b) for one pair of keys."""
    return _hash_out(_mix(_mix(np.uint64(0), a, _K0), b, _K1))


@njit(cache=True, inline="always")
def hash01_3(a, b, c):
    """world.textures.hash01(a, b, c) for one triple of keys."""
    return _hash_out(_mix(_mix(_mix(np.uint64(0), a, _K0), b, _K1), c, _K2))


@njit(cache=True, inline="always")
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@njit(cache=True, inline="always")
def _pulse_integral(x, period, lo, hi):
    n_periods = math.floor(x / period)
    rest = x - n_periods * period
    return n_periods * (hi - lo) + _clip(rest - lo, 0.0, hi - lo)


@njit(cache=True, inline="always")
def _pulse(x, period, lo, hi, width):
    """world.textures.box_filtered_pulse for one point."""
    w = max(width, MIN_FOOTPRINT_M)
    upper = _pulse_integral(x + 0.5 * w, period, lo, hi)
    lower = _pulse_integral(x - 0.5 * w, period, lo, hi)
    return _clip((upper - lower) / w, 0.0, 1.0)


@njit(cache=True, inline="always")
def _step(x, edge, width):
    """world.textures.box_filtered_step for one point."""
    w = max(width, MIN_FOOTPRINT_M)
    return _clip((x - edge) / w + 0.5, 0.0, 1.0)


@njit(cache=True)
def facade_columns(b, u, fu, tex_f, column):
    """The terms of world.textures.FacadeTextures.__call__ that depend on (building, u, footprint_u)
    only, computed once per image column into column (6,): bay, window cover along u, ribbon
    mullions, door along u, door bay, pilaster. tex_f (B, 5): spacing, floor, window_w, window_h,
    height [m]."""
    sp = tex_f[b, 0]
    column[0] = math.floor(u / sp)
    win_lo_u, win_hi_u = 0.5 * (1 - tex_f[b, 2]) * sp, 0.5 * (1 + tex_f[b, 2]) * sp
    column[1] = _pulse(u, sp, win_lo_u, win_hi_u, fu)
    column[2] = 1.0 - _pulse(u, sp, 0.0, 0.08 * sp, fu)  # thin mullions
    door_period = DOOR_PERIOD_BAYS * sp
    door_w = min(DOOR_WIDTH_FRAC * sp, 2.4)
    door_lo = sp + 0.5 * (sp - door_w)
    column[3] = _pulse(u, door_period, door_lo, door_lo + door_w, fu)
    column[4] = _pulse(u, door_period, sp, 2 * sp, fu)
    column[5] = _pulse(u + 0.5 * PILASTER_WIDTH_FRAC * sp, sp, 0.0, PILASTER_WIDTH_FRAC * sp, fu)


@njit(cache=True)
def facade_texture(b, h, fh, column, tex_f, tex_i, tex_rgb, out):
    """world.textures.FacadeTextures.__call__ for one facade point at height h [m] (footprint fh) of
    the column whose facade_columns are ``column``, written into out (3,). tex_i (B,): pattern
    (0 grid, 1 bands, 2 plain, 3 columns); tex_rgb (B, 4, 3): base, window, door, band."""
    fl = tex_f[b, 1]
    pattern = tex_i[b]
    grid, bands, plain, columns = pattern == 0, pattern == 1, pattern == 2, pattern == 3
    bay, cover_u, ribbon_u, door_u, door_bay, pilaster = (
        column[0],
        column[1],
        column[2],
        column[3],
        column[4],
        column[5],
    )
    storey = math.floor(h / fl)
    win_lo_h, win_hi_h = 0.5 * (1 - tex_f[b, 3]) * fl, 0.5 * (1 + tex_f[b, 3]) * fl
    cover_h = _pulse(h, fl, win_lo_h, win_hi_h, fh)
    window = (ribbon_u if bands else cover_u) * cover_h
    if plain:
        window = 0.0
    door_h_m = min(DOOR_HEIGHT_M, 0.85 * fl)
    door = door_u * (1.0 - _step(h, door_h_m, fh))
    ground_floor = 1.0 - _step(h, fl, fh)
    window = window * (1.0 - door_bay * ground_floor)
    glass_gain = 0.7 + 0.5 * hash01_3(b, bay, storey)
    wall_gain = 0.93 + 0.07 * _clip(h / 6.0, 0.0, 1.0)
    seams = _pulse(h, fl, 0.0, 0.12, fh) * (1.0 if plain else 0.0)
    seam_gain = 1.0 - 0.12 * seams
    spandrel = _pulse(h, fl, 0.0, SPANDREL_LINE_M, fh)
    decoration = (pilaster if columns else 0.0) + (spandrel if bands else 0.0) * (1 - window)
    decoration = _clip(decoration, 0.0, 1.0) * (0.0 if grid else 1.0)
    plinth = 1.0 - _step(h, PLINTH_HEIGHT_M, fh)
    plinth_gain = 1.0 - 0.25 * plinth * (1.0 - door)
    trim_m = _clip(0.06 * tex_f[b, 4], 0.4, ROOF_TRIM_HEIGHT_M * 1.5)
    trim = _step(h, tex_f[b, 4] - trim_m, fh)
    for c in range(3):
        wall = tex_rgb[b, 0, c] * wall_gain
        wall = wall * seam_gain
        rgb = wall + window * (tex_rgb[b, 1, c] * glass_gain - wall)
        rgb = rgb + decoration * (tex_rgb[b, 3, c] - rgb)
        rgb = rgb + door * (tex_rgb[b, 2, c] - rgb)
        rgb = rgb * plinth_gain
        rgb = rgb + trim * (tex_rgb[b, 3, c] * 0.9 - rgb)
        out[c] = _clip(rgb, 0.0, 255.0)


@njit(cache=True, inline="always")
def _segment_hit(ox, oy, dx, dy, start, vec, m):
    """(t, s) of ray (ox, oy) + t (dx, dy) against segment m (start[m] + s vec[m]), as
    world.geometry.ray_segment_hits; t = inf on a miss."""
    ex, ey = vec[m, 0], vec[m, 1]
    wx, wy = start[m, 0] - ox, start[m, 1] - oy
    denom = dx * ey - dy * ex
    if not abs(denom) > PARALLEL_EPS:
        return np.inf, 0.0
    t = (wx * ey - wy * ex) / denom
    s = (wx * dy - wy * dx) / denom
    if t > MIN_HIT_DISTANCE_M and s >= 0.0 and s <= 1.0:
        return t, s
    return np.inf, s


@njit(cache=True)
def layout_kernel(
    origins,
    dirs,
    col_cos,
    row_slope,
    mount_m,
    range_m,
    fac_start,
    fac_vec,
    fac_height,
    fac_near,
    near,
    n_car_seg,
    car_start,
    car_vec,
    circ_center,
    circ_radius,
    prim_kind,
    prim_mid,
    prim_half,
    prim_center,
    prim_reach,
    prim_normal,
    n_layers,
):
    """Per robot r (origins (R, 2), dirs (R, W, 2)): nearest facade per column, its distance t_b
    (inf beyond range_m) and segment parameter; the n_layers nearest clutter hits per column
    (t inf: none), their primitive, ``along``, height band and outward normal; per pixel the
    covering layer (-1 background, 0..n_layers-1 clutter, n_layers the facade). near (R, P) bool:
    the primitives within reach of the robot (numpy's culling); fac_near (R, F) bool: the facades
    that come within range_m (+ a margin) of it. A farther facade can only be hit beyond range_m,
    where nothing is drawn (t_b inf; facade and s_b are then never read), so skipping it changes no
    pixel."""
    n_robots, width = dirs.shape[0], dirs.shape[1]
    height = row_slope.shape[0]
    t_b = np.empty((n_robots, width))
    facade = np.zeros((n_robots, width), dtype=np.int64)
    s_b = np.zeros((n_robots, width))
    t_c = np.full((n_robots, width, n_layers), np.inf)
    prim_c = np.zeros((n_robots, width, n_layers), dtype=np.int64)
    along_c = np.zeros((n_robots, width, n_layers))
    lo_c = np.zeros((n_robots, width, n_layers))
    hi_c = np.zeros((n_robots, width, n_layers))
    normal_c = np.zeros((n_robots, width, n_layers, 2))
    layer = np.full((n_robots, height, width), -1, dtype=np.int8)
    n_prim = near.shape[1]
    for r in range(n_robots):
        ox, oy = origins[r, 0], origins[r, 1]
        for j in range(width):
            dx, dy = dirs[r, j, 0], dirs[r, j, 1]
            best_t, best_f, best_s = np.inf, 0, 0.0
            for f in range(fac_start.shape[0]):  # ray_segment_hits + argmin
                if not fac_near[r, f]:
                    continue
                t, s = _segment_hit(ox, oy, dx, dy, fac_start, fac_vec, f)
                if t < best_t:
                    best_t, best_f, best_s = t, f, s
            limit = best_t if best_t <= range_m else np.inf
            t_b[r, j], facade[r, j], s_b[r, j] = limit, best_f, _clip(best_s, 0.0, 1.0)
            # clutter: keep the n_layers nearest hits closer than the facade and range_m
            count = 0
            for p in range(n_prim):
                if not near[r, p]:
                    continue
                if p < n_car_seg:  # ray_segment_hits
                    t, s = _segment_hit(ox, oy, dx, dy, car_start, car_vec, p)
                    if t == np.inf:
                        continue
                    along = _clip(s, 0.0, 1.0)
                else:  # ray_circle_hits
                    q = p - n_car_seg
                    rad = circ_radius[q]
                    ocx, ocy = ox - circ_center[q, 0], oy - circ_center[q, 1]
                    b = dx * ocx + dy * ocy
                    cc = (ocx * ocx + ocy * ocy) - rad * rad
                    disc = b * b - cc
                    t = -b - math.sqrt(max(disc, 0.0))
                    if not (disc >= 0.0 and cc > 0.0 and t > MIN_HIT_DISTANCE_M):
                        continue
                    offset = math.sqrt(max(cc + rad * rad - b * b, 0.0))
                    along = _clip(offset / rad, 0.0, 1.0)
                if not (t < limit and t <= range_m):
                    continue
                # insert into the sorted list (a later primitive at an equal distance goes after)
                pos = min(count, n_layers)
                while pos > 0 and t_c[r, j, pos - 1] > t:
                    if pos < n_layers:
                        t_c[r, j, pos] = t_c[r, j, pos - 1]
                        prim_c[r, j, pos] = prim_c[r, j, pos - 1]
                        along_c[r, j, pos] = along_c[r, j, pos - 1]
                    pos -= 1
                if pos < n_layers:
                    t_c[r, j, pos], prim_c[r, j, pos], along_c[r, j, pos] = t, p, along
                count += 1
            for k in range(min(count, n_layers)):
                p, along, t = prim_c[r, j, k], along_c[r, j, k], t_c[r, j, k]
                shrink = math.sqrt(1.0 - along * along) if prim_kind[p] == _KIND_CROWN else 1.0
                lo_c[r, j, k] = prim_mid[p] - prim_half[p] * shrink
                hi_c[r, j, k] = prim_mid[p] + prim_half[p] * shrink
                if prim_kind[p] == _KIND_CAR:
                    normal_c[r, j, k, 0], normal_c[r, j, k, 1] = (
                        prim_normal[p, 0],
                        prim_normal[p, 1],
                    )
                else:
                    radius = max(prim_reach[p], 1e-9)
                    normal_c[r, j, k, 0] = (ox + t * dx - prim_center[p, 0]) / radius
                    normal_c[r, j, k, 1] = (oy + t * dy - prim_center[p, 1]) / radius
            # per pixel: the nearest covering layer
            b_hi = fac_height[best_f] if limit < np.inf else 0.0
            tb_perp = (limit if limit < np.inf else 0.0) * col_cos[j]
            n_hit = min(count, n_layers)
            for i in range(height):
                found = -1
                for k in range(n_hit):
                    h = mount_m + (t_c[r, j, k] * col_cos[j]) * row_slope[i]
                    if h >= lo_c[r, j, k] and h <= hi_c[r, j, k]:
                        found = k
                        break
                if found < 0 and limit < np.inf:
                    h = mount_m + tb_perp * row_slope[i]
                    if h >= 0.0 and h <= b_hi:
                        found = n_layers
                layer[r, i, j] = found
    return t_b, facade, s_b, t_c, prim_c, along_c, hi_c, normal_c, layer


@njit(cache=True)
def shade_kernel(
    origins,
    dirs,
    col_cos,
    row_slope,
    mount_m,
    focal_px,
    layer,
    t_b,
    facade,
    s_b,
    keep_b,
    t_c,
    prim_c,
    along_c,
    hi_c,
    keep_c,
    light,
    light_start,
    fac_building,
    fac_length,
    fac_normal,
    fac_shade,
    tex_f,
    tex_i,
    tex_rgb,
    prim_kind,
    prim_rgb,
    sky,
    ground_row_of,
    t_ground,
    speckle_fade,
    darken,
    keep_g,
    haze_add,
    haze_rgb,
    sidewalk_rgb,
    asphalt_rgb,
    sidewalk_width_m,
):
    """(R, H, W, 3) float RGB before the sensor: sky, ground, facade texture or clutter colour,
    shaded and hazed, per pixel as CameraRenderer._background / _shade_batch. light: the Lambert
    factors of all clutter pixels (robot by robot, rows then columns), robot r's from
    light_start[r]."""
    n_robots, height, width = layer.shape
    n_layers = t_c.shape[2]
    # as CameraRenderer._sensor's astype
    out = np.empty((n_robots, height, width, 3), dtype=np.float32)
    tex = np.empty(3)
    colour = np.empty(3)
    column = np.empty((width, 6))
    footprint_h = np.empty(width)
    for r in range(n_robots):
        ox, oy = origins[r, 0], origins[r, 1]
        n_light = light_start[r]
        for j in range(width):  # facade terms constant along a column
            if t_b[r, j] < np.inf:
                f = facade[r, j]
                d_perp = t_b[r, j] * col_cos[j]
                incidence = max(
                    abs(dirs[r, j, 0] * fac_normal[f, 0] + dirs[r, j, 1] * fac_normal[f, 1]), 0.15
                )
                facade_columns(
                    fac_building[f],
                    s_b[r, j] * fac_length[f],
                    d_perp * col_cos[j] / (focal_px * incidence),
                    tex_f,
                    column[j],
                )
                footprint_h[j] = d_perp / focal_px
        for i in range(height):
            g = ground_row_of[i]
            for j in range(width):
                k = layer[r, i, j]
                if k == n_layers:  # facade: texture, shade, haze
                    f = facade[r, j]
                    h = mount_m + (t_b[r, j] * col_cos[j]) * row_slope[i]
                    facade_texture(
                        fac_building[f], h, footprint_h[j], column[j], tex_f, tex_i, tex_rgb, tex
                    )
                    keep = keep_b[r, j]
                    for c in range(3):
                        out[r, i, j, c] = tex[c] * fac_shade[f] * keep + haze_rgb[c] * (1.0 - keep)
                elif k >= 0:  # clutter: _clutter_colour
                    p = prim_c[r, j, k]
                    h = mount_m + (t_c[r, j, k] * col_cos[j]) * row_slope[i]
                    top = hi_c[r, j, k]
                    along = along_c[r, j, k]
                    rel = h / max(top, 1e-9)
                    for c in range(3):
                        colour[c] = prim_rgb[p, c]
                    kind = prim_kind[p]
                    if kind == _KIND_CAR:
                        wheel_zone = (along > 0.12 and along < 0.3) or (
                            along > 0.7 and along < 0.88
                        )
                        if (rel < 0.32 and wheel_zone) or rel < 0.1:
                            colour[0], colour[1], colour[2] = 38.0, 38.0, 40.0
                        elif rel > 0.62 and rel < 0.95:
                            colour[0] = 0.35 * colour[0] + 0.65 * 52.0
                            colour[1] = 0.35 * colour[1] + 0.65 * 60.0
                            colour[2] = 0.35 * colour[2] + 0.65 * 70.0
                    elif kind == _KIND_CROWN:
                        mottle = 0.8 + 0.4 * hash01_3(
                            math.floor(h / 0.3), math.floor(along * 5.0), math.floor(top * 10.0)
                        )
                        for c in range(3):
                            colour[c] *= mottle
                    lit = light[n_light]
                    n_light += 1
                    keep = keep_c[r, j, k]
                    for c in range(3):
                        out[r, i, j, c] = colour[c] * lit * keep + haze_rgb[c] * (1.0 - keep)
                elif g >= 0:  # ground: speckled asphalt / sidewalk
                    tg = t_ground[g, j]
                    px = ox + tg * dirs[r, j, 0]
                    py = oy + tg * dirs[r, j, 1]
                    sidewalk = (t_b[r, j] - tg) < sidewalk_width_m
                    speckle = (
                        (hash01_2(math.floor(px / 0.4), math.floor(py / 0.4)) - 0.5)
                        * 30.0
                        * speckle_fade[g, j]
                    )
                    for c in range(3):
                        base = sidewalk_rgb[c] if sidewalk else asphalt_rgb[c]
                        out[r, i, j, c] = ((base + speckle) * darken[g, j]) * keep_g[
                            g, j, 0
                        ] + haze_add[g, j, c]
                else:
                    for c in range(3):
                        out[r, i, j, c] = sky[i, j, c]
    return out


@njit(cache=True)
def sensor_kernel(image, gain, noise):
    """uint8 of clip(rint(image * gain + noise), 0, 255) per pixel, as CameraRenderer._sensor:
    image (R, H, W, 3) float32 times the robot's float32 gain (a float32 product), plus float64
    noise."""
    out = np.empty(image.shape, dtype=np.uint8)
    for r in range(image.shape[0]):
        for i in range(image.shape[1]):
            for j in range(image.shape[2]):
                for c in range(image.shape[3]):
                    value = np.float64(image[r, i, j, c] * gain[r]) + noise[r, i, j, c]
                    out[r, i, j, c] = np.uint8(min(max(np.rint(value), 0.0), 255.0))
    return out
