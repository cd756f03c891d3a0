"""Hard caps of the wire format and the per-deployment `Limits` that decoding checks against."""

from __future__ import annotations

from dataclasses import dataclass

from protocol.ids import check_swarm_id

MAX_ROBOTS = 256  # robot ids are in [0, MAX_ROBOTS) whatever the deployment
MAX_CLASSES = 64  # longest probability vector
MAX_IMAGE_SIDE_PX = 256  # images are at most 256 x 256 x 3
MAX_STEP = 2**31  # steps are in [0, MAX_STEP)
MAX_ROUND = 2**16  # gossip rounds are in [0, MAX_ROUND)
MAX_TEXT_CHARS = 1024  # free-text fields (LinkReply.message, WorldControl.reason)
MAX_COUNTERS = 64  # EstimateMsg.counters entries
# EstimateMsg.particles rows (24 KiB): what a robot sends and the recorder keeps
MAX_SNAPSHOT_PARTICLES = 1000
MAX_MESSAGE_BYTES = 1 << 18  # 256 KiB: a 256 x 256 x 3 image plus headroom
ANGLE_ATOL_RAD = 1e-9  # yaw must lie in [-pi - atol, pi + atol]


@dataclass(frozen=True)
class Limits:
    """What a receiver expects. ``None`` = not checked (only the hard caps apply).

    `swarm_id`: messages of another swarm are rejected ('wrong_swarm').
    `n_robots`: ids must be in [0, n_robots) ('id_out_of_range').
    `n_classes`: every probability vector must have this length ('bad_value').
    `map_bounds`: (xmin, ymin, xmax, ymax) [m]; a belief summary off the map is rejected
    ('bad_belief').
    """

    swarm_id: str | None = None
    n_robots: int | None = None
    n_classes: int | None = None
    max_entries: int = MAX_ROBOTS
    max_image_side_px: int = MAX_IMAGE_SIDE_PX
    max_message_bytes: int = MAX_MESSAGE_BYTES
    map_bounds: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.map_bounds is not None:
            bounds = tuple(float(v) for v in self.map_bounds)
            if (
                len(bounds) != 4
                or not all(abs(v) < float("inf") for v in bounds)
                or not (bounds[0] < bounds[2] and bounds[1] < bounds[3])
            ):
                raise ValueError(
                    "Limits.map_bounds must be finite (xmin, ymin, xmax, ymax), got "
                    f"{self.map_bounds!r}"
                )
            object.__setattr__(self, "map_bounds", bounds)
        if self.swarm_id is not None:
            try:
                check_swarm_id(self.swarm_id)
            except ValueError as error:
                raise ValueError(f"Limits.swarm_id: {error}") from None
        _check_cap("n_robots", self.n_robots, MAX_ROBOTS, optional=True)
        _check_cap("n_classes", self.n_classes, MAX_CLASSES, optional=True)
        _check_cap("max_entries", self.max_entries, MAX_ROBOTS)
        _check_cap("max_image_side_px", self.max_image_side_px, MAX_IMAGE_SIDE_PX)
        _check_cap("max_message_bytes", self.max_message_bytes, 1 << 24)

    @property
    def robots(self) -> int:
        """How many robots ids may name: `n_robots`, or the hard cap MAX_ROBOTS when unset."""
        return MAX_ROBOTS if self.n_robots is None else self.n_robots


def _check_cap(name: str, value: object, cap: int, optional: bool = False) -> None:
    if value is None and optional:
        return
    if type(value) is not int or not 1 <= value <= cap:
        raise ValueError(f"Limits.{name} must be an int in [1, {cap}], got {value!r}")
