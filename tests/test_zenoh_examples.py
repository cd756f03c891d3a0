"""The example Zenoh config files shipped in deploy/zenoh/ load through make_zenoh_config."""

from __future__ import annotations

from pathlib import Path

import zenoh

from protocol.zenoh_config import free_tcp_port, make_router_config, make_zenoh_config

EXAMPLES = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"


def test_peer_example_loads_with_its_endpoints_and_lease():
    config = make_zenoh_config("peer", config_file=EXAMPLES / "peer-example.json5")
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("connect/endpoints") == '["tcp/machine-a:7447"]'
    assert config.get_json("listen/endpoints") == '["tcp/0.0.0.0:7448"]'
    assert config.get_json("transport/link/tx/lease") == "3000"
    assert config.get_json("scouting/multicast/enabled") == "false"


def test_command_line_endpoints_override_the_peer_example():
    config = make_zenoh_config(
        "peer", connect=["tcp/127.0.0.1:7447"], config_file=EXAMPLES / "peer-example.json5"
    )
    assert config.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert config.get_json("listen/endpoints") == '["tcp/0.0.0.0:7448"]'


def test_router_example_opens_a_real_router_on_loopback():
    port = free_tcp_port()
    config = make_router_config(
        [f"tcp/127.0.0.1:{port}"], config_file=EXAMPLES / "router-example.json5"
    )
    assert config.get_json("mode") == '"router"'
    assert config.get_json("transport/link/tx/lease") == "3000"
    with zenoh.open(config) as session:
        assert str(session.zid())
