"""Helper process for tests/test_zenoh_config.py: one zenoh session per process.

    python tests/zenoh_gossip_peer.py sub ENDPOINT SWARM_ID TIMEOUT_S
        listen on ENDPOINT, print READY, print the first GossipWire received (JSON), exit 0.
    python tests/zenoh_gossip_peer.py pub ENDPOINT SWARM_ID TIMEOUT_S
        connect to ENDPOINT, publish a fixed GossipWire until the subscriber has come and gone,
        exit 0.
Both exit 1 after TIMEOUT_S without success.
"""

from __future__ import annotations

import json
import queue
import sys
import time

import numpy as np
import zenoh

from protocol import GossipEntryWire, GossipWire, Limits, SwarmKeys, decode, encode
from protocol.zenoh_config import make_zenoh_config


def sample_message(swarm_id: str) -> GossipWire:
    entries = (
        GossipEntryWire(owner=2, hops=0, yaw_rad=0.25, probs=np.array([0.5, 0.25, 0.25])),
        GossipEntryWire(owner=0, hops=1, yaw_rad=-3.0, probs=np.array([0.0, 0.0, 1.0])),
    )
    return GossipWire(swarm_id=swarm_id, step=7, round=1, sender=2, done=False, entries=entries)


def subscribe(endpoint: str, swarm_id: str, timeout_s: float) -> int:
    keys = SwarmKeys(swarm_id)
    inbox: queue.Queue = queue.Queue()
    # the callback runs on a zenoh thread: only hand the bytes over
    with (
        zenoh.open(make_zenoh_config(listen=[endpoint], lease_s=1.0)) as session,
        session.declare_subscriber(
            keys.all_gossip(), lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes()))
        ),
    ):
        print("READY", flush=True)
        try:
            key, payload = inbox.get(timeout=timeout_s)
        except queue.Empty:
            return 1
    msg = decode(GossipWire, payload, Limits(swarm_id=swarm_id, n_robots=3, n_classes=3))
    sender = keys.robot_id_from_key(key, "gossip", n_robots=3)
    print(
        json.dumps(
            {
                "key_sender": sender,
                "step": msg.step,
                "round": msg.round,
                "sender": msg.sender,
                "done": msg.done,
                "entries": [[e.owner, e.hops, e.yaw_rad, e.probs.tolist()] for e in msg.entries],
            }
        ),
        flush=True,
    )
    return 0


def publish(endpoint: str, swarm_id: str, timeout_s: float) -> int:
    keys = SwarmKeys(swarm_id)
    message = sample_message(swarm_id)
    payload = encode(message)
    deadline = time.monotonic() + timeout_s
    seen_subscriber = False
    with (
        zenoh.open(make_zenoh_config(connect=[endpoint], lease_s=1.0)) as session,
        session.declare_publisher(
            keys.gossip(message.sender), congestion_control=zenoh.CongestionControl.BLOCK
        ) as publisher,
    ):
        while time.monotonic() < deadline:
            matching = publisher.matching_status.matching
            if matching:
                seen_subscriber = True
                publisher.put(payload)
            elif seen_subscriber:
                return 0  # the subscriber got a message and left
            time.sleep(0.05)
    return 1


if __name__ == "__main__":
    role, endpoint_arg, swarm_arg, timeout_arg = sys.argv[1:5]
    run = {"sub": subscribe, "pub": publish}[role]
    sys.exit(run(endpoint_arg, swarm_arg, float(timeout_arg)))
