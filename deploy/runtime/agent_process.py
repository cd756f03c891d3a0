"""`swarm agent`: one robot as an OS process with its own Zenoh session.

Radio-like delivery: an agent subscribes to ``gossip/<j>`` of its current neighbours j only (the
frame's neighbour set; re-declared when a frame brings another set, before its step starts) and
holds a ``hears`` token per subscription (declared after it, undeclared before it); before its
first gossip message of a step it waits (at most one round timeout) until every neighbour holds the
token for it, so no message goes out before its receiver listens, and a put that no subscriber
matches never leaves the sender. Nothing from a robot that is not a neighbour of the message's step
is decoded: a sample from a robot we no longer listen to (in flight at a re-declaration) is counted
(``gossip_unsubscribed_total``) and dropped; a message of a later step is kept undecoded (its step
rides in the attachment) until that step's frame says whether its sender is a neighbour
(``gossip_not_neighbour_total`` when not); ``decoded_non_neighbour_total`` counts any payload
decoded all the same (the check after the decoder: 0 when delivery works).

Per SensorFrame k: ``RobotPipeline.begin_step`` -> gossip rounds over Zenoh -> ``finish_step`` ->
publish an EstimateMsg, whose counters carry ``gossip_rounds`` and ``gossip_time_us`` (first gossip
message of the step to done, wall clock). An agent that falls behind (realtime mode) looks only at
the newest frame queued; the older ones (``frames_skipped_total``) still move its filter, in step
order (``RobotPipeline.skip_step``: odometry and magnetometer, no camera or gossip), so no motion
is lost. A frame newer than the step it gossips ends that step's waiting
(``gossip_cut_short_total``). A round ends when every neighbour of THIS step's frame has sent its
message of the round (or is done); a neighbour silent for ``gossip_round_timeout_s`` (or whose
liveliness token disappears) is marked silent, and until it sends a message again a round does not
wait for it alone (``gossip_not_waited_total``): a robot that pauses or hangs does not make its
neighbours late. After a gap of frames that never arrived longer than the lease (the world
removed the robot meanwhile) it re-localizes from scratch (``relocalized_total``). Messages of a
later step within ``FUTURE_STEP_WINDOW`` are kept for that step; older or farther ones are
dropped and counted. Before the first frame (a restarted robot rejoining a running swarm) it
listens to nobody; its neighbours of that frame wait for its hears tokens.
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
from deploy.runtime.membership import ZENOH_DEFAULT_LEASE_S, rejoin_grace_s
from deploy.runtime.node_common import (
    REACH_FIRST_REPORT_S,
    REACH_REPORT_EVERY_S,
    SESSION_CLOSED_LINE,
    DropCounter,
    gossip_pusher,
    handle_next_item,
    install_stop_signals,
    make_logger,
    open_session,
    reach,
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
    attachment_step,
    decode,
    encode,
    step_attachment,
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
    zenoh_mode: str = "peer"  # "client": one session to a router (--client)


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
        # step-level counters (late frames, buffered gossip, ...)
        self.events: Counter[str] = Counter()
        # step -> (sender, key, payload) received early, undecoded until that step's frame
        self.future: dict[int, list[tuple[int, str, bytes]]] = {}
        self.gossip_subs: dict[int, object] = {}  # neighbour -> our subscriber on gossip/<j>
        self.hears_tokens: dict[int, object] = {}  # neighbour -> our hears token for it
        self.listeners: set[int] = set()  # robots whose hears token for us is visible
        self.pending_frames: list[SensorFrame] = []
        self.alive_agents: set[int] = set()
        # neighbours whose wait ended without their message (timed out or cut short) and that
        # have sent nothing since: a round does not wait for them alone (see _gossip)
        self.unresponsive: set[int] = set()
        self.world_seen = False
        self.world_alive = False
        self.world_lost_at: float | None = None  # monotonic time the world's token went away
        self.world_grace_s = rejoin_grace_s(options.lease_s)
        self.lease_s = ZENOH_DEFAULT_LEASE_S if options.lease_s is None else options.lease_s
        self.stop_reason: str | None = None
        self.last_step: int | None = None
        self.current_state = None

    # ---- zenoh declarations ---------------------------------------------------------------
    def declare(self):
        """Subscribers first, then publishers, then our liveliness token (so whoever sees the token
        can already reach our subscribers). Returns the declared entities (kept alive by the
        caller)."""
        s, k = self.session, self.keys
        alive = s.liveliness()
        entities = [
            s.declare_subscriber(k.frame(self.robot_id), sample_pusher(self.inbox, "frame")),
            s.declare_subscriber(k.world_control(), sample_pusher(self.inbox, "control")),
            alive.declare_subscriber(
                k.alive_world(), sample_pusher(self.inbox, "alive"), history=True
            ),
            alive.declare_subscriber(
                k.all_alive_agents(), sample_pusher(self.inbox, "alive"), history=True
            ),
            alive.declare_subscriber(
                k.hearers_of(self.robot_id), sample_pusher(self.inbox, "hears"), history=True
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

    def listen_to(self, neighbours) -> None:
        """Subscribe to exactly these robots' gossip: a subscriber then a hears token for each new
        one, the token then the subscriber undeclared for each gone one."""
        wanted = set(neighbours)
        gone = sorted(set(self.gossip_subs) - wanted)
        new = sorted(wanted - set(self.gossip_subs))
        for j in gone:
            self.hears_tokens.pop(j).undeclare()
            self.gossip_subs.pop(j).undeclare()
        for j in new:
            self.gossip_subs[j] = self.session.declare_subscriber(
                self.keys.gossip(j), gossip_pusher(self.inbox)
            )
            self.hears_tokens[j] = self.session.liveliness().declare_token(
                self.keys.hears(j, self.robot_id)
            )
        if gone or new:
            self.events["subscriptions_changed"] += 1

    def undeclare_neighbours(self) -> None:
        self.listen_to(())

    # ---- main loop ------------------------------------------------------------------------
    def run(self, stop_signal) -> None:
        self.stop_signal = stop_signal
        started = time.monotonic()
        next_report = started + REACH_FIRST_REPORT_S
        try:
            while True:
                if self.pending_frames:
                    self.drain_inbox()  # what else has arrived: maybe a newer frame
                    *behind, frame = self.pending_frames
                    self.pending_frames = []
                    self.skip_frames(behind)
                    self.start_over_after_a_gap(frame)
                    self.run_step(frame)
                    continue
                if not self.world_seen:
                    waited_s = time.monotonic() - started
                    if waited_s > self.options.world_timeout_s:
                        raise RuntimeError(
                            f"no world process seen on swarm {self.options.swarm_id!r} within "
                            f"{self.options.world_timeout_s:.0f} s: {self.no_world_reason()}"
                        )
                    if time.monotonic() >= next_report:
                        self.log.warning(
                            "no world of swarm %r after %.0f s: %s; still trying, giving up after "
                            "%.0f s (--world-timeout-s)",
                            self.options.swarm_id,
                            waited_s,
                            self.no_world_reason(),
                            self.options.world_timeout_s,
                        )
                        next_report = time.monotonic() + REACH_REPORT_EVERY_S
                self.handle_next(timeout_s=0.2)
        except Stopped:
            self.log.info("stopping: %s", self.stop_reason)

    def no_world_reason(self) -> str:
        """What this agent's session reaches, and why that is no world of its swarm."""
        line = reach(self.session, self.options)
        if self.session.info.peers_zid() or self.session.info.routers_zid():
            line += f", but none holds the world token of swarm {self.options.swarm_id!r} "
            line += "(another --swarm-id? the world not started yet?)"
        return line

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

    def on_gossip(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self.events["gossip_samples"] += 1  # every gossip sample zenoh delivers to this process
        try:
            sender = self.keys.robot_id_from_key(key, "gossip", self.n_robots)
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        if sender not in self.gossip_subs:  # in flight when we stopped listening to it
            self.events["gossip_unsubscribed"] += 1
            return
        self.unresponsive.discard(sender)  # it speaks: wait for it again
        step = attachment_step(attachment)
        if step is None:
            self.drops.drop("bad_attachment", f"{key}: no step in the attachment")
            return
        state = self.current_state
        current = state.step if state is not None else self.last_step
        current = -1 if current is None else current
        if state is not None and step == current and not state.done:
            self._deliver(state, sender, key, payload)
        elif step == current:
            # a neighbour's last rounds after we finished this step: lockstep would not deliver
            # them either
            self.events["gossip_after_done"] += 1
        elif step < current:
            self.drops.drop(
                "stale_gossip", f"gossip of step {step} from {sender} at step {current}"
            )
        elif step > current + FUTURE_STEP_WINDOW:
            self.drops.drop(
                "far_future_gossip", f"gossip of step {step} from {sender} at step {current}"
            )
        elif sum(len(v) for v in self.future.values()) >= MAX_BUFFERED_MESSAGES:
            self.drops.drop("buffer_full", f"gossip of step {step} from {sender}")
        else:
            self.future.setdefault(step, []).append((sender, key, payload))

    def on_control(self, key: str, payload: bytes, kind: str) -> None:
        try:
            control = decode(WorldControl, payload, self.limits)
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        self.stop_reason = f"world sent {control.action} after step {control.step}" + (
            f" ({control.reason})" if control.reason else ""
        )

    def on_hears(self, key: str, payload: bytes, kind: str) -> None:
        try:
            sender, listener = self.keys.hears_from_key(key, self.n_robots)
            if sender != self.robot_id:
                raise ProtocolError(
                    "malformed", f"{key!r} is not a token for robot {self.robot_id}"
                )
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        if kind == "PUT":
            self.listeners.add(listener)
        else:
            self.listeners.discard(listener)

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
    def skip_frames(self, frames: list[SensorFrame]) -> None:
        """Realtime and behind: frames older than the newest one queued get no camera, gossip or
        estimate, but their motion counts (``RobotPipeline.skip_step``: odometry and magnetometer,
        in step order). Their gossip is dropped as stale when the newest frame's step begins."""
        if not frames:
            return
        self.events["frames_skipped"] += len(frames)
        self.log.warning(
            "behind the world: %d frame(s) of steps %d..%d skipped (odometry and magnetometer "
            "applied; no camera, gossip or estimate)",
            len(frames),
            frames[0].step,
            frames[-1].step,
        )
        for frame in frames:
            self.start_over_after_a_gap(frame)
            try:
                self.pipeline.skip_step(observation_from_frame(frame))
            except ValueError as error:  # agent.validation.InvalidInput
                self.drops.drop("bad_frame", f"frame of step {frame.step}: {error}")

    def start_over_after_a_gap(self, frame: SensorFrame) -> None:
        """Before ``frame``: if the frames of more than a lease of steps never arrived (our link
        was down that long: the world removed this robot, which stood still, and what it sent
        before that is lost), the robot cannot know how it moved, so it re-localizes from scratch
        as a restarted robot does (``relocalized_total``). A shorter gap (a link reset, a frame
        dropped) is bridged by the frame's own odometry over the gap."""
        last = self.pipeline.last_step
        if last is None:
            return
        missing_s = (frame.step - last - 1) * self.config.world.time_step_s
        if missing_s <= self.lease_s:
            return
        self.events["relocalized"] += 1
        self.log.warning(
            "frames of steps %d..%d never arrived (%.1f s of steps, more than the %.1f s lease): "
            "motion unknown, re-localizing from scratch",
            last + 1,
            frame.step - 1,
            missing_s,
            self.lease_s,
        )
        self.pipeline.relocalize()

    def run_step(self, frame: SensorFrame) -> None:
        self.listen_to(frame.neighbours)  # first: our neighbours wait for our hears tokens
        observation = observation_from_frame(frame)
        try:
            state = self.pipeline.begin_step(observation)
        except (
            ValueError
        ) as error:  # agent.validation.InvalidInput, or an image the classifier refuses
            self.drops.drop("bad_frame", f"frame of step {frame.step}: {error}")
            return
        self.current_state = state
        try:
            for sender, key, payload in self.future.pop(frame.step, []):
                self._deliver(state, sender, key, payload)
            for old in [s for s in self.future if s < frame.step]:
                for _ in self.future.pop(old):
                    self.drops.drop("stale_gossip", f"buffered gossip of step {old} never used")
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

    def _deliver(self, state, sender: int, key: str, payload: bytes) -> None:
        """Decode a message of this step from a neighbour of this step and hand it to the gossip
        state, which counts its own drop reasons. A sender that is not a neighbour in this step's
        frame is counted and never decoded."""
        if sender not in state.neighbours:
            self.events["gossip_not_neighbour"] += 1
            return
        if state.done:
            self.events["gossip_after_done"] += 1
            return
        try:
            # entries this robot knows are left out undecoded: it would ignore them (most of a
            # message's entries in a swarm of many neighbours)
            wire = decode(GossipWire, payload, self.limits, skip=state.knows)
            if wire.sender != sender or wire.step != state.step:
                raise ProtocolError(
                    "bad_value",
                    f"gossip of sender {wire.sender}, step {wire.step} on robot {sender}'s key "
                    f"with step {state.step} attached",
                )
        except ProtocolError as error:
            self.drops.protocol_error(error, key)
            return
        if wire.sender not in state.neighbours:  # the gate above failed: what the bench checks
            self.events["decoded_non_neighbour"] += 1
            return
        state.receive(gossip_from_wire(wire))

    def _await_neighbour_tokens(self, state) -> None:
        """Before round 0: wait (at most one round timeout) until every neighbour holds its hears
        token for us, i.e. its subscriber on our gossip is declared and our first message cannot be
        lost on the way."""
        deadline = time.monotonic() + self.round_timeout_s
        while not set(state.neighbours) <= self.listeners:
            left = deadline - time.monotonic()
            timed_out = left <= 0 or not self.handle_next(timeout_s=left)
            if timed_out and time.monotonic() >= deadline:
                return

    def _gossip(self, state) -> None:
        """Rounds until done: publish outgoing(), wait until the round is complete or timed out."""
        while not state.done:
            self.gossip_pub.put(
                encode(gossip_to_wire(self.options.swarm_id, state.outgoing())),
                attachment=step_attachment(state.step),
            )
            if state.done:
                break  # that was our final message
            waiting = len(state.waiting_for())
            deadline = time.monotonic() + self.round_timeout_s
            while not state.round_complete():
                left = deadline - time.monotonic()
                if left <= 0 or self.newer_frame_waiting(state.step):
                    if left > 0:  # the world has moved on: this step's estimate is late already
                        self.events["gossip_cut_short"] += 1
                    self.unresponsive.update(state.waiting_for())
                    for neighbour in state.waiting_for():
                        state.mark_neighbour_silent(neighbour)
                    break
                if self.only_unresponsive_left(state):
                    for neighbour in state.waiting_for():
                        state.mark_neighbour_silent(neighbour)
                    break
                if self.handle_next(timeout_s=left):
                    now_waiting = len(state.waiting_for())
                    if now_waiting < waiting:  # progress: a neighbour spoke
                        waiting = now_waiting
                        deadline = time.monotonic() + self.round_timeout_s
            state.advance()

    def only_unresponsive_left(self, state) -> bool:
        """Every neighbour still waited for went silent at an earlier step and has not spoken
        since (a paused or hung robot): the round goes on without it (``gossip_not_waited``), so
        one robot that stops does not make its neighbours' estimates late for as long."""
        waiting = state.waiting_for()
        if waiting and set(waiting) <= self.unresponsive:
            self.events["gossip_not_waited"] += 1
            return True
        return False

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
    try:  # a zenoh client waits for its router as a peer waits for the world
        session = open_session(options, log, options.world_timeout_s, stop_signal)
    except RuntimeError as error:
        log.error("robot %d: %s", options.robot_id, error)
        return 1
    code = 0
    with session:
        node = AgentNode(options, config, pipeline, session, log)
        entities = node.declare()
        log.info(
            "zenoh session open (zid %s, %s mode), swarm %s, waiting for frames",
            session.zid(),
            options.zenoh_mode,
            options.swarm_id,
        )
        try:
            node.run(stop_signal)
        except RuntimeError as error:
            log.error("%s", error)
            code = 1
        finally:
            node.undeclare_neighbours()
            for entity in reversed(entities):
                entity.undeclare()
        if node.drops.counts:
            log.info("dropped messages by reason: %s", dict(node.drops.counts))
    log.info(SESSION_CLOSED_LINE)
    return code
