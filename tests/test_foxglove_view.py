"""The Foxglove view in run.mcap (`swarm sim`): well-known schemas, valid messages, known
contents."""

import json
import math
import socket
import struct
import time

import matplotlib.pyplot as plt
import numpy as np
import pytest
from fakes import FakeClassifier
from foxglove_checks import check_message, cloud_points, quaternion_yaw, read_view
from typer.testing import CliRunner
from websockets.sync.client import connect

import deploy.sim.in_process as sim
from deploy.cli.app import app
from deploy.config import RunConfig
from deploy.runs.recorder import read_recording
from deploy.runs.run_log import snapshot_steps
from deploy.sim.in_process import run_in_process
from deploy.viewer.live import DEFAULT_LIVE_PORT, expand_live_flag
from deploy.viewer.scene import ELLIPSE_CHI2_95, covariance_ellipse_xy
from world.link_events import LinkEvent

N = 3
STEPS = 12
FOXGLOVE_SCHEMAS = {
    "foxglove.SceneUpdate",
    "foxglove.FrameTransforms",
    "foxglove.PoseInFrame",
    "foxglove.PointCloud",
    "foxglove.RawImage",
    "foxglove.Log",
}


def small_config() -> RunConfig:
    return RunConfig().replace(
        **{"steps": STEPS, "world.n_robots": N, "agent.filter.n_particles": 200}
    )


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    events = [LinkEvent(5, "cut", (0, 1))]
    log = run_in_process(
        small_config(), out, progress=False, events=events, classifier=FakeClassifier()
    )
    return out / "run.mcap", log


def test_sim_recording_has_valid_foxglove_schemas(sim_run):
    path, _log = sim_run
    schema_of, messages = read_view(path)
    assert set(schema_of.values()) >= FOXGLOVE_SCHEMAS
    for topic, items in messages.items():
        for _, msg in items:
            check_message(schema_of[topic], msg)
    assert {f"/robot_{i}/image" for i in range(N)} | {
        f"/robot_{i}/estimate" for i in range(N)
    } <= set(messages)
    assert (
        len(messages["/tf"])
        == len(messages["/scene/comm_graph"])
        == len(messages["/position_error"])
        == STEPS
    )
    assert len(messages["/robot_0/particles"]) == len(snapshot_steps(STEPS))
    # the swarm.* channels are still there and read back exactly
    assert read_recording(path).n_steps == STEPS


def test_view_contents_are_the_run(sim_run):
    """Frame tree = ground truth, estimates = the recorded estimates, images = the world's camera
    frames."""
    path, log = sim_run
    _, messages = read_view(path)
    for k, (stamp_ns, tfs) in enumerate(messages["/tf"]):
        assert stamp_ns == round(log.time_s[k] * 1e9)
        for i, tf in enumerate(tfs.transforms):
            assert tf.child_frame_id == f"robot_{i}"
            np.testing.assert_allclose(
                [tf.translation.x, tf.translation.y], log.true_poses[k, i, :2], rtol=0, atol=0
            )
            assert math.isclose(
                math.remainder(quaternion_yaw(tf.rotation) - log.true_poses[k, i, 2], 2 * math.pi),
                0.0,
                abs_tol=1e-12,
            )
    estimates = messages["/robot_1/estimate"]
    assert len(estimates) == STEPS
    np.testing.assert_array_equal(
        [[m.pose.position.x, m.pose.position.y] for _, m in estimates], log.est_poses[:, 1, :2]
    )
    for (_, cloud), step in zip(messages["/robot_0/particles"], sorted(log.particle_snapshots)):
        np.testing.assert_allclose(
            cloud_points(cloud)[:, :2], log.particle_snapshots[step][:, :2], rtol=1e-6
        )

    from world.env import SwarmWorld

    config = small_config()
    first = SwarmWorld(sim.load_city(config), config.world).reset(config.seed)
    image = messages["/robot_2/image"][0][1]
    assert (image.height, image.width) == first[2].image.shape[:2]
    assert image.data == first[2].image.tobytes()

    scene = messages["/scene/buildings"][0][1]
    buildings = log.metadata["map"]["buildings"]
    labels = sorted(t.text for e in scene.entities for t in e.texts if e.id.startswith("building_"))
    assert labels == sorted(f"{b['id']} {b['name']}" for b in buildings)
    building = next(e for e in scene.entities if e.id == f"building_{buildings[0]['id']}")
    roof_z = {p.z for p in building.triangles[1].points}
    assert roof_z == {buildings[0]["height_m"]}
    assert [
        round(c * 255)
        for c in (
            building.triangles[1].color.r,
            building.triangles[1].color.g,
            building.triangles[1].color.b,
        )
    ] == buildings[0]["rgb"]

    graph = messages["/scene/comm_graph"]
    for k, (_, update) in enumerate(graph):
        n_edges = int(np.triu(log.adjacency[k], 1).sum())
        assert sum(len(line.points) for e in update.entities for line in e.lines) == 2 * n_edges
    logs = [m.message for _, m in messages["/log"]]
    assert any("link event cut [0, 1]" in line for line in logs), logs
    # every filter starts with global localization
    assert sum("status start -> global" in line for line in logs) == N


def test_no_images_leaves_only_the_camera_frames_out(tmp_path, sim_run):
    path, _ = sim_run
    run_in_process(
        small_config(),
        tmp_path,
        progress=False,
        events=[LinkEvent(5, "cut", (0, 1))],
        classifier=FakeClassifier(),
        images=False,
    )
    schema_of, messages = read_view(tmp_path / "run.mcap")
    assert "foxglove.RawImage" not in schema_of.values()
    _, with_images = read_view(path)
    assert set(with_images) - set(messages) == {f"/robot_{i}/image" for i in range(N)}
    assert (tmp_path / "run.mcap").stat().st_size < path.stat().st_size - N * STEPS * 64 * 48 * 3


def test_covariance_ellipse_of_a_known_gaussian():
    outline = covariance_ellipse_xy(np.array([10.0, -5.0]), np.diag([4.0, 1.0, 0.3]), points=360)
    np.testing.assert_allclose(
        np.abs(outline - [10.0, -5.0]).max(axis=0),
        [math.sqrt(4.0 * ELLIPSE_CHI2_95), math.sqrt(ELLIPSE_CHI2_95)],
        rtol=1e-4,
    )
    rotated = covariance_ellipse_xy(np.zeros(2), np.array([[2.5, 1.5], [1.5, 2.5]]), points=360)
    radius = np.hypot(rotated[:, 0], rotated[:, 1])  # eigenvalues 4 and 1 along the diagonals
    assert math.isclose(radius.max(), math.sqrt(4.0 * ELLIPSE_CHI2_95), rel_tol=1e-4)
    assert covariance_ellipse_xy(np.zeros(2), np.full((3, 3), np.nan)) is None


def test_live_flag_default_port():
    assert expand_live_flag(["sim", "--live"]) == ["sim", "--live", str(DEFAULT_LIVE_PORT)]
    assert expand_live_flag(["sim", "--live", "--quiet"]) == [
        "sim",
        "--live",
        str(DEFAULT_LIVE_PORT),
        "--quiet",
    ]
    assert expand_live_flag(["sim", "--live", "9001"]) == ["sim", "--live", "9001"]


@pytest.mark.parametrize(
    "port, message",
    [
        ("0", "port must be an integer in 1..65535"),
        ("70000", "port must be an integer in 1..65535"),
    ],
)
def test_live_bad_port_is_one_clear_error(tmp_path, port, message):
    result = CliRunner().invoke(
        app, ["sim", "--steps", "3", "--out", str(tmp_path / "x"), "--live", port]
    )
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "x").exists()


def test_live_port_in_use_is_one_clear_error(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = CliRunner().invoke(
            app, ["run", "--steps", "3", "--out", str(tmp_path / "x"), "--live", str(port)]
        )
    assert result.exit_code == 2
    assert f"cannot serve on 127.0.0.1:{port}" in result.output and "Traceback" not in result.output


def _topics_in(node) -> set[str]:
    if isinstance(node, dict):
        found = {
            v
            for k, v in node.items()
            if k in ("imageTopic", "topicToRender") and isinstance(v, str)
        }
        found |= {v.split(".")[0] for k, v in node.items() if k == "value" and isinstance(v, str)}
        found |= (
            {k for k in node.get("topics", {})} if isinstance(node.get("topics"), dict) else set()
        )
        return found.union(*(_topics_in(v) for v in node.values()))
    if isinstance(node, list):
        return set().union(*(_topics_in(v) for v in node))
    return set()


def test_layout_is_the_shipped_one_and_names_only_recorded_topics():

    from deploy.viewer.layout import SHIPPED_LAYOUT, SHIPPED_LAYOUT_ROBOTS, swarm_layout
    from deploy.viewer.scene import SceneEncoder

    assert (
        SHIPPED_LAYOUT.read_text(encoding="utf-8")
        == swarm_layout(SHIPPED_LAYOUT_ROBOTS).to_json() + "\n"
    )
    layout = json.loads(SHIPPED_LAYOUT.read_text(encoding="utf-8"))
    topics = _topics_in(layout)
    recorded = {c.topic for c in SceneEncoder({"n_robots": SHIPPED_LAYOUT_ROBOTS}).channels}
    assert {f"/robot_{i}/image" for i in range(SHIPPED_LAYOUT_ROBOTS)} | {
        "/log",
        "/position_error",
        "/scene/buildings",
    } <= topics
    assert topics <= recorded, topics - recorded
    panels = []

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "panel":
                panels.append(node["panelType"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(layout)
    assert sorted(panels) == sorted(["ThreeDee", "Plot", "Log"] + ["Image"] * SHIPPED_LAYOUT_ROBOTS)


def test_trajectory_figure_draws_global_localization_light_and_marks_convergence(tmp_path):
    """Robot 0 converges at step 4 (error < 2 m from then on), robot 1 never: known phases in the
    artists."""
    from deploy.runs.figures import (
        GLOBAL_PHASE_ALPHA,
        _draw_tracks,
        converged_from,
        plot_trajectories,
    )
    from deploy.runs.run_log import RunLogBuilder
    from deploy.step import StepRecord
    from deploy.viewer.colours import robot_colour_hex

    k_steps, n = 10, 2
    builder = RunLogBuilder({"n_robots": n, "fusion": "wnbc", "seed": 0, "map": {"buildings": []}})
    for k in range(k_steps):
        truth = np.array([[k, 0.0, 0.0], [k, 10.0, 0.0]])
        est = truth.copy()
        est[0, 1] += 30.0 if k < 4 else 0.5  # robot 0: jumps, then within 0.5 m
        est[1, 1] += 5.0  # robot 1: always 5 m off
        builder.add(
            StepRecord(
                step=k,
                time_s=0.5 * k,
                true_poses=truth,
                true_labels=np.full(n, -1),
                alive=np.array([True, k < 7]),
                adjacency=np.zeros((n, n), bool),
                components=[[0], [1]],
                est_poses=est,
                est_covariances=np.tile(np.eye(3), (n, 1, 1)),
                own_labels=np.full(n, -1),
                fused_labels=np.full(n, -1),
                fused_owners=[[0], [1]],
            )
        )
    log = builder.build()
    assert converged_from(log) == [4, None]
    fig, ax = plt.subplots()
    _draw_tracks(ax, log, converged_from(log))
    dashed = [line for line in ax.lines if line.get_linestyle() == "--"]
    light0, strong0, light1, strong1 = dashed
    assert light0.get_color() == strong0.get_color() == robot_colour_hex(0) != light1.get_color()
    assert light0.get_alpha() == GLOBAL_PHASE_ALPHA and strong0.get_alpha() is None
    # steps 0..4 (joins the strong part)
    np.testing.assert_array_equal(light0.get_xdata(), np.arange(5))
    np.testing.assert_array_equal(strong0.get_xdata(), np.arange(4, k_steps))
    assert len(light1.get_xdata()) == k_steps and len(strong1.get_xdata()) == 0
    markers = {line.get_marker() for line in ax.lines if line.get_linestyle() in ("None", "")}
    assert {"o", "x", "s"} <= markers  # converged, removed, start
    plt.close(fig)
    plot_trajectories(log, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_recorder_serves_its_channels_live(tmp_path):
    """In-process (`swarm sim --live`): a client subscribed to /tf gets each recorded step's
    message."""

    from deploy.runs.recorder import Recorder
    from deploy.step import StepRecord

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    meta = {"n_robots": 2, "fusion": "wnbc", "seed": 0}
    with (
        Recorder(tmp_path / "run.mcap", meta, live_port=port) as recorder,
        connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws,
    ):
        channels = {}
        while "/tf" not in channels:
            message = json.loads(ws.recv(timeout=5.0))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in message["channels"]})
        assert set(channels) == set(recorder._channels)
        ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": 9, "channelId": channels["/tf"]}]}
            )
        )
        time.sleep(0.3)  # the subscription reaches the server thread
        for k in range(3):
            recorder.write_step(
                StepRecord(
                    step=k,
                    time_s=0.5 * k,
                    true_poses=np.array([[k, 0.0, 0.0], [0.0, k, 1.0]]),
                    true_labels=np.array([-1, -1]),
                    alive=np.array([True, True]),
                    adjacency=np.zeros((2, 2), bool),
                    components=[[0], [1]],
                    est_poses=np.full((2, 3), np.nan),
                    est_covariances=np.full((2, 3, 3), np.nan),
                    own_labels=np.array([-2, -2]),
                    fused_labels=np.array([-2, -2]),
                    fused_owners=[[], []],
                )
            )
        stamps = []
        while len(stamps) < 3:
            frame = ws.recv(timeout=5.0)
            if isinstance(frame, bytes):
                sid, stamp = struct.unpack_from("<IQ", frame, 1)
                assert frame[0] == 1 and sid == 9
                stamps.append(stamp)
    assert stamps == [0, 500_000_000, 1_000_000_000]


def test_status_changes_are_logged_once_each():
    """Robot 1 goes global -> tracking -> lost, robot 0 loses its estimate then is removed: one line
    per change."""
    from deploy.step import StepRecord
    from deploy.viewer.scene import SceneEncoder

    encoder = SceneEncoder({"n_robots": 2}, images=False)
    statuses = ["global", "global", "tracking", "tracking", "lost"]
    lines = []
    for k, status in enumerate(statuses):
        est = np.zeros((2, 3))
        if k >= 2:
            est[0] = np.nan
        record = StepRecord(
            step=k,
            time_s=float(k),
            true_poses=np.zeros((2, 3)),
            true_labels=np.array([-1, -1]),
            alive=np.array([k < 4, True]),
            adjacency=np.zeros((2, 2), bool),
            components=[[0], [1]],
            est_poses=est,
            est_covariances=np.tile(np.eye(3), (2, 1, 1)),
            own_labels=np.array([-1, -1]),
            fused_labels=np.array([-1, -1]),
            fused_owners=[[0], [1]],
        )
        record.status = ["", status]  # as estimates carry it (issue 8)
        lines += [m.message for _, m in read_messages(encoder.step_messages(record), "/log")]
    robot_lines = [line for line in lines if "status" in line]
    assert robot_lines == [
        "step 0: robot 0 status start -> estimating",  # no status recorded: ""
        "step 0: robot 1 status start -> global",
        "step 2: robot 0 status estimating -> no_estimate",
        "step 2: robot 1 status global -> tracking",
        "step 4: robot 0 status no_estimate -> removed",
        "step 4: robot 1 status tracking -> lost",
    ]


def read_messages(messages, topic):
    from foxglove.messages import Log
    from foxglove_checks import protobuf_class

    schema = Log.get_schema()
    log_class = protobuf_class(schema.name, bytes(schema.data))
    return [(topic, log_class.FromString(data)) for name, data in messages if name == topic]
