"""Link events as typed on the `swarm link` command line, checked by the same parser as scenario
files.

``swarm link partition 0,1,2 3,4`` and a scenario's ``[[event]] action = "partition", groups = [[0,
1, 2], [3, 4]]`` are the same event: the command-line words become the scenario table (``pair`` /
``groups``) and go through ``world.link_events.parse_link_events``, so both accept and reject
exactly the same things. ``link_command`` turns a checked event into the wire ``LinkCommand`` the
world's queryable applies.
"""

from __future__ import annotations

import re

from protocol import LinkCommand
from protocol.limits import MAX_ROBOTS, MAX_STEP
from world.link_events import LINK_ACTIONS, LinkEvent, LinkEventError, parse_link_events

#: What `swarm link` can send: the scenario actions plus `list` (reads the link state, changes
# nothing).
CLI_ACTIONS = (*LINK_ACTIONS, "list")

_ROBOT_ID = re.compile(r"[0-9]+")
_SOURCE = "swarm link"


class LinkSyntaxError(ValueError):
    """Command-line words that do not make a link event (one line that says why)."""


def parse_robot_id(text: str, what: str = "robot id") -> int:
    """A robot id typed as a non-negative decimal integer."""
    word = text.strip()
    if _ROBOT_ID.fullmatch(word) is None:
        raise LinkSyntaxError(f"{what} must be a non-negative integer, got {text!r}")
    robot_id = int(word)
    if robot_id >= MAX_ROBOTS:
        raise LinkSyntaxError(f"{what} {robot_id} is too large (robot ids are below {MAX_ROBOTS})")
    return robot_id


def parse_group(text: str, index: int) -> list[int]:
    """One partition group typed as comma-separated robot ids, e.g. ``0,1,2``."""
    words = text.split(",")
    if not text.strip() or any(not w.strip() for w in words):
        raise LinkSyntaxError(
            f"partition group {index + 1} {text!r} must be comma-separated robot ids like 0,1,2"
        )
    return [parse_robot_id(w, f"partition group {index + 1}: robot id") for w in words]


def event_table(action: str, words: list[str]) -> dict:
    """The scenario-file table (without ``step``) of ``swarm link ACTION WORDS...``."""
    if action not in LINK_ACTIONS:
        raise LinkSyntaxError(f"action must be one of {', '.join(LINK_ACTIONS)}, got {action!r}")
    if action in ("cut", "restore"):
        if len(words) != 2:
            raise LinkSyntaxError(f"{action} needs two robot ids I J, got {len(words)} argument(s)")
        return {
            "action": action,
            "pair": [parse_robot_id(words[0], "I"), parse_robot_id(words[1], "J")],
        }
    if action == "partition":
        if not words:
            raise LinkSyntaxError("partition needs at least one group, e.g. `partition 0,1,2 3,4`")
        return {"action": action, "groups": [parse_group(w, g) for g, w in enumerate(words)]}
    if words:
        raise LinkSyntaxError(f"{action} takes no arguments, got {' '.join(words)!r}")
    return {"action": action}


def check_event_table(table: dict, step: int = 1) -> LinkEvent:
    """Validate one table with the scenario parser (robot ids up to the wire cap; the world checks
    its n)."""
    try:
        (event,) = parse_link_events([{"step": step, **table}], _SOURCE, MAX_ROBOTS, MAX_STEP)
    except LinkEventError as error:
        raise LinkSyntaxError(str(error).removeprefix(f"{_SOURCE}: event 0: ")) from None
    return event


def parse_cli_event(action: str, words: list[str]) -> LinkEvent:
    """``swarm link ACTION WORDS...`` -> a checked LinkEvent (its ``step`` is a placeholder:
    "now")."""
    return check_event_table(event_table(action, words))


def link_command(event: LinkEvent, swarm_id: str, at_step: int | None = None) -> LinkCommand:
    """The wire command of a checked event, applying from ``at_step`` (None: the world's next step).

    A partition may list one group only (as a scenario may): the world puts the rest in one more
    group.
    """
    if event.action in ("cut", "restore"):
        return LinkCommand(
            swarm_id=swarm_id, action=event.action, pairs=(event.pair,), at_step=at_step
        )
    if event.action == "partition":
        return LinkCommand(
            swarm_id=swarm_id,
            action="partition",
            groups=tuple(tuple(g) for g in event.groups),
            at_step=at_step,
        )
    return LinkCommand(swarm_id=swarm_id, action=event.action, at_step=at_step)


def events_of_command(command: LinkCommand, step: int) -> list[LinkEvent]:
    """The scenario events (applied at ``step``) a changing LinkCommand stands for: one per pair."""
    if command.action in ("cut", "restore"):
        return [LinkEvent(step, command.action, pair=(int(i), int(j))) for i, j in command.pairs]
    if command.action == "partition":
        return [
            LinkEvent(
                step, "partition", groups=tuple(tuple(int(r) for r in g) for g in command.groups)
            )
        ]
    if command.action == "heal":
        return [LinkEvent(step, "heal")]
    raise ValueError(f"link command {command.action!r} changes no link")


def list_command(swarm_id: str) -> LinkCommand:
    """The read-only `list` command."""
    return LinkCommand(swarm_id=swarm_id, action="list")
