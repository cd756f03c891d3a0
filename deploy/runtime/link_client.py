"""Client side of link control: send one LinkCommand to a running world and return its LinkReply.

The world's queryable answers on ``swarm/<sid>/control/link``; this opens a short-lived Zenoh
session in client mode connected to the world's endpoint (or a router), asks, and closes.
"""

from __future__ import annotations

import zenoh

from protocol import LinkCommand, LinkReply, ProtocolError, SwarmKeys, decode, encode
from protocol.zenoh_config import SecureProfile, ZenohConfigError, make_zenoh_config

DEFAULT_TIMEOUT_S = 5.0


class LinkClientError(RuntimeError):
    """No world answered, or it answered with an error or garbage."""


def send_link_command(
    endpoint: str,
    swarm_id: str,
    command: LinkCommand,
    *,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    zenoh_config_file: str | None = None,
    secure: SecureProfile | None = None,
) -> LinkReply:
    """Ask the world of ``swarm_id`` reachable at ``endpoint`` (``tcp/HOST:PORT``) to apply
    ``command``.

    ``secure``: the operator's secure profile (``tls/`` endpoint, mutual TLS; only the operator may
    query). Returns the world's LinkReply (``ok`` False if it rejected the command). Raises
    LinkClientError if no world answers within ``timeout_s`` or the reply cannot be decoded.
    """
    if command.swarm_id != swarm_id:
        raise ValueError(f"command is for swarm {command.swarm_id!r}, not {swarm_id!r}")
    key = SwarmKeys(swarm_id).link_control()
    try:
        config = make_zenoh_config(
            "client", connect=[endpoint], config_file=zenoh_config_file, secure=secure
        )
        session = zenoh.open(config)
    except (zenoh.ZError, ZenohConfigError) as error:
        raise LinkClientError(f"cannot reach {endpoint}: {error}") from None
    with session:
        replies = session.get(key, payload=encode(command), timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                try:
                    return decode(LinkReply, reply.ok.payload.to_bytes())
                except ProtocolError as error:
                    raise LinkClientError(
                        f"the world at {endpoint} sent an unreadable reply: {error}"
                    ) from None
            raise LinkClientError(
                f"the world at {endpoint} answered with an error: "
                f"{reply.err.payload.to_bytes().decode(errors='replace')}"
            )
    raise LinkClientError(
        f"no world of swarm {swarm_id!r} answered at {endpoint} within {timeout_s:.1f} s "
        f"(is `swarm run`/`swarm world` running with that --swarm-id?)"
    )
