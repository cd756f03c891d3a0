"""Shared glue of the world and agent processes: logging, stop signals, rate-limited drop logs.

Zenoh callbacks only push onto a ``queue.Queue`` (never block, never call zenoh); the main thread
of each process does all decoding and publishing.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import re
import signal
import sys
import threading
import time
from collections import Counter

import zenoh

from protocol import ProtocolError
from protocol.zenoh_config import make_zenoh_config

SESSION_CLOSED_LINE = "zenoh session closed"
REACH_FIRST_REPORT_S = 5.0  # a node still alone this long after its session opened says so
REACH_REPORT_EVERY_S = 10.0  # ... and again this often while it keeps trying


class LogFileHandler(logging.StreamHandler):
    """A StreamHandler to stderr that remembers a failed write (disk full, a file-size limit)
    instead of printing a traceback where it cannot write anyway: ``log_write_error``."""

    def __init__(self) -> None:
        super().__init__()
        self.write_error: OSError | None = None

    def handleError(self, record: logging.LogRecord) -> None:
        error = sys.exc_info()[1]
        if isinstance(error, OSError):
            self.write_error = self.write_error or error
        else:
            super().handleError(record)


def log_write_error(logger: logging.Logger) -> tuple[str, OSError] | None:
    """(the log file, the first OSError) if a line of ``logger`` could not be written, else
    None."""
    for handler in logger.handlers:
        if isinstance(handler, LogFileHandler) and handler.write_error is not None:
            destination = "stderr"
            with contextlib.suppress(OSError):
                destination = os.readlink("/proc/self/fd/2")  # the log file under `swarm run`
            return destination, handler.write_error
    return None


def make_logger(name: str) -> logging.Logger:
    """A logger writing ``time name level message`` lines to stderr (the process log file)."""
    logger = logging.getLogger(f"swarm.{name}")
    if not logger.handlers:
        handler = LogFileHandler()
        handler.setFormatter(logging.Formatter(f"%(asctime)s {name} %(levelname)s %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False
    return logger


def install_stop_signals() -> threading.Event:
    """SIGINT and SIGTERM set the returned event (the main loop then stops cleanly)."""
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def sample_pusher(inbox: queue.Queue, tag: str):
    """A zenoh callback that copies (tag, key, payload bytes, kind name) onto ``inbox`` and
    returns."""

    def push(sample) -> None:
        kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
        inbox.put((tag, str(sample.key_expr), sample.payload.to_bytes(), kind))

    return push


def gossip_pusher(inbox: queue.Queue):
    """A zenoh callback for gossip samples: copies ("gossip", key, payload bytes, attachment bytes
    or None) onto ``inbox`` (the attachment carries the step: protocol.keys.step_attachment)."""

    def push(sample) -> None:
        attachment = sample.attachment
        attachment = None if attachment is None else attachment.to_bytes()
        inbox.put(("gossip", str(sample.key_expr), sample.payload.to_bytes(), attachment))

    return push


def handle_next_item(inbox: queue.Queue, node: object, timeout_s: float) -> bool:
    """Take one ``(tag, key, payload, extra)`` item off ``inbox`` (waiting at most ``timeout_s``)
    and call ``node.on_<tag>(key, payload, extra)`` on this (the main) thread; ``extra`` is the
    sample kind ("PUT" / "DELETE"), for gossip the attachment. False on timeout."""
    try:
        tag, key, payload, extra = inbox.get(timeout=max(0.0, timeout_s))
    except queue.Empty:
        return False
    getattr(node, f"on_{tag}")(key, payload, extra)
    return True


class DropCounter:
    """Counts rejected messages by reason; logs at most one line per reason every ``interval_s``."""

    def __init__(self, logger: logging.Logger, interval_s: float = 2.0) -> None:
        self.counts: Counter[str] = Counter()
        self._logger = logger
        self._interval_s = interval_s
        self._last_log: dict[str, float] = {}

    def drop(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        now = time.monotonic()
        if now - self._last_log.get(reason, -1e9) >= self._interval_s:
            self._last_log[reason] = now
            self._logger.warning(
                "dropped message (%s, %d so far): %s", reason, self.counts[reason], detail[:200]
            )

    def protocol_error(self, error: ProtocolError, where: str) -> None:
        self.drop(error.reason, f"{where}: {error.message}")


def reach(session, options) -> str:
    """Whom this node's zenoh session reaches, for a one-line diagnosis: the endpoints it was told
    to connect to (or listens on) and how many zenoh peers and routers answer."""
    peers, routers = len(session.info.peers_zid()), len(session.info.routers_zid())
    connect = ", ".join(options.connect)
    listen = ", ".join(options.listen)
    where = f"--connect {connect}" if connect else f"listening on {listen or 'nothing'}"
    if peers + routers:
        return f"{peers} zenoh peer(s) and {routers} router(s) reached ({where})"
    if not connect:
        return f"no zenoh node has connected ({where})"
    why = "nothing listens there or it is unreachable"
    if options.secure is not None:
        why += ", or its TLS certificates are not of this swarm's CA"
    return f"no zenoh node answers at {connect} ({why})"


CLIENT_RETRY_S = 1.0  # a zenoh client that finds no router tries again this often
_ZENOH_SOURCE = re.compile(r"\s*at /\S+?\.rs:\d+")  # " at /root/.cargo/.../orchestrator.rs:447"


def open_session(options, logger: logging.Logger, wait_s: float, stop: threading.Event):
    """zenoh.open for a world or agent node. A peer's session opens whether or not anybody answers
    (it keeps connecting in the background); a client's fails at once when no router answers at
    --connect, so a client tries again every CLIENT_RETRY_S until ``wait_s`` has passed, saying so
    in one line at the first failure and every 10 s. Raises RuntimeError (one line) when it gives
    up or is stopped; returns the open session."""
    started = time.monotonic()
    said_at = None
    while True:
        try:
            return zenoh.open(peer_config(options))
        except zenoh.ZError as error:
            reason = _ZENOH_SOURCE.sub("", str(error)).rstrip(". !")
            if getattr(options, "zenoh_mode", "peer") != "client":  # e.g. a --listen port in use
                raise RuntimeError(f"cannot open the zenoh session: {reason}") from None
            waited = time.monotonic() - started
            why = f"no zenoh router answers at {', '.join(options.connect)} (zenoh: {reason})"
            if waited >= wait_s:
                raise RuntimeError(f"{why}; gave up after {wait_s:.0f} s") from None
            if said_at is None or waited - said_at >= 10.0:
                logger.warning("%s; trying again for %.0f s more", why, wait_s - waited)
                said_at = waited
            if stop.wait(CLIENT_RETRY_S):
                raise RuntimeError(f"{why}; stopped while waiting") from None


def peer_config(options) -> zenoh.Config:
    """The Zenoh config of a world or agent node from its options (listen, connect,
    zenoh_config_file, lease_s, secure; zenoh_mode, "peer" unless the options say "client")."""
    return make_zenoh_config(
        getattr(options, "zenoh_mode", "peer"),
        listen=list(options.listen) or None,
        connect=list(options.connect) or None,
        config_file=options.zenoh_config_file,
        lease_s=options.lease_s,
        secure=options.secure,
    )
