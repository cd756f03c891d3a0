"""``--live [PORT]``: the run's channels served live with foxglove-sdk's WebSocket server.

The server lives in the process that records (``swarm sim`` itself, the world process of
``swarm run``), binds 127.0.0.1 by default and serves exactly the channels written to run.mcap
(``deploy.runs.recorder.Recorder`` logs every message to both). It never feeds anything back into
the run: a viewer that connects, lags or leaves changes no result. A slow client loses the oldest
data messages (foxglove-sdk's per-client backlog), never blocks the run.
"""

from __future__ import annotations

import socket
import threading

DEFAULT_LIVE_PORT = 8765
DEFAULT_LIVE_HOST = "127.0.0.1"
LIVE_FLAG = "--live"


class LiveViewError(RuntimeError):
    """The live view cannot start (bad port, port in use): one line that says why."""


def check_live_port(port: int, host: str = DEFAULT_LIVE_HOST) -> int:
    """The port if it is valid and free on ``host``; LiveViewError otherwise."""
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise LiveViewError(f"--live: port must be an integer in 1..65535, got {port!r}")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, port))
        except OSError as error:
            raise LiveViewError(
                f"--live: cannot serve on {host}:{port}: {error.strerror or error} "
                f"(is another viewer or run using it? pick another port)"
            ) from None
    return port


def expand_live_flag(argv: list[str]) -> list[str]:
    """``--live`` without a port value -> ``--live DEFAULT_LIVE_PORT`` (typer options need a
    value)."""
    out: list[str] = []
    for index, word in enumerate(argv):
        out.append(word)
        if word == LIVE_FLAG:
            following = argv[index + 1] if index + 1 < len(argv) else None
            if following is None or following.startswith("--"):
                out.append(str(DEFAULT_LIVE_PORT))
    return out


class _Listener:
    """Counts subscriptions; a new subscriber to the static scene gets it again (see
    ``LiveView``)."""

    def __init__(self, static_topics: set[str]) -> None:
        self.static_topics = static_topics
        self.resend_static = threading.Event()
        self.subscriptions = 0

    def on_subscribe(self, client, channel) -> None:
        self.subscriptions += 1
        if channel.topic in self.static_topics:
            self.resend_static.set()

    def on_unsubscribe(self, client, channel) -> None:
        return None


class LiveView:
    """A foxglove-sdk WebSocket server with one channel per view channel. Use ``close()`` at the
    end."""

    def __init__(
        self,
        port: int,
        host: str = DEFAULT_LIVE_HOST,
        name: str = "swarm-localization",
        static_topics: tuple[str, ...] = (),
    ) -> None:
        import foxglove

        check_live_port(port, host)
        self._foxglove = foxglove
        self.context = foxglove.Context()
        self.listener = _Listener(set(static_topics))
        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context, server_listener=self.listener
            )
        except Exception as error:  # the SDK's own error type: turn it into one clear line
            raise LiveViewError(
                f"--live: cannot start the WebSocket server on {host}:{port}: {error}"
            ) from None
        self.host, self.port = host, int(self.server.port)
        self._channels: dict[str, object] = {}

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
    ) -> None:
        foxglove = self._foxglove
        schema = foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
        self._channels[topic] = foxglove.Channel(
            topic, schema=schema, message_encoding=message_encoding, context=self.context
        )

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._channels[topic].log(data, log_time=log_time_ns)

    def take_static_request(self) -> bool:
        """True once after a viewer subscribed to a static topic (the caller re-sends the static
        scene)."""
        if self.listener.resend_static.is_set():
            self.listener.resend_static.clear()
            return True
        return False

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self.server.stop()
