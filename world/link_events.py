"""Scheduled link events (cut / restore / partition / heal) and their checked parser.

A ``LinkEvent`` applies to a world's ``LinkOverrides`` (world.comm_graph) from the next world step,
so an event has step >= 1. ``parse_link_events`` checks the ``[[event]]`` tables of a scenario
file (or one table typed on the ``swarm link`` command line) into LinkEvents; reading the file
itself is the caller's (deploy.config.load_scenario).
"""

from __future__ import annotations

from dataclasses import dataclass

LINK_ACTIONS = ("cut", "restore", "partition", "heal")


class LinkEventError(ValueError):
    """A link event table that cannot be used (one line naming the event and the key)."""


@dataclass(frozen=True)
class LinkEvent:
    step: int
    action: str  # cut | restore | partition | heal
    pair: tuple[int, int] | None = None  # cut / restore
    groups: tuple[tuple[int, ...], ...] | None = None  # partition

    def to_dict(self) -> dict:
        out: dict = {"step": self.step, "action": self.action}
        if self.pair is not None:
            out["pair"] = list(self.pair)
        if self.groups is not None:
            out["groups"] = [list(g) for g in self.groups]
        return out

    def apply(self, links) -> None:
        """Apply to a world's ``LinkOverrides``."""
        if self.action == "cut":
            links.cut(*self.pair)
        elif self.action == "restore":
            links.restore(*self.pair)
        elif self.action == "partition":
            links.partition([list(g) for g in self.groups])
        else:
            links.heal()


def parse_link_events(raw: object, source: str, n_robots: int, steps: int) -> list[LinkEvent]:
    """Validate ``[[event]]`` tables into LinkEvents sorted by step (stable for equal steps)."""
    if not isinstance(raw, list):
        raise LinkEventError(f"{source}: 'event' must be an array of tables ([[event]])")
    events = []
    for index, item in enumerate(raw):
        where = f"{source}: event {index}"
        if not isinstance(item, dict):
            raise LinkEventError(f"{where} must be a table")
        unknown = set(item) - {"step", "action", "pair", "groups"}
        if unknown:
            raise LinkEventError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
        step, action = item.get("step"), item.get("action")
        if not isinstance(step, int) or isinstance(step, bool) or not 1 <= step < steps:
            raise LinkEventError(
                f"{where}: step must be an integer in 1..{steps - 1} "
                f"(links change from the next world step), got {step!r}"
            )
        if action not in LINK_ACTIONS:
            raise LinkEventError(
                f"{where}: action must be one of {', '.join(LINK_ACTIONS)}, got {action!r}"
            )
        pair = groups = None
        if action in ("cut", "restore"):
            pair = _parse_pair(item.get("pair"), where, action, n_robots)
        elif action == "partition":
            groups = _parse_groups(item.get("groups"), where, n_robots)
        takes = {"cut": {"pair"}, "restore": {"pair"}, "partition": {"groups"}, "heal": set()}
        extra = set(item) - {"step", "action"} - takes[action]
        if extra:
            raise LinkEventError(f"{where}: {action} takes no {', '.join(sorted(extra))}")
        events.append(LinkEvent(step, action, pair, groups))
    return sorted(events, key=lambda e: e.step)


def _parse_pair(raw: object, where: str, action: str, n_robots: int) -> tuple[int, int]:
    if (
        not isinstance(raw, list)
        or len(raw) != 2
        or not all(_robot_id_ok(r, n_robots) for r in raw)
        or raw[0] == raw[1]
    ):
        raise LinkEventError(
            f"{where}: {action} needs pair = [i, j], two different robot ids "
            f"in 0..{n_robots - 1}, got {raw!r}"
        )
    return (int(raw[0]), int(raw[1]))


def _parse_groups(raw: object, where: str, n_robots: int) -> tuple[tuple[int, ...], ...]:
    if (
        not isinstance(raw, list)
        or not raw
        or not all(
            isinstance(g, list) and g and all(_robot_id_ok(r, n_robots) for r in g) for g in raw
        )
    ):
        raise LinkEventError(
            f"{where}: partition needs groups = [[ids...], ...] with robot ids "
            f"in 0..{n_robots - 1}, got {raw!r}"
        )
    flat = [r for g in raw for r in g]
    if len(flat) != len(set(flat)):
        raise LinkEventError(f"{where}: a robot appears in two partition groups: {raw!r}")
    return tuple(tuple(int(r) for r in g) for g in raw)


def _robot_id_ok(value: object, n_robots: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < n_robots
