"""deploy.runs.recorder_thread: a recorder's write_step in a thread of its own, on a hand-built
recorder (order, bounded queue, errors raised again on the caller's thread)."""

from __future__ import annotations

import threading

import pytest

from deploy.runs.recorder_thread import RecorderThread


class ListRecorder:
    """Records what it is given; fails on step ``fail_at``; waits for ``gate`` before each step."""

    def __init__(self, fail_at: int | None = None, gate: threading.Event | None = None) -> None:
        self.written: list[tuple[int, dict | None]] = []
        self.fail_at = fail_at
        self.gate = gate
        self.label = "list recorder"

    def write_step(self, record, images=None) -> None:
        if self.gate is not None:
            self.gate.wait(timeout=10)
        if record == self.fail_at:
            raise OSError(28, f"No space left on device (step {record})")
        self.written.append((record, images))


def test_steps_are_written_in_order_and_close_waits_for_them():
    recorder = ListRecorder()
    with RecorderThread(recorder, max_pending=2) as threaded:
        for k in range(50):
            threaded.write_step(k, {0: k})
        assert threaded.label == "list recorder"  # other attributes are the recorder's
    assert recorder.written == [(k, {0: k}) for k in range(50)]


def test_a_full_queue_makes_the_caller_wait():
    gate = threading.Event()
    recorder = ListRecorder(gate=gate)
    threaded = RecorderThread(recorder, max_pending=2)
    done = threading.Event()

    def feed():
        for k in range(5):  # 1 in the worker's hands + 2 queued, then the 4th put waits
            threaded.write_step(k)
        done.set()

    feeder = threading.Thread(target=feed)
    feeder.start()
    assert not done.wait(timeout=0.5)
    gate.set()
    assert done.wait(timeout=10)
    feeder.join()
    threaded.close()
    assert [k for k, _ in recorder.written] == [0, 1, 2, 3, 4]


def test_a_worker_error_is_raised_on_the_callers_thread_and_nothing_is_written_after_it():
    recorder = ListRecorder(fail_at=3)
    threaded = RecorderThread(recorder)
    with pytest.raises(OSError, match="step 3"):  # at the next call after the failure
        for k in range(6):
            threaded.write_step(k)
        threaded.flush()
    threaded.write_step(6)  # raised once: later calls are quiet, and nothing more is written
    threaded.close()
    assert [k for k, _ in recorder.written] == [0, 1, 2]


def test_leaving_with_an_error_keeps_that_error():
    recorder = ListRecorder(fail_at=0)
    with pytest.raises(KeyboardInterrupt), RecorderThread(recorder) as threaded:
        threaded.write_step(0)
        raise KeyboardInterrupt
    with pytest.raises(ValueError, match="max_pending"):
        RecorderThread(recorder, max_pending=0)
