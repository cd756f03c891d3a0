"""MCAP recorder: exact round trip, and a truncated file reads up to its last whole step."""

import numpy as np
import pytest

from deploy.runs.metrics import compute_metrics, metrics_json
from deploy.runs.recorder import Recorder, read_recording
from deploy.runs.run_log import RunLogBuilder
from deploy.step import MISSING_LABEL, StepRecord

N = 3
META = {
    "n_robots": N,
    "fusion": "nbc",
    "seed": 5,
    "time_step_s": 0.5,
    "map_id": "abc",
    "map": {
        "id": "abc",
        "name": "toy",
        "bounds": [0.0, 0.0, 50.0, 50.0],
        "buildings": [{"id": 0, "name": "b0", "footprint": [[1, 1], [4, 1], [4, 4], [1, 4]]}],
    },
    "config": {"steps": 20, "world": {"n_robots": N}},
}


def records(k_steps: int, rng: np.random.Generator) -> list[StepRecord]:
    out = []
    for k in range(k_steps):
        adj = np.zeros((N, N), bool)
        adj[0, 1] = adj[1, 0] = k % 2 == 0
        est = rng.normal(size=(N, 3))
        own = rng.integers(-1, 2, size=N)
        if k == 3:
            est[2] = np.nan
            own[2] = MISSING_LABEL
        out.append(
            StepRecord(
                step=k,
                time_s=0.5 * k,
                true_poses=rng.normal(size=(N, 3)),
                true_labels=rng.integers(-1, 2, size=N),
                alive=np.array([True, True, k < 15]),
                adjacency=adj,
                components=[[0, 1], [2]] if k % 2 == 0 else [[0], [1], [2]],
                est_poses=est,
                est_covariances=np.where(
                    np.isnan(est)[:, :, None], np.nan, np.tile(np.eye(3) * 0.3, (N, 1, 1))
                ),
                own_labels=own,
                fused_labels=own.copy(),
                fused_owners=[[0, 1], [0, 1], [] if k == 3 else [2]],
                gossip_counters={"gossip_rounds": k % 3 + 1, "entries_known": 4},
                link_events=[{"step": k, "action": "cut", "pair": [0, 1]}] if k == 5 else [],
                particles=rng.normal(size=(7, 3)) if k in (0, 10, 19) else None,
            )
        )
    return out


def build(recs):
    builder = RunLogBuilder(META)
    for r in recs:
        builder.add(r)
    return builder.build()


def assert_logs_equal(a, b):
    assert a.metadata == b.metadata
    for name in (
        "step",
        "time_s",
        "true_poses",
        "true_labels",
        "alive",
        "est_poses",
        "est_covariances",
        "own_labels",
        "fused_labels",
        "adjacency",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.fused_owners == b.fused_owners and a.components == b.components
    assert a.gossip_counters == b.gossip_counters and a.link_events == b.link_events
    assert sorted(a.particle_snapshots) == sorted(b.particle_snapshots)
    for step in a.particle_snapshots:
        np.testing.assert_array_equal(a.particle_snapshots[step], b.particle_snapshots[step])


def write(path, recs):
    with Recorder(path, META) as rec:
        for r in recs:
            rec.write_step(r)


def test_round_trip_is_exact(tmp_path):
    recs = records(20, np.random.default_rng(0))
    write(tmp_path / "run.mcap", recs)
    log = read_recording(tmp_path / "run.mcap")
    assert_logs_equal(build(recs), log)
    assert metrics_json(compute_metrics(log)) == metrics_json(compute_metrics(build(recs)))


def test_file_is_readable_by_the_mcap_reader_with_schemas(tmp_path):
    from mcap.reader import make_reader

    write(tmp_path / "run.mcap", records(4, np.random.default_rng(1)))
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        encodings = {s.encoding for s in summary.schemas.values()}
        counts = summary.statistics.channel_message_counts
    assert {
        "/truth",
        "/estimate",
        "/graph",
        "/link_event",
        "/gossip_counters",
        "/particles",
        "/metadata",
    } <= topics
    assert encodings == {
        "jsonschema",
        "protobuf",
    }  # swarm.* JSON + the Foxglove view (deploy.viewer)
    truth_id = next(i for i, c in summary.channels.items() if c.topic == "/truth")
    assert counts[truth_id] == 4


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_truncated_file_gives_whole_steps(tmp_path, seed):
    recs = records(20, np.random.default_rng(seed))
    path = tmp_path / "run.mcap"
    # Find the byte offset where step 10 ends by writing 11 steps (the file is flushed per step).
    with Recorder(path, META) as rec:
        for r in recs[:11]:
            rec.write_step(r)
        end_of_step_10 = path.stat().st_size
        for r in recs[11:]:
            rec.write_step(r)
    data = path.read_bytes()
    cut = int(np.random.default_rng(seed).integers(end_of_step_10, len(data)))
    path.write_bytes(data[:cut])
    log = read_recording(path)
    assert 11 <= log.n_steps <= 20
    assert_logs_equal(build(recs[: log.n_steps]), log)


def test_killed_writer_leaves_readable_steps(tmp_path):
    """Without close(): everything flushed so far is readable (no footer, no summary)."""
    recs = records(6, np.random.default_rng(7))
    rec = Recorder(tmp_path / "run.mcap", META)
    for r in recs:
        rec.write_step(r)
    log = read_recording(tmp_path / "run.mcap")
    assert log.n_steps == 6
    rec.close()


def test_not_a_recording(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not a swarm recording"):
        read_recording(tmp_path / "x.mcap")
    with pytest.raises(FileNotFoundError):
        read_recording(tmp_path / "missing.mcap")
