"""Agents forked from one process that has already imported them (`swarm run` on one machine).

An exec'd agent spends ~1.1 s of CPU before it waits for its first frame, most of it importing
(numpy, cv2, zenoh, our code), and `swarm run` starts n of them at once on the same cores; a forked
one 0.3-0.5 s (`python -m deploy.bench.agent_start`, docs/speed.md). Here one *fork server*
(``python -m deploy.runtime.agent_forks``) imports the agent's code once, then forks one child per
robot: each child is a new OS process (its own session and process group, its own Zenoh session
opened after the fork, its log file as stdout and stderr) that runs exactly what ``python -m deploy
agent ARGS`` runs. The fork server never opens a Zenoh session and starts no thread of its own (the
idle worker threads of numpy's and cv2's OpenBLAS stop at a fork, by OpenBLAS's own fork handler,
and start again on use: measured, 3 threads before the first fork, 1 after); glibc malloc is tuned
and hashlib made builtin before the imports, as in an exec'd agent (deploy/runtime/agent_memory.py).
A child sets its process title to the command line an exec'd agent would have, so `ps`, the benches
and the tests' leftover-process checks see the same ``... -m deploy agent --id i ...`` line.

The wire between launcher and fork server: one JSON object per line. Launcher -> server
``{"argv": [...], "title": "...", "log": "..."}`` (argv: what follows ``deploy agent``); server ->
launcher ``{"started": pid}`` (or ``{"error": "..."}``) in request order, and ``{"exited": pid,
"code": c}`` when a child ends (``c`` as ``Popen.returncode``: negative = killed by that signal).
At the end of its input the server forks nothing more, waits for its children and exits. A server
that dies (killed) leaves its running children running: `AgentForkServer.lost` says so, a start is
a `ForkServerError`, and an orphan's exit is seen when its pid is gone (its code ``EXIT_UNKNOWN``).
`ForkedProcess` is the launcher's handle of a child: the ``pid`` / ``poll`` / ``wait`` /
``returncode`` / ``send_signal`` of a ``subprocess.Popen`` that deploy/runtime/processes.py and
the tests use.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import setproctitle

from deploy.runtime.processes import is_alive

READY_LINE = "agent fork server ready"
# the exit code of an agent that ended after its fork server (nobody left to tell it): not a code
# a process can have (0..255, or minus a signal number)
EXIT_UNKNOWN = -1000
START_TIMEOUT_S = 120.0  # its imports, on a busy small board


class ForkServerError(RuntimeError):
    """The fork server did not start, or stopped answering."""


class ForkedProcess:
    """A child of the fork server, seen from the launcher (a ``subprocess.Popen`` look-alike)."""

    def __init__(self, server: AgentForkServer, pid: int, args: list[str]) -> None:
        self._server = server
        self.pid = pid
        self.args = args

    @property
    def returncode(self) -> int | None:
        return self._server.exit_code(self.pid)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        code = self._server.wait_exit(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return code

    def send_signal(self, sig: int) -> None:
        """``sig`` to the agent (nothing once it has ended: its pid may be another's by then)."""
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class AgentForkServer:
    """The launcher's end: starts the fork server and forks agents through it.

    ``with AgentForkServer(log) as server: proc = server.start(argv, title, log_path)``."""

    def __init__(
        self, log_path: Path, *, swarm_id: str, timeout_s: float = START_TIMEOUT_S
    ) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = log_path
        with open(log_path, "ab", buffering=0) as log_file:
            self._proc = subprocess.Popen(  # the swarm id: for `ps` and the orphan scans
                [sys.executable, "-m", "deploy.runtime.agent_forks", "--swarm-id", swarm_id],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log_file,
                start_new_session=True,
            )
        self._lock = threading.Condition()
        self._started: list[dict] = []  # replies to start requests, in order
        self._exits: dict[int, int] = {}
        self._gone = False  # the server's stdout ended: no more exits will be reported
        self._closing = False  # close() called: the end of the server's output is expected
        self._lost = False  # it ended before that
        ready, exited = "", None
        if select.select([self._proc.stdout], [], [], timeout_s)[0]:
            ready = self._proc.stdout.readline().decode(errors="replace").strip()
            if not ready:  # the end of its output: it exited
                with contextlib.suppress(subprocess.TimeoutExpired):
                    exited = self._proc.wait(timeout=5.0)
        if ready != READY_LINE:
            self._proc.kill()
            self._proc.wait()
            why = (
                repr(ready)
                if ready
                else f"it exited with code {exited}"
                if exited is not None
                else f"no ready line within {timeout_s:.0f} s"
            )
            raise ForkServerError(f"the agent fork server did not start ({why}); see {log_path}")
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        """The fork server's own pid."""
        return self._proc.pid

    def _read(self) -> None:
        for raw in self._proc.stdout:
            try:
                event = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                if "exited" in event:
                    self._exits[int(event["exited"])] = int(event["code"])
                else:
                    self._started.append(event)
                self._lock.notify_all()
        with self._lock:
            self._gone = True
            self._lost = not self._closing
            self._lock.notify_all()

    def start(self, argv: list[str], title: str, log_path: Path) -> ForkedProcess:
        """Fork one agent running ``deploy agent *argv`` (stdout and stderr appended to
        ``log_path``); ForkServerError if the server is gone or refuses."""
        log_path.parent.mkdir(parents=True, exist_ok=True)
        request = {"argv": argv, "title": title, "log": str(log_path)}
        with self._lock:
            try:
                self._proc.stdin.write(json.dumps(request).encode() + b"\n")
                self._proc.stdin.flush()
            except (BrokenPipeError, ValueError) as error:
                raise ForkServerError(
                    f"the agent fork server is gone; see {self.log_path}"
                ) from error
            deadline = time.monotonic() + START_TIMEOUT_S
            while not self._started and not self._gone and time.monotonic() < deadline:
                self._lock.wait(timeout=1.0)
            if not self._started:
                raise ForkServerError(f"the agent fork server did not answer; see {self.log_path}")
            reply = self._started.pop(0)
        if "started" not in reply:
            raise ForkServerError(f"the agent fork server could not fork: {reply.get('error')}")
        return ForkedProcess(self, int(reply["started"]), [title])

    @property
    def lost(self) -> bool:
        """The server ended before it was closed (killed): its children's exit codes are unknown."""
        with self._lock:
            return self._lost

    def exit_code(self, pid: int) -> int | None:
        with self._lock:
            if pid in self._exits:
                return self._exits[pid]
            if self._gone and not is_alive(pid):  # an orphan's zombie counts as ended
                return EXIT_UNKNOWN
            return None

    def wait_exit(self, pid: int, timeout: float | None) -> int | None:
        """The exit code of child ``pid`` (EXIT_UNKNOWN once it has ended after its server);
        None if it is still running after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.exit_code(pid)) is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            with self._lock:
                if not self._gone and pid not in self._exits:
                    self._lock.wait(timeout=left)
                    continue
            time.sleep(0.05 if left is None else min(0.05, left))  # an orphan: poll its pid
        return code

    def close(self, timeout_s: float = 10.0) -> None:
        """No more forks: the server waits for its children (stopped by the launcher) and exits."""
        with self._lock:
            self._closing = True
        if self._proc.stdin is not None and not self._proc.stdin.closed:
            with contextlib.suppress(BrokenPipeError):
                self._proc.stdin.close()
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout=2.0)

    def __enter__(self) -> AgentForkServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- the fork server's own process -----------------------------------------------------------


def _child(request: dict, reply_fd: int, wake_fd: int) -> int:
    """In the forked child: become ``python -m deploy agent ARGS`` and run it; its exit code."""
    os.setsid()  # its own session and process group, as start_new_session gives an exec'd agent
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    for fd in (reply_fd, wake_fd):
        os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(null)
    os.close(log)
    setproctitle.setproctitle(request["title"])
    argv = request["argv"]
    sys.argv = [sys.argv[0], "agent", *argv]
    from deploy.runtime.agent_cli import main as agent_main

    return agent_main(argv)


def _checked(request: object) -> dict:
    """A start request, or ValueError saying what is wrong with it."""
    if not isinstance(request, dict) or set(request) != {"argv", "title", "log"}:
        raise ValueError('a request is {"argv": [...], "title": "...", "log": "..."}')
    argv, title, log = request["argv"], request["title"], request["log"]
    if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
        raise ValueError("argv must be a list of strings")
    if not isinstance(title, str) or not isinstance(log, str) or not log:
        raise ValueError("title and log must be strings (log not empty)")
    return request


def _write(fd: int, event: dict) -> None:
    data = json.dumps(event).encode() + b"\n"
    while data:
        data = data[os.write(fd, data) :]


def serve() -> int:
    """The fork server's loop; returns in the parent at the end of its input (0) and in every
    child with the agent's exit code."""
    # lazy import: tune malloc and hashlib before the big imports, as `python -m deploy agent` does
    from deploy.runtime.agent_memory import builtin_hashes, tune_malloc

    tune_malloc()
    builtin_hashes()
    import gc
    import selectors

    # what every child runs, imported once here (numpy.ma, numpy.random: on the start's first use)
    import numpy.ma
    import numpy.random  # noqa: F401

    import deploy.runtime.agent_process  # noqa: F401

    reply_fd = os.dup(1)  # replies; fd 1 itself -> our log, like stderr
    os.dup2(2, 1)
    requests = os.fdopen(os.dup(0), "rb", buffering=0)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    wake_r, wake_w = os.pipe()  # close-on-exec, as every fd Python makes (PEP 446)
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so SIGCHLD wakes the selector
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops us by closing our input
    gc.collect()
    gc.freeze()  # the imported objects stay in shared pages in every child (no refcount copies)
    os.write(reply_fd, (READY_LINE + "\n").encode())
    children: set[int] = set()
    open_input = True
    pending = b""
    with selectors.DefaultSelector() as selector:
        selector.register(requests, selectors.EVENT_READ)
        selector.register(wake_r, selectors.EVENT_READ)
        while open_input or children:
            for key, _ in selector.select(timeout=1.0):
                if key.fileobj is requests:
                    chunk = requests.read(65536)
                    if not chunk:
                        open_input = False
                        selector.unregister(requests)
                        continue
                    pending += chunk
                    while b"\n" in pending:
                        line, pending = pending.split(b"\n", 1)
                        try:
                            request = _checked(json.loads(line))
                            pid = os.fork()
                        except (ValueError, OSError) as error:
                            _write(reply_fd, {"error": str(error)})
                            continue
                        if pid == 0:
                            selector.close()
                            requests.close()
                            os.close(wake_r)
                            return _child(request, reply_fd, wake_w)
                        children.add(pid)
                        _write(reply_fd, {"started": pid})
                else:
                    while True:
                        try:
                            os.read(wake_r, 4096)
                        except BlockingIOError:
                            break
            while children:
                try:
                    pid, status = os.waitpid(-1, os.WNOHANG)
                except ChildProcessError:
                    children.clear()
                    break
                if pid == 0:
                    break
                children.discard(pid)
                _write(reply_fd, {"exited": pid, "code": os.waitstatus_to_exitcode(status)})
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--swarm-id":
        print("usage: python -m deploy.runtime.agent_forks --swarm-id ID", file=sys.stderr)
        sys.exit(2)
    sys.exit(serve())
