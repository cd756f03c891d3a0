"""Plan a closed formation route through free space of a map (used for imported maps).

Method: rasterise the footprints into an occupancy grid (OpenCV `fillPoly`), take the distance
transform, and call a cell free if it is at least `clearance_m` from every building and
`border_clearance_m` from the bounds. In the largest free component pick one goal per building
(the free cell nearest to its centroid; at most `max_goals`, chosen by farthest-point sampling),
order the goals into a tour (nearest neighbour + 2-opt on straight-line distance), join
consecutive goals by grid BFS (a vectorised wavefront of 8-connected dilations) and simplify the
path by line of sight on the clearance map. The result is a closed loop: the last waypoint
connects back to the first.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from world.city_map import MapError

GRID_MAX_CELLS = 400  # cells along the longer side of the planning area
MAX_GIVEN_GOALS = 64  # explicit goals (landmarks) beyond this are farthest-point sampled


@dataclass(frozen=True)
class RouteGrid:
    """Occupancy grid over `bounds`; cell (row, col) has its centre at origin + (col, row) *
    cell_m."""

    origin: np.ndarray  # (2,) centre of cell (0, 0) [m]
    cell_m: float
    clearance_m: np.ndarray  # (rows, cols) distance to the nearest building or bounds edge [m]
    free: np.ndarray  # (rows, cols) bool, clearance satisfied, largest component

    def to_xy(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells)
        return self.origin + cells[..., ::-1] * self.cell_m

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        rc = np.rint((np.asarray(xy, dtype=float) - self.origin) / self.cell_m)[..., ::-1].astype(
            np.int64
        )
        return np.clip(rc, 0, np.array(self.free.shape) - 1)


def build_grid(
    footprints: list[np.ndarray],
    bounds: tuple[float, float, float, float],
    *,
    clearance_m: float,
    border_clearance_m: float,
    cell_m: float,
) -> RouteGrid:
    xmin, ymin, xmax, ymax = bounds
    cols = int(np.floor((xmax - xmin) / cell_m)) + 1
    rows = int(np.floor((ymax - ymin) / cell_m)) + 1
    origin = np.array([xmin, ymin])
    occupied = np.zeros((rows, cols), dtype=np.uint8)
    shift = 4  # sub-cell precision of fillPoly
    polys = [
        np.rint((np.asarray(p) - origin) / cell_m * (1 << shift)).astype(np.int32)
        for p in footprints
    ]
    cv2.fillPoly(occupied, polys, 1, lineType=cv2.LINE_8, shift=shift)
    # Distance (in cells) to the nearest occupied cell; buildings are zero.
    to_building = cv2.distanceTransform(
        (1 - occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
    )
    r, c = np.arange(rows)[:, None], np.arange(cols)[None, :]
    to_border = np.minimum(np.minimum(r, rows - 1 - r), np.minimum(c, cols - 1 - c)).astype(
        np.float32
    )
    clearance = to_building.astype(float) * cell_m
    # Rasterisation moves edges by up to half a cell diagonal: stay conservative.
    margin_m = 0.75 * cell_m
    free = (clearance >= clearance_m + margin_m) & (to_border * cell_m >= border_clearance_m)
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(
        free.astype(np.uint8), connectivity=8
    )
    if n_labels < 2:
        raise MapError(f"no free space {clearance_m:g} m away from every building for a route")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return RouteGrid(
        origin=origin, cell_m=cell_m, clearance_m=clearance - margin_m, free=labels == largest
    )


def bfs_path(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> np.ndarray:
    """(L, 2) cells (row, col) of a shortest 8-connected path from start to goal inside `free`."""
    kernel = np.ones((3, 3), np.uint8)
    dist = np.full(free.shape, -1, dtype=np.int64)
    frontier = np.zeros(free.shape, dtype=np.uint8)
    frontier[start] = 1
    dist[start] = 0
    free_u8 = free.astype(np.uint8)
    step = 0
    while dist[goal] < 0:
        step += 1
        grown = cv2.dilate(frontier, kernel) & free_u8 & (dist < 0)
        if not grown.any():
            raise MapError("route goal not reachable in free space")
        dist[grown.astype(bool)] = step
        frontier = grown
    # Walk back along decreasing wavefront distance (one step per path cell).
    path = [np.array(goal)]
    offsets = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc])
    for d in range(dist[goal] - 1, -1, -1):
        nb = path[-1] + offsets
        ok = (
            (nb[:, 0] >= 0)
            & (nb[:, 0] < free.shape[0])
            & (nb[:, 1] >= 0)
            & (nb[:, 1] < free.shape[1])
        )
        nb = nb[ok]
        nb = nb[dist[nb[:, 0], nb[:, 1]] == d]
        path.append(nb[0])
    return np.array(path[::-1])


def _visible(grid: RouteGrid, a: np.ndarray, b: np.ndarray) -> bool:
    n = int(np.ceil(np.hypot(*(b - a)) / (0.5 * grid.cell_m))) + 2
    cells = grid.to_cell(a + np.linspace(0, 1, n)[:, None] * (b - a))
    return bool(np.all(grid.free[cells[:, 0], cells[:, 1]]))


def simplify(grid: RouteGrid, points: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcutting of a free polyline (keeps the first and last point)."""
    keep = [0]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not _visible(grid, points[i], points[j]):
            j = max(i + 1, i + (j - i) // 2) if j - i > 8 else j - 1
        keep.append(j)
        i = j
    return points[keep]


def _tour(points: np.ndarray) -> list[int]:
    """Closed tour over `points` (nearest neighbour from index 0, then 2-opt)."""
    n = len(points)
    d = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
    order = [0]
    left = set(range(1, n))
    while left:
        nxt = min(left, key=lambda k: d[order[-1], k])
        order.append(nxt)
        left.remove(nxt)
    improved = True
    while improved and n > 3:
        improved = False
        for i in range(n - 1):
            for j in range(i + 2, n if i > 0 else n - 1):
                a, b, c, e = order[i], order[i + 1], order[j], order[(j + 1) % n]
                if d[a, c] + d[b, e] < d[a, b] + d[c, e] - 1e-9:
                    order[i + 1 : j + 1] = order[i + 1 : j + 1][::-1]
                    improved = True
    return order


def _farthest_points(centroids: np.ndarray, k: int) -> np.ndarray:
    chosen = [0]
    dmin = np.hypot(*(centroids - centroids[0]).T)
    while len(chosen) < k:
        nxt = int(np.argmax(dmin))
        chosen.append(nxt)
        dmin = np.minimum(dmin, np.hypot(*(centroids - centroids[nxt]).T))
    return np.array(sorted(chosen))


def plan_route(
    footprints: list[np.ndarray],
    bounds: tuple[float, float, float, float],
    *,
    clearance_m: float = 8.0,
    border_clearance_m: float = 4.0,
    cell_m: float | None = None,
    max_goals: int = 24,
    area: tuple[float, float, float, float] | None = None,
    goals: np.ndarray | None = None,
) -> np.ndarray:
    """(P, 2) closed-loop waypoints [m] passing near many buildings, `clearance_m` from all of them.

    `area` (xmin, ymin, xmax, ymax) [m] restricts the route to a district (default: `bounds`); the
    grid covers only the district, at most GRID_MAX_CELLS cells a side, and only footprints whose
    bounding box meets it are rasterised, so memory does not grow with the map. `goals` (G, 2):
    points the route passes near (e.g. the landmarks), default the building centroids in the
    district, farthest-point sampled down to `max_goals`.
    """
    if not footprints:
        raise MapError("cannot plan a route without buildings")
    xmin, ymin, xmax, ymax = area if area is not None else bounds
    if cell_m is None:
        cell_m = max(0.5, max(xmax - xmin, ymax - ymin) / GRID_MAX_CELLS)
    boxes = np.array([np.r_[np.min(p, axis=0), np.max(p, axis=0)] for p in footprints])
    reach = clearance_m + 2.0 * cell_m
    near = (
        (boxes[:, 2] >= xmin - reach)
        & (boxes[:, 0] <= xmax + reach)
        & (boxes[:, 3] >= ymin - reach)
        & (boxes[:, 1] <= ymax + reach)
    )
    local = [footprints[k] for k in np.flatnonzero(near)]
    grid = build_grid(
        local,
        (xmin, ymin, xmax, ymax),
        clearance_m=clearance_m,
        border_clearance_m=border_clearance_m,
        cell_m=cell_m,
    )
    if goals is None:
        centroids = np.array([np.mean(np.asarray(p, dtype=float), axis=0) for p in local]).reshape(
            -1, 2
        )
        inside = (
            (centroids[:, 0] >= xmin)
            & (centroids[:, 0] <= xmax)
            & (centroids[:, 1] >= ymin)
            & (centroids[:, 1] <= ymax)
        )
        centroids = centroids[inside] if inside.sum() >= 2 else centroids
    else:
        centroids = np.asarray(goals, dtype=float).reshape(-1, 2)
    if len(centroids) == 0:
        raise MapError("no building in the route area")
    limit = max_goals if goals is None else max(max_goals, MAX_GIVEN_GOALS)
    if len(centroids) > limit:
        centroids = centroids[_farthest_points(centroids, limit)]
    free_cells = np.argwhere(grid.free)  # (G, 2) row, col
    free_xy = grid.to_xy(free_cells)
    nearest = np.array([int(np.argmin(np.sum((free_xy - c) ** 2, axis=1))) for c in centroids])
    goal_cells = np.unique(free_cells[nearest], axis=0)
    if len(goal_cells) < 2:
        raise MapError("free space too small for a route loop (fewer than 2 distinct goals)")
    order = _tour(grid.to_xy(goal_cells))
    pieces = []
    for k in range(len(order)):
        a, b = goal_cells[order[k]], goal_cells[order[(k + 1) % len(order)]]
        path = bfs_path(grid.free, tuple(a), tuple(b))
        pieces.append(simplify(grid, grid.to_xy(path))[:-1])  # end = next piece's start
    return _simplify_loop(grid, np.concatenate(pieces))


def _simplify_loop(grid: RouteGrid, route: np.ndarray) -> np.ndarray:
    """Drop duplicate waypoints and every waypoint whose neighbours see each other in free space."""
    points = [p for k, p in enumerate(route) if np.hypot(*(p - route[k - 1])) > 1e-9]
    changed = True
    while changed and len(points) > 3:
        changed = False
        k = 0
        while k < len(points) and len(points) > 3:
            prev, nxt = points[k - 1], points[(k + 1) % len(points)]
            if np.hypot(*(nxt - prev)) > 1e-9 and _visible(grid, prev, nxt):
                del points[k]
                changed = True
            else:
                k += 1
    return np.array(points)
