"""Compiled twins of the first-facade ray cast (agent/facade_index.py), eqs (18)-(19).

One numba kernel, `cast_rays`, gives exactly the answers of either numpy twin
(tests/test_facade_kernels.py holds them equal on random and degenerate poses, both index kinds):
  - BruteForceFacadeIndex (nearest hit of an unlimited ray over all facades; inside = back face):
    the kernel walks an acceleration grid of facades from the ray's cell to the grid's edge and
    stops once the next cell starts beyond the nearest hit (+ a margin);
  - GridFacadeIndex (nearest hit within range over the cells its traversal passes; inside = parity
    from the cell's reference point): the same cell walk (Amanatides & Woo), cut short the same way,
    and the same parity test, operation for operation.
Rays starting off the grid test every building, skipping those whose bounding box (grown by
BOX_MARGIN_M) they miss or enter beyond the nearest hit so far, nearest box first.
Every float is computed with the numpy path's operations in the same order; no fastmath (no
reassociation, no fused multiply-add), so hits, distances and ties (nearest, then the smaller facade
index) are bit-identical. cos/sin of the headings come from numpy (the caller passes them).
`cache=True` keeps the machine code in __pycache__, so only the first process ever compiles; agent
processes run the same source compiled ahead of time (agent/facade_aot.py), without LLVM in memory.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agent.facade_rules import INSIDE_BACK_FACE, INSIDE_PARITY
from world.geometry import MIN_HIT_DISTANCE_M, PARALLEL_EPS


@njit(cache=True, error_model="numpy", inline="always")
def _facade_hit(px, py, c, s, seg, f, best_t, range_m):
    """(t, denom) of the heading ray (px, py, c, s) against facade f if it is hit within min(best_t,
    range_m) (t == best_t kept for the tie rule), else (inf, 0). seg[f] = (start x, start y, e x, e
    y) with e = end - start; the same operations as agent.facade_index.first_hits."""
    ex = seg[f, 2]
    ey = seg[f, 3]
    wx = seg[f, 0] - px
    wy = seg[f, 1] - py
    denom = c * ey - s * ex  # cross(d, e), eqs (18)-(19)
    if not abs(denom) > PARALLEL_EPS:
        return math.inf, 0.0
    numer = wx * ey - wy * ex
    if (numer > 0.0) != (
        denom > 0.0
    ) or numer == 0.0:  # t <= 0 (or -0.0): no hit, skip the divisions
        return math.inf, 0.0
    t = numer / denom  # distance along the axis [m]
    if not (t > MIN_HIT_DISTANCE_M and t <= range_m and t <= best_t):
        return math.inf, 0.0
    u = (wx * s - wy * c) / denom  # position on the facade
    if u >= 0.0 and u <= 1.0:
        return t, denom
    return math.inf, 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _first_hit_all(px, py, c, s, seg, group_start, box, range_m, entry, order):
    """(facade, denom, t) of the nearest hit within range_m over all facades: only the buildings
    whose box the ray enters, nearest box first, until the next box starts beyond the nearest hit.
    box: (4, G) grown xmin, ymin, xmax, ymax rows; entry (G,), order (G,): scratch."""
    # slab test, branch-free so it vectorises; 1 / 0 -> a huge finite factor keeps 0 * inf = NaN
    # away
    inv_c = 1.0 / c if c != 0.0 else 1e300
    inv_s = 1.0 / s if s != 0.0 else 1e300
    n_groups = box.shape[1]
    for g in range(n_groups):
        ax = (box[0, g] - px) * inv_c
        bx = (box[2, g] - px) * inv_c
        ay = (box[1, g] - py) * inv_s
        by = (box[3, g] - py) * inv_s
        t0 = max(max(min(ax, bx), min(ay, by)), 0.0)
        t1 = min(max(ax, bx), max(ay, by))
        entry[g] = t0 if t0 <= t1 else math.inf
    limit = range_m
    n_entered = 0
    for g in range(n_groups):  # insertion sort of the entered boxes by entry
        e = entry[g]
        if e <= limit:
            k = n_entered
            while k > 0 and entry[order[k - 1]] > e:
                order[k] = order[k - 1]
                k -= 1
            order[k] = g
            n_entered += 1
    best_t = math.inf
    best_f = -1
    best_denom = 0.0
    for k in range(n_entered):
        g = order[k]
        if entry[g] > best_t:
            break  # every later box starts beyond the nearest hit
        for f in range(group_start[g], group_start[g + 1]):
            t, denom = _facade_hit(px, py, c, s, seg, f, best_t, range_m)
            if t < best_t or (t == best_t and f < best_f):  # nearest, then the smaller facade index
                best_t = t
                best_f = f
                best_denom = denom
    return best_f, best_denom, best_t


@njit(cache=True, error_model="numpy", inline="always")
def _grid_first_hit(
    px,
    py,
    c,
    s,
    ix,
    iy,
    seg,
    origin_x,
    origin_y,
    cell_m,
    nx,
    ny,
    cell_facades,
    range_m,
    n_steps,
    stop_margin_m,
):
    """GridFacadeIndex.nearest_facade for one in-grid ray: the same cells as its _traverse, in
    order, stopping when the next cell is entered beyond the nearest hit + stop_margin_m."""
    step_x = 1 if c > 0 else -1
    step_y = 1 if s > 0 else -1
    if c != 0:
        next_x = origin_x + (ix + (1 if c > 0 else 0)) * cell_m
        t_max_x = (next_x - px) / c
        t_delta_x = cell_m / abs(c)
    else:
        t_max_x = math.inf
        t_delta_x = math.inf
    if s != 0:
        next_y = origin_y + (iy + (1 if s > 0 else 0)) * cell_m
        t_max_y = (next_y - py) / s
        t_delta_y = cell_m / abs(s)
    else:
        t_max_y = math.inf
        t_delta_y = math.inf
    t_enter = 0.0
    cx = ix
    cy = iy
    best_t = math.inf
    best_f = -1
    best_denom = 0.0
    width = cell_facades.shape[1]
    for _ in range(n_steps):  # n_steps >= nx + ny: to the grid's edge (an unlimited ray)
        if not (t_enter <= range_m and cx >= 0 and cx < nx and cy >= 0 and cy < ny):
            break  # a straight ray never comes back in range or in the grid
        if t_enter > best_t + stop_margin_m:
            break  # every later cell starts beyond the nearest hit
        cell = cx * ny + cy
        for k in range(width):
            f = cell_facades[cell, k]
            if f < 0:
                break  # -1 padding comes last
            t, denom = _facade_hit(px, py, c, s, seg, f, best_t, range_m)
            if t < best_t or (t == best_t and f < best_f):  # nearest, then the smaller facade index
                best_t = t
                best_f = f
                best_denom = denom
        if t_max_x < t_max_y:
            t_enter = t_max_x
            cx += step_x
            t_max_x = t_max_x + t_delta_x
        else:
            t_enter = t_max_y
            cy += step_y
            t_max_y = t_max_y + t_delta_y
    return best_f, best_denom, best_t


@njit(cache=True, error_model="numpy", inline="always")
def _grid_inside(px, py, cell, seg, cell_facades, ref_points, ref_inside):
    """GridFacadeIndex.inside_building for one in-grid point (parity from the cell's reference
    point)."""
    rx = ref_points[cell, 0]
    ry = ref_points[cell, 1]
    dx = px - rx
    dy = py - ry
    crossings = 0
    for k in range(cell_facades.shape[1]):
        f = cell_facades[cell, k]
        if f < 0:
            break
        sx = seg[f, 0]
        sy = seg[f, 1]
        side_s = dx * (sy - ry) - dy * (sx - rx)
        side_e = dx * (seg[f, 5] - ry) - dy * (seg[f, 4] - rx)  # facade end point
        if (side_s > 0) == (side_e > 0):
            continue
        edge_x = seg[f, 2]
        edge_y = seg[f, 3]
        denom = dx * edge_y - dy * edge_x
        numer = (sx - rx) * edge_y - (sy - ry) * edge_x
        u = numer / denom
        if u >= 0.0 and u < 1.0:
            crossings += 1
    return ref_inside[cell] ^ (crossings % 2 == 1)


@njit(cache=True, error_model="numpy")
def cast_rays(
    x,
    y,
    cos_yaw,
    sin_yaw,
    seg,
    group_start,
    group_box,
    origin_x,
    origin_y,
    cell_m,
    nx,
    ny,
    cell_facades,
    ref_points,
    ref_inside,
    cast_range_m,
    n_steps,
    range_m,
    inside_rule,
    stop_margin_m,
    facade_out,
    front_out,
    inside_out,
):
    """Nearest facade hit of each heading ray within cast_range_m, reported if within range_m (else
    -1), its side (front = the particle is on the outward side), and inside a building by
    inside_rule: INSIDE_BACK_FACE (BruteForceFacadeIndex: the first hit of an unlimited ray,
    cast_range_m = inf, is a back face), INSIDE_PARITY (GridFacadeIndex: crossings from the cell's
    reference point) or INSIDE_NONE.

    In-grid rays walk the cells (n_steps >= nx + ny + 3 walks to the grid's edge: the grid covers
    every facade, so no hit lies beyond it) until the next cell starts beyond the nearest hit; rays
    from off the grid test every building box, nearest first. Same answers as testing every
    facade."""
    entry = np.empty(len(group_start) - 1)
    order = np.empty(len(group_start) - 1, dtype=np.int64)
    for i in range(len(x)):
        ix = int(math.floor((x[i] - origin_x) / cell_m))
        iy = int(math.floor((y[i] - origin_y) / cell_m))
        in_grid = ix >= 0 and ix < nx and iy >= 0 and iy < ny
        if in_grid:
            f, denom, t = _grid_first_hit(
                x[i],
                y[i],
                cos_yaw[i],
                sin_yaw[i],
                ix,
                iy,
                seg,
                origin_x,
                origin_y,
                cell_m,
                nx,
                ny,
                cell_facades,
                cast_range_m,
                n_steps,
                stop_margin_m,
            )
        else:
            f, denom, t = _first_hit_all(
                x[i],
                y[i],
                cos_yaw[i],
                sin_yaw[i],
                seg,
                group_start,
                group_box,
                cast_range_m,
                entry,
                order,
            )
        found = f >= 0
        front = found and denom < 0.0
        if inside_rule == INSIDE_BACK_FACE:
            inside_out[i] = found and not front
        elif inside_rule == INSIDE_PARITY:  # outside the grid: outside every building
            inside_out[i] = in_grid and _grid_inside(
                x[i], y[i], ix * ny + iy, seg, cell_facades, ref_points, ref_inside
            )
        if found and t <= range_m:
            facade_out[i] = f
            front_out[i] = front
        else:
            facade_out[i] = -1
            front_out[i] = False
