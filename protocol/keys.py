"""Key-expression layout: the only place that builds or parses a Zenoh key string.

Every key lives under ``swarm/<swarm_id>/`` so two swarms on one network never mix.
``swarm_id`` matches ``[a-z0-9_-]{1,32}``; robot ids are decimal without leading zeros.

| key expression                      | payload (protocol.messages) | publisher -> subscriber    |
|-------------------------------------|-----------------------------|----------------------------|
| ``swarm/<sid>/frame/<robot_id>``    | ``SensorFrame``             | world -> robot ``robot_id`` |
| ``swarm/<sid>/graph``               | ``GraphUpdate``             | world -> recorder, CLI     |
| ``swarm/<sid>/gossip/<sender_id>``  | ``GossipWire``              | robot -> every robot (1)   |
| ``swarm/<sid>/estimate/<robot_id>`` | ``EstimateMsg``             | robot -> world, recorder (2) |
| ``swarm/<sid>/control/world``       | ``WorldControl``            | world -> robots: stop/abort |
| ``swarm/<sid>/control/link``        | query ``LinkCommand`` (3)   | CLI -> world (queryable)   |
| ``swarm/<sid>/alive/agent/<id>``    | liveliness token            | robot process ``id``       |
| ``swarm/<sid>/alive/world``         | liveliness token            | world process              |

(1) receivers keep only their neighbours; (2) the world's step report; (3) reply ``LinkReply``.

Wildcards for subscribers: ``swarm/<sid>/frame/*``, ``swarm/<sid>/gossip/*``,
``swarm/<sid>/estimate/*``, ``swarm/<sid>/alive/agent/*``, ``swarm/<sid>/alive/**``.
Ground truth is never published on the network (the recorder runs inside the world process).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from protocol.errors import ProtocolError
from protocol.ids import check_swarm_id
from protocol.limits import MAX_ROBOTS
from world import checks
from world.checks import CheckError

_ROBOT_ID_PATTERN = re.compile(r"0|[1-9][0-9]{0,2}")
ROOT = "swarm"

#: Topics whose last chunk is a robot id, and topics without one.
ROBOT_TOPICS = ("frame", "gossip", "estimate", "alive/agent")
PLAIN_TOPICS = ("graph", "control/world", "control/link", "alive/world")


def _check_robot_id(robot_id: object) -> int:
    """An int id (numpy ints accepted, bool not) in [0, MAX_ROBOTS) (world.checks.robot_id)."""
    try:
        return checks.robot_id("robot id", robot_id, MAX_ROBOTS)
    except CheckError as error:
        raise ProtocolError.of(error) from None


@dataclass(frozen=True)
class SwarmKeys:
    """All key expressions of one swarm. ``SwarmKeys("demo").frame(3) == "swarm/demo/frame/3"``."""

    swarm_id: str

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.swarm_id}"

    def _robot_key(self, topic: str, robot_id: int) -> str:
        return f"{self.prefix}/{topic}/{_check_robot_id(robot_id)}"

    # concrete keys
    def frame(self, robot_id: int) -> str:
        return self._robot_key("frame", robot_id)

    def gossip(self, sender_id: int) -> str:
        return self._robot_key("gossip", sender_id)

    def estimate(self, robot_id: int) -> str:
        return self._robot_key("estimate", robot_id)

    def alive_agent(self, robot_id: int) -> str:
        return self._robot_key("alive/agent", robot_id)

    def graph(self) -> str:
        return f"{self.prefix}/graph"

    def world_control(self) -> str:
        return f"{self.prefix}/control/world"

    def link_control(self) -> str:
        return f"{self.prefix}/control/link"

    def alive_world(self) -> str:
        return f"{self.prefix}/alive/world"

    # wildcards for subscribers
    def all_frames(self) -> str:
        return f"{self.prefix}/frame/*"

    def all_gossip(self) -> str:
        return f"{self.prefix}/gossip/*"

    def all_estimates(self) -> str:
        return f"{self.prefix}/estimate/*"

    def all_alive_agents(self) -> str:
        return f"{self.prefix}/alive/agent/*"

    def all_alive(self) -> str:
        return f"{self.prefix}/alive/**"

    def everything(self) -> str:
        return f"{self.prefix}/**"

    # parsing
    def parse(self, key: object, n_robots: int | None = None) -> tuple[str, int | None]:
        """Split a concrete key of this swarm into ``(topic, robot_id or None)``.

        Raises ProtocolError: 'wrong_swarm' for another swarm's key, 'malformed' for an unknown
        layout, 'id_out_of_range' for an id outside ``[0, n_robots)`` (when `n_robots` is given).
        """
        if type(key) is not str:
            raise ProtocolError("malformed", f"key must be a str, got {type(key).__name__}")
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != ROOT:
            raise ProtocolError("malformed", f"key {key!r} is not under {ROOT}/<swarm_id>/")
        if parts[1] != self.swarm_id:
            raise ProtocolError("wrong_swarm", f"key {key!r} is not of swarm {self.swarm_id!r}")
        rest = "/".join(parts[2:])
        if rest in PLAIN_TOPICS:
            return rest, None
        topic, _, id_text = rest.rpartition("/")
        if topic not in ROBOT_TOPICS or _ROBOT_ID_PATTERN.fullmatch(id_text) is None:
            raise ProtocolError("malformed", f"key {key!r} does not match the key layout")
        robot_id = int(id_text)
        limit = MAX_ROBOTS if n_robots is None else n_robots
        if not robot_id < limit:
            raise ProtocolError(
                "id_out_of_range", f"key {key!r}: robot id {robot_id} not in [0, {limit})"
            )
        return topic, robot_id

    def robot_id_from_key(self, key: object, topic: str, n_robots: int | None = None) -> int:
        """The robot id in a key of `topic` (one of ROBOT_TOPICS); ProtocolError otherwise."""
        if topic not in ROBOT_TOPICS:
            raise ValueError(f"topic {topic!r} carries no robot id; choose one of {ROBOT_TOPICS}")
        found_topic, robot_id = self.parse(key, n_robots)
        if found_topic != topic or robot_id is None:
            raise ProtocolError("malformed", f"key {key!r} is not a {topic!r} key")
        return robot_id
