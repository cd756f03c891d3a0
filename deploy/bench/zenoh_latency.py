"""One-hop Zenoh latency on this machine: ``python -m deploy.bench.zenoh_latency``.

Two OS processes, one peer session each, on 127.0.0.1: this one publishes a gossip-sized payload
(~200 B) on robot 0's gossip key, the echo process answers on robot 1's. Both hand samples from
zenoh's thread to their main thread through a queue, as the swarm's nodes do, so the numbers
include that hop. Prints the median and p95 one-way latency (RTT / 2) over ``--count`` pings.
"""

from __future__ import annotations

import argparse
import queue
import subprocess
import sys
import time

import numpy as np
import zenoh

from protocol import SwarmKeys
from protocol.zenoh_config import free_tcp_port, make_zenoh_config

BENCH_SWARM_ID = "bench-latency"
STOP_PAYLOAD = b"stop"


def _pusher(inbox: queue.Queue):
    def push(sample) -> None:
        inbox.put(sample.payload.to_bytes())

    return push


def echo(port: int) -> None:
    """The far end: every sample on gossip/0 goes back on gossip/1 until STOP_PAYLOAD."""
    keys = SwarmKeys(BENCH_SWARM_ID)
    inbox: queue.Queue = queue.Queue()
    config = make_zenoh_config("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(config) as session:
        subscriber = session.declare_subscriber(keys.gossip(0), _pusher(inbox))
        publisher = session.declare_publisher(
            keys.gossip(1), congestion_control=zenoh.CongestionControl.BLOCK
        )
        print("ready", flush=True)
        while True:
            payload = inbox.get(timeout=60.0)
            if payload == STOP_PAYLOAD:
                break
            publisher.put(payload)
        subscriber.undeclare()
        publisher.undeclare()


def ping(port: int, count: int, payload_bytes: int, warmup: int) -> np.ndarray:
    """Round-trip times [s] of ``count`` pings (after ``warmup`` unmeasured ones)."""
    keys = SwarmKeys(BENCH_SWARM_ID)
    inbox: queue.Queue = queue.Queue()
    payload = bytes(np.random.default_rng(0).integers(0, 256, payload_bytes, dtype=np.uint8))
    config = make_zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"])
    rtts_s = np.empty(count)
    with zenoh.open(config) as session:
        subscriber = session.declare_subscriber(keys.gossip(1), _pusher(inbox))
        publisher = session.declare_publisher(
            keys.gossip(0), congestion_control=zenoh.CongestionControl.BLOCK
        )
        deadline = time.monotonic() + 20.0
        while True:  # until the route exists both ways
            publisher.put(payload)
            try:
                inbox.get(timeout=0.1)
                break
            except queue.Empty:
                if time.monotonic() > deadline:
                    raise RuntimeError("the echo process never answered") from None
        while not inbox.empty():
            inbox.get()
        for index in range(warmup + count):
            started = time.perf_counter()
            publisher.put(payload)
            inbox.get(timeout=5.0)
            if index >= warmup:
                rtts_s[index - warmup] = time.perf_counter() - started
        publisher.put(STOP_PAYLOAD)
        time.sleep(0.1)
        subscriber.undeclare()
        publisher.undeclare()
    return rtts_s


def measure_one_hop_s(count: int = 2000, payload_bytes: int = 200, warmup: int = 200) -> np.ndarray:
    """One-way latencies [s] (RTT / 2) against an echo process started here (and stopped)."""
    port = free_tcp_port()
    far = subprocess.Popen(
        [sys.executable, "-m", "deploy.bench.zenoh_latency", "--echo", str(port)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if far.stdout.readline().strip() != "ready":
            raise RuntimeError("the echo process did not start")
        return ping(port, count, payload_bytes, warmup) / 2.0
    finally:
        try:
            far.wait(timeout=10)
        except subprocess.TimeoutExpired:
            far.kill()
            far.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000, help="measured pings")
    parser.add_argument("--payload-bytes", type=int, default=200, help="payload size [B]")
    parser.add_argument("--echo", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo is not None:
        echo(args.echo)
        return
    if args.count < 1 or not 1 <= args.payload_bytes <= 1 << 16:
        parser.error("--count must be >= 1 and --payload-bytes in [1, 65536]")
    one_way_s = measure_one_hop_s(args.count, args.payload_bytes)
    us = one_way_s * 1e6
    print(
        f"zenoh one-hop latency, 127.0.0.1, {args.payload_bytes} B payload, {args.count} pings "
        f"(RTT/2, queue hand-off included): median {np.median(us):.0f} us, p95 "
        f"{np.percentile(us, 95):.0f} us, "
        f"min {us.min():.0f} us"
    )


if __name__ == "__main__":
    main()
