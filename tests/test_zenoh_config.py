"""protocol.zenoh_config: config contents, clear errors, and one real pub/sub between two
processes."""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol.zenoh_config import (
    ZenohConfigError,
    check_endpoint,
    free_tcp_port,
    make_router_config,
    make_zenoh_config,
    tcp_endpoint,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
HELPER = Path(__file__).with_name("zenoh_gossip_peer.py")


def _get(config, key):
    return json.loads(config.get_json(key))


def test_peer_config_has_explicit_endpoints_and_no_multicast():
    config = make_zenoh_config(
        listen=["tcp/127.0.0.1:7501"], connect=["tcp/127.0.0.1:7502", "tcp/localhost:7503"]
    )
    assert _get(config, "mode") == "peer"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7501"]
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7502", "tcp/localhost:7503"]
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "scouting/gossip/enabled") is True


def test_default_peer_listens_nowhere_instead_of_all_interfaces():
    config = make_zenoh_config()
    assert _get(config, "listen/endpoints") == []
    assert _get(config, "connect/endpoints") == []


def test_lease_is_set_in_milliseconds():
    assert _get(make_zenoh_config(lease_s=1.5), "transport/link/tx/lease") == 1500
    assert _get(make_zenoh_config(), "transport/link/tx/lease") == 10000  # zenoh's default


@pytest.mark.parametrize("lease_s", [0.0, -1.0, 0.05, 1e9, True, "2"])
def test_bad_lease_is_rejected(lease_s):
    with pytest.raises(ZenohConfigError, match="lease_s"):
        make_zenoh_config(lease_s=lease_s)


def test_router_config():
    config = make_router_config(listen=["tcp/127.0.0.1:7447"])
    assert _get(config, "mode") == "router"
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    with pytest.raises(ZenohConfigError, match="router needs"):
        make_router_config(listen=[])


def test_client_needs_connect_endpoint():
    with pytest.raises(ZenohConfigError, match="client needs"):
        make_zenoh_config(mode="client")
    assert (
        _get(make_zenoh_config(mode="client", connect=["tcp/127.0.0.1:7447"]), "mode") == "client"
    )


@pytest.mark.parametrize(
    "endpoint",
    [
        "127.0.0.1:7447",
        "udp/127.0.0.1:7447",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:",
        "tcp/127.0.0.1:70000",
        "tcp/999.0.0.1:7447",
        "tcp/[::g]:7447",
        "tcp/-bad-:7447",
        "tcp/127.0.0.1:7447?x=1",
        " tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:7447#iface=lo",
        "",
        7447,
        None,
    ],
)
def test_bad_endpoint_is_rejected_with_the_endpoint_named(endpoint):
    with pytest.raises(ZenohConfigError, match="endpoint"):
        make_zenoh_config(connect=[endpoint])


def test_good_endpoints_and_port_zero_only_for_listen():
    assert check_endpoint("tcp/[::1]:7447", listen=False) == "tcp/[::1]:7447"
    assert check_endpoint("tcp/robot-3.local:1", listen=False) == "tcp/robot-3.local:1"
    assert check_endpoint("tcp/127.0.0.1:0", listen=True) == "tcp/127.0.0.1:0"
    with pytest.raises(ZenohConfigError, match="port 0"):
        check_endpoint("tcp/127.0.0.1:0", listen=False)
    assert tcp_endpoint("::1", 80) == "tcp/[::1]:80"
    assert tcp_endpoint("127.0.0.1", 80) == "tcp/127.0.0.1:80"


def test_endpoint_list_must_be_a_list_without_repeats():
    with pytest.raises(ZenohConfigError, match="list of endpoints"):
        make_zenoh_config(listen="tcp/127.0.0.1:7447")
    with pytest.raises(ZenohConfigError, match="repeated"):
        make_zenoh_config(listen=["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"])


def test_bad_mode_is_rejected():
    with pytest.raises(ZenohConfigError, match="mode"):
        make_zenoh_config(mode="broker")


def test_config_file_is_loaded_then_overridden(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ // JSON5 comment\n mode: 'client', listen: { endpoints: ['tcp/127.0.0.1:7600'] },\n"
        " scouting: { multicast: { enabled: true } },"
        " transport: { link: { tx: { lease: 3000 } } } }\n"
    )
    config = make_zenoh_config(config_file=path, connect=["tcp/127.0.0.1:7601"])
    assert _get(config, "mode") == "peer"  # the argument wins
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7600"]  # not given: the file's
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7601"]
    assert _get(config, "scouting/multicast/enabled") is False  # always off
    assert _get(config, "transport/link/tx/lease") == 3000
    assert _get(make_zenoh_config(config_file=path, lease_s=2), "transport/link/tx/lease") == 2000


def test_unreadable_or_invalid_config_file_gives_a_clear_error(tmp_path):
    with pytest.raises(ZenohConfigError, match="cannot read zenoh config file"):
        make_zenoh_config(config_file=tmp_path / "missing.json5")
    with pytest.raises(ZenohConfigError, match="cannot read zenoh config file"):
        make_zenoh_config(config_file=tmp_path)  # a directory
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 3 ")
    with pytest.raises(ZenohConfigError, match="not a valid JSON5 zenoh config"):
        make_zenoh_config(config_file=bad)


def test_free_tcp_port_is_bindable():
    port = free_tcp_port()
    assert 1024 <= port <= 65535
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", port))


def _readline(process: subprocess.Popen, timeout_s: float) -> str:
    ready, _, _ = select.select([process.stdout], [], [], timeout_s)
    return process.stdout.readline() if ready else ""


def test_gossip_message_crosses_two_zenoh_processes():
    endpoint = tcp_endpoint("127.0.0.1", free_tcp_port())
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    command = [sys.executable, str(HELPER)]
    started = time.monotonic()
    processes = []
    try:
        subscriber = subprocess.Popen(
            [*command, "sub", endpoint, "test-swarm", "6"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO_ROOT,
        )
        processes.append(subscriber)
        assert _readline(subscriber, 6.0).strip() == "READY"
        publisher = subprocess.Popen(
            [*command, "pub", endpoint, "test-swarm", "6"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO_ROOT,
        )
        processes.append(publisher)
        received, sub_err = subscriber.communicate(timeout=7.0)
        _, pub_err = publisher.communicate(timeout=7.0)
        assert subscriber.returncode == 0, sub_err
        assert publisher.returncode == 0, pub_err
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait(timeout=5.0)
    assert all(process.poll() is not None for process in processes)
    assert time.monotonic() - started < 10.0
    decoded = json.loads(received.strip().splitlines()[-1])
    assert decoded == {
        "key_sender": 2,
        "step": 7,
        "round": 1,
        "sender": 2,
        "done": False,
        "entries": [[2, 0, 0.25, [0.5, 0.25, 0.25]], [0, 1, -3.0, [0.0, 0.0, 1.0]]],
    }
