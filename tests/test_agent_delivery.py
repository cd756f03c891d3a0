"""Radio-like gossip delivery in one agent (deploy.runtime.agent_process.AgentNode), with a fake
zenoh session: it subscribes to its current neighbours only, nothing from another robot reaches the
decoder, and bad input (unknown robots in the graph, a subscription storm, a gossip flood) is
counted drops with bounded memory.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from agent.gossip import GossipState
from deploy.config import RunConfig
from deploy.runtime.agent_process import MAX_BUFFERED_MESSAGES, AgentNode, AgentOptions
from protocol import (
    GossipEntryWire,
    GossipWire,
    SensorFrame,
    SwarmKeys,
    encode,
    step_attachment,
)

SWARM = "delivery"
N_ROBOTS = 6
N_CLASSES = 4
KEYS = SwarmKeys(SWARM)


class FakeEntity:
    def __init__(self, session, kind: str, key: str) -> None:
        self.session, self.kind, self.key = session, kind, key
        session.declared.append((kind, key))

    def undeclare(self) -> None:
        self.session.declared.remove((self.kind, self.key))
        self.session.undeclared.append((self.kind, self.key))


class FakeSession:
    """Records what is declared (in order) and undeclared."""

    def __init__(self) -> None:
        self.declared: list[tuple[str, str]] = []
        self.undeclared: list[tuple[str, str]] = []

    def declare_subscriber(self, key, callback):
        return FakeEntity(self, "subscriber", key)

    def liveliness(self):
        return SimpleNamespace(declare_token=lambda key: FakeEntity(self, "token", key))

    def subscribed(self) -> set[str]:
        return {key for kind, key in self.declared if kind == "subscriber"}

    def tokens(self) -> set[str]:
        return {key for kind, key in self.declared if kind == "token"}


def make_node(robot_id: int = 0) -> tuple[AgentNode, FakeSession]:
    config = RunConfig()
    config = RunConfig(world=type(config.world)(n_robots=N_ROBOTS))
    pipeline = SimpleNamespace(
        classifier=SimpleNamespace(n_classes=N_CLASSES),
        city=SimpleNamespace(bounds=(0, 0, 100, 100)),
    )
    options = AgentOptions(robot_id=robot_id, swarm_id=SWARM, connect=(), listen=())
    session = FakeSession()
    node = AgentNode(options, config, pipeline, session, logging.getLogger("test.delivery"))
    return node, session


def gossip_payload(sender: int, step: int, round_: int = 0) -> bytes:
    entry = GossipEntryWire(
        owner=sender, hops=0, yaw_rad=0.0, probs=np.full(N_CLASSES, 1.0 / N_CLASSES)
    )
    return encode(
        GossipWire(
            swarm_id=SWARM, step=step, round=round_, sender=sender, done=False, entries=(entry,)
        )
    )


def open_step(node: AgentNode, step: int, neighbours: tuple[int, ...]) -> GossipState:
    """What run_step does before gossiping: listen to the frame's neighbours, open the state."""
    node.listen_to(neighbours)
    state = GossipState(
        node.robot_id, step, np.full(N_CLASSES, 1.0 / N_CLASSES), 0.0, neighbours, None, None
    )
    node.current_state = state
    return state


def test_an_agent_listens_to_its_neighbours_only_and_says_so_after_subscribing():
    node, session = make_node(0)
    node.listen_to((1, 3))
    assert session.subscribed() == {KEYS.gossip(1), KEYS.gossip(3)}
    assert session.tokens() == {KEYS.hears(1, 0), KEYS.hears(3, 0)}
    # each subscriber before its token, so whoever sees the token reaches the subscriber
    order = [key for _, key in session.declared]
    assert order.index(KEYS.gossip(1)) < order.index(KEYS.hears(1, 0))
    node.listen_to((3, 4))  # 1 cut, 4 new
    assert session.subscribed() == {KEYS.gossip(3), KEYS.gossip(4)}
    assert session.tokens() == {KEYS.hears(3, 0), KEYS.hears(4, 0)}
    # the token goes before the subscriber: nobody sends to a subscriber about to go
    assert session.undeclared == [("token", KEYS.hears(1, 0)), ("subscriber", KEYS.gossip(1))]
    assert node.events["subscriptions_changed"] == 2
    node.undeclare_neighbours()
    assert session.declared == []


def test_nothing_from_beyond_a_cut_reaches_the_decoder():
    node, _ = make_node(0)
    state = open_step(node, 5, (1,))
    node.on_gossip(KEYS.gossip(1), gossip_payload(1, 5), step_attachment(5))
    assert state.waiting_for() == ()  # neighbour 1's message of round 0 was taken in
    # robot 2 is no neighbour: its sample (in flight at a re-declaration) is counted, not decoded
    node.on_gossip(KEYS.gossip(2), b"not even msgpack", step_attachment(5))
    assert node.events["gossip_unsubscribed"] == 1 and not node.drops.counts
    # a message of the next step waits undecoded: garbage shows only if it is ever decoded
    node.on_gossip(KEYS.gossip(1), b"garbage of step 6", step_attachment(6))
    assert not node.drops.counts and len(node.future[6]) == 1
    node.current_state = None
    node.last_step = 5
    state = open_step(node, 6, (3,))  # the graph changed: 1 is cut at step 6
    for sender, key, payload in node.future.pop(6):
        node._deliver(state, sender, key, payload)
    assert node.events["gossip_not_neighbour"] == 1 and not node.drops.counts  # never decoded
    assert node.events["decoded_non_neighbour"] == 0


def test_gossip_without_a_step_or_with_another_step_inside_is_a_counted_drop():
    node, _ = make_node(0)
    state = open_step(node, 5, (1,))
    node.on_gossip(KEYS.gossip(1), gossip_payload(1, 5), None)
    node.on_gossip(KEYS.gossip(1), gossip_payload(1, 5), b"\x01")
    node.on_gossip(KEYS.gossip(1), gossip_payload(1, 4), step_attachment(5))  # lies about its step
    node.on_gossip(KEYS.gossip(1), gossip_payload(2, 5), step_attachment(5))  # another's message
    assert node.drops.counts == {"bad_attachment": 2, "bad_value": 2}
    assert state.waiting_for() == (1,)


def test_a_frame_naming_robots_that_do_not_exist_is_a_counted_drop():
    node, session = make_node(0)
    frame = SensorFrame(
        swarm_id=SWARM,
        step=3,
        time_s=1.5,
        robot_id=0,
        image=np.zeros((4, 4, 3), np.uint8),
        odometry_v_mps=0.0,
        odometry_eta_radps=0.0,
        yaw_rad=0.0,
        neighbours=(1, 17),  # a 6-robot swarm
    )
    node.on_frame(KEYS.frame(0), encode(frame), "PUT")
    assert node.drops.counts == {"id_out_of_range": 1} and node.pending_frames == []
    assert session.subscribed() == set()


def test_a_subscription_storm_keeps_exactly_the_current_neighbours():
    """The graph changes every step for 100 steps: the declarations follow it, nothing piles up."""
    node, session = make_node(2)
    rng = np.random.default_rng(21)
    others = [i for i in range(N_ROBOTS) if i != 2]
    for _ in range(100):
        neighbours = tuple(sorted(rng.choice(others, int(rng.integers(0, 5)), replace=False)))
        node.listen_to(neighbours)
        assert session.subscribed() == {KEYS.gossip(j) for j in neighbours}
        assert session.tokens() == {KEYS.hears(j, 2) for j in neighbours}
        assert set(node.gossip_subs) == set(node.hears_tokens) == set(neighbours)
    assert len(session.declared) <= 2 * (N_ROBOTS - 1)
    assert node.events["subscriptions_changed"] <= 100


@pytest.mark.parametrize("future", [False, True])
def test_a_neighbour_flooding_gossip_is_counted_and_memory_stays_bounded(future):
    node, _ = make_node(0)
    state = open_step(node, 5, (1,))
    step = 6 if future else 5
    payload = gossip_payload(1, step)
    for _ in range(MAX_BUFFERED_MESSAGES + 500):
        node.on_gossip(KEYS.gossip(1), payload, step_attachment(step))
    if future:  # kept undecoded for step 6, at most MAX_BUFFERED_MESSAGES
        assert sum(len(v) for v in node.future.values()) == MAX_BUFFERED_MESSAGES
        assert node.drops.counts["buffer_full"] == 500
    else:  # one message of round 0 taken in, the copies counted by the gossip state
        assert state.drops["duplicate"] == MAX_BUFFERED_MESSAGES + 499
        assert node.future == {}
    far = gossip_payload(1, 50)
    node.on_gossip(KEYS.gossip(1), far, step_attachment(50))
    assert node.drops.counts["far_future_gossip"] == 1
