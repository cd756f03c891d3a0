"""Communication graph: range graph, hop distances, components, link overrides."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from world.comm_graph import (
    LinkOverrides,
    adjacency_from_positions,
    connected_components,
    hop_distances,
)


def _adjacency(n, edges):
    adj = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        adj[i, j] = adj[j, i] = True
    return adj


def _plain_bfs(adj):
    n = len(adj)
    dist = np.full((n, n), -1, dtype=int)
    for source in range(n):
        dist[source, source] = 0
        queue = deque([source])
        while queue:
            node = queue.popleft()
            for other in np.flatnonzero(adj[node]):
                if dist[source, other] < 0:
                    dist[source, other] = dist[source, node] + 1
                    queue.append(other)
    return dist


# Two triangles joined by the bridge 2-3, plus an isolated robot 6.
LAYOUT = _adjacency(7, [(0, 1), (1, 2), (0, 2), (2, 3), (3, 4), (4, 5), (3, 5)])


def test_range_graph_from_positions():
    positions = np.array([[0.0, 0.0], [5.0, 0.0], [11.0, 0.0], [0.0, 5.999]])
    adj = adjacency_from_positions(positions, 6.0)
    expected = _adjacency(4, [(0, 1), (0, 3)])
    expected[1, 3] = expected[3, 1] = np.hypot(5.0, 5.999) < 6.0
    np.testing.assert_array_equal(adj, expected)
    assert not adj[1, 2]  # exactly 6 m apart: not "closer than" r


def test_hop_distances_on_hand_made_layout():
    dist = hop_distances(LAYOUT)
    assert dist[0, 5] == 3 and dist[5, 0] == 3
    assert dist[1, 4] == 3 and dist[2, 3] == 1 and dist[0, 0] == 0
    assert np.all(dist[6, :6] == -1) and dist[6, 6] == 0
    np.testing.assert_array_equal(dist, _plain_bfs(LAYOUT))


@pytest.mark.parametrize("seed", range(5))
def test_hop_distances_match_bfs_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    upper = np.triu(rng.random((n, n)) < rng.uniform(0.02, 0.3), 1)
    adj = upper | upper.T
    np.testing.assert_array_equal(hop_distances(adj), _plain_bfs(adj))


def test_connected_components():
    assert connected_components(LAYOUT) == [[0, 1, 2, 3, 4, 5], [6]]
    assert connected_components(np.zeros((3, 3), bool)) == [[0], [1], [2]]
    assert connected_components(_adjacency(4, [(3, 0), (1, 2)])) == [[0, 3], [1, 2]]


def test_rejects_asymmetric_or_non_square():
    with pytest.raises(ValueError, match="symmetric"):
        hop_distances(np.array([[0, 1], [0, 0]], dtype=bool))
    with pytest.raises(ValueError, match="square"):
        connected_components(np.zeros((2, 3), bool))


def test_cut_bridge_splits_and_restore_merges():
    links = LinkOverrides(7)
    links.cut(3, 2)
    assert connected_components(links.apply(LAYOUT)) == [[0, 1, 2], [3, 4, 5], [6]]
    assert "2-3" in links.describe()
    assert links.restore(2, 3) is True
    assert connected_components(links.apply(LAYOUT)) == [[0, 1, 2, 3, 4, 5], [6]]
    assert links.restore(2, 3) is False  # nothing left to restore
    assert links.describe() == "no overrides"


def test_cut_never_adds_and_apply_does_not_mutate():
    links = LinkOverrides(7)
    links.cut(0, 6)
    before = LAYOUT.copy()
    np.testing.assert_array_equal(links.apply(LAYOUT), LAYOUT)
    np.testing.assert_array_equal(LAYOUT, before)


def test_partition_gives_exactly_the_groups_and_heal_restores():
    full = np.ones((6, 6), dtype=bool)
    np.fill_diagonal(full, False)
    links = LinkOverrides(6)
    links.partition([[0, 4], [2]])  # 1, 3, 5 form "the rest"
    assert connected_components(links.apply(full)) == [[0, 4], [1, 3, 5], [2]]
    assert links.describe() == "partition: [0, 4] | [2] | [1, 3, 5]"
    links.restore(0, 2)  # exempt one cross-group link
    assert connected_components(links.apply(full)) == [[0, 2, 4], [1, 3, 5]]
    links.partition([[0, 1, 2], [3, 4, 5]])  # replaces the previous partition
    assert connected_components(links.apply(full)) == [[0, 1, 2], [3, 4, 5]]
    links.cut(0, 1)
    links.heal()
    np.testing.assert_array_equal(links.apply(full), full)
    assert not links.active


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda links: links.cut(0, 7), "outside the swarm"),
        (lambda links: links.cut(-1, 2), "outside the swarm"),
        (lambda links: links.cut(2, 2), "itself"),
        (lambda links: links.restore(1.5, 2), "integer"),
        (lambda links: links.cut("a", 2), "integer"),
        (lambda links: links.partition([]), "at least one group"),
        (lambda links: links.partition([[0, 1], []]), "empty"),
        (lambda links: links.partition([[0, 1], [1, 2]]), "robot 1 is in group 0 and group 1"),
        (lambda links: links.partition([[0, 9]]), "outside the swarm"),
        (lambda links: links.partition([0, 1]), "list of robot ids"),
        (lambda links: links.apply(np.zeros((3, 3), bool)), "swarm has 7"),
    ],
)
def test_overrides_validate_ids(call, match):
    with pytest.raises(ValueError, match=match):
        call(LinkOverrides(7))
