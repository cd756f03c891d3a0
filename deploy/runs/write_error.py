"""A file of the run folder that cannot be written (disk full, a file-size limit, an I/O error).

Every writer of the run folder (the recorder, metrics.json, the figures, the layout,
membership.json, the world's own log) turns the OSError into one ``WriteError`` that names the file
and the step the run had reached. A run stopped by one keeps what it recorded: ``run.mcap`` holds
its whole steps (``swarm report`` reads them), ``metrics.json`` is written from them and says
``"partial": true``, and the command exits with ``WRITE_ERROR_EXIT_CODE``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

# the exit code of a run that stopped because a file of its folder could not be written
WRITE_ERROR_EXIT_CODE = 3


class WriteError(Exception):
    """``cannot write PATH at step K: REASON``; ``step`` None: before the first step or after
    the last."""

    def __init__(self, path: str | Path, cause: OSError, step: int | None = None) -> None:
        self.path = Path(path)
        self.cause = cause
        self.step = step
        where = "" if step is None else f" at step {step}"
        reason = cause.strerror or str(cause) or type(cause).__name__
        errno = f" [Errno {cause.errno}]" if cause.errno is not None else ""
        super().__init__(f"cannot write {self.path}{where}: {reason}{errno}")

    def __reduce__(self):  # across processes (swarm experiment --jobs)
        return type(self), (self.path, self.cause, self.step)


@contextlib.contextmanager
def writing(path: str | Path, step: int | None = None):
    """Inside: an OSError becomes a WriteError naming ``path`` (and ``step``)."""
    try:
        yield
    except OSError as error:
        raise WriteError(path, error, step) from None


def stop_line(error: WriteError, recorded_steps: int, planned_steps: int) -> str:
    """The one line of a run stopped by ``error``: the file, the step, and what was kept."""
    kept = (
        "nothing was recorded"
        if recorded_steps == 0
        else f"steps 0..{recorded_steps - 1} of {planned_steps} are recorded"
    )
    return f"{error}; the run stopped, {kept}"
