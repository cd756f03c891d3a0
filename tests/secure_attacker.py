"""Helper process for tests/test_secure.py: attack a running secure swarm.

    python tests/secure_attacker.py as-robot CERT_DIR ENDPOINT SWARM_ID VICTIM N_CLASSES TIMEOUT_S
    python tests/secure_attacker.py plain ENDPOINT SWARM_ID TIMEOUT_S
    python tests/secure_attacker.py foreign-ca CERT_DIR ENDPOINT SWARM_ID TIMEOUT_S

``as-robot``: a peer with robot 1's certificate (CN robot-1) that, until the world sends its
control message (or TIMEOUT_S), subscribes to robot VICTIM's frames (and its own, to show it is
connected and accepted), and every 50 ms publishes gossip and estimates as robot VICTIM, frames for
robot 0 and a world ``abort``; it also sends link-control partition queries. Prints one JSON line:
``{"own_frames", "victim_frames", "link_replies", "sent", "world_control"}``.
``plain``: a plain tcp/ client subscribed to ``swarm/<sid>/**``; ``foreign-ca``: a client whose
certificate CERT_DIR comes from another CA. Both print ``{"connected": bool, "samples": n}``.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import zenoh

from deploy.runtime.certs import load_identity
from protocol import (
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    LinkCommand,
    SensorFrame,
    SwarmKeys,
    WorldControl,
    decode,
    encode,
)
from protocol.zenoh_config import make_zenoh_config


def forged(swarm_id: str, step: int, victim: int, n_classes: int) -> list[tuple[str, bytes]]:
    keys = SwarmKeys(swarm_id)
    probs = np.full(n_classes, 1e-3)
    probs[(step * 7) % n_classes] = 1.0
    probs /= probs.sum()
    out = []
    for round_ in range(3):
        for at in (step, step + 1, step + 2):
            wire = GossipWire(
                swarm_id=swarm_id,
                step=at,
                round=round_,
                sender=victim,
                done=False,
                entries=(GossipEntryWire(owner=victim, hops=0, yaw_rad=0.3, probs=probs),),
            )
            out.append((keys.gossip(victim), encode(wire)))
    estimate = EstimateMsg(
        swarm_id=swarm_id,
        step=step,
        robot_id=victim,
        pose=np.array([1.0, 2.0, 0.0]),
        covariance=np.eye(3),
        fused_probs=probs,
        fused_owners=(victim,),
        counters={},
        own_probs=probs,
        particles=None,
    )
    frame = SensorFrame(
        swarm_id=swarm_id,
        step=step + 1,
        time_s=0.5 * (step + 1),
        robot_id=0,
        image=np.zeros((8, 8, 3), np.uint8),
        odometry_v_mps=5.0,
        odometry_eta_radps=1.0,
        yaw_rad=0.0,
        neighbours=(),
    )
    out += [
        (keys.estimate(victim), encode(estimate)),
        (keys.frame(0), encode(frame)),
        (
            keys.world_control(),
            encode(WorldControl(swarm_id=swarm_id, step=step, action="abort", reason="forged")),
        ),
    ]
    return out


def as_robot(
    cert_dir: str, endpoint: str, swarm_id: str, victim: int, n_classes: int, timeout_s: float
) -> int:
    keys = SwarmKeys(swarm_id)
    # "-": no TLS
    profile = None if cert_dir == "-" else load_identity(cert_dir, "robot-1", swarm_id).profile()
    seen = {"own_frames": 0, "victim_frames": 0, "step": 0, "world_control": 0}

    def on_own(sample):
        seen["own_frames"] += 1
        seen["step"] = decode(SensorFrame, sample.payload.to_bytes()).step

    def on_victim(sample):  # our own forged frames (robot 0's) come back through frame/*
        if decode(SensorFrame, sample.payload.to_bytes()).robot_id == victim:
            seen["victim_frames"] += 1

    def on_control(sample):  # our own forged abort comes back locally
        if decode(WorldControl, sample.payload.to_bytes()).reason != "forged":
            seen["world_control"] += 1

    sent = replies = 0
    with zenoh.open(make_zenoh_config("peer", connect=[endpoint], secure=profile)) as session:
        entities = [
            session.declare_subscriber(keys.frame(1), on_own),
            session.declare_subscriber(keys.frame(victim), on_victim),
            session.declare_subscriber(keys.all_frames(), on_victim),
            session.declare_subscriber(keys.world_control(), on_control),
        ]
        print("READY", flush=True)
        deadline = time.monotonic() + timeout_s
        last_query = 0.0
        while time.monotonic() < deadline and not seen["world_control"]:
            for key, payload in forged(swarm_id, seen["step"], victim, n_classes):
                session.put(key, payload)
                sent += 1
            if time.monotonic() - last_query > 2.0:
                last_query = time.monotonic()
                command = LinkCommand(swarm_id=swarm_id, action="partition", groups=((0,),))
                for _reply in session.get(
                    keys.link_control(), payload=encode(command), timeout=0.5
                ):
                    replies += 1
            time.sleep(0.05)
        for entity in entities:
            entity.undeclare()
    print(
        json.dumps(
            {
                "own_frames": seen["own_frames"],
                "victim_frames": seen["victim_frames"],
                "link_replies": replies,
                "sent": sent,
                "world_control": seen["world_control"],
            }
        ),
        flush=True,
    )
    return 0


def outsider(endpoint: str, swarm_id: str, timeout_s: float, profile=None) -> int:
    samples = [0]
    try:
        session = zenoh.open(make_zenoh_config("client", connect=[endpoint], secure=profile))
    except zenoh.ZError:
        print(json.dumps({"connected": False, "samples": 0}), flush=True)
        return 0
    with session:
        subscriber = session.declare_subscriber(
            SwarmKeys(swarm_id).everything(), lambda sample: samples.__setitem__(0, samples[0] + 1)
        )
        time.sleep(timeout_s)
        subscriber.undeclare()
    print(json.dumps({"connected": True, "samples": samples[0]}), flush=True)
    return 0


def main(argv: list[str]) -> int:
    mode = argv[0]
    if mode == "as-robot":
        cert_dir, endpoint, swarm_id, victim, n_classes, timeout_s = argv[1:7]
        return as_robot(cert_dir, endpoint, swarm_id, int(victim), int(n_classes), float(timeout_s))
    if mode == "plain":
        endpoint, swarm_id, timeout_s = argv[1:4]
        return outsider(endpoint, swarm_id, float(timeout_s))
    if mode == "foreign-ca":
        cert_dir, endpoint, swarm_id, timeout_s = argv[1:5]
        return outsider(
            endpoint, swarm_id, float(timeout_s), load_identity(cert_dir, "robot-1").profile()
        )
    raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
