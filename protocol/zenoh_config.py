"""Zenoh session configuration. The only module of `protocol/` that imports zenoh.

Peers run with multicast scouting off and explicit ``tcp/HOST:PORT`` endpoints; gossip scouting
(on, single hop) lets peers that reach one peer or router learn about and connect to the others.
A config file (JSON5) is loaded first; the arguments given here override it.
"""
from __future__ import annotations

import ipaddress
import json
import re
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

MODES = ("peer", "router", "client")
_ENDPOINT = re.compile(r"tcp/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})")
_HOSTNAME = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")


class ZenohConfigError(ValueError):
    """A bad endpoint, mode, lease or config file."""


def check_endpoint(endpoint: object, *, listen: bool) -> str:
    """Return `endpoint` if it is ``tcp/HOST:PORT`` (HOST: IPv4, [IPv6] or hostname).

    Port 0 (the OS picks one) is allowed for listening only.
    """
    match = _ENDPOINT.fullmatch(endpoint) if type(endpoint) is str else None
    if match is None:
        raise ZenohConfigError(f"endpoint {endpoint!r} must look like tcp/127.0.0.1:7447")
    host, port = match["host"], int(match["port"])
    if host.startswith("["):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ZenohConfigError(f"endpoint {endpoint!r}: {host} is not an IPv6 address") from None
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ZenohConfigError(f"endpoint {endpoint!r}: {host} is not an IPv4 address") from None
    elif _HOSTNAME.fullmatch(host) is None:
        raise ZenohConfigError(f"endpoint {endpoint!r}: {host!r} is not a host name")
    low = 0 if listen else 1
    if not low <= port <= 65535:
        raise ZenohConfigError(f"endpoint {endpoint!r}: port {port} not in [{low}, 65535]")
    return endpoint


def tcp_endpoint(host: str, port: int) -> str:
    """``tcp/HOST:PORT`` (IPv6 hosts bracketed), validated."""
    text = f"tcp/[{host}]:{port}" if ":" in host else f"tcp/{host}:{port}"
    return check_endpoint(text, listen=True)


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
) -> zenoh.Config:
    """A `zenoh.Config`: `config_file` (JSON5) first, then these settings on top.

    `listen` / `connect`: ``tcp/HOST:PORT`` lists; ``None`` keeps the file's (or none at all: a peer
    then opens no listening socket). `lease_s`: link lease (dead-link detection time), default zenoh's 10 s.
    Multicast scouting is always off; gossip scouting on, single hop.
    """
    if mode not in MODES:
        raise ZenohConfigError(f"mode {mode!r} not in {MODES}")
    listen_endpoints = _endpoints("listen", listen, listen=True)
    connect_endpoints = _endpoints("connect", connect, listen=False)
    if mode == "router" and not (listen_endpoints or config_file):
        raise ZenohConfigError("a router needs at least one listen endpoint")
    if mode == "client" and not (connect_endpoints or config_file):
        raise ZenohConfigError("a client needs at least one connect endpoint")
    config = _load(config_file) if config_file is not None else zenoh.Config()
    settings: dict[str, object] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": True,
        "scouting/gossip/multihop": False,
        # zenoh's shared-memory transport maps two 16 MiB pools into every process (32 MiB of an agent's
        # RSS, issue 9); swarm messages are small and most links are between machines anyway
        "transport/shared_memory/enabled": False,
    }
    if listen_endpoints is not None or config_file is None:
        settings["listen/endpoints"] = listen_endpoints or []
    if connect_endpoints is not None or config_file is None:
        settings["connect/endpoints"] = connect_endpoints or []
    if lease_s is not None:
        if isinstance(lease_s, bool) or not isinstance(lease_s, (int, float)) or not 0.1 <= lease_s <= 3600:
            raise ZenohConfigError(f"lease_s = {lease_s!r} must be a number of seconds in [0.1, 3600]")
        settings["transport/link/tx/lease"] = int(round(lease_s * 1000))  # [ms]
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
) -> zenoh.Config:
    """Config for ``swarm router``: a zenoh router (zenoh-python opens in router mode itself)."""
    return make_zenoh_config("router", listen=listen, connect=connect, config_file=config_file, lease_s=lease_s)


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
        raise ZenohConfigError(f"zenoh config file {str(path)!r} is not a valid JSON5 zenoh config: {error}") from None
