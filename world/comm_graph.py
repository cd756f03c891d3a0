"""The communication graph G(k) = (N, E(k)) of section 2 and injected link failures.

The range graph links robots closer than r (recomputed every step, so G(k) is time-varying);
``LinkOverrides`` then removes links: explicit cuts, and partitions of the swarm into groups.
Adjacency matrices are (n, n) bool, symmetric, with a False diagonal.
"""

from __future__ import annotations

import threading

import numpy as np


def adjacency_from_positions(positions_m: np.ndarray, range_m: float) -> np.ndarray:
    """(n, n) bool: robots i != j strictly closer than range_m can talk (undirected)."""
    p = np.asarray(positions_m, dtype=float)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"positions_m must have shape (n, 2) or (n, 3), got {p.shape}")
    if not np.isfinite(range_m) or range_m < 0.0:
        raise ValueError(f"range_m must be a non-negative finite number, got {range_m}")
    delta = p[:, None, :2] - p[None, :, :2]
    dist_sq = np.einsum("ijk,ijk->ij", delta, delta)
    adj = dist_sq < range_m * range_m
    np.fill_diagonal(adj, False)
    return adj


def _check_adjacency(adj: np.ndarray) -> np.ndarray:
    a = np.asarray(adj)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"adjacency must be a square (n, n) matrix, got shape {a.shape}")
    a = a.astype(bool)
    if not np.array_equal(a, a.T):
        raise ValueError("adjacency must be symmetric (the communication graph is undirected)")
    a = a.copy()
    np.fill_diagonal(a, False)
    return a


def hop_distances(adj: np.ndarray) -> np.ndarray:
    """(n, n) int: shortest-path hop count between robots (BFS from all sources at once); -1 if
    unreachable."""
    a = _check_adjacency(adj)
    n = a.shape[0]
    dist = np.full((n, n), -1, dtype=np.int64)
    np.fill_diagonal(dist, 0)
    a_float = a.astype(np.float64)
    visited = np.eye(n, dtype=bool)
    frontier = visited.copy()
    hops = 0
    while frontier.any():
        hops += 1
        reached = (
            frontier.astype(np.float64) @ a_float
        ) > 0.0  # row s: nodes adjacent to s's frontier
        frontier = reached & ~visited
        dist[frontier] = hops
        visited |= frontier
    return dist


def connected_components(adj: np.ndarray) -> list[list[int]]:
    """Connected components as sorted id lists, ordered by their smallest id."""
    reachable = hop_distances(adj) >= 0
    components: list[list[int]] = []
    assigned = np.zeros(reachable.shape[0], dtype=bool)
    for node in range(reachable.shape[0]):
        if not assigned[node]:
            members = np.flatnonzero(reachable[node])
            assigned[members] = True
            components.append(members.tolist())
    return components


class LinkOverrides:
    """Injected link failures on top of the range graph; the world applies them from its next step.

    - ``cut(i, j)``: link i-j is down whatever the distance.
    - ``partition(groups)``: links between different groups are down. Robots not listed in any
      group together form one extra group ("the rest"). A new partition replaces the previous one.
    - ``restore(i, j)``: removes an explicit cut of i-j and exempts i-j from the current partition,
      so the link follows the range graph again. Returns whether anything changed.
    - ``heal()``: clears every override.
    Overrides only remove links; they never create a link between robots out of range.
    Methods are thread-safe (link commands may arrive on a middleware thread).
    """

    def __init__(self, n_robots: int) -> None:
        if int(n_robots) != n_robots or n_robots < 1:
            raise ValueError(f"n_robots must be a positive integer, got {n_robots}")
        self.n_robots = int(n_robots)
        self._lock = threading.Lock()
        self._cuts: set[tuple[int, int]] = set()
        self._restored: set[tuple[int, int]] = set()  # exemptions from the partition
        self._group_of: np.ndarray | None = None  # (n,) group label per robot

    # ---- edits ----------------------------------------------------------------------------
    def cut(self, i: int, j: int) -> None:
        pair = self._pair(i, j)
        with self._lock:
            self._cuts.add(pair)
            self._restored.discard(pair)

    def restore(self, i: int, j: int) -> bool:
        pair = self._pair(i, j)
        with self._lock:
            changed = pair in self._cuts
            self._cuts.discard(pair)
            if self._group_of is not None and self._group_of[pair[0]] != self._group_of[pair[1]]:
                changed = changed or pair not in self._restored
                self._restored.add(pair)
            return changed

    def partition(self, groups: list[list[int]]) -> None:
        group_of = self._groups_to_labels(groups)
        with self._lock:
            self._group_of = group_of
            self._restored.clear()

    def heal(self) -> None:
        with self._lock:
            self._cuts.clear()
            self._restored.clear()
            self._group_of = None

    # ---- queries --------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        with self._lock:
            return bool(self._cuts) or self._group_of is not None

    def cut_pairs(self) -> tuple[tuple[int, int], ...]:
        """The explicit cuts as sorted (i, j) pairs, i < j."""
        with self._lock:
            return tuple(sorted(self._cuts))

    def partition_groups(self) -> tuple[tuple[int, ...], ...]:
        """The current partition as sorted id groups ordered by smallest id, "the rest" included; ()
        if none."""
        with self._lock:
            labels = None if self._group_of is None else self._group_of.copy()
        if labels is None:
            return ()
        groups = [tuple(int(r) for r in np.flatnonzero(labels == g)) for g in np.unique(labels)]
        return tuple(sorted(groups))

    def restored_pairs(self) -> tuple[tuple[int, int], ...]:
        """Pairs exempted from the current partition by ``restore``, sorted, i < j."""
        with self._lock:
            return tuple(sorted(self._restored))

    def down_mask(self) -> np.ndarray:
        """(n, n) bool: links forced down by the current overrides."""
        with self._lock:
            n = self.n_robots
            down = np.zeros((n, n), dtype=bool)
            if self._group_of is not None:
                down = self._group_of[:, None] != self._group_of[None, :]
                for i, j in self._restored:
                    down[i, j] = down[j, i] = False
            for i, j in self._cuts:
                down[i, j] = down[j, i] = True
            return down

    def apply(self, adj: np.ndarray) -> np.ndarray:
        """The range graph with the overridden links removed (a new array)."""
        a = _check_adjacency(adj)
        if a.shape[0] != self.n_robots:
            raise ValueError(
                f"adjacency is {a.shape[0]}x{a.shape[0]} but the swarm has {self.n_robots} robots"
            )
        return a & ~self.down_mask()

    def describe(self) -> str:
        """One line for logs and the CLI, e.g. ``cuts: 0-1; partition: [0, 1] | [2, 3, 4]``."""
        with self._lock:
            parts = []
            if self._cuts:
                parts.append("cuts: " + ", ".join(f"{i}-{j}" for i, j in sorted(self._cuts)))
            if self._group_of is not None:
                labels = self._group_of
                groups = [np.flatnonzero(labels == g).tolist() for g in np.unique(labels)]
                parts.append("partition: " + " | ".join(str(g) for g in groups))
                if self._restored:
                    parts.append(
                        "restored: " + ", ".join(f"{i}-{j}" for i, j in sorted(self._restored))
                    )
            return "; ".join(parts) if parts else "no overrides"

    # ---- validation -----------------------------------------------------------------------
    def _check_id(self, robot_id, what: str) -> int:
        try:
            rid = int(robot_id)
            integral = not isinstance(robot_id, (bool, np.bool_, str, bytes)) and rid == robot_id
        except (TypeError, ValueError, OverflowError):
            integral = False
        if not integral:
            raise ValueError(f"{what}: robot id must be an integer, got {robot_id!r}")
        if not 0 <= rid < self.n_robots:
            raise ValueError(
                f"{what}: robot id {rid} is outside the swarm (0..{self.n_robots - 1})"
            )
        return rid

    def _pair(self, i: int, j: int) -> tuple[int, int]:
        a, b = self._check_id(i, "link"), self._check_id(j, "link")
        if a == b:
            raise ValueError(f"link: a robot cannot be linked to itself (i == j == {a})")
        return (a, b) if a < b else (b, a)

    def _groups_to_labels(self, groups) -> np.ndarray:
        if isinstance(groups, (str, bytes)) or not hasattr(groups, "__iter__"):
            raise ValueError(
                f"partition: groups must be a list of lists of robot ids, got {groups!r}"
            )
        groups = list(groups)
        if not groups:
            raise ValueError("partition: at least one group is needed")
        labels = np.full(self.n_robots, len(groups), dtype=np.int64)  # unlisted: "the rest"
        seen: dict[int, int] = {}
        for g_index, group in enumerate(groups):
            if isinstance(group, (str, bytes)) or not hasattr(group, "__iter__"):
                raise ValueError(
                    f"partition: group {g_index} must be a list of robot ids, got {group!r}"
                )
            members = list(group)
            if not members:
                raise ValueError(f"partition: group {g_index} is empty")
            for robot_id in members:
                rid = self._check_id(robot_id, f"partition group {g_index}")
                if rid in seen:
                    raise ValueError(
                        f"partition: robot {rid} is in group {seen[rid]} and group {g_index}"
                    )
                seen[rid] = g_index
                labels[rid] = g_index
        return labels
