"""The secure profile: certificates, the generated ACL, and a real secure swarm under attack.

The process test runs world + 3 agents with ``--secure``, every link through the fault proxy, while
(a) a peer holding robot 1's certificate publishes gossip and estimates as robot 2, frames for robot
0 and a world abort, subscribes to robot 2's frames and sends link-control partitions, (b) a plain
tcp/ client and (c) a client with another CA's certificate subscribe to everything. The run must
equal the in-process `swarm sim` bit for bit (so: equal to the plain run, and as if nobody had
attacked).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    unique_swarm_id,
    wait_for_text,
    write_test_config,
)
from typer.testing import CliRunner

from deploy.cli.app import app
from deploy.runtime.certs import CertError, init_certs, load_identity
from protocol.acl import access_control, permissions, read_acl_document

ROOT = Path(__file__).resolve().parents[1]
ATTACKER = Path(__file__).with_name("secure_attacker.py")


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("certs") / "swarm"
    init_certs(directory, 3, "sec-demo")
    return directory


# ---- certificates ---------------------------------------------------------------------------
def test_init_writes_private_keys_and_never_overwrites_them(certs):
    for name in ("ca", "robot-0", "robot-1", "robot-2", "world", "operator", "router"):
        assert (certs / f"{name}.pem").is_file()
        assert os.stat(certs / f"{name}.key").st_mode & 0o777 == 0o600, name
    before = (certs / "robot-1.key").read_bytes()
    with pytest.raises(CertError, match="already exists"):
        init_certs(certs, 3, "sec-demo")
    assert (certs / "robot-1.key").read_bytes() == before
    result = CliRunner().invoke(
        app, ["certs", "init", str(certs), "--robots", "3", "--swarm-id", "sec-demo"]
    )
    assert result.exit_code == 2 and "already exists" in result.output
    identity = load_identity(certs, "robot-1", "sec-demo", 3)
    assert identity.cert_path.name == "robot-1.pem" and identity.swarm_id == "sec-demo"


def _copy(certs: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    target.mkdir(mode=0o700)
    for path in certs.iterdir():
        (target / path.name).write_bytes(path.read_bytes())
        os.chmod(target / path.name, 0o600)
    return target


def test_bad_certificate_directories_name_the_file(certs, tmp_path):
    broken = _copy(certs, tmp_path)
    with pytest.raises(CertError, match=re.escape("robot-7.pem: certificate not found")):
        load_identity(broken, "robot-7")
    os.chmod(broken / "robot-1.key", 0o644)
    with pytest.raises(
        CertError, match=r"robot-1.key: private key is readable by others \(mode 0644\)"
    ):
        load_identity(broken, "robot-1")
    os.chmod(broken / "robot-1.key", 0o600)
    with pytest.raises(
        CertError,
        match=re.escape("acl.json5: the ACL is for swarm 'sec-demo', this run is swarm 'other'"),
    ):
        load_identity(broken, "robot-1", "other")
    with pytest.raises(CertError, match="the ACL is for 3 robots, this run has 5"):
        load_identity(broken, "robot-1", "sec-demo", 5)
    (broken / "robot-2.pem").write_bytes((broken / "robot-1.pem").read_bytes())
    with pytest.raises(
        CertError, match=re.escape("robot-2.pem: certificate is for 'robot-1', expected 'robot-2'")
    ):
        load_identity(broken, "robot-2")
    (broken / "robot-2.pem").write_bytes((certs / "robot-2.pem").read_bytes())
    (broken / "robot-2.key").write_bytes((broken / "robot-0.key").read_bytes())
    with pytest.raises(CertError, match=re.escape("robot-2.key: private key does not belong")):
        load_identity(broken, "robot-2")
    foreign = tmp_path / "foreign"
    init_certs(foreign, 3, "sec-demo")
    (broken / "world.pem").write_bytes((foreign / "world.pem").read_bytes())
    with pytest.raises(
        CertError, match=re.escape("world.pem: certificate was not signed by the CA")
    ):
        load_identity(broken, "world")
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=400)
    with pytest.raises(CertError, match=re.escape("robot-1.pem: certificate expired on")):
        load_identity(certs, "robot-1", now=later)
    acl = broken / "acl.json5"
    acl.write_text(acl.read_text().replace('"deny"', '"allow"'))
    with pytest.raises(
        CertError, match=re.escape("acl.json5: the ACL differs from the one generated")
    ):
        load_identity(broken, "robot-1")


def test_expired_certificates_are_refused(tmp_path):
    old = dt.datetime.now(dt.UTC) - dt.timedelta(days=10)
    init_certs(tmp_path / "old", 2, "sec-demo", days=2, now=old)
    with pytest.raises(CertError, match=re.escape("robot-0.pem: certificate expired")):
        load_identity(tmp_path / "old", "robot-0", "sec-demo", 2)


def test_cli_refuses_bad_secure_setups_with_one_line(certs, tmp_path):
    runner = CliRunner()
    config = tmp_path / "c.toml"
    config.write_text("[world]\nn_robots = 3\n")
    result = runner.invoke(
        app,
        [
            "agent",
            "--id",
            "1",
            "--config",
            str(config),
            "--secure",
            str(certs),
            "--swarm-id",
            "other",
        ],
    )
    assert (
        result.exit_code == 2
        and "acl.json5: the ACL is for swarm 'sec-demo', not --swarm-id 'other'" in result.output
    )
    result = runner.invoke(
        app,
        [
            "world",
            "--config",
            str(config),
            "--secure",
            str(certs),
            "--listen",
            "tcp/127.0.0.1:7447",
        ],
    )
    assert result.exit_code == 2 and "--secure uses tls/ endpoints only" in result.output
    result = runner.invoke(
        app, ["world", "--config", str(config), "--listen", "tls/127.0.0.1:7447"]
    )
    assert result.exit_code == 2 and "needs --secure DIR" in result.output
    result = runner.invoke(
        app,
        ["link", "list", "--secure", str(tmp_path / "missing"), "--connect", "tls/127.0.0.1:7447"],
    )
    assert result.exit_code == 2 and "missing/acl.json5: ACL file not found" in result.output
    result = runner.invoke(app, ["run", "--robots", "4", "--secure", str(certs), "--steps", "2"])
    assert result.exit_code == 2 and "the ACL is for 3 robots, this run has 4" in result.output


# ---- the ACL --------------------------------------------------------------------------------
def test_acl_lets_robot_1_publish_only_its_own_keys():
    table = permissions("demo", 3)
    robot = table["robot-1"]
    assert robot["ingress", "put"] == {"swarm/demo/gossip/1", "swarm/demo/estimate/1"}
    assert robot["ingress", "declare_subscriber"] == {
        "swarm/demo/frame/1",
        "swarm/demo/gossip/*",
        "swarm/demo/control/world",
    }
    assert robot["ingress", "liveliness_token"] == {
        "swarm/demo/alive/agent/1",
        "swarm/demo/alive/hears/*/1",  # robot 1 listens to gossip/<s>: its own tokens only
    }
    assert "swarm/demo/alive/hears/**" in robot["ingress", "declare_liveliness_subscriber"]
    assert ("ingress", "query") not in robot
    world = table["world"]
    assert world["ingress", "put"] == {
        "swarm/demo/frame/0",
        "swarm/demo/frame/1",
        "swarm/demo/frame/2",
        "swarm/demo/graph",
        "swarm/demo/control/world",
    }
    assert table["operator"]["ingress", "query"] == {"swarm/demo/control/link"}
    for (
        subject,
        rules,
    ) in table.items():  # nobody else may query link control or publish world control
        if subject not in ("operator", "router"):
            assert ("ingress", "query") not in rules, subject
        if subject not in ("world", "router"):
            assert "swarm/demo/control/world" not in rules.get(("ingress", "put"), set()), subject
    block = access_control("demo", 3)
    assert block["default_permission"] == "deny" and block["enabled"] is True
    assert {s["id"] for s in block["subjects"]} == {
        "robot-0",
        "robot-1",
        "robot-2",
        "world",
        "operator",
        "router",
    }


def test_certs_acl_command_prints_the_file_that_init_wrote(certs):
    result = CliRunner().invoke(app, ["certs", "acl", str(certs)])
    assert result.exit_code == 0
    assert result.output == (certs / "acl.json5").read_text()
    assert read_acl_document(certs / "acl.json5")[:2] == ("sec-demo", 3)


# ---- a real secure swarm under attack -------------------------------------------------------
def _attacker(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ATTACKER), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


@pytest.mark.slow
def test_secure_run_through_the_fault_proxy_under_attack_equals_swarm_sim(
    tmp_path, certs, model_path
):
    """Also the fault proxy's lockstep check: every link of the swarm (not the attackers') goes
    through 50 +- 20 ms latency, a 1 MB/s limit and a 0.8 s stall, and the results stay exact."""
    from agent.classifier.dataset import class_names_for
    from deploy.config import load_config, write_config
    from deploy.runs.metrics import compute_metrics, metrics_json
    from deploy.runtime.launcher import (
        agent_command,
        plan_launch,
        start_fault_proxy,
        world_command,
        write_fault_zenoh_config,
    )
    from deploy.runtime.processes import start_process, stop_processes
    from deploy.sim.in_process import run_in_process
    from world.default_map import default_city

    model = model_path
    config_file = write_test_config(
        tmp_path / "run.toml",
        model,
        seed=5,
        steps=30,
        **{
            "world.n_robots": 3,
            "agent.filter.n_particles": 200,
            "agent.gossip_round_timeout_s": 5.0,
        },
    )
    config = load_config(config_file)
    out = tmp_path / "run"
    out.mkdir()
    # in every command line (the run folder): the orphan scan's token
    token = unique_swarm_id("sec")
    plan = plan_launch(config, out / token, "sec-demo", secure_dir=certs, faults=True)
    plan.out_dir.mkdir()
    write_config(config, plan.config_path)
    write_fault_zenoh_config(plan)
    faults = tmp_path / "faults.toml"
    faults.write_text(
        "seed = 11\nlatency_ms = 50.0\njitter_ms = 20.0\nbandwidth_bytes_per_s = 1000000\n"
        '[[event]]\nat_s = 5.0\naction = "stall"\nduration_s = 0.8\n'
    )  # 30 steps at >= 0.3 s: mid-run
    assert plan.world_endpoint.startswith("tls/127.0.0.1:") and plan.front_world.startswith(
        "tls/127.0.0.1:"
    )
    proxy = start_fault_proxy(plan, faults)
    world = start_process(world_command(plan, "lockstep", None, 2.0), plan.log_dir / "world.log")
    procs = [world]
    attackers = []
    try:
        wait_for_text(plan.log_dir / "world.log", "zenoh session open", 60, [world])
        port = plan.world_endpoint.rsplit(":", 1)[1]
        foreign = tmp_path / "foreign"
        init_certs(foreign, 3, "sec-demo")
        robot_1 = _attacker(
            "as-robot",
            str(certs),
            plan.world_endpoint,
            "sec-demo",
            "2",
            str(len(class_names_for(default_city()))),
            "120",
        )
        attackers.append(robot_1)
        assert robot_1.stdout.readline().strip() == "READY", robot_1.stderr.read()
        attackers += [
            _attacker("plain", f"tcp/127.0.0.1:{port}", "sec-demo", "6"),
            _attacker("foreign-ca", str(foreign), plan.world_endpoint, "sec-demo", "6"),
        ]
        # a robot with certificates of another swarm's CA: it says so, then gives up
        lost = agent_command(plan, 0, 2.0)
        lost[lost.index("--secure") + 1] = str(foreign)
        lost[lost.index("--listen") + 1] = "tls/127.0.0.1:0"  # not robot 0's port
        attackers.append(
            start_process([*lost, "--world-timeout-s", "12"], plan.log_dir / "foreign.log")
        )
        procs += [
            start_process(agent_command(plan, i, 2.0), plan.log_dir / f"agent_{i}.log")
            for i in range(3)
        ]
        assert world.wait(timeout=150) == 0, (plan.log_dir / "world.log").read_text()[-3000:]
        reports = [
            json.loads(a.communicate(timeout=30)[0].strip().splitlines()[-1])
            for a in attackers[:-1]
        ]
        assert attackers[-1].wait(timeout=60) == 1
    finally:
        codes = stop_processes(procs + attackers)
        stop_processes([proxy])
    assert codes[1:4] == [0, 0, 0], codes
    attack, plain, other_ca = reports
    # connected and accepted as robot 1
    assert attack["own_frames"] >= 10 and attack["world_control"] >= 1
    assert attack["sent"] > 100 and attack["victim_frames"] == 0 and attack["link_replies"] == 0
    assert plain == {"connected": False, "samples": 0} or plain["samples"] == 0, plain
    assert other_ca == {"connected": False, "samples": 0} or other_ca["samples"] == 0, other_ca
    assert_no_orphans(token)
    assert_sessions_closed(plan.log_dir, ["world", "agent_0", "agent_1", "agent_2"])
    reference = run_in_process(config, None, progress=False)
    assert (plan.out_dir / "metrics.json").read_text() == metrics_json(compute_metrics(reference))
    proxy_log = (plan.log_dir / "fault_proxy.log").read_text()
    # 3 to the world + 3 pairs
    assert "FAULT 5." in proxy_log and proxy_log.count("CONNECT ") >= 6, proxy_log
    world_log = (plan.log_dir / "world.log").read_text()
    assert "link command" not in world_log and "abort" not in world_log
    foreign_log = (plan.log_dir / "foreign.log").read_text()
    assert (
        f"no world of swarm 'sec-demo' after 5 s: no zenoh node answers at "
        f"{plan.front_world} (nothing listens there or it is unreachable, or its TLS "
        "certificates are not of this swarm's CA)" in foreign_log
    ), foreign_log


def test_secure_zenoh_config_is_tls_only_with_mutual_tls_and_default_deny(certs):
    from protocol.zenoh_config import ZenohConfigError, make_zenoh_config

    profile = load_identity(certs, "world").profile()
    config = make_zenoh_config("peer", listen=["tls/127.0.0.1:0"], secure=profile)
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"] == str(
        certs.resolve() / "ca.pem"
    )
    assert tls["listen_certificate"] == str(certs.resolve() / "world.pem")
    block = json.loads(config.get_json("access_control"))
    assert block["enabled"] is True and block["default_permission"] == "deny"
    with pytest.raises(ZenohConfigError, match="tls/ endpoints only"):
        make_zenoh_config("peer", listen=["tcp/127.0.0.1:0"], secure=profile)
    with pytest.raises(ZenohConfigError, match="needs certificates"):
        make_zenoh_config("peer", connect=["tls/127.0.0.1:7447"])
