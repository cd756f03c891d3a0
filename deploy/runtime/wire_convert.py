"""Conversions between the in-process types (Observation, GossipMessage, Estimate) and wire
messages.

Every conversion is exact (float64 and uint8 arrays pass through unchanged), so a distributed run
computes on the same numbers as the in-process one.
"""

from __future__ import annotations

import numpy as np

from agent.cooperation import BeliefSummary
from agent.gossip import GossipEntry, GossipMessage
from protocol import EstimateMsg, GossipEntryWire, GossipWire, SensorFrame
from world.env import Observation


def frame_from_observation(swarm_id: str, observation: Observation) -> SensorFrame:
    return SensorFrame(
        swarm_id=swarm_id,
        step=int(observation.step),
        time_s=float(observation.time_s),
        robot_id=int(observation.robot_id),
        image=observation.image,
        odometry_v_mps=float(observation.odometry_v_mps),
        odometry_eta_radps=float(observation.odometry_eta_radps),
        yaw_rad=float(observation.yaw_rad),
        neighbours=tuple(int(j) for j in observation.neighbours),
    )


def observation_from_frame(frame: SensorFrame) -> Observation:
    return Observation(
        robot_id=frame.robot_id,
        step=frame.step,
        time_s=frame.time_s,
        image=frame.image,
        odometry_v_mps=frame.odometry_v_mps,
        odometry_eta_radps=frame.odometry_eta_radps,
        yaw_rad=frame.yaw_rad,
        neighbours=tuple(frame.neighbours),
    )


def belief_to_wire(belief: BeliefSummary | None) -> np.ndarray | None:
    """[x, y, cov_xx, cov_xy, cov_yx, cov_yy, confidence] (protocol.validation.belief), or None."""
    if belief is None:
        return None
    return np.concatenate(
        [belief.position_m, np.asarray(belief.covariance_m2).reshape(4), [belief.confidence]]
    )


def belief_from_wire(values: np.ndarray | None) -> BeliefSummary | None:
    if values is None:
        return None
    return BeliefSummary(values[:2], np.asarray(values[2:6]).reshape(2, 2), float(values[6]))


def gossip_to_wire(swarm_id: str, message: GossipMessage) -> GossipWire:
    entries = tuple(
        GossipEntryWire(
            owner=int(e.owner),
            hops=int(e.hops),
            yaw_rad=float(e.yaw_rad),
            probs=np.asarray(e.probs, dtype=np.float64),
            belief=belief_to_wire(e.belief),
        )
        for e in message.entries
    )
    return GossipWire(
        swarm_id=swarm_id,
        step=int(message.step),
        round=int(message.round),
        sender=int(message.sender),
        done=bool(message.done),
        entries=entries,
    )


def gossip_from_wire(wire: GossipWire) -> GossipMessage:
    entries = tuple(
        GossipEntry(e.owner, e.hops, e.yaw_rad, e.probs, belief_from_wire(e.belief))
        for e in wire.entries
    )
    return GossipMessage(
        sender=wire.sender, step=wire.step, round=wire.round, entries=entries, done=wire.done
    )


def estimate_to_wire(
    swarm_id: str, estimate, counters: dict[str, int], particles: np.ndarray | None = None
) -> EstimateMsg:
    """An agent.robot.Estimate (+ counters, + optional particle snapshot) as an EstimateMsg."""
    extra = {}
    if particles is not None:
        extra["particles"] = np.asarray(particles, dtype=np.float64)
    return EstimateMsg(
        swarm_id=swarm_id,
        step=int(estimate.step),
        robot_id=int(estimate.robot_id),
        pose=np.asarray(estimate.pose, dtype=np.float64),
        covariance=np.asarray(estimate.covariance, dtype=np.float64),
        fused_probs=np.asarray(estimate.fused_probs, dtype=np.float64),
        fused_owners=tuple(sorted(int(o) for o in estimate.fused_owners)),
        counters=dict(counters),
        own_probs=np.asarray(estimate.own_probs, dtype=np.float64),
        status=str(estimate.status),
        **extra,
    )
