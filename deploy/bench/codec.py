"""Wire codec speed, this tree against a reference commit: ``python -m deploy.bench.codec
[--reference REV] [--repeats N] [--json]``.

Per message kind (a 64 x 48 camera frame, gossip of 5 entries of 18 classes with belief
summaries, the same decoded by a receiver that knows 3 of them (``gossip_2_new``: decode's
`skip`), gossip of 50 entries (a 50-robot swarm), an estimate with and without a 1000-particle
snapshot, a 5-robot graph, a link command), the time of one construction (the validating
constructor, what every sender runs), one ``encode`` and one ``decode`` (with the receiver's
Limits), in microseconds. Each tree runs in its own child process (``git archive REV`` unpacked in
a temporary folder, first on ``sys.path``); the children alternate, ``--repeats`` times each, so
load from other processes hits both alike. Figures are medians over the repeats; ``ratio`` is this
tree's time over the reference's (< 1: faster).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OPERATIONS = ("construct", "encode", "decode")

# Runs in a child whose sys.path[0] is the tree to time; only the public API both trees share.
_WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import protocol
from protocol import (EstimateMsg, GossipEntryWire, GossipWire, GraphUpdate, LinkCommand, Limits,
                      SensorFrame, decode, encode)

assert protocol.__file__.startswith(sys.argv[1]), protocol.__file__
rng = np.random.default_rng(0)
probs = lambda: (lambda w: w / w.sum())(rng.random(18))
image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
belief = np.array([40.0, -12.0, 4.0, 0.5, 0.5, 9.0, 0.8])
covariance = np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.01], [0.0, 0.01, 0.02]])
particles = np.column_stack([rng.uniform(0, 100, 1000), rng.uniform(0, 80, 1000),
                             rng.uniform(-3, 3, 1000)])
builders = {
    "frame": lambda: SensorFrame("bench", 12, 6.0, 1, image, 0.8, -0.1, 1.25, (0, 2, 3)),
    "gossip": lambda: GossipWire("bench", 12, 2, 1, False, tuple(
        GossipEntryWire(i, i % 3, 0.5 - 0.1 * i, p, belief) for i, p in enumerate(P5))),
    "gossip_2_new": lambda: builders["gossip"](),
    "gossip_50": lambda: GossipWire("bench", 12, 2, 1, False, tuple(
        GossipEntryWire(i, i % 3, 0.5 - 0.02 * i, p, belief) for i, p in enumerate(P50))),
    "estimate": lambda: EstimateMsg("bench", 12, 1, np.array([40.0, -12.0, 1.0]), covariance,
        P5[0], (0, 1, 2, 3, 4), {"gossip_rounds": 3, "entries_known": 5}, P5[1], None, "tracking"),
    "estimate_particles": lambda: EstimateMsg("bench", 12, 0, np.array([40.0, -12.0, 1.0]),
        covariance, P5[0], (0, 1, 2, 3, 4), {"gossip_rounds": 3}, P5[1], particles, "global"),
    "graph": lambda: GraphUpdate("bench", 12, 5, ((0, 1), (1, 2), (2, 3), (3, 4)), (0, 1, 2, 3, 4)),
    "link_command": lambda: LinkCommand("bench", "partition", groups=((0, 1), (2, 3, 4)),
                                        at_step=40),
}
P5 = [probs() for _ in range(5)]
P50 = [probs() for _ in range(50)]
limits = Limits(swarm_id="bench", n_robots=5, n_classes=18, map_bounds=(-100, -100, 200, 200))
limits_of = {"gossip_50": Limits(swarm_id="bench", n_robots=50, n_classes=18,
                                 map_bounds=(-100, -100, 200, 200))}
skip_of = {"gossip_2_new": lambda owner: owner < 3}  # the receiver knows 3 of the 5 owners


def per_call_us(function, budget_s=0.05):
    calls, start = 0, time.perf_counter()
    while True:
        function()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= budget_s and calls >= 20:
            return 1e6 * elapsed / calls


result = {}
for kind, build in builders.items():
    msg = build()
    data = encode(msg)
    cls = type(msg)
    result[kind] = {
        "construct": per_call_us(build),
        "encode": per_call_us(lambda: encode(msg)),
        "decode": per_call_us(lambda: decode(cls, data, limits_of.get(kind, limits),
                                             skip=skip_of.get(kind))),
        "bytes": len(data),
    }
print(json.dumps(result))
"""


def unpack_reference(revision: str, folder: Path) -> None:
    """The reference commit's agent/, world/ and protocol/ in `folder` (git archive)."""
    archive = folder / "reference.tar"
    subprocess.run(
        [
            "git",
            "-C",
            str(ROOT),
            "archive",
            "-o",
            str(archive),
            revision,
            "agent",
            "world",
            "protocol",
        ],
        check=True,
    )
    with tarfile.open(archive) as tar:
        tar.extractall(folder, filter="data")


def run_worker(tree: Path) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _WORKER, str(tree)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"bench worker for {tree} failed:\n{done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", default="main", help="commit to compare with (git rev)")
    parser.add_argument("--repeats", type=int, default=5, help="runs of each tree, alternated")
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    with tempfile.TemporaryDirectory(prefix="codec-bench-") as tmp:
        reference = Path(tmp)
        try:
            unpack_reference(args.reference, reference)
        except subprocess.CalledProcessError:
            parser.error(f"--reference {args.reference!r}: not a commit of {ROOT}")
        runs = {"reference": [], "this": []}
        for _ in range(args.repeats):
            runs["reference"].append(run_worker(reference))
            runs["this"].append(run_worker(ROOT))
    table = {}
    for kind in runs["this"][0]:
        table[kind] = {"bytes": runs["this"][0][kind]["bytes"]}
        for op in OPERATIONS:
            ours = statistics.median(r[kind][op] for r in runs["this"])
            theirs = statistics.median(r[kind][op] for r in runs["reference"])
            table[kind][op] = {"this_us": ours, "reference_us": theirs, "ratio": ours / theirs}
    same_bytes = all(
        runs["this"][0][kind]["bytes"] == runs["reference"][0][kind]["bytes"] for kind in table
    )
    if args.json:
        print(
            json.dumps(
                {
                    "reference": args.reference,
                    "repeats": args.repeats,
                    "kinds": table,
                    "same_sizes": same_bytes,
                },
                indent=2,
            )
        )
        return
    print(
        f"codec, this tree vs {args.reference} ({args.repeats} alternated runs each; medians, us)"
    )
    print(f"{'kind':<20}{'bytes':>7}" + "".join(f"{op:>26}" for op in OPERATIONS))
    for kind, row in table.items():
        cells = "".join(
            f"{row[op]['this_us']:9.1f} /{row[op]['reference_us']:8.1f} ={row[op]['ratio']:5.2f}x"
            for op in OPERATIONS
        )
        print(f"{kind:<20}{row['bytes']:>7}{cells}")
    print(f"encoded sizes equal: {same_bytes}")


if __name__ == "__main__":
    main()
