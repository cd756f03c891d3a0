"""The userspace fault proxy: delivery times on hand-built inputs, real sockets through it, and
a realtime swarm through it (on time, back after a reset). The lockstep swarm through the proxy
(== `swarm sim`) is tests/test_secure.py's process test."""

from __future__ import annotations

import asyncio
import datetime as dt
import os
import re
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    swarm_cli,
    unique_swarm_id,
    wait_for_text,
    write_test_config,
)

from deploy.runtime.fault_proxy import (
    FaultProxy,
    FaultScript,
    FaultScriptError,
    _Direction,
    fault_script_from_dict,
    load_fault_script,
    parse_route,
)
from deploy.runtime.processes import pids_with_cmdline_containing, stop_processes
from protocol.zenoh_config import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]


# ---- delivery times -------------------------------------------------------------------------
def _direction(seed: int = 3, **values) -> _Direction:
    return _Direction(FaultScript(seed=seed, **values), np.random.default_rng(seed))


def test_latency_with_jitter_stays_in_its_band_and_never_reorders():
    d = _direction(latency_ms=50.0, jitter_ms=20.0)
    times = [d.delivery_time(0.001 * k, 100) for k in range(200)]
    read = 0.001 * np.arange(200)
    assert np.all(np.diff(times) >= 0)  # TCP order kept
    assert np.all(np.asarray(times) - read >= 0.030 - 1e-12)
    first = [
        d.delivery_time(10.0 * k, 1) - 10.0 * k for k in range(1, 200)
    ]  # far apart: pure latency
    assert min(first) >= 0.030 and max(first) <= 0.070 and np.std(first) > 0.008
    again = _direction(latency_ms=50.0, jitter_ms=20.0)
    assert [again.delivery_time(0.001 * k, 100) for k in range(200)] == times  # seeded
    other = _direction(seed=4, latency_ms=50.0, jitter_ms=20.0)
    assert [other.delivery_time(0.001 * k, 100) for k in range(200)] != times


def test_bandwidth_limit_spaces_chunks_by_their_size():
    d = _direction(bandwidth_bytes_per_s=10_000.0)
    times = [d.delivery_time(0.0, 1000) for _ in range(10)]
    # 1000 B takes 0.1 s
    assert times == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])


def test_a_stall_holds_bytes_until_it_ends():
    script = fault_script_from_dict(
        {"event": [{"at_s": 1.0, "action": "stall", "duration_s": 0.5}]}
    )
    d = _Direction(script, np.random.default_rng(0))
    assert d.delivery_time(0.5, 10) == 0.5
    assert d.delivery_time(1.2, 10) == 1.5
    assert d.delivery_time(1.6, 10) == 1.6


def test_bad_fault_scripts_are_one_clear_error(tmp_path):
    with pytest.raises(FaultScriptError, match=r"jitter_ms .* must not exceed latency_ms"):
        fault_script_from_dict({"latency_ms": 10, "jitter_ms": 20})
    with pytest.raises(FaultScriptError, match="action must be one of"):
        fault_script_from_dict({"event": [{"at_s": 1, "action": "explode"}]})
    with pytest.raises(FaultScriptError, match="a stall needs duration_s > 0"):
        fault_script_from_dict({"event": [{"at_s": 1, "action": "stall"}]})
    with pytest.raises(FaultScriptError, match="unknown keys"):
        fault_script_from_dict({"latency": 5})
    with pytest.raises(FaultScriptError, match="fault script not found"):
        load_fault_script(tmp_path / "none.toml")
    with pytest.raises(FaultScriptError, match="must look like"):
        parse_route("127.0.0.1:1")


# ---- real sockets through the proxy ---------------------------------------------------------
class _Echo:
    """A TCP echo server on a free loopback port (one thread per connection)."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn) -> None:
        with conn:
            try:
                while data := conn.recv(65536):
                    conn.sendall(data)
            except OSError:
                pass


class _ProxyThread:
    def __init__(self, script: FaultScript, back_port: int) -> None:
        self.port = free_tcp_port()
        self.proxy = FaultProxy(script, [(("127.0.0.1", self.port), ("127.0.0.1", back_port))])
        self.ready = threading.Event()
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.ready.wait(10)

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.stop = asyncio.Event()
        self.loop.run_until_complete(self.proxy.serve(self.stop, on_ready=self.ready.set))

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(10)


def _round_trip(sock, payload: bytes) -> float:
    started = time.perf_counter()
    sock.sendall(payload)
    got = b""
    while len(got) < len(payload):
        got += sock.recv(65536)
    assert got == payload
    return time.perf_counter() - started


def test_real_connection_gets_latency_bandwidth_and_a_reset():
    echo = _Echo()
    script = fault_script_from_dict(
        {"seed": 1, "latency_ms": 50, "jitter_ms": 20, "bandwidth_bytes_per_s": 400_000}
    )
    proxy = _ProxyThread(script, echo.port)
    try:
        with socket.create_connection(("127.0.0.1", proxy.port)) as sock:
            rtts = [_round_trip(sock, b"ping %d" % k) for k in range(5)]
            assert min(rtts) >= 0.060  # two one-way latencies of >= 30 ms
            # 100 kB at 400 kB/s (both ways pipelined)
            assert _round_trip(sock, bytes(100_000)) >= 0.25
            # as on SIGUSR1: down for 1 s
            proxy.loop.call_soon_threadsafe(proxy.proxy.reset_now, 1.0)
            time.sleep(0.2)
            with pytest.raises(OSError):  # reset by the proxy (RST): the link broke
                sock.sendall(b"after the reset")
                if not sock.recv(10):
                    raise ConnectionResetError("closed")
        # link still down: refused
        with socket.create_connection(("127.0.0.1", proxy.port)) as sock, pytest.raises(OSError):
            sock.sendall(b"x")
            if not sock.recv(10):
                raise ConnectionResetError("closed")
        time.sleep(1.0)
        with socket.create_connection(("127.0.0.1", proxy.port)) as sock:  # back up
            assert _round_trip(sock, b"again") >= 0.060
    finally:
        proxy.close()
        echo.server.close()
    assert proxy.proxy.resets == 1 and proxy.proxy.connections >= 2


# ---- real swarms through the proxy ----------------------------------------------------------
def _run(args: list[str], timeout_s: float = 200.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        swarm_cli(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
    )


def _step_times(world_log: str) -> dict[int, float]:
    found = re.findall(r"^(\S+ \S+) world INFO step (\d+): \d+/\d+ estimates", world_log, re.M)
    return {int(k): dt.datetime.strptime(t, "%Y-%m-%d %H:%M:%S,%f").timestamp() for t, k in found}


@pytest.mark.slow
def test_realtime_through_the_proxy_stays_on_time_and_recovers_from_a_reset(tmp_path, model_path):
    from deploy.runs.recorder import read_recording

    # a reset loses the step in flight (3 of 60 estimates)
    period_s, lease_s, steps, n, reset_after = 1.0, 2.0, 20, 3, 4
    faults = tmp_path / "faults.toml"
    faults.write_text("seed = 5\nlatency_ms = 50.0\njitter_ms = 20.0\n")
    config = write_test_config(
        tmp_path / "run.toml",
        model_path,
        seed=4,
        steps=steps,
        **{
            "world.n_robots": n,
            "agent.filter.n_particles": 200,
            "agent.gossip_round_timeout_s": 0.3,
        },
    )
    swarm_id = unique_swarm_id("fprt")
    out = tmp_path / "run"
    run = subprocess.Popen(
        swarm_cli(
            "run",
            "--config",
            str(config),
            "--out",
            str(out),
            "--swarm-id",
            swarm_id,
            "--faults",
            str(faults),
            "--mode",
            "realtime",
            "--period-s",
            repr(period_s),
            "--lease-s",
            repr(lease_s),
        ),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for_text(out / "logs" / "world.log", f"step {reset_after}:", 120, [run])
        (proxy_pid,) = [
            pid
            for pid, cmd in pids_with_cmdline_containing("deploy.runtime.fault_proxy")
            if str(faults.resolve()) in cmd
        ]
        os.kill(proxy_pid, signal.SIGUSR1)  # reset every link now
        output, _ = run.communicate(timeout=120)
    finally:
        stop_processes([run])
    assert run.returncode == 0, output
    assert_no_orphans(swarm_id)
    assert_sessions_closed(out / "logs", ["world", "agent_0", "agent_1", "agent_2"])
    proxy_log = (out / "logs" / "fault_proxy.log").read_text()
    reset = re.search(r"^FAULT (\S+) reset \S+ (\S+)$", proxy_log, re.M)
    reset_at = float(reset.group(2))
    after = [
        float(t)
        for t in re.findall(r"^CONNECT (\S+) ", proxy_log, re.M)
        if float(t) > float(reset.group(1))
    ]
    assert len(after) >= 6, proxy_log  # every link made again through the proxy
    times = _step_times((out / "logs" / "world.log").read_text())
    reset_step = min(k for k, t in times.items() if t >= reset_at)
    assert reset_after < reset_step < steps - 4
    recording = read_recording(out / "run.mcap")
    # estimates the world had before the next step
    on_time = np.isfinite(recording.est_poses[:, :, 0])
    fraction = on_time.mean()
    print(
        f"realtime through the proxy: {fraction:.3f} of estimates on time; "
        f"reset at step {reset_step}"
    )
    # the reset costs the step in flight and, since the realtime world is pipelined (step k+1's
    # frames go out while the links are made again), the next one; every other step is on time
    outside = np.ones(len(on_time), dtype=bool)
    outside[reset_step : reset_step + 2] = False
    assert on_time[outside].mean() >= 0.95, on_time.astype(int).T
    back = next(k for k in range(reset_step, steps) if on_time[k].all())
    assert (back - reset_step) * period_s <= lease_s, on_time.astype(int).T
