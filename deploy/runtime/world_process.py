"""`swarm world`: the simulated world as an OS process with its own Zenoh session.

Step order (deploy.step's, as ``deploy.sim.in_process.run_in_process`` runs it), lockstep::

    observations = world.reset(seed); wait for the n agents' liveliness tokens
    for k in 0 .. steps-1:
        if k > 0: apply link events / link commands of step k; observations = world.step()
        publish SensorFrame k to every alive robot, then GraphUpdate k
        wait for the EstimateMsg k of every live agent (or step_timeout_s; late ones counted);
        realtime: collect estimates until the period T ends (after a stall of the world itself, T
        from now: WorldNode.next_tick)
        record the step (truth + estimates): handed to the recorder's own thread
        agents whose liveliness token went away: world.remove_agent (no links from the next step);
        agents whose token came back (restarted): world.readmit_agent (frames from the next step)
    publish WorldControl stop; write the run folder (metrics.json, figures, run.mcap)

Realtime (period T) is pipelined, since the robots' motion does not depend on the estimates: at
tick k the frames of step k, made during step k-1, go out first (their delay after the tick is
the world's own lateness, ``world_publish_delay_us`` in the step's counters); then the record of
step k-1, membership changes (they reach step k+1: one step later than in lockstep) and step k+1's
world step and images, while step k's estimates come in until tick k+1.

Link control: a queryable answers LinkCommands; each is scheduled for its ``at_step`` (None: the
next step) and applied to ``world.links`` exactly there, after that step's scenario events, as
``deploy.step.advance_world`` applies a scenario. A step already made is rejected.
Zenoh callbacks only push onto the inbox; this module's main thread does the rest.
"""

from __future__ import annotations

import queue
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from deploy.config import RunConfig
from deploy.run_setup import load_city, run_metadata
from deploy.runs.recorder import Recorder
from deploy.runs.recorder_thread import RecorderThread
from deploy.runs.run_folder import default_run_dir, write_run_outputs
from deploy.runs.run_log import RunLogBuilder, StepRecord, snapshot_steps
from deploy.runs.write_error import WRITE_ERROR_EXIT_CODE, WriteError, stop_line, writing
from deploy.runtime.link_commands import events_of_command
from deploy.runtime.membership import MEMBERSHIP_FILE, Membership, rejoin_grace_s
from deploy.runtime.node_common import (
    REACH_FIRST_REPORT_S,
    REACH_REPORT_EVERY_S,
    SESSION_CLOSED_LINE,
    DropCounter,
    handle_next_item,
    install_stop_signals,
    log_write_error,
    make_logger,
    open_session,
    reach,
    sample_pusher,
)
from deploy.runtime.wire_convert import frame_from_observation
from deploy.step import advance_world, events_by_step, step_record
from protocol import (
    EstimateMsg,
    GraphUpdate,
    Limits,
    LinkCommand,
    LinkReply,
    ProtocolError,
    SwarmKeys,
    WorldControl,
    decode,
    encode,
)
from protocol.zenoh_config import SecureProfile
from world.comm_graph import LinkOverrides
from world.env import SwarmWorld

MODES = ("lockstep", "realtime")
PROGRESS_PREFIX = "PROGRESS"
STOPPED_PREFIX = "STOPPED"  # stdout: the one line of a run stopped by a write error
STALL_PERIODS = 5.0  # realtime: a world this many periods behind its clock restarts the clock
WAITING_PREFIX = "WAITING"  # stdout (--progress): the world's waiting-for-agents line
LATE_PUBLISH_FRACTION = 0.1  # realtime: frames out later than this part of T after their tick


@dataclass(frozen=True)
class WorldOptions:
    swarm_id: str
    listen: tuple[str, ...]
    connect: tuple[str, ...] = ()
    mode: str = "lockstep"
    step_timeout_s: float = 30.0  # lockstep: longest wait for the estimates of one step
    period_s: float | None = None  # realtime: wall-clock period (default: world.time_step_s)
    start_timeout_s: float = 120.0  # wait this long for the n agents' liveliness tokens
    out_dir: Path | None = None
    progress: bool = False  # print "PROGRESS k steps" lines on stdout (for the launcher)
    zenoh_config_file: str | None = None
    lease_s: float | None = None
    images: bool = True  # camera frames in run.mcap (deploy.viewer.scene)
    # serve the recording live on ws://127.0.0.1:PORT (deploy.viewer.live)
    live_port: int | None = None
    # --secure DIR: mutual TLS + access control (deploy.runtime.certs)
    secure: SecureProfile | None = None


class WorldNode:
    """The world's main-thread logic; zenoh callbacks only fill ``self.inbox``."""

    def __init__(
        self, options: WorldOptions, config: RunConfig, world, city, events, session, logger
    ) -> None:
        if options.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {options.mode!r}")
        self.options = options
        self.config = config
        self.world = world
        self.city = city
        # scenario events first, then link commands in arrival order
        self.events_by_step: dict[int, list] = events_by_step(events)
        self.session = session
        self.log = logger
        self.keys = SwarmKeys(options.swarm_id)
        self.n = config.world.n_robots
        self.limits = Limits(swarm_id=options.swarm_id, n_robots=self.n)
        self.inbox: queue.Queue = queue.Queue()
        self.drops = DropCounter(logger)
        self.counters: Counter[str] = Counter()
        self.alive_tokens: set[int] = set()
        self.membership = Membership()  # tokens lost / back: removed / readmitted at the step's end
        self.step: int | None = None  # step whose frames are out
        self.made_step: int | None = None  # latest step made by the world (realtime: step + 1)
        self.truth = None  # ground truth of self.step (the graph `swarm link list` reports)
        self.publish_delays_s: list[float] = []  # realtime: frames out after their tick
        self.estimates: dict[int, EstimateMsg] = {}
        self.frames_skipped: dict[
            int, int
        ] = {}  # robot -> frames it skipped so far (its own count)

    def declare(self):
        s, k = self.session, self.keys
        entities = [
            s.declare_subscriber(k.all_estimates(), sample_pusher(self.inbox, "estimate")),
            s.liveliness().declare_subscriber(
                k.all_alive_agents(), sample_pusher(self.inbox, "alive"), history=True
            ),
            s.declare_queryable(
                k.link_control(), lambda query: self.inbox.put(("query", "", query, ""))
            ),
        ]
        block = zenoh.CongestionControl.BLOCK
        self.frame_pubs = {
            i: s.declare_publisher(k.frame(i), congestion_control=block) for i in range(self.n)
        }
        self.graph_pub = s.declare_publisher(k.graph(), congestion_control=block)
        self.control_pub = s.declare_publisher(k.world_control(), congestion_control=block)
        entities += [
            *list(self.frame_pubs.values()),
            self.graph_pub,
            self.control_pub,
            s.liveliness().declare_token(k.alive_world()),
        ]
        return entities

    # ---- inbox ----------------------------------------------------------------------------
    def handle_next(self, timeout_s: float) -> bool:
        """Handle one inbox item (False on timeout). A stop signal raises KeyboardInterrupt."""
        if self.stop_signal.is_set():
            raise KeyboardInterrupt
        return handle_next_item(self.inbox, self, timeout_s)

    def on_estimate(self, key: str, payload: bytes, kind: str) -> None:
        try:
            robot_id = self.keys.robot_id_from_key(key, "estimate", self.n)
            msg = decode(EstimateMsg, payload, self.limits)
            if msg.robot_id != robot_id:
                raise ProtocolError(
                    "bad_value", f"estimate of robot {msg.robot_id} on robot {robot_id}'s key"
                )
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        self.frames_skipped[msg.robot_id] = int(msg.counters.get("frames_skipped_total", 0))
        if self.step is None or msg.step != self.step:
            self.counters["late_estimates"] += 1
            self.log.warning(
                "estimate of robot %d for step %d arrived at step %s (late, not recorded)",
                msg.robot_id,
                msg.step,
                self.step,
            )
        elif msg.robot_id in self.estimates:
            self.drops.drop("duplicate_estimate", f"robot {msg.robot_id} step {msg.step}")
        else:
            self.estimates[msg.robot_id] = msg

    def on_alive(self, key: str, payload: bytes, kind: str) -> None:
        try:
            robot_id = self.keys.robot_id_from_key(key, "alive/agent", self.n)
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        if kind == "PUT":
            if self.membership.token_back(robot_id, self.step):
                self.log.warning(
                    "agent %d is back (new liveliness token) at step %s", robot_id, self.step
                )
            else:
                self.alive_tokens.add(robot_id)
                self.log.info("agent %d is up (%d/%d)", robot_id, len(self.alive_tokens), self.n)
        elif robot_id in self.alive_tokens or self.membership.is_waiting_to_return(robot_id):
            self.alive_tokens.discard(robot_id)
            self.membership.token_lost(robot_id, self.step)
            self.log.warning(
                "agent %d is gone (liveliness token lost) at step %s", robot_id, self.step
            )

    def on_query(self, key: str, query, kind: str) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                command = decode(LinkCommand, payload, self.limits)
                reply = self.apply_link_command(command)
            except (ProtocolError, ValueError) as error:
                reply = self.link_reply(False, f"rejected: {error}")
            query.reply(self.keys.link_control(), encode(reply))
        except Exception as error:  # a bad query must never stop the world
            self.log.warning("link query failed: %s", error)
        finally:
            query.drop()

    # ---- link control ---------------------------------------------------------------------
    def next_step(self) -> int:
        """The first step a link change can still reach: step 0's graph is made by ``reset``;
        in realtime the world has made the step after the current one already."""
        return 1 if self.made_step is None else self.made_step + 1

    def apply_link_command(self, command: LinkCommand) -> LinkReply:
        """Schedule a command for its ``at_step`` (None: the next step); ``list`` only reads."""
        if command.action == "list":
            return self.link_reply(True, f"links: {self.world.links.describe()}")
        earliest = self.next_step()
        at_step = earliest if command.at_step is None else command.at_step
        if at_step < earliest:
            where = "has not started" if self.step is None else f"is at step {self.step}"
            return self.link_reply(
                False,
                f"rejected: {command.action} at step {at_step} is in the past "
                f"(the world {where}; the earliest is step {earliest})",
            )
        if at_step >= self.config.steps:
            return self.link_reply(
                False,
                f"rejected: {command.action} at step {at_step} is after the run's "
                f"last step {self.config.steps - 1}",
            )
        events = events_of_command(command, at_step)
        for event in events:
            self.check_event(event)
        self.events_by_step.setdefault(at_step, []).extend(events)
        self.log.info("link command %s scheduled for step %d", command.action, at_step)
        return self.link_reply(
            True, f"{command.action} applies from step {at_step}", applies_from_step=at_step
        )

    def check_event(self, event) -> None:
        """Reject now (ValueError) what LinkOverrides would reject when the event applies."""
        event.apply(LinkOverrides(self.n))

    def link_reply(self, ok: bool, message: str, applies_from_step: int | None = None) -> LinkReply:
        truth = self.truth
        edges: tuple = ()
        components: tuple = ()
        if truth is not None:
            upper = np.triu(truth.adjacency, k=1)
            edges = tuple((int(i), int(j)) for i, j in zip(*np.nonzero(upper)))
            components = tuple(tuple(int(r) for r in c) for c in truth.components)
        at_step = self.next_step() if applies_from_step is None else applies_from_step
        links = self.overrides_at(at_step)
        return LinkReply(
            swarm_id=self.options.swarm_id,
            ok=ok,
            message=message[:1000],
            edges=edges,
            components=components,
            cut_pairs=links.cut_pairs(),
            partition_groups=links.partition_groups(),
            applies_from_step=at_step,
        )

    def overrides_at(self, step: int):
        """The LinkOverrides in force at ``step``: the current ones plus every event scheduled up
        to it."""
        now = self.world.links
        future = LinkOverrides(self.n)
        if now.partition_groups():
            future.partition([list(g) for g in now.partition_groups()])
        for i, j in now.restored_pairs():
            future.restore(i, j)
        for i, j in now.cut_pairs():
            future.cut(i, j)
        for k in sorted(s for s in self.events_by_step if self.next_step() <= s <= step):
            for event in self.events_by_step[k]:
                event.apply(future)
        return future

    # ---- the run --------------------------------------------------------------------------
    def wait_for_agents(self) -> None:
        started = time.monotonic()
        deadline = started + self.options.start_timeout_s
        next_report = started + REACH_FIRST_REPORT_S
        while len(self.alive_tokens) < self.n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(
                    f"only {len(self.alive_tokens)} of {self.n} agents came up within "
                    f"{self.options.start_timeout_s:.0f} s; {self.waiting_for_agents_line()}"
                )
            if time.monotonic() >= next_report:
                line = (
                    f"waiting {time.monotonic() - started:.0f} s for agents: "
                    f"{self.waiting_for_agents_line()}; giving up after "
                    f"{self.options.start_timeout_s:.0f} s (--start-timeout-s)"
                )
                self.log.warning("%s", line)
                if self.options.progress:  # `swarm run` prints it
                    print(f"{WAITING_PREFIX} {line}", flush=True)
                next_report = time.monotonic() + REACH_REPORT_EVERY_S
            self.handle_next(timeout_s=min(left, 0.2))
        self.log.info("all %d agents are up", self.n)

    def waiting_for_agents_line(self) -> str:
        """Who is up, who is missing, on which swarm id, and what this world's session reaches."""
        missing = sorted(set(range(self.n)) - self.alive_tokens)
        shown = ", ".join(str(i) for i in missing[:20]) + (", ..." if len(missing) > 20 else "")
        return (
            f"{len(self.alive_tokens)} of {self.n} agents of swarm {self.options.swarm_id!r} up, "
            f"missing robot ids [{shown}]; {reach(self.session, self.options)}"
        )

    def run(self, stop_signal, recorder, builder: RunLogBuilder) -> None:
        self.stop_signal = stop_signal
        observations = self.world.reset(self.config.seed)
        self.made_step = 0
        self.wait_for_agents()
        started = time.perf_counter()
        if self.options.mode == "lockstep":
            self.run_lockstep(observations, recorder, builder)
        else:
            self.run_realtime(observations, recorder, builder)
        wall_s = time.perf_counter() - started
        self.log.info(
            "run finished: %d steps in %.2f s (%.2f steps/s)",
            self.config.steps,
            wall_s,
            self.config.steps / wall_s,
        )

    def run_lockstep(self, observations: dict, recorder, builder: RunLogBuilder) -> None:
        """Step k's frames, all of its estimates, its record, then step k+1."""
        snapshots = set(snapshot_steps(self.config.steps))
        for k in range(self.config.steps):
            applied = []
            if k > 0:
                observations, applied = advance_world(self.world, k, self.events_by_step)
                self.made_step = k
            truth = self.world.ground_truth()
            self.publish_step(k, observations, truth)
            self.collect_lockstep(observations)
            finished = (k, observations, truth, applied, self.estimates, dict(self.counters))
            self.record_step(*finished, k in snapshots, recorder, builder)
            self.end_of_step(k)

    def run_realtime(self, observations: dict, recorder, builder: RunLogBuilder) -> None:
        """On the wall clock, pipelined (module docstring): frames at the tick, then the world's
        own work for the next step while this step's estimates come in."""
        snapshots = set(snapshot_steps(self.config.steps))
        period_s = self.options.period_s or self.config.world.time_step_s
        truth, applied = self.world.ground_truth(), []
        finished = None  # step k-1, recorded after step k's frames are out
        tick = time.monotonic()
        for k in range(self.config.steps):
            self.publish_step(k, observations, truth)
            self.note_publish_delay(time.monotonic() - tick, period_s)
            if finished is not None:
                self.record_step(*finished, finished[0] in snapshots, recorder, builder)
            self.end_of_step(k)
            made = (observations, truth, applied)
            if k + 1 < self.config.steps:
                observations, applied = advance_world(self.world, k + 1, self.events_by_step)
                truth = self.world.ground_truth()
                self.made_step = k + 1
            tick = self.next_tick(tick, period_s, k)
            self.collect_until(made[0], tick)
            self.counters["agent_frames_skipped"] = sum(self.frames_skipped.values())
            finished = (k, *made, self.estimates, dict(self.counters))
        if finished is not None:
            self.record_step(*finished, finished[0] in snapshots, recorder, builder)
        delays_ms = np.array(self.publish_delays_s) * 1e3
        self.log.info(
            "realtime, period %.3f s: %d estimates missed their step, %d arrived late; "
            "frames skipped per agent %s; the world's frames left %.1f ms (median) / %.1f ms "
            "(max) after their tick, later than %.0f %% of the period in %d of %d steps",
            period_s,
            self.counters["missing_estimates"],
            self.counters["late_estimates"],
            dict(sorted(self.frames_skipped.items())),
            float(np.median(delays_ms)) if delays_ms.size else 0.0,
            float(delays_ms.max()) if delays_ms.size else 0.0,
            LATE_PUBLISH_FRACTION * 100,
            self.counters["late_publish_steps"],
            delays_ms.size,
        )

    def note_publish_delay(self, delay_s: float, period_s: float) -> None:
        """The world's own lateness at one tick (realtime), in this step's world counters."""
        self.publish_delays_s.append(delay_s)
        self.counters["publish_delay_us"] = int(round(delay_s * 1e6))
        if delay_s > LATE_PUBLISH_FRACTION * period_s:
            self.counters["late_publish_steps"] += 1

    def record_step(
        self,
        k: int,
        observations: dict,
        truth,
        applied: list[dict],
        estimates: dict,
        counters: dict,
        snapshot: bool,
        recorder,
        builder: RunLogBuilder,
    ) -> None:
        """Step k's record from its truth and estimates: into the run log and to the recorder."""
        record = self.step_record(truth, estimates, counters, snapshot, applied)
        builder.add(record)
        recorder.write_step(record, {i: obs.image for i, obs in observations.items()})
        self.check_log_written(k)
        self.log.info("step %d: %d/%d estimates", k, len(estimates), len(observations))
        if self.options.progress:
            print(f"{PROGRESS_PREFIX} {k + 1} {self.config.steps}", flush=True)

    def end_of_step(self, k: int) -> None:
        """Departures and returns seen so far reach the world's next step (k + 1)."""
        removed, readmitted = self.membership.end_of_step(self.world, k, self.log)
        if removed:
            self.counters["removed_agents"] += len(removed)
        if readmitted:
            self.counters["readmitted_agents"] += len(readmitted)
            self.alive_tokens.update(readmitted)
        if not self.world.agents:
            self.wait_for_a_return(k)

    def check_log_written(self, k: int) -> None:
        """WriteError (the run stops like on a recording error) if a line of our log was lost."""
        failed = log_write_error(self.log)
        if failed is not None:
            raise WriteError(failed[0], failed[1], k)

    def report_stop(self, line: str) -> None:
        """The one line of a run stopped early: in our log and, for `swarm run`, on stdout (the
        launcher prints it: our log file may be the one that is full)."""
        self.log.error("%s", line)
        if self.options.progress:
            print(f"{STOPPED_PREFIX} {line}", flush=True)

    def wait_for_a_return(self, k: int) -> None:
        """Every robot is gone after step ``k``: wait up to rejoin_grace_s for tokens to come back
        (a link reset), readmit them, or give up (RuntimeError)."""
        grace_s = rejoin_grace_s(self.options.lease_s)
        deadline = time.monotonic() + grace_s
        while not self.world.agents:
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(
                    f"every agent is gone after step {k} and none came back within "
                    f"{grace_s:.1f} s: nothing left to run"
                )
            self.handle_next(timeout_s=min(left, 0.2))
            _, readmitted = self.membership.end_of_step(self.world, k, self.log)
            if readmitted:
                self.counters["readmitted_agents"] += len(readmitted)
                self.alive_tokens.update(readmitted)

    def publish_step(self, k: int, observations: dict, truth) -> None:
        self.step = k
        self.truth = truth
        self.estimates = {}
        for i in sorted(observations):
            if i in self.alive_tokens:
                self.frame_pubs[i].put(
                    encode(frame_from_observation(self.options.swarm_id, observations[i]))
                )
        upper = np.triu(truth.adjacency, k=1)
        edges = tuple((int(i), int(j)) for i, j in zip(*np.nonzero(upper)))
        self.graph_pub.put(
            encode(
                GraphUpdate(
                    swarm_id=self.options.swarm_id,
                    step=k,
                    n_robots=self.n,
                    edges=edges,
                    alive=tuple(int(i) for i in np.flatnonzero(truth.alive)),
                )
            )
        )

    def _waiting(self, observations: dict) -> set[int]:
        return {i for i in observations if i in self.alive_tokens} - set(self.estimates)

    def collect_lockstep(self, observations: dict) -> None:
        deadline = time.monotonic() + self.options.step_timeout_s
        while self._waiting(observations):
            left = deadline - time.monotonic()
            if left <= 0:
                late = sorted(self._waiting(observations))
                self.counters["missing_estimates"] += len(late)
                self.log.warning(
                    "step %d: no estimate from %s within %.1f s",
                    self.step,
                    late,
                    self.options.step_timeout_s,
                )
                return
            self.handle_next(timeout_s=min(left, 0.5))

    def next_tick(self, tick: float, period_s: float, k: int) -> float:
        """Realtime: the end of step k's period, one period after the last one's. A world more than
        STALL_PERIODS periods behind its clock (its process was paused, or starved of CPU) starts
        the clock again from now instead of rushing through the steps it is late for with no
        time left for the agents (``world_clock_resets``)."""
        late_s = time.monotonic() - tick
        if late_s > STALL_PERIODS * period_s:
            self.counters["clock_resets"] += 1
            self.log.warning(
                "step %d: the world is %.1f s behind its clock (paused or starved of CPU); the "
                "clock starts again from now",
                k,
                late_s,
            )
            tick += late_s
        return tick + period_s

    def collect_until(self, observations: dict, tick: float) -> None:
        while True:
            left = tick - time.monotonic()
            if left <= 0:
                break
            self.handle_next(timeout_s=left)
        self.counters["missing_estimates"] += len(self._waiting(observations))

    def step_record(
        self,
        truth,
        estimates: dict,
        world_counters: dict,
        snapshot: bool,
        applied_events: list[dict],
    ) -> StepRecord:
        """The step's record (deploy.step.step_record) from the agents' EstimateMsgs."""
        particles = None
        if snapshot and 0 in estimates and estimates[0].particles is not None:
            particles = estimates[0].particles
        counters = {i: est.counters for i, est in estimates.items()}
        return step_record(
            truth,
            estimates,
            counters,
            self.city.n_landmarks,
            particles,
            applied_events,
            world_counters,
        )

    def stop_agents(self, action: str, reason: str = "") -> None:
        step = 0 if self.step is None else self.step
        self.control_pub.put(
            encode(
                WorldControl(
                    swarm_id=self.options.swarm_id, step=step, action=action, reason=reason[:1000]
                )
            )
        )


def run_world(options: WorldOptions, config: RunConfig, events: list) -> int:
    """Open the session, run the steps, write the run folder. Returns the exit code."""
    log = make_logger("world")
    stop_signal = install_stop_signals()
    if config.agent.fusion.mode == "oracle":
        log.error(
            "fusion 'oracle' needs ground truth: it exists only in the in-process `swarm sim`"
        )
        return 2
    out_dir = options.out_dir or default_run_dir("run", config)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        log.error("cannot make the run folder %s: %s", out_dir, error.strerror or error)
        return 2
    city = load_city(config)
    world = SwarmWorld(city, config.world)
    metadata = run_metadata(config, city, events, mode=f"distributed_{options.mode}")
    metadata["swarm_id"] = options.swarm_id
    builder = RunLogBuilder(metadata)
    try:
        session = open_session(options, log, options.start_timeout_s, stop_signal)
    except RuntimeError as error:  # e.g. its --listen port is taken
        log.error("%s", error)
        return 2
    code = 0
    recorder = None
    with session:
        node = WorldNode(options, config, world, city, events, session, log)
        entities = node.declare()
        log.info(
            "zenoh session open (zid %s), swarm %s, listening on %s",
            session.zid(),
            options.swarm_id,
            ", ".join(options.listen) or "-",
        )
        try:
            with Recorder(
                out_dir / "run.mcap", metadata, images=options.images, live_port=options.live_port
            ) as recorder:
                if recorder.live is not None:
                    log.info(
                        "live view on %s (Foxglove: open connection, Foxglove WebSocket)",
                        recorder.live.url,
                    )
                with RecorderThread(recorder) as recording:  # off the critical path
                    node.run(stop_signal, recording, builder)
            node.stop_agents("stop", "run finished")
        except WriteError as error:  # run.mcap or our log: stop, keep what was recorded
            recorded = 0 if recorder is None else recorder.whole_steps
            builder.metadata["stopped"] = stop_line(error, recorded, config.steps)
            node.report_stop(builder.metadata["stopped"])
            node.stop_agents("abort", builder.metadata["stopped"])
            code = WRITE_ERROR_EXIT_CODE
        except KeyboardInterrupt:
            log.warning("interrupted at step %s: stopping the agents", node.step)
            builder.metadata["stopped"] = f"world interrupted at step {node.step}"
            node.stop_agents("abort", "world interrupted")
            code = 130
        except RuntimeError as error:
            log.error("%s", error)
            builder.metadata["stopped"] = str(error)
            node.stop_agents("abort", str(error))
            code = 1
        time.sleep(0.2)  # let the control message leave before the session closes
        for entity in reversed(entities):
            entity.undeclare()
        if node.drops.counts:
            log.info("dropped messages by reason: %s", dict(node.drops.counts))
    log.info(SESSION_CLOSED_LINE)
    if recorder is not None:
        del builder.records[recorder.whole_steps :]  # what the recording holds
    if builder.records:
        code = write_world_outputs(node, builder, out_dir, code)
    return code


def write_world_outputs(node: WorldNode, builder: RunLogBuilder, out_dir: Path, code: int) -> int:
    """metrics.json (``"partial": true`` after a stop), the figures, membership.json; a file that
    cannot be written is one line and exit code WRITE_ERROR_EXIT_CODE. Returns the exit code."""
    try:
        write_run_outputs(builder.build(), out_dir, figures=node.config.figures)
        with writing(out_dir / MEMBERSHIP_FILE):
            node.membership.write(out_dir)
    except WriteError as error:
        node.report_stop(f"{error}; the run folder {out_dir} is incomplete")
        return WRITE_ERROR_EXIT_CODE
    node.log.info("run folder written: %s", out_dir)
    return code
