"""Big maps (kilometres of free space): a robot's own wide cloud is a normal state, never a stop.

Short runs (3 steps, 40 particles) on synthetic maps of 2 km and 5 km extent in every fusion mode:
the global start's cloud covers the map, its covariance is far above the (1 km)^2 that a
neighbour's summary may claim, and every run still goes to its end.
"""

import numpy as np
import pytest
from fakes import FakeClassifier

from agent.config import AgentConfig, FilterConfig, FusionConfig
from agent.cooperation import BeliefSummary
from agent.gossip import GossipEntry, GossipMessage, GossipState
from agent.robot import RobotPipeline
from deploy.bench.synthetic_city import wide_city
from deploy.config import RunConfig
from deploy.sim.in_process import run_in_process
from world.checks import MAX_BELIEF_VARIANCE_M2
from world.map_file import load_map, save_map


@pytest.fixture(scope="module", params=[2000.0, 5000.0], ids=["2km", "5km"])
def wide_map(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("wide") / f"wide{request.param:g}.json"
    save_map(wide_city(request.param), path)
    return path


@pytest.mark.parametrize("mode", FusionConfig.MODES)
def test_every_fusion_mode_runs_to_the_end_on_a_big_map(wide_map, mode):
    config = RunConfig(steps=3, map_path=str(wide_map)).replace(
        **{"agent.fusion.mode": mode, "agent.filter.n_particles": 40, "world.n_robots": 3}
    )
    log = run_in_process(
        config,
        None,
        progress=False,
        record=False,
        classifier=FakeClassifier(n_classes=7, floor=0.05),
    )
    assert log.n_steps == 3
    assert np.all(np.isfinite(log.est_poses))


def test_own_wide_cloud_is_sent_as_not_confident(wide_map):
    city = load_map(wide_map)
    config = AgentConfig(filter=FilterConfig(n_particles=40))
    pipeline = RobotPipeline(0, city, config, FakeClassifier(n_classes=7, floor=0.05), 0, 0.5, 6.0)
    pose = np.array([10.0, 10.0, 0.0])
    wide = np.diag([4.0e6, 3.0e6, 1.0])  # what a uniform cloud's corner mode gives on 5 km
    pipeline._last_estimate = (pose, wide)
    pipeline.monitor.confidence = 0.9  # even a (wrongly) confident monitor cannot send it
    summary = pipeline._belief_summary(0.0, 0.0, 0.5)
    assert summary.confidence == 0.0
    assert summary.covariance_m2.max() <= MAX_BELIEF_VARIANCE_M2
    assert np.isclose(summary.covariance_m2[1, 1] / summary.covariance_m2[0, 0], 0.75)
    GossipState(0, 0, np.full(7, 1 / 7), 0.0, (1,), summary)  # accepted as its own entry


def test_neighbours_absurd_summary_is_dropped_and_counted():
    state = GossipState(0, 4, np.full(7, 1 / 7), 0.0, (1,))
    absurd = BeliefSummary(np.zeros(2), np.diag([1e9, 1.0]), 1.0)
    entry = GossipEntry(1, 0, 0.0, np.full(7, 1 / 7), absurd)
    assert state.receive(GossipMessage(1, 4, 0, (entry,))) is None  # the message is taken in
    assert state.drops["bad_belief"] == 1  # the entry is not
    assert [e.owner for e in state.known_entries()] == [0]
