"""Which facade does each particle's heading ray hit first? (geometry of eqs 18-19, section 3.3.2)

Two interchangeable indexes with the same answers:
  `BruteForceFacadeIndex`: every particle against every facade (fine for a few hundred facades).
  `GridFacadeIndex`: a uniform grid over the map; each facade is listed in the cells its bounding
  box touches, and each ray only tests the facades of the cells it passes within range (exact grid
  traversal, Amanatides & Woo). This is the paper's future-work remark on large maps.
Both resolve ties by the smaller facade index, so they agree exactly.

Each index runs one of three interchangeable back-ends with bit-identical answers: "aot" (default:
the kernel of agent/facade_kernels.py compiled ahead of time, agent/facade_aot.py), "numba" (the
same kernel JIT-compiled in the process) or "numpy" (the vectorised reference below, kept as the
plain twin the tests hold the kernels equal to).
"""

from __future__ import annotations

import math

import numpy as np

from agent import facade_aot
from agent.facade_rules import INSIDE_BACK_FACE, INSIDE_NONE, INSIDE_PARITY
from world.city_map import CityMap, MapError
from world.geometry import MIN_HIT_DISTANCE_M, PARALLEL_EPS

# particle x candidate pairs per chunk (bounds temporary memory, cache-sized)
_PAIR_BUDGET = 1 << 18
BACKENDS = ("aot", "numba", "numpy")
# A box or cell skip must never drop a facade the numpy path would hit: the hit point lies in the
# facade's box, so a box grown by this margin is entered at least this far before the hit (rounding
# of the slab distances is ~1e-12 m on maps of 100 km), and never "beyond the best hit" when it
# ties.
BOX_MARGIN_M = 1e-6
# the grid's (cells, K) facade table may use at most this much memory; a larger map is refused
GRID_MEMORY_BUDGET_BYTES = 512 * 2**20


def _check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown ray-cast backend {backend!r}; expected one of {BACKENDS}")
    return backend


def _load_kernels(backend: str):
    """The module with the compiled cast_rays: "numba" = JIT in this process (imports numba/LLVM),
    "aot" = the same source compiled ahead of time (agent/facade_aot.py; no numba at run time)."""
    if backend == "numba":
        from agent import facade_kernels  # lazy: numba and LLVM (~115 MiB), backend "numba" only

        return facade_kernels
    return facade_aot.load()


def _kernel_inputs(city: CityMap, particles: np.ndarray):
    """Arrays the compiled kernels take: x, y, cos, sin of the heading (numpy's cos/sin, as
    first_hits)."""
    p = np.asarray(particles, dtype=np.float64)
    yaw = p[:, 2]
    return (np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), np.cos(yaw), np.sin(yaw))


def first_hits(
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    candidates: np.ndarray | None,
    facade_start: np.ndarray,
    facade_end: np.ndarray,
    range_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest facade crossed by each heading ray within range_m (may be inf).

    x, y, yaw: (N,); candidates: (N, K) facade indices with -1 padding, or None for all facades.
    Returns (facade index (N,) or -1, front (N,) bool: the particle is on the facade's outward side,
    distance (N,) [m], inf on a miss).

    Same ray/segment rule as the camera's label (``world.geometry.ray_segment_hits``): with the
    segment a_s + s (a_f - a_s) and w = a_s - q, t = cross(w, e) / cross(d, e), s = cross(w, d) /
    cross(d, e), a hit needs |cross(d, e)| > 1e-12, t > 1e-9 and 0 <= s <= 1. This is eqs (18)-(19)
    (the crossing of the heading axis with the line through the facade) written without rotating.
    The side test of the paper (c > 0 for the line a x + b y + c = 0 in the robot frame) is
    cross(e, w) > 0, i.e. cross(d, e) < 0 at a hit in front (t > 0): the particle is outside the
    facade's (CCW) polygon, on its outward side.
    """
    n = len(x)
    if candidates is None:
        start, end = facade_start[None, :, :], facade_end[None, :, :]  # (1, F, 2)
        index = np.broadcast_to(np.arange(len(facade_start)), (n, len(facade_start)))
        valid = None
    else:
        index = candidates
        valid = candidates >= 0
        safe = np.where(valid, candidates, 0)
        start, end = facade_start[safe], facade_end[safe]  # (N, K, 2)
    ex, ey = end[..., 0] - start[..., 0], end[..., 1] - start[..., 1]  # segment vector e
    cos_yaw, sin_yaw = np.cos(yaw)[:, None], np.sin(yaw)[:, None]  # heading d
    wx, wy = start[..., 0] - x[:, None], start[..., 1] - y[:, None]  # w = a_s - q
    denom = cos_yaw * ey - sin_yaw * ex  # cross(d, e), eqs (18)-(19)
    nonparallel = np.abs(denom) > PARALLEL_EPS
    safe_denom = np.where(nonparallel, denom, 1.0)
    t = (wx * ey - wy * ex) / safe_denom  # distance along the axis [m]
    s = (wx * sin_yaw - wy * cos_yaw) / safe_denom  # position on the facade
    hit = nonparallel & (t > MIN_HIT_DISTANCE_M) & (s >= 0.0) & (s <= 1.0) & (t <= range_m)
    if valid is not None:
        hit &= valid
    distance = np.where(hit, t, np.inf)
    if candidates is None:
        column = np.argmin(distance, axis=1)  # nearest, then smallest index
    else:  # candidate lists repeat facades and are not sorted: nearest, then smallest facade index
        nearest_m = distance.min(axis=1)
        tie_key = np.where(hit & (distance == nearest_m[:, None]), index, np.iinfo(np.int64).max)
        column = np.argmin(tie_key, axis=1)
    rows = np.arange(n)
    nearest_m = distance[rows, column]
    found = np.isfinite(nearest_m)
    facade = np.where(found, np.asarray(index)[rows, column], -1)
    front = found & (np.broadcast_to(denom, distance.shape)[rows, column] < 0.0)
    return facade, front, nearest_m


class BruteForceFacadeIndex:
    """All particles against all facades (chunked over particles); the kernel skips buildings whose
    bounding box a ray misses."""

    def __init__(
        self, city: CityMap, backend: str = "aot", kernel_cell_m: float | None = None
    ) -> None:
        self.city = city
        self.backend = _check_backend(backend)
        if backend != "numpy":  # the kernel walks a facade grid to find the same nearest hit sooner
            if (
                kernel_cell_m is None
            ):  # ~ one facade per cell: 8 m on the default map (6.5 vs 4.9 M rays/s at 10 m)
                lengths = city.facade_length
                kernel_cell_m = (
                    float(np.clip(np.median(lengths), 1.0, 50.0)) if len(lengths) else 10.0
                )
            self._grid = GridFacadeIndex(city, kernel_cell_m, backend=backend)

    def _hits(
        self, particles: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(particles)
        facade = np.full(n, -1, dtype=np.int64)
        front = np.zeros(n, dtype=bool)
        distance = np.full(n, np.inf)
        chunk = max(1, _PAIR_BUDGET // max(len(self.city.facade_start), 1))
        for lo in range(0, n, chunk):
            p = particles[lo : lo + chunk]
            facade[lo : lo + chunk], front[lo : lo + chunk], distance[lo : lo + chunk] = first_hits(
                p[:, 0],
                p[:, 1],
                p[:, 2],
                None,
                self.city.facade_start,
                self.city.facade_end,
                range_m,
            )
        return facade, front, distance

    def nearest_facade(
        self, particles: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.backend != "numpy":
            facade, front, _ = self._grid._cast(
                particles, range_m, range_m, "none", walk_to_edge=True
            )
            return facade, front
        facade, front, _ = self._hits(particles, range_m)
        return facade, front

    def view(
        self, particles: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(facade within range or -1, front, inside a building) from one unlimited ray per
        particle.

        Footprints are simple, CCW and do not overlap, so the first facade crossed from outside
        every building is crossed from its outward side, and from inside building B it is one of B's
        facades crossed from inside: inside <=> the first hit is a back face.
        """
        if self.backend != "numpy":
            return self._grid._cast(particles, np.inf, range_m, "back_face", walk_to_edge=True)
        facade, front, distance = self._hits(particles, np.inf)
        inside = (facade >= 0) & ~front
        in_range = distance <= range_m
        return np.where(in_range, facade, -1), front & in_range, inside

    def inside_building(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        chunk = max(1, _PAIR_BUDGET // max(len(self.city.facade_start), 1))
        return np.concatenate(
            [
                self.city.inside_building(points[lo : lo + chunk])
                for lo in range(0, len(points), chunk)
            ]
            or [np.zeros(0, bool)]
        )


class GridFacadeIndex:
    """Uniform grid over facades; same answers as BruteForceFacadeIndex, cost ~ facades near the
    ray."""

    # reference point of each cell, as a fraction of the cell (irrational-ish: never on a facade
    # vertex)
    _REF_FRACTION = (0.5 + 0.1 / math.pi, 0.5 + 0.1 / math.e)

    def __init__(self, city: CityMap, cell_size_m: float, backend: str = "aot") -> None:
        if not cell_size_m > 0:
            raise ValueError(f"grid cell size must be > 0, got {cell_size_m}")
        self.city = city
        self.backend = _check_backend(backend)
        self.cell_m = float(cell_size_m)
        start, end = city.facade_start, city.facade_end
        xmin, ymin, xmax, ymax = city.bounds
        if len(start):
            xmin, ymin = min(xmin, start[:, 0].min()), min(ymin, start[:, 1].min())
            xmax, ymax = max(xmax, start[:, 0].max()), max(ymax, start[:, 1].max())
        margin = self.cell_m
        self.origin = np.array([xmin - margin, ymin - margin])
        self.nx = int(math.ceil((xmax - xmin + 2 * margin) / self.cell_m))
        self.ny = int(math.ceil((ymax - ymin + 2 * margin) / self.cell_m))
        self.cell_facades = self._register_facades(start, end)  # (cells, K) -1 padded
        self.ref_points, self.ref_inside = self._reference_status()
        if backend != "numpy":
            self._kernels = _load_kernels(backend)
            self._seg = facade_segments(start, end)
            self._group_start, self._group_box = facade_groups(start, end, city.facade_building)

    # ---- construction ---------------------------------------------------------------------
    def _check_budget(self, n_bytes: int, what: str) -> None:
        if n_bytes > GRID_MEMORY_BUDGET_BYTES:
            raise MapError(
                f"map {self.city.name!r}: its facade grid ({self.nx} x {self.ny} cells of "
                f"{self.cell_m:g} m, {what}) needs {n_bytes / 2**20:.0f} MiB, over the "
                f"{GRID_MEMORY_BUDGET_BYTES / 2**20:.0f} MiB budget: use a larger "
                f"grid_cell_size_m or a smaller map"
            )

    def _register_facades(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        eps = 1e-9 * max(self.cell_m, 1.0)
        low = (np.minimum(start, end) - eps - self.origin) / self.cell_m
        high = (np.maximum(start, end) + eps - self.origin) / self.cell_m
        i0 = np.clip(np.floor(low).astype(np.int64), 0, [self.nx - 1, self.ny - 1])
        i1 = np.clip(np.floor(high).astype(np.int64), 0, [self.nx - 1, self.ny - 1])
        span = i1 - i0 + 1  # (F, 2)
        counts = span[:, 0] * span[:, 1]
        self._check_budget(self.nx * self.ny * 8 + int(counts.sum()) * 8 * 6, "its cell list")
        facade = np.repeat(np.arange(len(start)), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        cx = i0[facade, 0] + local % span[facade, 0]
        cy = i0[facade, 1] + local // span[facade, 0]
        cell = cx * self.ny + cy
        order = np.lexsort((facade, cell))
        cell, facade = cell[order], facade[order]
        per_cell = np.bincount(cell, minlength=self.nx * self.ny)
        self._check_budget(
            self.nx * self.ny * max(int(per_cell.max(initial=0)), 1) * 8,
            f"up to {int(per_cell.max(initial=0))} facades per cell",
        )
        table = np.full(
            (self.nx * self.ny, max(int(per_cell.max(initial=0)), 1)), -1, dtype=np.int64
        )
        slot = np.arange(len(cell)) - np.repeat(np.cumsum(per_cell) - per_cell, per_cell)
        table[cell, slot] = facade
        return table

    def _reference_status(self) -> tuple[np.ndarray, np.ndarray]:
        """Inside/outside of each cell's reference point, by parity along horizontal rows."""
        fx, fy = self._REF_FRACTION
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        ix, iy = ix.ravel(), iy.ravel()  # cell = ix * ny + iy
        x_left = self.origin[0] + ix * self.cell_m
        x_ref = x_left + fx * self.cell_m
        y_ref = self.origin[1] + (iy + fy) * self.cell_m
        cand = self.cell_facades
        valid = cand >= 0
        s, e = (
            self.city.facade_start[np.where(valid, cand, 0)],
            self.city.facade_end[np.where(valid, cand, 0)],
        )
        y = y_ref[:, None]
        straddle = valid & ((s[..., 1] > y) != (e[..., 1] > y))
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = s[..., 0] + (y - s[..., 1]) * (e[..., 0] - s[..., 0]) / (
                e[..., 1] - s[..., 1]
            )
        in_cell = (
            straddle & (x_cross >= x_left[:, None]) & (x_cross < x_left[:, None] + self.cell_m)
        )
        before_ref = straddle & (x_cross >= x_left[:, None]) & (x_cross < x_ref[:, None])
        cell_parity = in_cell.sum(axis=1).reshape(self.nx, self.ny)
        left_parity = np.cumsum(cell_parity, axis=0) - cell_parity  # crossings left of each cell
        inside = (left_parity.ravel() + before_ref.sum(axis=1)) % 2 == 1
        return np.stack([x_ref, y_ref], axis=1), inside

    # ---- queries --------------------------------------------------------------------------
    def _cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ij = np.floor((points[:, :2] - self.origin) / self.cell_m).astype(np.int64)
        in_grid = (ij[:, 0] >= 0) & (ij[:, 0] < self.nx) & (ij[:, 1] >= 0) & (ij[:, 1] < self.ny)
        return ij[:, 0], ij[:, 1], in_grid

    def inside_building(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool, same as CityMap.inside_building: parity of crossings from the cell's reference
        point."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        result = np.zeros(len(points), dtype=bool)  # outside the grid: outside every building
        ix, iy, in_grid = self._cell_of(points)
        chunk = max(1, _PAIR_BUDGET // self.cell_facades.shape[1])
        where = np.flatnonzero(in_grid)
        for lo in range(0, len(where), chunk):
            rows = where[lo : lo + chunk]
            cell = ix[rows] * self.ny + iy[rows]
            ref, p = self.ref_points[cell], points[rows]
            cand = self.cell_facades[cell]
            valid = cand >= 0
            s = self.city.facade_start[np.where(valid, cand, 0)]
            e = self.city.facade_end[np.where(valid, cand, 0)]
            d = (p - ref)[:, None, :]
            side_s = d[..., 0] * (s[..., 1] - ref[:, None, 1]) - d[..., 1] * (
                s[..., 0] - ref[:, None, 0]
            )
            side_e = d[..., 0] * (e[..., 1] - ref[:, None, 1]) - d[..., 1] * (
                e[..., 0] - ref[:, None, 0]
            )
            straddle = valid & ((side_s > 0) != (side_e > 0))
            edge = e - s
            denom = d[..., 0] * edge[..., 1] - d[..., 1] * edge[..., 0]
            numer = (s[..., 0] - ref[:, None, 0]) * edge[..., 1] - (
                s[..., 1] - ref[:, None, 1]
            ) * edge[..., 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = numer / denom  # crossing at ref + u (p - ref)
            crossing = straddle & (u >= 0.0) & (u < 1.0)
            result[rows] = self.ref_inside[cell] ^ (crossing.sum(axis=1) % 2 == 1)
        return result

    def _n_steps(self, range_m: float) -> int:
        # a segment of length R crosses at most R(|dx|+|dy|)/cell + 2 grid lines: R*sqrt(2)/cell + 3
        # cells
        return int(math.ceil(range_m * math.sqrt(2.0) / self.cell_m)) + 3

    def _cast(
        self,
        particles: np.ndarray,
        cast_range_m: float,
        range_m: float,
        inside_rule: str,
        walk_to_edge: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The compiled kernel (agent.facade_kernels.cast_rays) on this grid."""
        k = self._kernels
        x, y, c, s = _kernel_inputs(self.city, particles)
        n = len(x)
        facade, front, inside = (
            np.empty(n, dtype=np.int64),
            np.empty(n, dtype=bool),
            np.zeros(n, dtype=bool),
        )
        n_steps = self.nx + self.ny + 3 if walk_to_edge else self._n_steps(range_m)
        rule = {"none": INSIDE_NONE, "back_face": INSIDE_BACK_FACE, "parity": INSIDE_PARITY}[
            inside_rule
        ]
        k.cast_rays(
            x,
            y,
            c,
            s,
            self._seg,
            self._group_start,
            self._group_box,
            float(self.origin[0]),
            float(self.origin[1]),
            float(self.cell_m),
            int(self.nx),
            int(self.ny),
            self.cell_facades,
            self.ref_points,
            self.ref_inside,
            float(cast_range_m),
            int(n_steps),
            float(range_m),
            rule,
            BOX_MARGIN_M,
            facade,
            front,
            inside,
        )
        return facade, front, inside

    def nearest_facade(
        self, particles: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        particles = np.asarray(particles, dtype=np.float64)
        if self.backend != "numpy":
            facade, front, _ = self._cast(particles, range_m, range_m, "none")
            return facade, front
        facade = np.full(len(particles), -1, dtype=np.int64)
        front = np.zeros(len(particles), dtype=bool)
        ix, iy, in_grid = self._cell_of(particles)
        outside = np.flatnonzero(~in_grid)
        if len(outside):  # rays starting off the grid (rare, far off the map): test all facades
            facade[outside], front[outside] = BruteForceFacadeIndex(
                self.city, "numpy"
            ).nearest_facade(particles[outside], range_m)
        n_steps = self._n_steps(range_m)
        chunk = max(1, _PAIR_BUDGET // (n_steps * self.cell_facades.shape[1]))
        where = np.flatnonzero(in_grid)
        for lo in range(0, len(where), chunk):
            rows = where[lo : lo + chunk]
            cells = self._traverse(particles[rows], ix[rows], iy[rows], range_m, n_steps)  # (n, S)
            cand = np.where(cells[:, :, None] >= 0, self.cell_facades[np.maximum(cells, 0)], -1)
            p = particles[rows]
            facade[rows], front[rows], _ = first_hits(
                p[:, 0],
                p[:, 1],
                p[:, 2],
                cand.reshape(len(rows), -1),
                self.city.facade_start,
                self.city.facade_end,
                range_m,
            )
        return facade, front

    def view(
        self, particles: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(facade within range or -1, front, inside a building), as BruteForceFacadeIndex.view."""
        particles = np.asarray(particles, dtype=np.float64)
        if self.backend != "numpy":
            return self._cast(particles, range_m, range_m, "parity")
        facade, front = self.nearest_facade(particles, range_m)
        return facade, front, self.inside_building(particles[:, :2])

    def _traverse(
        self, p: np.ndarray, ix: np.ndarray, iy: np.ndarray, range_m: float, n_steps: int
    ) -> np.ndarray:
        """Cells (flat index, -1 = none) passed by each ray segment [0, range_m] (vectorised
        DDA)."""
        dx, dy = np.cos(p[:, 2]), np.sin(p[:, 2])
        step_x, step_y = np.where(dx > 0, 1, -1), np.where(dy > 0, 1, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            next_x = self.origin[0] + (ix + (dx > 0)) * self.cell_m
            next_y = self.origin[1] + (iy + (dy > 0)) * self.cell_m
            t_max_x = np.where(dx != 0, (next_x - p[:, 0]) / dx, np.inf)
            t_max_y = np.where(dy != 0, (next_y - p[:, 1]) / dy, np.inf)
            t_delta_x = np.where(dx != 0, self.cell_m / np.abs(dx), np.inf)
            t_delta_y = np.where(dy != 0, self.cell_m / np.abs(dy), np.inf)
        t_enter = np.zeros(len(p))
        cx, cy = ix.copy(), iy.copy()
        cells = np.full((len(p), n_steps), -1, dtype=np.int64)
        for s in range(n_steps):  # loop over traversal steps, vectorised over particles
            ok = (t_enter <= range_m) & (cx >= 0) & (cx < self.nx) & (cy >= 0) & (cy < self.ny)
            cells[:, s] = np.where(ok, cx * self.ny + cy, -1)
            go_x = t_max_x < t_max_y
            t_enter = np.where(go_x, t_max_x, t_max_y)
            cx = np.where(go_x, cx + step_x, cx)
            cy = np.where(go_x, cy, cy + step_y)
            t_max_x = np.where(go_x, t_max_x + t_delta_x, t_max_x)
            t_max_y = np.where(go_x, t_max_y, t_max_y + t_delta_y)
        return cells


def facade_segments(facade_start: np.ndarray, facade_end: np.ndarray) -> np.ndarray:
    """(F, 6) contiguous: start x, start y, e x, e y (e = end - start, numpy's subtraction), end x,
    end y."""
    start = np.asarray(facade_start, dtype=np.float64)
    end = np.asarray(facade_end, dtype=np.float64)
    return np.ascontiguousarray(np.column_stack([start, end - start, end]))


def facade_groups(
    facade_start: np.ndarray, facade_end: np.ndarray, facade_building: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(group_start (G + 1,), box (4, G) = xmin, ymin, xmax, ymax rows grown by BOX_MARGIN_M): runs
    of consecutive facades of one building, and the bounding box of each run."""
    n = len(facade_start)
    if n == 0:
        return np.zeros(1, dtype=np.int64), np.zeros((4, 0))
    first = np.flatnonzero(np.r_[True, np.diff(facade_building) != 0]).astype(np.int64)
    group_start = np.append(first, n).astype(np.int64)
    low = np.minimum(facade_start, facade_end)
    high = np.maximum(facade_start, facade_end)
    box = np.column_stack(
        [
            np.minimum.reduceat(low[:, 0], first),
            np.minimum.reduceat(low[:, 1], first),
            np.maximum.reduceat(high[:, 0], first),
            np.maximum.reduceat(high[:, 1], first),
        ]
    )
    box[:, :2] -= BOX_MARGIN_M
    box[:, 2:] += BOX_MARGIN_M
    return group_start, np.ascontiguousarray(box.T)


def make_facade_index(
    city: CityMap, kind: str, min_facades: int, cell_size_m: float, backend: str = "aot"
):
    """'brute', 'grid', or 'auto' (grid from `min_facades` facades on), on the "aot", "numba" or
    "numpy"
    back-end."""
    if kind not in ("auto", "grid", "brute"):
        raise ValueError(f"unknown facade index {kind!r}; expected auto, grid or brute")
    use_grid = kind == "grid" or (kind == "auto" and len(city.facade_start) >= min_facades)
    if use_grid:
        return GridFacadeIndex(city, cell_size_m, backend)
    return BruteForceFacadeIndex(city, backend)
