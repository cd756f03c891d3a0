"""Gossip of probability vectors within one time step k (section 3.2, message S_i^j of eq (3)).

Synchronous rounds b = 0, 1, 2, ...  In round 0 a robot sends its own entry (hops 0). In round b it
sends the entries it learned in round b-1; the receiver adds 1 to `hops`, so the counter of eq (3)
"increased every time the message is rebounded" ends up as r_i^h, the shortest-path length between
i and h in G(k).

Why hops are BFS distances and why a quiet round means the component is known (induction on b):
  Claim: the entries robot i learns in round b are exactly the robots at distance b+1 from i, and
  each is stored with hops = b+1.  In round b every neighbour j sends the robots it learned in round
  b-1, i.e. (hypothesis) the robots at distance exactly b from j (round 0: j itself, distance 0).
  Such a robot h has d(i,h) <= b+1, and it is new to i only if d(i,h) > b, because after round b-1
  i knows exactly the ball of radius b.  Conversely every h with d(i,h) = b+1 has a neighbour j of i
  on a shortest path with d(j,h) = b, so h arrives in round b.  Hence new(b) = {h : d(i,h) = b+1}.
  Termination: if round b brings nothing new there is no robot at distance b+1, hence none farther
  (any shortest path to a robot at distance d > b+1 passes one at distance b+1).  So i knows its
  whole connected component, and its own next message would be empty; it sends one final message
  with done=True (neighbours stop waiting for it) and is done.  Neighbours never needed more from i:
  what j could learn through i lies at distance <= b+1 from i, which i has already relayed.

`mark_neighbour_silent(j)` handles the distributed timeout case: j is then treated as done (the
distance guarantee holds for the robots reachable without j).

A robot that knows the swarm's size n (``swarm_size``; the robots are ids 0 .. n - 1) and has
learned every robot in round b knows its component is the whole swarm: it relays what it learned in
round b in one last message (done=True with its entries) instead of a quiet round and an empty
final message, so it sends ecc(i) + 1 messages instead of ecc(i) + 2; it learns nothing more, and
what its neighbours need from it is in that message. A robot cut off from some of the swarm ends
with the quiet round as above.

A horizon H (``max_hops``, beyond the paper, whose every robot hears the whole swarm): the claim
above holds for b < H, so after round H - 1 a robot knows exactly the robots within H hops, and what
it would send in round H would reach its neighbours at H + 1 hops. So its message of round H - 1
(the robots at H - 1 hops) is its last: it carries done=True with its entries, the robot still takes
in that round's messages and is done when it closes the round. A robot's gossip is then at most H
messages, and the entries it receives come from its H-hop ball, whatever the size of the swarm;
H >= the component's diameter changes nothing but the number of rounds. An entry arriving beyond
the horizon (from a neighbour with a wider one) is ignored like an entry already known.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from agent.cooperation import BeliefSummary, check_belief
from agent.validation import (
    InvalidInput,
    check_index,
    check_probability_vector,
    check_robot_id,
    check_yaw,
)


@dataclass(frozen=True, eq=False)
class GossipEntry:
    """Content of S_i^j, eq (3): p(z_i|O^i), r_i^j (hops), phi_i (yaw), owner i.

    ``belief`` (fusion mode "coop", beyond eq 3): the owner's BeliefSummary (agent/cooperation.py),
    or None.
    """

    owner: int
    hops: int
    yaw_rad: float
    probs: np.ndarray
    belief: BeliefSummary | None = None

    def __post_init__(self) -> None:
        probs = np.array(self.probs, dtype=np.float64)
        probs.setflags(write=False)
        object.__setattr__(self, "probs", probs)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GossipEntry):
            return NotImplemented
        return (
            self.owner == other.owner
            and self.hops == other.hops
            and self.yaw_rad == other.yaw_rad
            and np.array_equal(self.probs, other.probs)
            and self.belief == other.belief
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class GossipMessage:
    """What one robot broadcasts in one gossip round of one time step."""

    sender: int
    step: int
    round: int
    entries: tuple[GossipEntry, ...]
    done: bool = False


def check_gossip_limits(robot_id: int, max_hops: int | None, swarm_size: int | None) -> None:
    """ValueError unless the horizon and the swarm's size are each None or an integer >= 1 and
    `robot_id` is one of the swarm's ids 0 .. swarm_size - 1 (GossipState's arguments)."""
    for name, value in (("max_hops", max_hops), ("swarm_size", swarm_size)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise ValueError(f"{name} must be an integer >= 1 or None, got {value!r}")
    if swarm_size is not None and robot_id >= swarm_size:
        raise ValueError(f"robot {robot_id} is not in a swarm of {swarm_size}")


class GossipState:
    """Gossip state machine of one robot for one time step (no transport, no clock)."""

    def __init__(
        self,
        robot_id: int,
        step: int,
        own_probs,
        own_yaw_rad: float,
        neighbours,
        own_belief: BeliefSummary | None = None,
        map_bounds: tuple[float, float, float, float] | None = None,
        max_hops: int | None = None,
        swarm_size: int | None = None,
    ) -> None:
        """`map_bounds` (xmin, ymin, xmax, ymax) [m]: a received belief summary off the map is
        dropped ('bad_belief'). `max_hops`: the horizon H (module docstring); None = the whole
        component, as in the paper. `swarm_size`: n, the robots being ids 0 .. n - 1 (module
        docstring: a robot that knows all of them stops a round earlier); None = unknown."""
        self.robot_id = check_robot_id(robot_id, name="robot_id")
        check_gossip_limits(self.robot_id, max_hops, swarm_size)
        self.max_hops = max_hops
        # the robots not known yet (None: the swarm's size is not known)
        self._unknown: set[int] | None = (
            None if swarm_size is None else set(range(swarm_size)) - {self.robot_id}
        )
        self.map_bounds = map_bounds
        self.step = int(step)
        own = GossipEntry(
            self.robot_id,
            0,
            check_yaw(own_yaw_rad, name="own_yaw_rad"),
            check_probability_vector(own_probs, name="own_probs"),
            None if own_belief is None else check_belief(own_belief, name="own belief"),
        )
        neighbour_ids = {check_robot_id(j, name="neighbour id") for j in neighbours}
        if self.robot_id in neighbour_ids:
            raise ValueError(f"robot {self.robot_id}: its own id is in its neighbour list")
        self.own_entry = own
        self.neighbours: tuple[int, ...] = tuple(sorted(neighbour_ids))
        self.round = 0
        self.drops: Counter[str] = Counter()
        self._known: dict[int, GossipEntry] = {self.robot_id: own}
        self._to_send: tuple[GossipEntry, ...] = (own,)  # learned in the previous round
        self._learned_this_round: list[GossipEntry] = []
        self._received_this_round: set[int] = set()
        self._done_neighbours: set[int] = set()
        self._pending: dict[int, list[GossipMessage]] = {}  # early messages by round
        self._finishing = False  # next message is the final one
        # next message is the last, with its entries: every robot of the swarm known
        self._complete = self._unknown is not None and not self._unknown
        self._sent_round: int | None = None
        self._sent_message: GossipMessage | None = None
        self.done = False

    # ---- sending -------------------------------------------------------------------------
    def outgoing(self) -> GossipMessage:
        """The message of the current round (idempotent within a round). The final one sets done."""
        if self.done and self._sent_message is not None and self._sent_message.done:
            return self._sent_message
        if self._sent_round != self.round:
            # the last round with entries (the horizon's, or the swarm all known): done with its
            # entries; the robot closes the round, then is done
            last = self._complete or (self.max_hops is not None and self.round + 1 >= self.max_hops)
            entries = () if self._finishing else self._to_send
            self._sent_message = GossipMessage(
                self.robot_id, self.step, self.round, entries, self._finishing or last
            )
            self._sent_round = self.round
            if self._finishing:
                self.done = True
        assert self._sent_message is not None
        return self._sent_message

    # ---- receiving -----------------------------------------------------------------------
    def receive(self, message: GossipMessage) -> str | None:
        """Take in a neighbour's message; returns None if accepted (or buffered), else a drop
        reason."""
        reason = self._drop_reason(message)
        if reason is not None:
            self.drops[reason] += 1
            return reason
        if message.round > self.round:
            self._pending.setdefault(message.round, []).append(message)
            return None
        self._accept(message)
        return None

    def knows(self, owner: int) -> bool:
        """An entry of robot `owner` is known already: one received from now on is ignored (it
        comes at no fewer hops), so a transport need not convert it."""
        return owner in self._known

    def _drop_reason(self, message: GossipMessage) -> str | None:
        if not isinstance(message, GossipMessage):
            return "not_a_message"
        if message.step != self.step:
            return "wrong_step"
        if message.sender not in self.neighbours:
            return "not_neighbour"
        if self.done:
            return "receiver_done"
        if message.sender in self._done_neighbours:
            return "sender_done"
        if message.round < self.round:
            return "stale_round"
        if message.round == self.round and message.sender in self._received_this_round:
            return "duplicate"
        if message.round > self.round and any(
            m.sender == message.sender for m in self._pending.get(message.round, ())
        ):
            return "duplicate"
        return None

    def _accept(self, message: GossipMessage) -> None:
        self._received_this_round.add(message.sender)
        if message.done:
            self._done_neighbours.add(message.sender)
        for entry in message.entries:
            try:
                owner = check_robot_id(getattr(entry, "owner", None), name="entry owner")
                if owner in self._known:
                    continue  # already known at no more hops: not used, so not checked further
                hops = check_index(entry.hops, name=f"hops of robot {owner}", reason="bad_hops") + 1
                if self.max_hops is not None and hops > self.max_hops:
                    continue  # beyond the horizon: not used, so not checked further
                belief = getattr(entry, "belief", None)
                # stored as relayed: one more hop
                stored = GossipEntry(
                    owner,
                    hops,
                    check_yaw(entry.yaw_rad, name="entry yaw_rad"),
                    check_probability_vector(
                        entry.probs,
                        name=f"entry of robot {entry.owner}",
                        expected_length=self.own_entry.probs.size,
                    ),
                    None
                    if belief is None
                    else check_belief(belief, self.map_bounds, name=f"belief of {entry.owner}"),
                )
            except (InvalidInput, AttributeError, TypeError) as error:
                self.drops[getattr(error, "reason", "bad_entry")] += 1
                continue
            self._known[owner] = stored
            self._learned_this_round.append(stored)
            if self._unknown is not None:
                self._unknown.discard(owner)

    # ---- rounds --------------------------------------------------------------------------
    def waiting_for(self) -> tuple[int, ...]:
        """Neighbours whose message of the current round has not arrived and that are not done."""
        return tuple(
            j
            for j in self.neighbours
            if j not in self._received_this_round and j not in self._done_neighbours
        )

    def round_complete(self) -> bool:
        return not self.done and not self.waiting_for()

    def mark_neighbour_silent(self, neighbour: int) -> None:
        """Distributed timeout: stop waiting for `neighbour` (treated as done)."""
        if neighbour not in self.neighbours:
            raise ValueError(f"robot {self.robot_id}: {neighbour} is not a neighbour")
        self._done_neighbours.add(neighbour)
        self.drops["silent_neighbour"] += 1

    def advance(self) -> None:
        """Close the current round (must be complete and sent) and open the next one."""
        if self.done:
            raise RuntimeError(f"robot {self.robot_id}: gossip already done")
        if self._sent_round != self.round:
            raise RuntimeError(f"robot {self.robot_id}: round {self.round} advanced before sending")
        if not self.round_complete():
            raise RuntimeError(
                f"robot {self.robot_id}: round {self.round} still waiting for {self.waiting_for()}"
            )
        assert self._sent_message is not None
        if self._sent_message.done:
            self.done = True  # the last round with entries (outgoing): nothing more to send
            return
        if not self._learned_this_round:
            self._finishing = True  # quiet round: whole component known
        elif self._unknown is not None and not self._unknown:
            self._complete = True  # before the early messages below: theirs are next round's
        self._to_send = tuple(self._learned_this_round)
        self._learned_this_round = []
        self._received_this_round = set()
        self.round += 1
        for message in self._pending.pop(self.round, []):
            if message.sender not in self._done_neighbours:
                self._accept(message)

    def known_entries(self) -> tuple[GossipEntry, ...]:
        """All entries known (own included, hops 0), in canonical (hops, owner) order."""
        return tuple(sorted(self._known.values(), key=lambda e: (e.hops, e.owner)))


def run_lockstep_gossip(states: dict[int, GossipState], max_rounds: int | None = None) -> int:
    """In-process driver: deliver every round's messages along the senders' neighbour lists.

    A message that cannot arrive in lockstep (the sender is missing, done, or does not list the
    receiver) is handled as the distributed timeout: the receiver marks that neighbour silent.
    Returns the number of rounds used (rounds in which at least one robot sent).
    """
    limit = max_rounds if max_rounds is not None else len(states) + 2
    rounds = 0
    while any(not state.done for state in states.values()):
        if rounds >= limit:
            raise RuntimeError(f"gossip did not terminate within {limit} rounds")
        active = [state for state in states.values() if not state.done]
        messages = [state.outgoing() for state in active]
        for message in messages:
            for receiver_id in states[message.sender].neighbours:
                receiver = states.get(receiver_id)
                if receiver is not None and not receiver.done:
                    receiver.receive(message)
        for state in active:
            if state.done:
                continue
            for neighbour in state.waiting_for():
                state.mark_neighbour_silent(neighbour)
            state.advance()
        rounds += 1
    return rounds
