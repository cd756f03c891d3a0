"""A userspace fault proxy for TCP links (this kernel has no ``netem``/``tbf``): seeded, scripted.

``python -m deploy.runtime.fault_proxy --script faults.toml --route 127.0.0.1:9001=127.0.0.1:7447
...`` listens on each route's front address and forwards every connection to its back address (TCP,
so it works between processes on one machine or between network-namespace hosts). Per direction of
each connection, every chunk of bytes read is delivered

* after a latency drawn uniformly from ``latency_ms +- jitter_ms`` (clipped at 0), never before
  the previous chunk (TCP keeps order: jitter delays, it does not reorder);
* no faster than ``bandwidth_bytes_per_s`` (0: unlimited), a chunk taking ``len / rate`` seconds;
* not during a ``stall`` (nothing moves for ``duration_s``; bytes wait in the proxy);
* and every connection open at a ``reset`` is aborted with a TCP RST; for ``duration_s`` after it
  new connections are refused (reset at once) too, as a link that is down.

The script (TOML)::

    seed = 7
    latency_ms = 50.0
    jitter_ms = 20.0
    bandwidth_bytes_per_s = 0
    [[event]]
    at_s = 12.0            # seconds after the proxy started
    action = "reset"       # or "stall"
    duration_s = 0.0

``kill -USR1 <proxy pid>`` resets every connection at once (for tests and demos that want a reset at
a given step rather than a given time). Latencies come from
``numpy.random.default_rng(SeedSequence([seed, connection_index, direction]))`` (connections
numbered in accept order), so a run's faults are reproducible. The proxy prints ``FAULT_PROXY
READY`` on stdout when it listens, one ``FAULT <t> <action> <duration_s> <unix time>`` line per
event, ``CONNECT <t> <index> <back address>`` per connection made, and ``FAULT_PROXY STOPPED
connections=.. resets=.. bytes=..`` at the end.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import socket
import struct
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from deploy.config import read_toml_file

ACTIONS = ("reset", "stall")
READY_LINE = "FAULT_PROXY READY"
CHUNK_BYTES = 65536


class FaultScriptError(ValueError):
    """A fault script that cannot be used (the message names the file and the field)."""


@dataclass(frozen=True)
class FaultEvent:
    at_s: float
    action: str
    duration_s: float = 0.0


@dataclass(frozen=True)
class FaultScript:
    seed: int = 0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    bandwidth_bytes_per_s: float = 0.0
    events: tuple[FaultEvent, ...] = ()

    def stall_end(self, t_s: float) -> float:
        """The end of the stall that covers time ``t_s``, or ``t_s`` if none does."""
        for event in self.events:
            if event.action == "stall" and event.at_s <= t_s < event.at_s + event.duration_s:
                return event.at_s + event.duration_s
        return t_s

    def link_down(self, t_s: float) -> bool:
        return any(
            e.action == "reset" and e.at_s <= t_s < e.at_s + e.duration_s for e in self.events
        )


def load_fault_script(path: Path) -> FaultScript:
    data = read_toml_file(path, "fault script", FaultScriptError)
    return fault_script_from_dict(data, str(path))


def fault_script_from_dict(data: dict, where: str = "fault script") -> FaultScript:
    known = {"seed", "latency_ms", "jitter_ms", "bandwidth_bytes_per_s", "event"}
    unknown = set(data) - known
    if unknown:
        raise FaultScriptError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FaultScriptError(f"{where}: seed must be an int >= 0, got {seed!r}")
    values = {}
    for name in ("latency_ms", "jitter_ms", "bandwidth_bytes_per_s"):
        value = data.get(name, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1e12:
            raise FaultScriptError(f"{where}: {name} must be a number >= 0, got {value!r}")
        values[name] = float(value)
    if values["jitter_ms"] > values["latency_ms"]:
        raise FaultScriptError(
            f"{where}: jitter_ms ({values['jitter_ms']}) must not exceed latency_ms "
            f"({values['latency_ms']})"
        )
    events = []
    for k, event in enumerate(data.get("event", [])):
        if not isinstance(event, dict) or set(event) - {"at_s", "action", "duration_s"}:
            raise FaultScriptError(
                f"{where}: event {k} must be a table with at_s, action, duration_s"
            )
        action = event.get("action")
        if action not in ACTIONS:
            raise FaultScriptError(
                f"{where}: event {k}: action must be one of {ACTIONS}, got {action!r}"
            )
        at_s, duration_s = event.get("at_s"), event.get("duration_s", 0.0)
        for name, value in (("at_s", at_s), ("duration_s", duration_s)):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not 0 <= value < 1e6
            ):
                raise FaultScriptError(
                    f"{where}: event {k}: {name} must be a number of seconds >= 0, got {value!r}"
                )
        if action == "stall" and duration_s <= 0:
            raise FaultScriptError(f"{where}: event {k}: a stall needs duration_s > 0")
        events.append(FaultEvent(float(at_s), action, float(duration_s)))
    return FaultScript(seed=seed, events=tuple(sorted(events, key=lambda e: e.at_s)), **values)


def parse_route(text: str) -> tuple[tuple[str, int], tuple[str, int]]:
    """``FRONT_HOST:PORT=BACK_HOST:PORT`` -> ((front host, port), (back host, port))."""
    try:
        front, back = text.split("=")
        pair = []
        for part in (front, back):
            host, port = part.rsplit(":", 1)
            pair.append((host.strip("[]"), int(port)))
        return pair[0], pair[1]
    except ValueError:
        raise FaultScriptError(
            f"route {text!r} must look like 127.0.0.1:9001=127.0.0.1:7447"
        ) from None


@dataclass
class _Direction:
    """Delivery times of one direction of one connection (eq: t = max(prev, read + latency, stall
    end))."""

    script: FaultScript
    rng: np.random.Generator
    last_delivery_s: float = 0.0

    def delivery_time(self, read_s: float, n_bytes: int) -> float:
        low = max(0.0, self.script.latency_ms - self.script.jitter_ms) / 1e3
        high = (self.script.latency_ms + self.script.jitter_ms) / 1e3
        latency_s = float(self.rng.uniform(low, high)) if high > 0 else 0.0
        t = max(self.last_delivery_s, read_s + latency_s)
        if self.script.bandwidth_bytes_per_s > 0:
            t = max(t, self.last_delivery_s + n_bytes / self.script.bandwidth_bytes_per_s)
        t = self.script.stall_end(t)
        self.last_delivery_s = t
        return t


@dataclass
class FaultProxy:
    """The proxy's state; ``serve`` runs it on the current asyncio loop until ``stop`` is set."""

    script: FaultScript
    routes: list[tuple[tuple[str, int], tuple[str, int]]]
    connections: int = 0
    resets: int = 0
    bytes_forwarded: int = 0
    _open: set = field(default_factory=set)
    _start: float = field(default_factory=time.monotonic)

    def now(self) -> float:
        return time.monotonic() - self._start

    async def serve(self, stop: asyncio.Event, on_ready=None) -> None:
        servers = [
            await asyncio.start_server(lambda r, w, back=back: self._accept(r, w, back), host, port)
            for (host, port), back in self.routes
        ]
        self._start = time.monotonic()
        if on_ready is not None:
            on_ready()
        events = asyncio.ensure_future(self._run_events())
        await stop.wait()
        events.cancel()
        for server in servers:
            server.close()
        for writer in list(self._open):
            _abort(writer)
        others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in others:
            task.cancel()
        await asyncio.gather(*others, return_exceptions=True)

    async def _run_events(self) -> None:
        for event in self.script.events:
            await asyncio.sleep(max(0.0, event.at_s - self.now()))
            if event.action == "reset":
                self.reset_now(event.duration_s)
            else:
                print(
                    f"FAULT {self.now():.3f} stall {event.duration_s:g} {time.time():.3f}",
                    flush=True,
                )

    def reset_now(self, duration_s: float = 0.0) -> None:
        """Abort every open connection with a RST (also on SIGUSR1: ``kill -USR1 <proxy pid>``)."""
        print(f"FAULT {self.now():.3f} reset {duration_s:g} {time.time():.3f}", flush=True)
        if duration_s > 0:
            self.script = replace(
                self.script,
                events=(*self.script.events, FaultEvent(self.now(), "reset", duration_s)),
            )
        self.resets += 1
        for writer in list(self._open):
            _abort(writer)

    async def _accept(self, reader, writer, back) -> None:
        if self.script.link_down(self.now()):
            _abort(writer)
            return
        index = self.connections
        self.connections += 1
        try:
            back_reader, back_writer = await asyncio.open_connection(*back)
        except OSError:
            _abort(writer)
            return
        self._open |= {writer, back_writer}
        print(f"CONNECT {self.now():.3f} {index} {back[0]}:{back[1]}", flush=True)
        directions = [
            _Direction(
                self.script,
                np.random.default_rng(np.random.SeedSequence([self.script.seed, index, d])),
            )
            for d in (0, 1)
        ]
        pumps = [
            asyncio.ensure_future(self._pump(reader, back_writer, directions[0])),
            asyncio.ensure_future(self._pump(back_reader, writer, directions[1])),
        ]
        await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        for pump in pumps:
            pump.cancel()
        for w in (writer, back_writer):
            self._open.discard(w)
            _abort(w)

    async def _pump(self, reader, writer, direction: _Direction) -> None:
        queue: asyncio.Queue = asyncio.Queue()

        async def deliver() -> None:
            while True:
                at_s, data = await queue.get()
                if data is None:
                    return
                await asyncio.sleep(max(0.0, at_s - self.now()))
                writer.write(data)
                await writer.drain()
                self.bytes_forwarded += len(data)

        sender = asyncio.ensure_future(deliver())
        try:
            while True:
                data = await reader.read(CHUNK_BYTES)
                if not data:
                    break
                queue.put_nowait((direction.delivery_time(self.now(), len(data)), data))
            queue.put_nowait((0.0, None))
            await sender
        except (ConnectionError, OSError):
            pass
        finally:
            sender.cancel()


def _abort(writer) -> None:
    """Close with a TCP RST (SO_LINGER 0), as a link that breaks, not one that says goodbye."""
    sock = writer.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    writer.transport.abort()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.runtime.fault_proxy", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--script", type=Path, required=True, help="fault script (TOML)")
    parser.add_argument(
        "--route", action="append", required=True, help="FRONT_HOST:PORT=BACK_HOST:PORT"
    )
    args = parser.parse_args(argv)
    try:
        script = load_fault_script(args.script)
        routes = [parse_route(r) for r in args.route]
    except FaultScriptError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    proxy = FaultProxy(script, routes)

    async def run() -> None:
        import signal

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        loop.add_signal_handler(signal.SIGUSR1, proxy.reset_now)
        await proxy.serve(stop, on_ready=lambda: print(READY_LINE, flush=True))

    try:
        asyncio.run(run())
    except OSError as error:
        print(f"error: cannot listen: {error}", file=sys.stderr)
        return 2
    print(
        f"FAULT_PROXY STOPPED connections={proxy.connections} resets={proxy.resets} "
        f"bytes={proxy.bytes_forwarded}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
