"""`swarm agent`: one robot as an OS process with its own Zenoh session.

Per SensorFrame k: ``RobotPipeline.begin_step`` -> gossip rounds over Zenoh -> ``finish_step`` ->
publish an EstimateMsg, whose counters carry ``gossip_rounds`` and ``gossip_time_us`` (first gossip
message of the step to done, wall clock). An agent that falls behind (realtime mode) skips stale
frames: it takes the newest frame queued (``frames_skipped_total`` counts the others), and a frame
newer than the step it gossips ends that step's waiting (``gossip_cut_short_total``). A round ends
when every neighbour of THIS step's frame has sent its message of the round (or is done); a
neighbour silent for ``gossip_round_timeout_s`` (or whose liveliness token disappears) is marked
silent. Messages of a later step within ``FUTURE_STEP_WINDOW`` are kept for that step; older or
farther ones are dropped and counted. Before the first frame (a restarted robot rejoining a running
swarm) every message is kept (the oldest evicted first; ``gossip_before_join`` counts what turns
out older than that frame), so the robot catches up at its first frame.
Anything undecodable on our keys is counted by its ProtocolError reason and logged (rate-limited).
The agent never receives ground truth. It stops when the world sends ``stop``/``abort``, when the
world's liveliness token has been away for ``rejoin_grace_s`` (three leases: a link reset that zenoh
re-makes is survived), or on SIGINT/SIGTERM; the exit code is then 0.
"""

from __future__ import annotations

import queue
import time
from collections import Counter
from dataclasses import dataclass

import zenoh

from deploy.config import RunConfig
from deploy.run_setup import load_city, load_classifier, make_pipeline
from deploy.runs.run_log import snapshot_steps, subsample_particles
from deploy.runtime.agent_memory import TRIM_EVERY_STEPS, release_free_memory
from deploy.runtime.agent_memory import available as malloc_tunable
from deploy.runtime.membership import rejoin_grace_s
from deploy.runtime.node_common import (
    SESSION_CLOSED_LINE,
    DropCounter,
    handle_next_item,
    install_stop_signals,
    make_logger,
    peer_config,
    sample_pusher,
)
from deploy.runtime.wire_convert import (
    estimate_to_wire,
    gossip_from_wire,
    gossip_to_wire,
    observation_from_frame,
)
from deploy.step import robot_counters
from protocol import (
    GossipWire,
    Limits,
    ProtocolError,
    SensorFrame,
    SwarmKeys,
    WorldControl,
    decode,
    encode,
)
from protocol.zenoh_config import SecureProfile

FUTURE_STEP_WINDOW = 2  # gossip of steps k+1 .. k+2 is kept while we are at step k
MAX_BUFFERED_MESSAGES = 4096  # per agent, all future steps together


@dataclass(frozen=True)
class AgentOptions:
    robot_id: int
    swarm_id: str
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    zenoh_config_file: str | None = None
    lease_s: float | None = None
    # --secure DIR: mutual TLS + access control (deploy.runtime.certs)
    secure: SecureProfile | None = None
    world_timeout_s: float = 120.0  # give up if no world token is seen for this long at start


class Stopped(Exception):
    """The run ended (world stop/abort, world gone, or a signal) while we were waiting."""


class AgentNode:
    """The main-thread logic of one agent; zenoh callbacks only fill ``self.inbox``."""

    def __init__(self, options: AgentOptions, config: RunConfig, pipeline, session, logger) -> None:
        self.options = options
        self.config = config
        self.pipeline = pipeline
        self.robot_id = options.robot_id
        self.keys = SwarmKeys(options.swarm_id)
        self.n_robots = config.world.n_robots
        self.limits = Limits(
            swarm_id=options.swarm_id,
            n_robots=self.n_robots,
            n_classes=pipeline.classifier.n_classes,
            map_bounds=tuple(pipeline.city.bounds),
        )
        self.round_timeout_s = config.agent.gossip_round_timeout_s
        self.snapshots = set(snapshot_steps(config.steps)) if self.robot_id == 0 else set()
        self.log = logger
        self.session = session
        self.inbox: queue.Queue = queue.Queue()
        self.drops = DropCounter(logger)
        self.events: Counter[str] = (
            Counter()
        )  # step-level counters (late frames, buffered gossip, ...)
        self.future: dict[int, list] = {}  # step -> GossipMessages received early
        self.pending_frames: list[SensorFrame] = []
        self.alive_agents: set[int] = set()
        self.world_seen = False
        self.world_alive = False
        self.world_lost_at: float | None = None  # monotonic time the world's token went away
        self.world_grace_s = rejoin_grace_s(options.lease_s)
        self.stop_reason: str | None = None
        self.last_step: int | None = None
        self.current_state = None

    # ---- zenoh declarations ---------------------------------------------------------------
    def declare(self):
        """Subscribers first, then publishers, then our liveliness token (so whoever sees the token
        can already reach our subscribers). Returns the declared entities (kept alive by the
        caller)."""
        s, k = self.session, self.keys
        entities = [
            s.declare_subscriber(k.frame(self.robot_id), sample_pusher(self.inbox, "frame")),
            s.declare_subscriber(k.all_gossip(), sample_pusher(self.inbox, "gossip")),
            s.declare_subscriber(k.world_control(), sample_pusher(self.inbox, "control")),
            s.liveliness().declare_subscriber(
                k.all_alive(), sample_pusher(self.inbox, "alive"), history=True
            ),
        ]
        self.gossip_pub = s.declare_publisher(
            k.gossip(self.robot_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.estimate_pub = s.declare_publisher(
            k.estimate(self.robot_id), congestion_control=zenoh.CongestionControl.BLOCK
        )
        entities += [
            self.gossip_pub,
            self.estimate_pub,
            s.liveliness().declare_token(k.alive_agent(self.robot_id)),
        ]
        return entities

    # ---- main loop ------------------------------------------------------------------------
    def run(self, stop_signal) -> None:
        self.stop_signal = stop_signal
        started = time.monotonic()
        try:
            while True:
                if self.pending_frames:
                    self.drain_inbox()  # what else has arrived: maybe a newer frame
                    if (
                        len(self.pending_frames) > 1
                    ):  # realtime and behind: only the newest frame counts
                        self.events["frames_skipped"] += len(self.pending_frames) - 1
                        self.log.warning(
                            "behind the world: skipping frames of steps %s",
                            [f.step for f in self.pending_frames[:-1]],
                        )
                    frame = self.pending_frames[-1]
                    self.pending_frames = []
                    self.run_step(frame)
                    continue
                if (
                    not self.world_seen
                    and time.monotonic() - started > self.options.world_timeout_s
                ):
                    raise RuntimeError(
                        f"no world process seen on swarm {self.options.swarm_id!r} "
                        f"within {self.options.world_timeout_s:.0f} s"
                    )
                self.handle_next(timeout_s=0.2)
        except Stopped:
            self.log.info("stopping: %s", self.stop_reason)

    def drain_inbox(self) -> None:
        """Handle everything already queued, without waiting."""
        while self.handle_next(timeout_s=0.0):
            pass

    def newer_frame_waiting(self, step: int) -> bool:
        return any(f.step > step for f in self.pending_frames)

    def handle_next(self, timeout_s: float) -> bool:
        """Handle one inbox item (False on timeout). Raises Stopped when the run is over."""
        if self.stop_signal.is_set():
            self.stop_reason = "signal"
            raise Stopped
        handled = handle_next_item(self.inbox, self, timeout_s)
        if (
            self.world_lost_at is not None
            and time.monotonic() - self.world_lost_at > self.world_grace_s
        ):
            self.stop_reason = (
                f"the world's liveliness token went away and did not come back within "
                f"{self.world_grace_s:.1f} s"
            )
        if self.stop_reason is not None:
            raise Stopped
        return handled

    # ---- inbox handlers -------------------------------------------------------------------
    def on_frame(self, key: str, payload: bytes, kind: str) -> None:
        try:
            frame = decode(SensorFrame, payload, self.limits)
            if frame.robot_id != self.robot_id:
                raise ProtocolError(
                    "bad_value", f"frame for robot {frame.robot_id} on robot {self.robot_id}'s key"
                )
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        newest = max(
            [self.last_step if self.last_step is not None else -1]
            + [f.step for f in self.pending_frames]
        )
        if frame.step <= newest:
            self.drops.drop("stale_frame", f"frame of step {frame.step} after step {newest}")
            return
        self.pending_frames.append(frame)

    def on_gossip(self, key: str, payload: bytes, kind: str) -> None:
        try:
            sender = self.keys.robot_id_from_key(key, "gossip", self.n_robots)
            if sender == self.robot_id:
                return  # our own message, looped back
            wire = decode(GossipWire, payload, self.limits)
            if wire.sender != sender:
                raise ProtocolError(
                    "bad_value", f"gossip of sender {wire.sender} on robot {sender}'s key"
                )
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        message = gossip_from_wire(wire)
        if self.current_state is None and self.last_step is None:
            self._buffer_before_first_frame(message)
            return
        current = self.current_state.step if self.current_state is not None else self.last_step
        current = -1 if current is None else current
        if (
            self.current_state is not None
            and message.step == current
            and not self.current_state.done
        ):
            self._deliver(self.current_state, message)
            return
        if message.step == current:
            # a neighbour's last rounds after we finished this step: lockstep would not deliver
            # them either
            self.events["gossip_after_done"] += 1
        elif message.step < current:
            self.drops.drop(
                "stale_gossip", f"gossip of step {message.step} from {sender} at step {current}"
            )
        elif message.step > current + FUTURE_STEP_WINDOW:
            self.drops.drop(
                "far_future_gossip",
                f"gossip of step {message.step} from {sender} at step {current}",
            )
        elif sum(len(v) for v in self.future.values()) >= MAX_BUFFERED_MESSAGES:
            self.drops.drop("buffer_full", f"gossip of step {message.step} from {sender}")
        else:
            self.future.setdefault(message.step, []).append(message)

    def _buffer_before_first_frame(self, message) -> None:
        """Before our first frame (at start, or after a restart while the swarm is at step k) we do
        not know the current step: keep every message (at most MAX_BUFFERED_MESSAGES, the oldest
        steps evicted first, counted as ``gossip_before_join``); the first frame sorts them out."""
        if sum(len(v) for v in self.future.values()) >= MAX_BUFFERED_MESSAGES:
            oldest = min(self.future)
            if message.step <= oldest:
                self.events["gossip_before_join"] += 1
                return
            self.events["gossip_before_join"] += len(self.future.pop(oldest))
        self.future.setdefault(message.step, []).append(message)

    def on_control(self, key: str, payload: bytes, kind: str) -> None:
        try:
            control = decode(WorldControl, payload, self.limits)
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        self.stop_reason = f"world sent {control.action} after step {control.step}" + (
            f" ({control.reason})" if control.reason else ""
        )

    def on_alive(self, key: str, payload: bytes, kind: str) -> None:
        try:
            topic, robot_id = self.keys.parse(key)
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        present = kind == "PUT"
        if topic == "alive/world":
            self.world_alive = present
            if present:
                self.world_seen = True
                if self.world_lost_at is not None:
                    self.log.warning("the world's liveliness token is back")
                self.world_lost_at = None
            elif (
                self.world_seen
            ):  # a broken link zenoh may re-make: wait rejoin_grace_s before stopping
                self.world_lost_at = time.monotonic()
                self.log.warning(
                    "the world's liveliness token went away; waiting %.1f s for it",
                    self.world_grace_s,
                )
        elif topic == "alive/agent" and robot_id is not None:
            if present:
                self.alive_agents.add(robot_id)
            else:
                self.alive_agents.discard(robot_id)
                state = self.current_state
                if state is not None and not state.done and robot_id in state.waiting_for():
                    state.mark_neighbour_silent(robot_id)

    # ---- one step -------------------------------------------------------------------------
    def run_step(self, frame: SensorFrame) -> None:
        observation = observation_from_frame(frame)
        try:
            state = self.pipeline.begin_step(observation)
        except (
            ValueError
        ) as error:  # agent.validation.InvalidInput, or an image the classifier refuses
            self.drops.drop("bad_frame", f"frame of step {frame.step}: {error}")
            return
        self.current_state = state
        first_frame = self.last_step is None
        try:
            for message in self.future.pop(frame.step, []):
                self._deliver(state, message)
            for old in [s for s in self.future if s < frame.step]:
                for _ in self.future.pop(old):
                    if first_frame:  # heard while (re)joining, before the world readmitted us
                        self.events["gossip_before_join"] += 1
                    else:
                        self.drops.drop("stale_gossip", f"buffered gossip of step {old} never used")
            for far in [
                s for s in self.future if first_frame and s > frame.step + FUTURE_STEP_WINDOW
            ]:
                for message in self.future.pop(far):
                    self.drops.drop(
                        "far_future_gossip",
                        f"gossip of step {far} from {message.sender} at step {frame.step}",
                    )
            self._await_neighbour_tokens(state)
            gossip_started = time.perf_counter()
            self._gossip(state)
            gossip_time_us = int(round((time.perf_counter() - gossip_started) * 1e6))
        finally:
            self.current_state = None
        estimate = self.pipeline.finish_step(state)
        self.last_step = frame.step
        particles = None
        if frame.step in self.snapshots:
            particles = subsample_particles(self.pipeline.filter.particles)
        counters = self._counters(state)
        counters["gossip_time_us"] = gossip_time_us
        self.estimate_pub.put(
            encode(estimate_to_wire(self.options.swarm_id, estimate, counters, particles))
        )
        if frame.step % TRIM_EVERY_STEPS == 0:
            release_free_memory()  # deploy/runtime/agent_memory.py (RSS, issue 9)

    def _deliver(self, state, message) -> None:
        """Hand a message of this step to the gossip state, which counts its own drop reasons.

        Messages from robots that are not our neighbours in this step's frame (everyone hears the
        gossip wildcard) are counted here and never reach the state, as in the lockstep driver."""
        if message.sender not in state.neighbours:
            self.events["gossip_not_neighbour"] += 1
        elif not state.done:
            state.receive(message)

    def _await_neighbour_tokens(self, state) -> None:
        """Before round 0: wait (at most one round timeout) until every neighbour's token is
        visible, i.e. its subscribers are declared and our first message cannot be lost on the
        way."""
        deadline = time.monotonic() + self.round_timeout_s
        while not set(state.neighbours) <= self.alive_agents:
            left = deadline - time.monotonic()
            timed_out = left <= 0 or not self.handle_next(timeout_s=left)
            if timed_out and time.monotonic() >= deadline:
                return

    def _gossip(self, state) -> None:
        """Rounds until done: publish outgoing(), wait until the round is complete or timed out."""
        while not state.done:
            self.gossip_pub.put(encode(gossip_to_wire(self.options.swarm_id, state.outgoing())))
            if state.done:
                break  # that was our final message
            waiting = len(state.waiting_for())
            deadline = time.monotonic() + self.round_timeout_s
            while not state.round_complete():
                left = deadline - time.monotonic()
                if left <= 0 or self.newer_frame_waiting(state.step):
                    if left > 0:  # the world has moved on: this step's estimate is late already
                        self.events["gossip_cut_short"] += 1
                    for neighbour in state.waiting_for():
                        state.mark_neighbour_silent(neighbour)
                    break
                if self.handle_next(timeout_s=left):
                    now_waiting = len(state.waiting_for())
                    if now_waiting < waiting:  # progress: a neighbour spoke
                        waiting = now_waiting
                        deadline = time.monotonic() + self.round_timeout_s
            state.advance()

    def _counters(self, state) -> dict[str, int]:
        counters = robot_counters(state)
        for name, count in self.events.items():
            counters[f"{name}_total"] = int(count)
        for reason, count in self.drops.counts.items():
            counters[f"drop_{reason}_total"] = int(count)
        return counters


def run_agent(options: AgentOptions, config: RunConfig) -> int:
    """Build the pipeline, open the session, run until stopped. Returns the exit code."""

    log = make_logger(f"agent {options.robot_id}")
    stop_signal = install_stop_signals()
    if not malloc_tunable():
        log.info(
            "no glibc malloc here: the memory settings of deploy/runtime/agent_memory.py are not "
            "applied"
        )
    if not 0 <= options.robot_id < config.world.n_robots:
        log.error(
            "robot id %d is outside the swarm (0..%d)", options.robot_id, config.world.n_robots - 1
        )
        return 2
    if config.agent.fusion.mode == "oracle":
        log.error(
            "fusion 'oracle' needs ground truth: it exists only in the in-process `swarm sim`"
        )
        return 2
    try:
        city = load_city(config)
        classifier = load_classifier(config, city)
        pipeline = make_pipeline(config, city, classifier, options.robot_id)
    except (ValueError, OSError) as error:  # ConfigError, MapError, a bad model file, ...
        log.error("cannot start robot %d: %s", options.robot_id, error)
        return 2
    release_free_memory()  # the global start's temporaries (deploy/runtime/agent_memory.py)
    zconfig = peer_config(options)
    code = 0
    with zenoh.open(zconfig) as session:
        node = AgentNode(options, config, pipeline, session, log)
        entities = node.declare()
        log.info(
            "zenoh session open (zid %s), swarm %s, waiting for frames",
            session.zid(),
            options.swarm_id,
        )
        try:
            node.run(stop_signal)
        except RuntimeError as error:
            log.error("%s", error)
            code = 1
        finally:
            for entity in reversed(entities):
                entity.undeclare()
        if node.drops.counts:
            log.info("dropped messages by reason: %s", dict(node.drops.counts))
    log.info(SESSION_CLOSED_LINE)
    return code
