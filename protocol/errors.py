"""The one exception of the protocol package and its machine-readable reasons."""

from __future__ import annotations

#: Every reason a `ProtocolError` may carry. Callers count dropped messages by these.
REASONS = (
    "malformed",  # not msgpack, not a map, missing/extra fields, wrong wire type
    "schema_version",  # `schema` is not SCHEMA_VERSION
    "wrong_kind",  # a valid message of another kind (e.g. a frame on the gossip key)
    "too_large",  # byte size, entry count, image size or vector length over a limit
    "bad_value",  # NaN/inf, negative, out-of-range, wrong length, inconsistent fields
    "id_out_of_range",  # a robot id not in [0, n_robots)
    "wrong_swarm",  # swarm_id differs from the expected one
    # a gossip entry's belief summary: NaN, off the map, covariance negative/non-symmetric/absurd
    "bad_belief",
)


class ProtocolError(ValueError):
    """A message (or key) that the protocol rejects. `reason` is one of `REASONS`."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown ProtocolError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message

    @classmethod
    def of(cls, error) -> ProtocolError:
        """The ProtocolError of a failed world.checks check (a CheckError: same reason and
        message)."""
        return cls(error.reason, error.message)
