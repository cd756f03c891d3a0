"""Zenoh session configuration. The only module of `protocol/` that imports zenoh.

Peers run with multicast scouting off and explicit ``tcp/HOST:PORT`` endpoints; gossip scouting
(on, single hop) lets peers that reach one peer or router learn about and connect to the others.
A config file (JSON5) is loaded first; the arguments given here override it.

The secure profile (``secure=SecureProfile(...)``): ``tls/HOST:PORT`` endpoints only (the tcp
protocol is switched off, so nothing can fall back to it), mutual TLS against the swarm's CA, and
the access-control block of ``protocol.acl`` (subjects by certificate common name, default deny).
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

MODES = ("peer", "router", "client")
_ENDPOINT = re.compile(
    r"(?P<proto>tcp|tls)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})"
)
_HOSTNAME = re.compile(
    r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*"
)


class ZenohConfigError(ValueError):
    """A bad endpoint, mode, lease or config file."""


@dataclass(frozen=True)
class SecureProfile:
    """Mutual TLS + access control of one process: PEM files (CA, own certificate, own key) and the
    ``access_control`` block (``protocol.acl.access_control``)."""

    ca_path: Path
    cert_path: Path
    key_path: Path
    access_control: dict


def check_endpoint(endpoint: object, *, listen: bool) -> str:
    """Return `endpoint` if it is ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` (HOST: IPv4, [IPv6] or
    hostname).

    Port 0 (the OS picks one) is allowed for listening only.
    """
    match = _ENDPOINT.fullmatch(endpoint) if type(endpoint) is str else None
    if match is None:
        raise ZenohConfigError(
            f"endpoint {endpoint!r} must look like tcp/127.0.0.1:7447 (or tls/...)"
        )
    host, port = match["host"], int(match["port"])
    if host.startswith("["):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ZenohConfigError(
                f"endpoint {endpoint!r}: {host} is not an IPv6 address"
            ) from None
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ZenohConfigError(
                f"endpoint {endpoint!r}: {host} is not an IPv4 address"
            ) from None
    elif _HOSTNAME.fullmatch(host) is None:
        raise ZenohConfigError(f"endpoint {endpoint!r}: {host!r} is not a host name")
    low = 0 if listen else 1
    if not low <= port <= 65535:
        raise ZenohConfigError(f"endpoint {endpoint!r}: port {port} not in [{low}, 65535]")
    return endpoint


def tcp_endpoint(host: str, port: int, protocol: str = "tcp") -> str:
    """``tcp/HOST:PORT`` (or ``tls/...``; IPv6 hosts bracketed), validated."""
    text = f"{protocol}/[{host}]:{port}" if ":" in host else f"{protocol}/{host}:{port}"
    return check_endpoint(text, listen=True)


def as_tls(endpoint: str) -> str:
    """``tcp/HOST:PORT`` -> ``tls/HOST:PORT`` (a tls endpoint is returned unchanged)."""
    check_endpoint(endpoint, listen=True)
    return "tls/" + endpoint.split("/", 1)[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free right now on `host` (for tests; another process may take it later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def make_zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    lease_s: float | None = None,
    secure: SecureProfile | None = None,
) -> zenoh.Config:
    """A `zenoh.Config`: `config_file` (JSON5) first, then these settings on top.

    `listen` / `connect`: ``tcp/HOST:PORT`` lists; ``None`` keeps the file's (or none at all: a peer
    then opens no listening socket). `lease_s`: link lease (dead-link detection time), default
    zenoh's 10 s. Multicast scouting is always off; gossip scouting on, single hop, unless
    `config_file` sets ``scouting/gossip/enabled`` (the fault-proxy topology switches it off).
    `secure`: the secure profile (every endpoint must then be ``tls/``); without it, ``tls/``
    endpoints are refused.
    """
    if mode not in MODES:
        raise ZenohConfigError(f"mode {mode!r} not in {MODES}")
    listen_endpoints = _endpoints("listen", listen, listen=True)
    connect_endpoints = _endpoints("connect", connect, listen=False)
    for endpoint in (listen_endpoints or []) + (connect_endpoints or []):
        if secure is not None and not endpoint.startswith("tls/"):
            raise ZenohConfigError(
                f"endpoint {endpoint!r}: the secure profile uses tls/ endpoints only "
                f"(write tls/{endpoint.split('/', 1)[1]})"
            )
        if secure is None and endpoint.startswith("tls/"):
            raise ZenohConfigError(f"endpoint {endpoint!r}: tls/ needs certificates (--secure DIR)")
    if mode == "router" and not (listen_endpoints or config_file):
        raise ZenohConfigError("a router needs at least one listen endpoint")
    if mode == "client" and not (connect_endpoints or config_file):
        raise ZenohConfigError("a client needs at least one connect endpoint")
    config = _load(config_file) if config_file is not None else zenoh.Config()
    settings: dict[str, object] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        # zenoh's shared-memory transport maps two 16 MiB pools into every process (32 MiB of an
        # agent's RSS, issue 9); swarm messages are small and most links are between machines anyway
        "transport/shared_memory/enabled": False,
    }
    if (
        json.loads(config.get_json("scouting/gossip/enabled")) is None
    ):  # a config file may switch it off
        settings.update({"scouting/gossip/enabled": True, "scouting/gossip/multihop": False})
    if listen_endpoints is not None or config_file is None:
        settings["listen/endpoints"] = listen_endpoints or []
    if connect_endpoints is not None or config_file is None:
        settings["connect/endpoints"] = connect_endpoints or []
    if lease_s is not None:
        if (
            isinstance(lease_s, bool)
            or not isinstance(lease_s, (int, float))
            or not 0.1 <= lease_s <= 3600
        ):
            raise ZenohConfigError(
                f"lease_s = {lease_s!r} must be a number of seconds in [0.1, 3600]"
            )
        settings["transport/link/tx/lease"] = int(round(lease_s * 1000))  # [ms]
    if secure is not None:
        settings.update(secure_settings(secure))
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as error:
            raise ZenohConfigError(f"zenoh rejected {key} = {value!r}: {error}") from None
    return config


def make_router_config(
    listen: Sequence[str],
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    lease_s: float | None = None,
    secure: SecureProfile | None = None,
) -> zenoh.Config:
    """Config for ``swarm router``: a zenoh router (zenoh-python opens in router mode itself)."""
    return make_zenoh_config(
        "router",
        listen=listen,
        connect=connect,
        config_file=config_file,
        lease_s=lease_s,
        secure=secure,
    )


def secure_settings(secure: SecureProfile) -> dict[str, object]:
    """The config entries of the secure profile: tls only, mutual TLS, access control."""
    tls = {
        "root_ca_certificate": str(secure.ca_path),
        "listen_private_key": str(secure.key_path),
        "listen_certificate": str(secure.cert_path),
        "connect_private_key": str(secure.key_path),
        "connect_certificate": str(secure.cert_path),
        "enable_mtls": True,
        # identity is the certificate's CN (checked by the ACL), not the address: peers learn each
        # other's addresses by gossip scouting, and a robot's address changes with its network
        "verify_name_on_connect": False,
    }
    settings: dict[str, object] = {
        "transport/link/protocols": ["tls"],
        "access_control": secure.access_control,
    }
    settings.update({f"transport/link/tls/{key}": value for key, value in tls.items()})
    return settings


def _endpoints(name: str, endpoints: Sequence[str] | None, *, listen: bool) -> list[str] | None:
    if endpoints is None:
        return None
    if isinstance(endpoints, str):
        raise ZenohConfigError(f"{name} must be a list of endpoints, got the string {endpoints!r}")
    checked = [check_endpoint(endpoint, listen=listen) for endpoint in endpoints]
    if len(set(checked)) != len(checked):
        raise ZenohConfigError(f"{name} has repeated endpoints: {checked}")
    return checked


def _load(config_file: str | Path) -> zenoh.Config:
    path = Path(config_file)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ZenohConfigError(f"cannot read zenoh config file {str(path)!r}: {error}") from None
    try:
        return zenoh.Config.from_json5(text)
    except zenoh.ZError as error:
        raise ZenohConfigError(
            f"zenoh config file {str(path)!r} is not a valid JSON5 zenoh config: {error}"
        ) from None
