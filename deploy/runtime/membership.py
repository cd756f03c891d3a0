"""Who is in the distributed swarm, step by step: robots that leave and robots that rejoin.

A robot process whose liveliness token goes away (crash, SIGKILL, reboot, a link dead for longer
than the lease) leaves the world at the end of that step (``SwarmWorld.remove_agent``: no links, no
frames, it stops). When a process with the same id declares its token again, the world readmits
the robot at the end of the step in which the token appeared (``SwarmWorld.readmit_agent``), so its
first frame is the next step's: it catches up with the current step at once and re-localizes from
scratch (a fresh particle filter). The run folder's ``membership.json`` records every gap::

    {"robots": {"2": [{"left_after_step": 99, "token_back_at_step": 104, "readmitted_at_step": 105,
                       "gap_steps": 5}]}, "left": 1, "rejoined": 1}

Nothing here touches zenoh; the world process calls ``token_lost`` / ``token_back`` from its
liveliness handler and ``end_of_step`` once per step.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

MEMBERSHIP_FILE = "membership.json"
ZENOH_DEFAULT_LEASE_S = 10.0
GRACE_LEASES = 3.0


def rejoin_grace_s(lease_s: float | None) -> float:
    """How long a process waits for a peer that vanished to come back (a broken link that zenoh
    re-makes, a restart): three link leases. The world waits this long when every robot is gone;
    a robot this long for the world's liveliness token before it stops."""
    return GRACE_LEASES * (ZENOH_DEFAULT_LEASE_S if lease_s is None else lease_s)


@dataclass
class Gap:
    left_after_step: int | None  # last step the robot was part of (None: before step 0)
    token_back_at_step: int | None = None
    readmitted_at_step: int | None = None  # first step it gets a frame again

    def to_dict(self) -> dict:
        gap = None
        if self.readmitted_at_step is not None:
            gap = (
                self.readmitted_at_step
                - (-1 if self.left_after_step is None else self.left_after_step)
                - 1
            )
        return {
            "left_after_step": self.left_after_step,
            "token_back_at_step": self.token_back_at_step,
            "readmitted_at_step": self.readmitted_at_step,
            "gap_steps": gap,
        }


@dataclass
class Membership:
    """Pending departures and returns, applied to the world at the end of a step."""

    leaving: set[int] = field(default_factory=set)
    returning: set[int] = field(default_factory=set)
    gaps: dict[int, list[Gap]] = field(default_factory=dict)

    def token_lost(self, robot_id: int, step: int | None) -> None:
        self.returning.discard(robot_id)
        self.leaving.add(robot_id)

    def token_back(self, robot_id: int, step: int | None) -> bool:
        """A token of a robot that left (or is leaving) came back; True if it is a return."""
        gaps = self.gaps.get(robot_id, [])
        if robot_id not in self.leaving and not (gaps and gaps[-1].readmitted_at_step is None):
            return False
        self.returning.add(robot_id)
        return True

    def end_of_step(self, world, step: int, log) -> tuple[list[int], list[int]]:
        """Remove the robots that left during ``step`` and readmit those whose token is back
        (their next frame is step ``step + 1``). Returns (removed, readmitted)."""
        removed, readmitted = [], []
        for robot_id in sorted(self.leaving):
            if robot_id in world.agents:
                world.remove_agent(robot_id)
                removed.append(robot_id)
                self.gaps.setdefault(robot_id, []).append(Gap(left_after_step=step))
                log.warning("robot %d removed from the world from step %d on", robot_id, step + 1)
        self.leaving.clear()
        for robot_id in sorted(self.returning):
            if robot_id not in world.agents:
                world.readmit_agent(robot_id)
                readmitted.append(robot_id)
                gap = self.gaps.setdefault(robot_id, [Gap(left_after_step=None)])[-1]
                gap.token_back_at_step, gap.readmitted_at_step = step, step + 1
                log.warning(
                    "robot %d readmitted: back in the world from step %d on", robot_id, step + 1
                )
        self.returning.clear()
        return removed, readmitted

    def is_waiting_to_return(self, robot_id: int) -> bool:
        return robot_id in self.returning

    def to_dict(self) -> dict:
        return {
            "robots": {
                str(i): [g.to_dict() for g in gaps] for i, gaps in sorted(self.gaps.items())
            },
            "left": sum(len(g) for g in self.gaps.values()),
            "rejoined": sum(
                1 for gaps in self.gaps.values() for g in gaps if g.readmitted_at_step is not None
            ),
        }

    def write(self, out_dir: Path) -> Path:
        path = Path(out_dir) / MEMBERSHIP_FILE
        path.write_text(
            json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n", encoding="utf-8"
        )
        return path
