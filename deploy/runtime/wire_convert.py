"""Conversions between the in-process types (Observation, GossipMessage, Estimate) and wire
messages.

Every conversion is exact (float64 and uint8 arrays pass through unchanged), so a distributed run
computes on the same numbers as the in-process one. Fields are matched by name (the wire messages
use the in-process names), so only what differs is written here: the swarm id, the counters and
particle snapshot an estimate travels with, and the belief summary's wire form.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from agent.cooperation import BeliefSummary
from agent.gossip import GossipEntry, GossipMessage
from protocol import EstimateMsg, GossipEntryWire, GossipWire, SensorFrame
from world.env import Observation


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def _convert(cls: type, source: object, **given: object):
    """A `cls` whose fields are `given` or else read from the same-named attributes of `source`:
    the field lists are those of the declarations (a new field needs no edit here)."""
    values = {name: getattr(source, name) for name in _field_names(cls) if name not in given}
    return cls(**values, **given)


def frame_from_observation(swarm_id: str, observation: Observation) -> SensorFrame:
    return _convert(SensorFrame, observation, swarm_id=swarm_id)


def observation_from_frame(frame: SensorFrame) -> Observation:
    return _convert(Observation, frame)


def belief_to_wire(belief: BeliefSummary | None) -> np.ndarray | None:
    """[x, y, cov_xx, cov_xy, cov_yx, cov_yy, confidence] (protocol.fields.Belief), or None."""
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
        _convert(GossipEntryWire, e, belief=belief_to_wire(e.belief)) for e in message.entries
    )
    return _convert(GossipWire, message, swarm_id=swarm_id, entries=entries)


def gossip_from_wire(wire: GossipWire) -> GossipMessage:
    """The in-process message (an agent decodes it without the entries it knows already:
    protocol.decode's `skip`)."""
    entries = tuple(
        _convert(GossipEntry, e, belief=belief_from_wire(e.belief)) for e in wire.entries
    )
    return _convert(GossipMessage, wire, entries=entries)


def estimate_to_wire(
    swarm_id: str, estimate, counters: dict[str, int], particles: np.ndarray | None = None
) -> EstimateMsg:
    """An agent.robot.Estimate (+ counters, + optional particle snapshot) as an EstimateMsg."""
    return _convert(
        EstimateMsg, estimate, swarm_id=swarm_id, counters=dict(counters), particles=particles
    )
