"""Recording off the world's critical path: a Recorder's ``write_step`` in a thread of its own.

The world process hands each step's record and camera frames to ``RecorderThread.write_step``,
which queues them and returns; one worker thread writes them, in order, with the wrapped
recorder. At most ``max_pending`` steps wait in the queue: beyond that the caller waits, so memory
stays bounded and a recorder slower than the period shows up as the world's own lateness.

An error of the worker (a full disk, ...) is raised again, with its own type, on the caller's
thread at its next call (``write_step``, ``flush`` or ``close``); the worker writes nothing after
it, so the file keeps its whole steps. Other attributes are the wrapped recorder's (``live``, ...).
Nothing here knows what a step holds: the records must not change after they are handed over
(the world builds new ones every step).
"""

from __future__ import annotations

import contextlib
import queue
import threading

DEFAULT_MAX_PENDING = 4  # steps queued before write_step waits


class RecorderThread:
    """``write_step`` of ``recorder`` run by one worker thread. Use as a context manager."""

    def __init__(self, recorder, max_pending: int = DEFAULT_MAX_PENDING) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.recorder = recorder
        self._queue: queue.Queue = queue.Queue(maxsize=max_pending)
        self._error: BaseException | None = None  # the worker's, not yet raised on the caller
        self._failed = False  # once the worker failed it writes nothing more
        self._thread = threading.Thread(target=self._work, name="recorder", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if not self._failed:
                    self.recorder.write_step(*item)
            except BaseException as error:  # raised again on the caller's thread
                self._failed = True
                self._error = error
            finally:
                self._queue.task_done()

    def _raise_pending(self) -> None:
        error, self._error = self._error, None
        if error is not None:
            raise error

    def write_step(self, record, images: dict | None = None) -> None:
        """Queue one step (waits while ``max_pending`` steps are queued)."""
        self._raise_pending()
        if self._failed:
            return
        self._queue.put((record, images))

    def flush(self) -> None:
        """Wait until every queued step is written; raise the worker's error if there is one."""
        self._queue.join()
        self._raise_pending()

    def close(self) -> None:
        """Write what is queued, stop the worker, raise its error if there is one."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise_pending()

    def __getattr__(self, name: str):
        return getattr(self.recorder, name)

    def __enter__(self) -> RecorderThread:
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        if exc_type is None:
            self.close()
            return
        # already leaving with an error: stop the worker; the error in flight is the one to report
        with contextlib.suppress(BaseException):
            self.close()
