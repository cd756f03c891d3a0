"""Gossip state machine: hop counts are BFS distances, termination, drops."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from agent.cooperation import BeliefSummary
from agent.gossip import GossipEntry, GossipMessage, GossipState, run_lockstep_gossip


def bfs(adjacency: dict[int, set[int]], source: int) -> dict[int, int]:
    distance = {source: 0}
    queue = deque([source])
    while queue:
        node = queue.popleft()
        for other in adjacency[node]:
            if other not in distance:
                distance[other] = distance[node] + 1
                queue.append(other)
    return distance


def states_for(
    adjacency: dict[int, set[int]], n_classes: int = 4, step: int = 3, max_hops: int | None = None
) -> dict[int, GossipState]:
    rng = np.random.default_rng(7)
    return {
        i: GossipState(
            i,
            step,
            rng.dirichlet(np.ones(n_classes)),
            float(rng.uniform(-3, 3)),
            adjacency[i],
            max_hops=max_hops,
        )
        for i in adjacency
    }


def random_graph(rng: np.random.Generator, n: int, p: float) -> dict[int, set[int]]:
    adjacency = {i: set() for i in range(n)}
    for i in range(n):
        for j in range(i + 1, n):
            if rng.uniform() < p:
                adjacency[i].add(j)
                adjacency[j].add(i)
    return adjacency


@pytest.mark.parametrize("seed", range(40))
def test_hops_equal_bfs_distances_and_component_on_random_graphs(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    adjacency = random_graph(rng, n, float(rng.uniform(0.05, 0.6)))
    states = states_for(adjacency)
    rounds = run_lockstep_gossip(states)
    assert all(state.done for state in states.values())
    for i, state in states.items():
        expected = bfs(adjacency, i)
        assert {e.owner: e.hops for e in state.known_entries()} == expected
        assert sum(state.drops.values()) == 0
    eccentricity = max(max(bfs(adjacency, i).values()) for i in adjacency)
    assert rounds == eccentricity + 2  # learn up to the farthest, one quiet round, one final send


@pytest.mark.parametrize("seed", range(30))
def test_a_horizon_keeps_exactly_the_ball_of_that_many_hops(seed):
    """With max_hops H a robot knows the robots within H hops, at their BFS distance, and sends
    H messages (fewer when its component is known sooner); entries equal the full gossip's."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 14))
    adjacency = random_graph(rng, n, float(rng.uniform(0.1, 0.4)))
    horizon = int(rng.integers(1, 4))
    full = states_for(adjacency)
    run_lockstep_gossip(full)
    states = states_for(adjacency, max_hops=horizon)
    rounds = run_lockstep_gossip(states)
    for i, state in states.items():
        distance = bfs(adjacency, i)
        assert {e.owner: e.hops for e in state.known_entries()} == {
            j: d for j, d in distance.items() if d <= horizon
        }
        assert sum(state.drops.values()) == 0
        sent = min(max(distance.values()) + 2, horizon)
        assert state.round == sent - 1 and state.outgoing().done
        kept = {e.owner: e for e in full[i].known_entries()}
        for entry in state.known_entries():
            assert entry == kept[entry.owner]
    eccentricity = max(max(bfs(adjacency, i).values()) for i in adjacency)
    assert rounds == min(eccentricity + 2, horizon)


@pytest.mark.parametrize("seed", range(30))
def test_a_robot_that_knows_the_whole_swarm_stops_a_round_sooner(seed):
    """With swarm_size n a robot that has heard all n robots sends ecc + 1 messages (its last one
    done, with its entries), one cut off from some keeps the quiet round (ecc + 2); the entries
    are the same; with a horizon too, the sooner of the two."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    adjacency = random_graph(rng, n, float(rng.uniform(0.05, 0.6)))
    horizon = [None, 2][seed % 2]
    full = states_for(adjacency)
    run_lockstep_gossip(full)
    draw = np.random.default_rng(7)
    states = {
        i: GossipState(
            i,
            3,
            draw.dirichlet(np.ones(4)),
            float(draw.uniform(-3, 3)),
            adjacency[i],
            max_hops=horizon,
            swarm_size=n,
        )
        for i in adjacency
    }
    run_lockstep_gossip(states)
    for i, state in states.items():
        distance = bfs(adjacency, i)
        eccentricity = max(distance.values())
        sent = eccentricity + 1 if len(distance) == n else eccentricity + 2
        if horizon is not None:
            sent = min(sent, horizon)
        assert state.round == sent - 1 and state.outgoing().done, (i, distance)
        assert sum(state.drops.values()) == 0
        expected = [e for e in full[i].known_entries() if horizon is None or e.hops <= horizon]
        assert list(state.known_entries()) == expected


def test_owners_outside_the_swarm_do_not_complete_it():
    """Entries of ids >= swarm_size (a faulty peer) never count as the swarm heard."""
    state = GossipState(0, 0, [0.5, 0.5], 0.0, [1], swarm_size=3)
    fake = (GossipEntry(1, 0, 0.0, np.array([0.3, 0.7])), GossipEntry(7, 1, 0.0, np.array([1, 0])))
    state.receive(GossipMessage(1, 0, 0, fake))
    assert not state.outgoing().done
    state.advance()
    message = state.outgoing()  # robot 2 not heard: an ordinary relay, not the last message
    assert not message.done and [e.owner for e in message.entries] == [1, 7]
    with pytest.raises(ValueError, match="not in a swarm of 2"):
        GossipState(2, 0, [1.0], 0.0, [], swarm_size=2)


def test_an_entry_beyond_the_horizon_is_ignored_not_dropped():
    """A neighbour with a wider horizon (or none) relays robots farther than mine: not kept, not a
    drop; a bad horizon is one error."""
    state = GossipState(0, 0, [0.5, 0.5], 0.0, [1], max_hops=1)
    relayed = (
        GossipEntry(1, 0, 0.0, np.array([0.3, 0.7])),
        GossipEntry(2, 1, 0.0, np.array([0.6, 0.4])),
    )
    assert state.receive(GossipMessage(1, 0, 0, relayed)) is None
    assert [(e.owner, e.hops) for e in state.known_entries()] == [(0, 0), (1, 1)]
    assert not state.knows(2) and not state.drops
    last = state.outgoing()  # round 0 is the last of a 1-hop horizon: own entry, done
    assert last.done and [e.owner for e in last.entries] == [0] and not state.done
    state.advance()
    assert state.done and state.outgoing() is last
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ValueError, match="max_hops"):
            GossipState(0, 0, [1.0], 0.0, [], max_hops=bad)


def test_disconnected_graph_each_robot_knows_exactly_its_component():
    adjacency = {0: {1}, 1: {0, 2}, 2: {1}, 3: {4}, 4: {3}, 5: set()}
    states = states_for(adjacency)
    run_lockstep_gossip(states)
    owners = {i: sorted(e.owner for e in s.known_entries()) for i, s in states.items()}
    assert owners == {0: [0, 1, 2], 1: [0, 1, 2], 2: [0, 1, 2], 3: [3, 4], 4: [3, 4], 5: [5]}


def test_path_graph_hops_and_payload_are_the_owners():
    adjacency = {0: {1}, 1: {0, 2}, 2: {1, 3}, 3: {2}}
    states = states_for(adjacency)
    run_lockstep_gossip(states)
    entries = {e.owner: e for e in states[0].known_entries()}
    assert [entries[j].hops for j in range(4)] == [0, 1, 2, 3]
    for j in range(4):
        assert np.array_equal(entries[j].probs, states[j].own_entry.probs)
        assert entries[j].yaw_rad == states[j].own_entry.yaw_rad
    assert [e.owner for e in states[2].known_entries()] == [
        2,
        1,
        3,
        0,
    ]  # canonical (hops, owner) order


def test_receive_drop_reasons():
    state = GossipState(0, 5, [0.5, 0.5], 0.0, [1, 2])
    entry = GossipEntry(1, 0, 0.1, np.array([0.2, 0.8]))
    assert state.receive(GossipMessage(9, 5, 0, (entry,))) == "not_neighbour"
    assert state.receive(GossipMessage(1, 4, 0, (entry,))) == "wrong_step"
    assert state.receive(GossipMessage(1, 5, 0, (entry,))) is None
    assert state.receive(GossipMessage(1, 5, 0, (entry,))) == "duplicate"
    assert not state.round_complete()
    assert state.waiting_for() == (2,)
    state.outgoing()
    state.mark_neighbour_silent(2)
    assert state.round_complete()
    state.advance()
    assert state.receive(GossipMessage(1, 5, 0, ())) == "stale_round"
    assert state.receive(GossipMessage(2, 5, 1, ())) == "sender_done"
    assert state.drops == {
        "not_neighbour": 1,
        "wrong_step": 1,
        "duplicate": 1,
        "stale_round": 1,
        "sender_done": 1,
        "silent_neighbour": 1,
    }


def test_bad_entry_is_dropped_but_message_counts_for_the_round():
    state = GossipState(0, 0, [0.5, 0.5], 0.0, [1])
    bad = GossipEntry(3, 1, 0.0, np.array([np.nan, 1.0]))
    wrong_length = GossipEntry(4, 1, 0.0, np.array([0.2, 0.3, 0.5]))
    good = GossipEntry(1, 0, 0.0, np.array([0.3, 0.7]))
    assert state.receive(GossipMessage(1, 0, 0, (bad, wrong_length, good))) is None
    assert state.round_complete()
    assert [e.owner for e in state.known_entries()] == [0, 1]
    assert state.drops["bad_probs"] == 1 and state.drops["bad_length"] == 1


def test_entries_with_negative_hops_or_a_belief_off_the_map_are_dropped_on_receipt():
    """GossipState is the one check of a received entry (RobotPipeline fuses what it kept)."""
    state = GossipState(0, 0, [0.5, 0.5], 0.0, [1], map_bounds=(0.0, 0.0, 100.0, 50.0))
    on_map = BeliefSummary(np.array([10.0, 20.0]), np.eye(2), 0.9)
    off_map = BeliefSummary(np.array([150.0, 20.0]), np.eye(2), 0.9)
    entries = (
        GossipEntry(2, -1, 0.0, np.array([0.5, 0.5])),
        GossipEntry(3, 0, 0.0, np.array([0.5, 0.5]), off_map),
        GossipEntry(1, 0, 0.0, np.array([0.3, 0.7]), on_map),
    )
    assert state.receive(GossipMessage(1, 0, 0, entries)) is None
    assert [(e.owner, e.hops) for e in state.known_entries()] == [(0, 0), (1, 1)]
    assert state.drops == {"bad_hops": 1, "bad_belief": 1}


def test_early_message_is_buffered_until_its_round():
    a = GossipState(0, 0, [0.5, 0.5], 0.0, [1])
    a.outgoing()
    early = GossipMessage(1, 0, 1, (GossipEntry(2, 1, 0.0, np.array([0.1, 0.9])),))
    assert a.receive(early) is None
    assert (
        a.receive(GossipMessage(1, 0, 0, (GossipEntry(1, 0, 0.0, np.array([0.6, 0.4])),))) is None
    )
    a.advance()
    assert {e.owner: e.hops for e in a.known_entries()} == {0: 0, 1: 1, 2: 2}


def test_isolated_robot_terminates_alone():
    state = GossipState(4, 0, [1.0], 0.0, [])
    assert run_lockstep_gossip({4: state}) == 2
    final = state.outgoing()
    assert final.done and final.entries == () and state.done


def test_one_way_link_is_timed_out_not_deadlocked():
    states = states_for({0: {1}, 1: set()})  # 0 lists 1, 1 does not list 0
    run_lockstep_gossip(states)
    assert [e.owner for e in states[0].known_entries()] == [0]
    assert states[0].drops["silent_neighbour"] == 1


def test_own_id_in_neighbours_rejected():
    with pytest.raises(ValueError, match="own id"):
        GossipState(1, 0, [1.0], 0.0, [1, 2])


class _OverTheWire(GossipState):
    """Receives as an agent process does: each message through its wire bytes, the entries this
    robot already knows left out undecoded (deploy/runtime/agent_process.py)."""

    left_out = 0

    def receive(self, message):
        from deploy.runtime.wire_convert import gossip_from_wire, gossip_to_wire
        from protocol import GossipWire, Limits, decode, encode

        data = encode(gossip_to_wire("s", message))
        wire = decode(GossipWire, data, Limits(swarm_id="s"), skip=self.knows)
        converted = gossip_from_wire(wire)
        _OverTheWire.left_out += len(message.entries) - len(converted.entries)
        return super().receive(converted)


@pytest.mark.parametrize("seed", range(6))
def test_leaving_out_known_entries_undecoded_changes_nothing(seed):
    rng = np.random.default_rng(seed)
    adjacency = random_graph(rng, 9, 0.4)
    beliefs = {i: BeliefSummary([float(i), 2.0], np.eye(2), 0.5) for i in adjacency}
    made = {}
    _OverTheWire.left_out = 0
    for kind in (GossipState, _OverTheWire):
        draw = np.random.default_rng(seed + 100)
        made[kind] = {
            i: kind(i, 3, draw.dirichlet(np.ones(4)), 0.1 * i, adjacency[i], own_belief=beliefs[i])
            for i in adjacency
        }
        run_lockstep_gossip(made[kind])
    for i in adjacency:
        plain, wired = made[GossipState][i], made[_OverTheWire][i]
        assert wired.known_entries() == plain.known_entries()
        assert dict(wired.drops) == dict(plain.drops)
    # entries were left out (a robot hears its own entry back from every neighbour, at least)
    assert _OverTheWire.left_out > 0
