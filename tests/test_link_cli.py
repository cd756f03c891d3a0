"""`swarm link`: parsing shared with scenario files, error lines, and partition/heal of a real
running swarm.

The swarm test starts `swarm run` (5 agents, lockstep) as OS processes, partitions it through the
`swarm link` CLI mid-run, heals it, and checks in run.mcap that every robot fused exactly the
robots of its connected component: split while partitioned, all five again after the heal.
"""

from __future__ import annotations

import inspect
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from helpers_processes import assert_no_orphans, swarm_cli, unique_swarm_id
from typer.testing import CliRunner

from deploy.cli import link as cli_link
from deploy.cli.app import app
from deploy.config import load_scenario
from deploy.runs.recorder import read_recording
from deploy.runtime.link_client import LinkClientError, send_link_command
from deploy.runtime.link_commands import CLI_ACTIONS, LinkSyntaxError, link_command, parse_cli_event
from deploy.runtime.processes import pids_with_cmdline_containing, start_process, stop_processes
from protocol import LinkCommand
from protocol.zenoh_config import free_tcp_port
from world.link_events import LINK_ACTIONS

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "deploy" / "scenarios"
runner = CliRunner()


# ---- parsing (no swarm) ------------------------------------------------------------------------
def test_cli_actions_are_the_scenario_actions_plus_list():
    assert (*LINK_ACTIONS, "list") == CLI_ACTIONS
    assert set(LINK_ACTIONS) == {"cut", "restore", "partition", "heal"}


def test_cli_words_give_the_same_events_as_the_shipped_scenario():
    from_file = load_scenario(SCENARIOS / "partition_heal.toml", 5, 400)
    typed = [
        parse_cli_event("partition", ["0,1,2", "3,4"]),
        parse_cli_event("cut", ["3", "4"]),
        parse_cli_event("heal", []),
    ]
    assert [(e.action, e.pair, e.groups) for e in typed] == [
        (e.action, e.pair, e.groups) for e in from_file
    ]


@pytest.mark.parametrize(
    "action, words, message",
    [
        ("cut", ["1", "1"], "two different robot ids"),
        ("cut", ["-1", "2"], "non-negative integer"),
        ("cut", ["0"], "two robot ids"),
        ("restore", ["0", "x"], "non-negative integer"),
        ("partition", [], "at least one group"),
        ("partition", ["0,1", "1,2"], "two partition groups"),
        ("partition", ["0,,1"], "comma-separated"),
        ("partition", ["0,1", ""], "comma-separated"),
        ("partition", ["0;1"], "non-negative integer"),
        ("heal", ["now"], "takes no arguments"),
        ("cut", ["0", "999"], "too large"),
    ],
)
def test_bad_words_are_one_clear_error(action, words, message):
    with pytest.raises(LinkSyntaxError, match=message):
        parse_cli_event(action, words)


def test_link_command_of_events():
    sid = "demo"
    assert link_command(parse_cli_event("cut", ["4", "1"]), sid) == LinkCommand(
        sid, "cut", pairs=((1, 4),)
    )
    assert link_command(parse_cli_event("heal", []), sid) == LinkCommand(sid, "heal")
    two = link_command(parse_cli_event("partition", ["3,4", "0,1,2"]), sid)
    assert set(two.groups) == {(0, 1, 2), (3, 4)}
    # one group (as in isolate_robot0.toml): sent as it is, the world puts the rest in a group of
    # its own
    one = link_command(load_scenario(SCENARIOS / "isolate_robot0.toml", 5, 400)[0], sid)
    assert one.groups == ((0,),) and one.at_step is None
    assert link_command(parse_cli_event("heal", []), sid, at_step=7).at_step == 7


@pytest.mark.parametrize(
    "args, message",
    [
        (["cut", "2", "2"], "two different robot ids"),
        (["cut", "-1", "2"], "I must be a non-negative integer, got '-1'"),
        (["partition", "0,1,2", "2,3"], "a robot appears in two partition groups"),
        (["partition", "0,a"], "robot id must be a non-negative integer"),
        (["heal", "--swarm-id", "Bad Id"], "--swarm-id"),
        (["heal", "--connect", "127.0.0.1:7447"], "--connect"),
        (["heal", "--timeout-s", "0"], "--timeout-s"),
    ],
)
def test_cli_bad_syntax_exits_2_with_one_line(args, message):
    env = {"SWARM_ID": "demo", "SWARM_CONNECT": "tcp/127.0.0.1:7447"}
    result = runner.invoke(app, ["link", *args], env=env)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert "Traceback" not in result.output


def test_cli_without_swarm_id_or_endpoint_says_what_to_export():
    result = runner.invoke(app, ["link", "list"], env={"SWARM_ID": None, "SWARM_CONNECT": None})
    assert result.exit_code == 2 and "SWARM_ID" in result.stderr
    result = runner.invoke(app, ["link", "list", "--swarm-id", "demo"], env={"SWARM_CONNECT": None})
    assert result.exit_code == 2 and "SWARM_CONNECT" in result.stderr


SHARED = ["--swarm-id", "--connect", "--timeout-s", "--zenoh-config", "--secure", "--at-step"]


def test_shared_options_are_declared_once_and_listed_in_every_commands_help():
    overview = runner.invoke(app, ["link", "--help"], env={"COLUMNS": "200"})
    assert overview.exit_code == 0 and all(option in overview.output for option in SHARED)
    for action in (*CLI_ACTIONS, "play"):
        result = runner.invoke(app, ["link", action, "--help"], env={"COLUMNS": "200"})
        assert result.exit_code == 0, result.output
        shared = result.output.split("Options of `swarm link`")[1]
        assert all(option in shared for option in SHARED), (action, result.output)
    for command in cli_link.app.registered_commands:  # no command declares them again
        names = set(inspect.signature(command.callback).parameters)
        assert not names & {"swarm_id", "connect", "timeout_s", "zenoh_config", "secure"}, names


@pytest.mark.parametrize(
    "args",
    [
        ["link", "--swarm-id", "Bad Id", "heal"],  # before the command
        ["link", "heal", "--swarm-id", "Bad Id"],  # after it, as before issue 22
        ["link", "heal", "--swarm-id=Bad Id"],
        [
            "link",
            "--timeout-s",
            "3",
            "heal",
            "--connect",
            "tcp/127.0.0.1:9",
            "--swarm-id",
            "Bad Id",
        ],
    ],
)
def test_shared_options_work_before_or_after_the_command(args):
    result = runner.invoke(app, args, env={"SWARM_ID": None, "SWARM_CONNECT": "tcp/127.0.0.1:9"})
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "error: --swarm-id: swarm_id 'Bad Id' must match [a-z0-9_-]{1,32}"
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["list", "--at-step", "3"], "swarm link list takes no --at-step (it changes nothing)"),
        (["play", "x.toml", "--at-step", "3"], "swarm link play takes no --at-step"),
        (["cut", "0", "1", "--swarm-id"], "Option '--swarm-id' requires an argument"),
        (["cut", "0", "1", "--at-step", "0"], "--at-step"),
    ],
)
def test_shared_option_misuse_is_one_line(args, message):
    env = {"SWARM_ID": "demo", "SWARM_CONNECT": "tcp/127.0.0.1:7447"}
    result = runner.invoke(app, ["link", *args], env=env)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines


def test_moving_shared_options_keeps_words_and_stops_at_double_dash():
    names = {"--swarm-id", "--at-step"}
    commands = {"cut", "heal"}
    assert cli_link._shared_options_first(
        ["cut", "-1", "2", "--at-step", "5"], commands, names
    ) == ["--at-step", "5", "cut", "-1", "2"]
    assert cli_link._shared_options_first(
        ["--swarm-id", "cut", "heal", "--at-step=4", "--", "--swarm-id", "x"], commands, names
    ) == ["--swarm-id", "cut", "--at-step=4", "heal", "--", "--swarm-id", "x"]
    assert cli_link._shared_options_first(["--help"], commands, names) == ["--help"]


def test_no_swarm_at_endpoint_is_one_line_and_exit_3():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    started = time.monotonic()
    result = runner.invoke(
        app, ["link", "heal", "--swarm-id", "nobody", "--connect", endpoint, "--timeout-s", "2"]
    )
    assert time.monotonic() - started < 10
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"error: no swarm 'nobody' answered at {endpoint}"
    ), result.stderr
    assert "Traceback" not in result.output


# ---- a real swarm ------------------------------------------------------------------------------
# The commands that change the links (partition, heal, play) run the `swarm link` app in this
# process: each costs a zenoh session's start-up (~10 steps of this swarm), not a python one (~150
# steps on a loaded machine), so the run needs no long tail of padding steps. Three commands (a
# rejected cut, a wrong swarm id, a swarm gone) still run as `swarm link` processes, the first two
# while the links change.
# long enough that the run is still going when those two processes ask, even when the swarm steps
# fast (about 10 steps/s) and they start slowly (a few seconds on a loaded machine)
STEPS = 160
# the played cut's step, this far beyond the heal: beyond where the world gets while `link play`
# opens its zenoh session (about 10 steps)
PLAY_AHEAD_STEPS = 50
GROUPS = ([0, 1, 2], [3, 4])


def _link(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        swarm_cli("link", *args),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **(env or {})},
    )


def _link_process(*args: str, env: dict) -> subprocess.Popen:
    """`swarm link ARGS` started in the background (read it with .communicate())."""
    return subprocess.Popen(
        swarm_cli("link", *args),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
        start_new_session=True,  # a group of its own, as stop_processes expects
    )


def _link_here(*args: str, env: dict):
    """`swarm link ARGS` run in this process (the same typer app as the console script)."""
    return runner.invoke(app, ["link", *args], env={"COLUMNS": "200", **env})


def _applies_from(result) -> int:
    match = re.search(r"applies from step (\d+)", result.stdout)
    assert result.exit_code == 0 and match, result.stdout + result.stderr
    return int(match.group(1))


def _world_step(endpoint: str, swarm_id: str) -> int:
    return (
        send_link_command(
            endpoint, swarm_id, LinkCommand(swarm_id, "list"), timeout_s=5.0
        ).applies_from_step
        - 1
    )


def _wait_for_step(
    endpoint: str, swarm_id: str, step: int, proc: subprocess.Popen, timeout_s: float
) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"`swarm run` ended (code {proc.returncode}) before step {step}"
        try:
            now = _world_step(endpoint, swarm_id)
            if now >= step:
                return now
        except LinkClientError:
            pass  # the world is not up yet
        time.sleep(0.1)
    raise AssertionError(f"the world did not reach step {step} within {timeout_s} s")


def _endpoint_from_log(log: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        match = (
            re.search(r"world endpoint (tcp/127\.0\.0\.1:\d+)", log.read_text(errors="replace"))
            if log.is_file()
            else None
        )
        if match:
            return match.group(1)
        assert proc.poll() is None, log.read_text(errors="replace")[-2000:]
        time.sleep(0.1)
    raise AssertionError(f"`swarm run` printed no world endpoint in {timeout_s} s")


def _check_owners_are_components(log, steps: range) -> None:
    for k in steps:
        for component in log.components[k]:
            for i in component:
                assert sorted(log.fused_owners[k][i]) == component, (
                    f"step {k}: robot {i} fused {log.fused_owners[k][i]}, "
                    f"its component is {component}"
                )


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_partition_and_heal_a_running_swarm_through_the_cli(tmp_path, model_path):
    model = model_path
    swarm_id = unique_swarm_id("link")
    out = tmp_path / "run"
    launcher_log = tmp_path / "launcher.log"
    link_processes: list[subprocess.Popen] = []
    proc = start_process(
        swarm_cli(
            "run",
            "--robots",
            "5",
            "--steps",
            str(STEPS),
            "--particles",
            "100",
            "--model",
            str(model),
            "--swarm-id",
            swarm_id,
            "--out",
            str(out),
        ),
        launcher_log,
        env={**os.environ, "COLUMNS": "200"},
    )
    try:
        endpoint = _endpoint_from_log(launcher_log, proc)
        exported = {
            "SWARM_ID": swarm_id,
            "SWARM_CONNECT": endpoint,
        }  # as a user in another terminal would
        _wait_for_step(endpoint, swarm_id, 3, proc, timeout_s=90)

        # two `swarm link` processes, answered while the links change below
        rejecting = _link_process("cut", "0", "7", env=exported)  # no robot 7 in this swarm
        wrong_id = ["--swarm-id", "not-this-swarm", "--connect", endpoint, "--timeout-s", "1"]
        asking_wrong = _link_process("list", *wrong_id, env={})
        link_processes += [rejecting, asking_wrong]

        parted = _link_here("partition", "0,1,2", "3,4", env=exported)
        partition_step = _applies_from(parted)
        assert "partition [0, 1, 2] | [3, 4]" in parted.stdout, parted.stdout
        _wait_for_step(endpoint, swarm_id, partition_step + 10, proc, timeout_s=60)
        healed = _link_here("heal", "--swarm-id", swarm_id, "--connect", endpoint, env={})
        heal_step = _applies_from(healed)
        assert "overrides: none" in healed.stdout, healed.stdout

        scenario = tmp_path / "cut.toml"
        scenario.write_text(
            f'[[event]]\nstep = {heal_step + PLAY_AHEAD_STEPS}\naction = "cut"\npair = [3, 4]\n'
        )
        played = _link_here("play", str(scenario), env=exported)
        found = re.search(r"step (\d+): cut -> applies from step (\d+)", played.stdout)
        assert (
            played.exit_code == 0 and found and int(found.group(1)) == heal_step + PLAY_AHEAD_STEPS
        ), played.stdout + played.stderr
        cut_step = int(found.group(2))
        # scheduled: exactly at its step
        assert cut_step == heal_step + PLAY_AHEAD_STEPS, played.stdout

        rejected_out, rejected_err = rejecting.communicate(timeout=60)
        # exit code 3 here would mean the run was over before this process asked
        assert rejecting.returncode == 1 and "rejected" in rejected_out, rejected_out + rejected_err
        _, wrong_err = asking_wrong.communicate(timeout=60)
        assert asking_wrong.returncode == 3 and "no swarm 'not-this-swarm' answered" in wrong_err, (
            wrong_err
        )
        assert cut_step + 5 < STEPS, f"the run was too fast: the cut applied at step {cut_step}"

        assert proc.wait(timeout=120) == 0, launcher_log.read_text(errors="replace")[-3000:]
    finally:
        stop_processes([proc, *link_processes])
        for pid, _ in pids_with_cmdline_containing(
            swarm_id
        ):  # our own children, if the launcher died
            os.kill(pid, 9)
    assert_no_orphans(swarm_id)
    after = _link("list", "--swarm-id", swarm_id, "--connect", endpoint, "--timeout-s", "1")
    assert after.returncode == 3 and "no swarm" in after.stderr and "Traceback" not in after.stderr

    log = read_recording(out / "run.mcap")
    assert log.n_steps == STEPS
    events = [(e["step"], e["action"]) for e in log.link_events]
    assert events == [(partition_step, "partition"), (heal_step, "heal"), (cut_step, "cut")], (
        log.link_events
    )
    before, split, merged = (
        range(1, partition_step),
        range(partition_step, heal_step),
        range(heal_step, STEPS),
    )
    for k in split:
        assert all(
            set(c) <= set(GROUPS[0]) or set(c) <= set(GROUPS[1]) for c in log.components[k]
        ), f"step {k}: components {log.components[k]} cross the partition"
    assert [sorted(c) for c in log.components[heal_step]] == [
        [0, 1, 2, 3, 4]
    ]  # the range graph is connected
    assert [sorted(c) for c in log.components[partition_step - 1]] == [[0, 1, 2, 3, 4]]
    _check_owners_are_components(log, before)
    _check_owners_are_components(log, split)
    _check_owners_are_components(log, merged)
    print(
        f"partition from step {partition_step}, heal from {heal_step}, "
        f"played cut from {cut_step} of {STEPS}"
    )
