"""Hand-built valid messages of every kind, shared by tests/test_protocol*.py."""

from __future__ import annotations

import numpy as np

from protocol import (
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    GraphUpdate,
    LinkCommand,
    LinkReply,
    SensorFrame,
    WorldControl,
)

SWARM = "test-swarm"
N_ROBOTS = 4
N_CLASSES = 3


def image(height_px: int = 4, width_px: int = 5) -> np.ndarray:
    return (
        (np.arange(height_px * width_px * 3) % 251).astype(np.uint8).reshape(height_px, width_px, 3)
    )


def frame(**changes) -> SensorFrame:
    fields = dict(
        swarm_id=SWARM,
        step=12,
        time_s=6.0,
        robot_id=1,
        image=image(),
        odometry_v_mps=0.8,
        odometry_eta_radps=-0.1,
        yaw_rad=1.25,
        neighbours=(0, 3),
    )
    return SensorFrame(**{**fields, **changes})


def entry(**changes) -> GossipEntryWire:
    fields = dict(owner=1, hops=0, yaw_rad=0.5, probs=np.array([0.2, 0.3, 0.5]))
    return GossipEntryWire(**{**fields, **changes})


BELIEF = np.array([12.0, -3.0, 1.5, 0.2, 0.2, 0.8, 0.9])  # x, y, cov xx, xy, yx, yy, confidence


def gossip(**changes) -> GossipWire:
    entries = (
        entry(),
        entry(owner=3, hops=2, yaw_rad=-3.0, probs=np.array([1.0, 0.0, 0.0]), belief=BELIEF.copy()),
    )
    fields = dict(swarm_id=SWARM, step=12, round=2, sender=1, done=False, entries=entries)
    return GossipWire(**{**fields, **changes})


def graph(**changes) -> GraphUpdate:
    fields = dict(
        swarm_id=SWARM, step=12, n_robots=N_ROBOTS, edges=((0, 1), (1, 3)), alive=(0, 1, 3)
    )
    return GraphUpdate(**{**fields, **changes})


def estimate(**changes) -> EstimateMsg:
    covariance = np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.01], [0.0, 0.01, 0.02]])
    fields = dict(
        swarm_id=SWARM,
        step=12,
        robot_id=1,
        pose=np.array([10.0, -4.5, 3.0]),
        covariance=covariance,
        fused_probs=np.array([0.1, 0.6, 0.3]),
        fused_owners=(0, 1, 3),
        counters={"gossip_rounds": 3, "drop_malformed": 0, "drop_wrong_swarm": 2},
        own_probs=np.array([0.0, 0.9, 0.1]),
        particles=np.array([[10.0, -4.0, 3.0], [11.0, -5.0, -2.5]]),
        status="lost",
    )
    return EstimateMsg(**{**fields, **changes})


def world_control(**changes) -> WorldControl:
    fields = dict(swarm_id=SWARM, step=99, action="abort", reason="robot 2 stopped reporting")
    return WorldControl(**{**fields, **changes})


def link_command(**changes) -> LinkCommand:
    fields = dict(swarm_id=SWARM, action="cut", pairs=((0, 1), (3, 1)))
    return LinkCommand(**{**fields, **changes})


def link_reply(**changes) -> LinkReply:
    fields = dict(
        swarm_id=SWARM,
        ok=True,
        message="cut 2 links",
        edges=((0, 3), (2, 3)),
        components=((0, 2, 3), (1,)),
        cut_pairs=((0, 1), (1, 3)),
        partition_groups=(),
        applies_from_step=13,
    )
    return LinkReply(**{**fields, **changes})


BUILDERS = {
    "frame": frame,
    "gossip": gossip,
    "graph": graph,
    "estimate": estimate,
    "world_control": world_control,
    "link_command": link_command,
    "link_reply": link_reply,
}


def all_messages() -> list:
    return [build() for build in BUILDERS.values()]
