"""Schema-2 wire bytes are frozen: hand-built messages of every kind (edge cases included) encode to
exactly the bytes in tests/fixtures/wire/*.bin, and those bytes decode back to the same messages.

The .bin files were written by the hand-written codec of before issue 22 (``python
tests/test_wire_golden.py --write``, run once, before protocol/ was changed); a change of the wire
is a new SCHEMA_VERSION and new golden files, never an edit of these.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from protocol import (
    SCHEMA_VERSION,
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    GraphUpdate,
    LinkCommand,
    LinkReply,
    SensorFrame,
    WorldControl,
    decode,
    encode,
)

GOLDEN = Path(__file__).parent / "fixtures" / "wire"
SWARM = "golden-2"


def _image(height_px: int, width_px: int) -> np.ndarray:
    return (
        ((np.arange(height_px * width_px * 3) * 37) % 256)
        .astype(np.uint8)
        .reshape(height_px, width_px, 3)
    )


def _probs(*weights: float) -> np.ndarray:
    values = np.array(weights, dtype=np.float64)
    return values / values.sum()


BELIEF = np.array([12.25, -3.5, 1.5, 0.2, 0.2, 0.8, 0.9])  # x, y, cov xx, xy, yx, yy, confidence


def messages() -> dict[str, object]:
    """name -> message: every kind, plus the edge cases (None belief, no particles, no entries,
    empty sets, defaults, yaw at +-pi, numpy scalars, the largest counts)."""
    covariance = np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.01], [0.0, 0.01, 0.02]])
    return {
        "frame": SensorFrame(
            swarm_id=SWARM,
            step=12,
            time_s=6.0,
            robot_id=1,
            image=_image(4, 5),
            odometry_v_mps=0.8,
            odometry_eta_radps=-0.1,
            yaw_rad=1.25,
            neighbours=(0, 3),
        ),
        "frame_alone_at_pi": SensorFrame(
            swarm_id=SWARM,
            step=np.int64(0),
            time_s=0.0,
            robot_id=np.int32(255),
            image=_image(1, 1),
            odometry_v_mps=-0.0,
            odometry_eta_radps=1e-300,
            yaw_rad=math.pi,
            neighbours=(),
        ),
        "frame_tall_image": SensorFrame(
            swarm_id=SWARM,
            step=2**31 - 1,
            time_s=1e9,
            robot_id=0,
            image=_image(17, 3),
            odometry_v_mps=12.5,
            odometry_eta_radps=-math.pi,
            yaw_rad=-math.pi,
            neighbours=[np.int64(7), 2, 200],
        ),
        "gossip": GossipWire(
            swarm_id=SWARM,
            step=12,
            round=2,
            sender=1,
            done=False,
            entries=(
                GossipEntryWire(owner=1, hops=0, yaw_rad=0.5, probs=_probs(2, 3, 5)),
                GossipEntryWire(
                    owner=3, hops=2, yaw_rad=-3.0, probs=_probs(1, 0, 0), belief=BELIEF.copy()
                ),
            ),
        ),
        "gossip_no_entries_done": GossipWire(
            swarm_id=SWARM, step=7, round=0, sender=0, done=True, entries=()
        ),
        "gossip_beliefs_and_none": GossipWire(
            swarm_id=SWARM,
            step=2**20,
            round=2**16 - 1,
            sender=np.int64(9),
            done=np.bool_(False),
            entries=tuple(
                GossipEntryWire(
                    owner=owner,
                    hops=owner % 4,
                    yaw_rad=math.pi if owner == 0 else -0.01 * owner,
                    probs=_probs(*(1.0 + ((owner + c) % 5) for c in range(18))),
                    belief=None
                    if owner % 2
                    else np.array([owner, -owner, 4.0, -1.0, -1.0, 9.0, owner / 256.0]),
                )
                for owner in (0, 4, 5, 8, 250)
            ),
        ),
        "graph": GraphUpdate(
            swarm_id=SWARM, step=12, n_robots=4, edges=((0, 1), (1, 3)), alive=(0, 1, 3)
        ),
        "graph_one_robot_no_edges": GraphUpdate(
            swarm_id=SWARM, step=0, n_robots=1, edges=(), alive=(0,)
        ),
        "graph_nobody_alive": GraphUpdate(
            swarm_id=SWARM, step=99, n_robots=256, edges=(), alive=()
        ),
        "estimate": EstimateMsg(
            swarm_id=SWARM,
            step=12,
            robot_id=1,
            pose=np.array([10.0, -4.5, 3.0]),
            covariance=covariance,
            fused_probs=_probs(1, 6, 3),
            fused_owners=(0, 1, 3),
            counters={"gossip_rounds": 3, "drop_malformed": 0, "drop_wrong_swarm": 2},
            own_probs=_probs(0, 9, 1),
            particles=np.array([[10.0, -4.0, 3.0], [11.0, -5.0, -2.5]]),
            status="lost",
        ),
        "estimate_no_particles_defaults": EstimateMsg(
            swarm_id=SWARM,
            step=0,
            robot_id=0,
            pose=np.array([0.0, 0.0, -math.pi]),
            covariance=np.zeros((3, 3)),
            fused_probs=np.array([1.0]),
            fused_owners=(),
            counters={},
            own_probs=np.array([1.0]),
        ),
        "estimate_global_many_particles": EstimateMsg(
            swarm_id=SWARM,
            step=400,
            robot_id=np.int64(4),
            pose=np.array([123.456, -7.25, 0.125], dtype=np.float32),
            covariance=np.diag([4.0, 9.0, 0.5]),
            fused_probs=_probs(*range(1, 19)),
            fused_owners=[4, np.int64(2), 0],
            counters={f"c{k:02d}": k * 2**40 for k in range(64)},
            own_probs=_probs(*range(18, 0, -1)),
            particles=np.stack(
                [np.linspace(-50.0, 50.0, 1000), np.linspace(3.0, -3.0, 1000), np.zeros(1000)],
                axis=1,
            ),
            status="global",
        ),
        "world_control_stop": WorldControl(swarm_id=SWARM, step=399, action="stop", reason=""),
        "world_control_abort": WorldControl(
            swarm_id=SWARM, step=5, action="abort", reason="robot 2 stopped reporting (ünïcode)"
        ),
        "link_cut": LinkCommand(swarm_id=SWARM, action="cut", pairs=((0, 1), (3, 1))),
        "link_partition_at_step": LinkCommand(
            swarm_id=SWARM, action="partition", groups=[[3, 1], [2], [0]], at_step=50
        ),
        "link_list": LinkCommand(swarm_id=SWARM, action="list"),
        "link_heal_at_step": LinkCommand(swarm_id=SWARM, action="heal", at_step=2**31 - 1),
        "link_reply": LinkReply(
            swarm_id=SWARM,
            ok=True,
            message="cut 2 links",
            edges=((0, 3), (2, 3)),
            components=((0, 2, 3), (1,)),
            cut_pairs=((0, 1), (1, 3)),
            partition_groups=(),
            applies_from_step=13,
        ),
        "link_reply_rejected_defaults": LinkReply(
            swarm_id=SWARM, ok=False, message="no such robot 9"
        ),
        "link_reply_partition": LinkReply(
            swarm_id=SWARM,
            ok=True,
            message="x" * 1024,
            edges=(),
            components=((0,), (1, 2)),
            cut_pairs=(),
            partition_groups=((0,), (1, 2)),
            applies_from_step=2**31 - 1,
        ),
    }


def write() -> None:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, msg in messages().items():
        (GOLDEN / f"{name}.bin").write_bytes(encode(msg))


def test_golden_files_are_schema_2_and_cover_every_kind():
    assert SCHEMA_VERSION == 2, "a new schema gets new golden files, not an edit of these"
    assert sorted(p.stem for p in GOLDEN.glob("*.bin")) == sorted(messages())
    kinds = {type(msg).KIND for msg in messages().values()}
    assert kinds == {"frame", "gossip", "graph", "estimate", "world_control"} | {
        "link_command",
        "link_reply",
    }


@pytest.mark.parametrize("name", sorted(messages()))
def test_encoder_writes_exactly_the_golden_bytes_and_decoder_reads_them_back(name):
    msg = messages()[name]
    golden = (GOLDEN / f"{name}.bin").read_bytes()
    assert encode(msg) == golden
    decoded = decode(type(msg), golden)
    assert decoded == msg
    assert encode(decoded) == golden


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_wire_golden.py --write  (only for a new SCHEMA_VERSION)")
    write()
