"""OS-process helpers for the distributed swarm: start in a new process group, stop without orphans.

Every child runs in its own session/process group (``start_new_session=True``) so a signal to the
group reaches the child and anything it spawned, and a Ctrl-C in the launcher's terminal reaches
only the launcher, which then stops the children in order: SIGINT -> SIGTERM -> SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path


def start_process(
    args: list[str], log_path: Path, *, stdout_pipe: bool = False, env: dict | None = None
) -> subprocess.Popen:
    """Start ``args`` in its own process group; stderr (and stdout unless piped) go to
    ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab", buffering=0) as log_file:  # the child holds its own descriptor
        return subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if stdout_pipe else log_file,
            stderr=log_file,
            start_new_session=True,
            env=env,
        )


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:  # no such group (yet: a forked agent not yet in its own session)
        if proc.poll() is None:  # not reaped: the pid is still this process's
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(proc.pid, sig)
    except PermissionError:
        pass


def stop_processes(
    procs: list[subprocess.Popen], *, grace_s: float = 5.0, term_s: float = 3.0
) -> list[int]:
    """Stop every process (and its group): SIGINT, wait ``grace_s``; SIGTERM, wait ``term_s``;
    SIGKILL.

    Returns the exit codes (negative: killed by that signal). Processes already gone are just
    reaped.
    """
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, term_s), (signal.SIGKILL, 5.0)):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            _signal_group(p, sig)
        deadline = time.monotonic() + wait_s
        for p in alive:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
    for p in procs:  # members of the groups that outlived their leader
        _signal_group(p, signal.SIGKILL)
    return [p.wait() for p in procs]


def proc_stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (state, ppid, ...; utime and stime at
    11 and 12), None if there is no such process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def is_alive(pid: int) -> bool:
    """A process and not a zombie (which is dead already; its parent has not reaped it yet)."""
    fields = proc_stat(pid)
    return fields is not None and fields[0] != "Z"


def cpu_s(pid: int) -> float | None:
    """utime + stime of a process [s], None if there is no such process."""
    fields = proc_stat(pid)
    if fields is None:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pids_with_cmdline_containing(token: str) -> list[tuple[int, str]]:
    """(pid, cmdline) of every live process whose command line contains ``token`` (Linux /proc
    scan)."""
    found = []
    own = os.getpid()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == own:
            continue
        try:
            raw = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if not is_alive(int(entry.name)):
            continue
        cmdline = raw.replace(b"\0", b" ").decode(errors="replace").strip()
        if token in cmdline:
            found.append((int(entry.name), cmdline))
    return found
