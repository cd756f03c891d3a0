"""A full disk, made here by a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored: a write past it
fails with EFBIG): `swarm sim` and `swarm run` stop with one line naming the file and the step,
exit code 3, keep a recording that `swarm report` reads up to that step, write metrics.json of it
marked partial, and no log holds a traceback."""

from __future__ import annotations

import errno
import json
import logging
import re
import resource
import signal
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest
from helpers_processes import (
    assert_no_orphans,
    assert_sessions_closed,
    swarm_cli,
    unique_swarm_id,
    write_test_config,
)

from agent.classifier import default_model_path
from deploy.runs.metrics import compute_metrics
from deploy.runs.recorder import read_recording
from deploy.runs.write_error import WRITE_ERROR_EXIT_CODE, WriteError
from deploy.runtime.node_common import LogFileHandler, log_write_error
from deploy.runtime.world_process import WorldNode

ROOT = Path(__file__).resolve().parents[1]
STEPS = 40
# ~47 kB per step with 3 robots' camera frames: the limit is reached near step 11
LIMIT_BYTES = 600_000


def limit_file_size():
    """preexec_fn of the child: files of at most LIMIT_BYTES; a write past it raises EFBIG."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_BYTES, LIMIT_BYTES))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> Path:
    from agent import facade_aot
    from world import camera_aot

    # the compiled ray-cast kernel (~0.7 MB) and camera kernels are built here, not under the limit
    facade_aot.load()
    camera_aot.load()
    return write_test_config(
        tmp_path_factory.mktemp("disk") / "swarm.toml",
        default_model_path(),  # the shipped model: no torch import for an untrained one
        steps=STEPS,
        figures=True,  # a partial run keeps its figures too
        **{"world.n_robots": 3, "agent.filter.n_particles": 200},
    )


def run_limited(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        swarm_cli(*args),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=limit_file_size,
    )


def check_partial_folder(out: Path, output: str, report_cli: bool) -> int:
    """The one line, metrics.json marked partial, the recording read back (by `swarm report` with
    ``report_cli``); returns the step the run stopped at."""
    lines = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, output
    found = re.search(rf"cannot write {re.escape(str(out / 'run.mcap'))} at step (\d+): ", lines[0])
    assert found and "File too large [Errno 27]" in lines[0], lines[0]
    step = int(found.group(1))
    assert 3 < step < STEPS - 3, lines[0]  # the limit is reached mid-run
    assert f"steps 0..{step - 1} of {STEPS} are recorded" in lines[0]
    assert "Traceback" not in output
    assert (out / "run.mcap").stat().st_size == LIMIT_BYTES
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["partial"] is True and metrics["planned_steps"] == STEPS
    assert metrics["steps"] == step and metrics["recorded_steps"] == [0, step - 1]
    assert metrics["stopped"].startswith(f"cannot write {out / 'run.mcap'} at step {step}")
    assert (out / "errors.png").is_file()
    if report_cli:
        report = subprocess.run(
            swarm_cli("report", str(out), "--out", str(out / "report")),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert report.returncode == 0, report.stderr
        assert f"partial: {step} of {STEPS} planned" in report.stdout
        again = json.loads((out / "report" / "metrics.json").read_text())
    else:
        again = compute_metrics(read_recording(out / "run.mcap"))
    assert again == metrics | {"stopped": None}  # the same numbers, from the recording alone
    return step


@pytest.mark.slow
def test_sim_with_a_full_disk_stops_at_the_step_and_keeps_it(tmp_path, config_file):
    out = tmp_path / "sim"
    done = run_limited(["sim", "--config", str(config_file), "--out", str(out), "--quiet"])
    assert done.returncode == WRITE_ERROR_EXIT_CODE, done.stderr[-3000:]
    check_partial_folder(out, done.stdout + done.stderr, report_cli=False)
    assert '("partial": true)' in done.stderr


@pytest.mark.slow
def test_run_with_a_full_disk_stops_every_process_and_keeps_the_steps(tmp_path, config_file):
    out, swarm_id = tmp_path / "run", unique_swarm_id("disk")
    done = run_limited(
        ["run", "--config", str(config_file), "--out", str(out), "--swarm-id", swarm_id]
    )
    assert done.returncode == WRITE_ERROR_EXIT_CODE, done.stderr[-3000:]
    assert "non-zero exit code" not in done.stderr  # the world's line says it all
    assert f"partial run folder: {out}" in done.stderr
    step = check_partial_folder(out, done.stdout + done.stderr, report_cli=True)
    assert_no_orphans(swarm_id)
    names = ["world", "agent_0", "agent_1", "agent_2"]
    assert_sessions_closed(out / "logs", names)
    for name in names:
        text = (out / "logs" / f"{name}.log").read_text()
        assert "Traceback" not in text, text[-3000:]
        if name != "world":  # the world's abort names the file and the step
            # the recorder writes in its own thread, so the agents may be one step further on
            found = re.search(
                rf"world sent abort after step (\d+) \(cannot write \S*run\.mcap at step {step}: ",
                text,
            )
            assert found and int(found.group(1)) in (step, step + 1), text[-3000:]


class FullStream:
    """A log stream on a full disk."""

    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self) -> None:
        pass


def test_a_lost_log_line_is_remembered_not_a_traceback(capsys):
    logger = logging.getLogger("test.full_log")
    handler = LogFileHandler()
    handler.setStream(FullStream())
    logger.addHandler(handler)
    logger.propagate = False
    try:
        assert log_write_error(logger) is None
        logger.warning("step %d", 3)  # lost: no exception, nothing printed
        destination, error = log_write_error(logger)
        assert error.errno == errno.ENOSPC and destination
        assert capsys.readouterr().err == ""
        world = SimpleNamespace(log=logger)
        with pytest.raises(WriteError, match=r"at step 7: No space left on device \[Errno 28\]"):
            WorldNode.check_log_written(world, 7)  # the world stops as on a recording error
    finally:
        logger.removeHandler(handler)
