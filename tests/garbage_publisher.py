"""Helper process for tests/test_agent_robustness.py: publish garbage on a swarm's keys.

    python tests/garbage_publisher.py ENDPOINT SWARM_ID TARGET_ROBOT DURATION_S SEED

Connects (peer) to ENDPOINT and, every 20 ms for DURATION_S, publishes on TARGET_ROBOT's frame key
and on the gossip keys of robots 0, TARGET_ROBOT + 1 and 99: random bytes, a valid message of
the wrong kind, a valid message of another swarm and a stale frame (step 1); gossip samples every
other time without an attachment, else with the step after the target's latest estimate attached
(so that a neighbour's key reaches the decoder; gossip/99 reaches nobody: no robot listens to it).
Meanwhile it listens to
TARGET_ROBOT's estimates; after the garbage it waits for one more estimate and prints ``SENT <n>``
and ``COUNTERS <json>`` (that estimate's counters), then exits 0 (1 if no estimate came).
"""

from __future__ import annotations

import json
import queue
import sys
import time

import numpy as np
import zenoh

from protocol import (
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    SensorFrame,
    SwarmKeys,
    decode,
    encode,
    step_attachment,
)
from protocol.zenoh_config import make_zenoh_config


def garbage_payloads(swarm_id: str, rng: np.random.Generator) -> list[bytes]:
    other = SensorFrame(
        swarm_id="someone-else",
        step=1,
        time_s=0.5,
        robot_id=1,
        image=np.zeros((4, 4, 3), np.uint8),
        odometry_v_mps=0.0,
        odometry_eta_radps=0.0,
        yaw_rad=0.0,
        neighbours=(),
    )
    gossip = GossipWire(
        swarm_id=swarm_id,
        step=10**6,
        round=0,
        sender=0,
        done=False,
        entries=(GossipEntryWire(owner=0, hops=0, yaw_rad=0.0, probs=np.array([1.0])),),
    )
    stale = SensorFrame(
        swarm_id=swarm_id,
        step=1,
        time_s=0.5,
        robot_id=1,
        image=np.zeros((4, 4, 3), np.uint8),
        odometry_v_mps=0.0,
        odometry_eta_radps=0.0,
        yaw_rad=0.0,
        neighbours=(),
    )
    return [
        rng.bytes(int(rng.integers(0, 300))),
        encode(other),
        encode(gossip),
        b"\x81\xa6schema\x07",
        encode(stale),
    ]


def main(endpoint: str, swarm_id: str, target: int, duration_s: float, seed: int) -> int:
    keys = SwarmKeys(swarm_id)
    rng = np.random.default_rng(seed)
    sent = 0
    estimates: queue.Queue = queue.Queue()
    with zenoh.open(make_zenoh_config("peer", connect=[endpoint])) as session:
        subscriber = session.declare_subscriber(
            keys.estimate(target), lambda sample: estimates.put(sample.payload.to_bytes())
        )
        time.sleep(0.5)  # let gossip scouting connect us to the agents
        frame_key = keys.frame(target)
        targets = [frame_key, keys.gossip(0), keys.gossip(target + 1), keys.gossip(99)]
        deadline = time.monotonic() + duration_s
        latest_step = 0
        while time.monotonic() < deadline:
            while not estimates.empty():
                latest_step = max(latest_step, decode(EstimateMsg, estimates.get()).step)
            for key in targets:
                for payload in garbage_payloads(swarm_id, rng):
                    attached = key != frame_key and sent % 2 == 0
                    session.put(
                        key,
                        payload,
                        attachment=step_attachment(latest_step + 1) if attached else None,
                    )
                    sent += 1
            time.sleep(0.02)
        print(f"SENT {sent}", flush=True)
        while not estimates.empty():
            estimates.get()
        try:
            last = decode(EstimateMsg, estimates.get(timeout=20.0))
        except queue.Empty:
            return 1
        finally:
            subscriber.undeclare()
    print("COUNTERS " + json.dumps(dict(last.counters), sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":
    endpoint_arg, swarm_arg, target_arg, duration_arg, seed_arg = sys.argv[1:6]
    sys.exit(main(endpoint_arg, swarm_arg, int(target_arg), float(duration_arg), int(seed_arg)))
