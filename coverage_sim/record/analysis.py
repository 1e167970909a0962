"""Metrics of a recorded run, from the bag alone (odometry and the stored scenario).

One implementation for ``coverage run`` (its summary.json) and ``coverage analyze``. Given
the team's key, the agents' states and statuses in the bag are checked as the agents check
them (their tags, their sequences, the robots' motion: :class:`SampleCheck`) and what a
foreign process put there is counted by reason. A run with a sensing model records the true
states on /robot_<i>/ground_truth beside what the sensors reported (odom or pose): every
metric is then of the truth, and the analysis says how far the measurements and the agents'
estimates (their AgentState) were from it.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag2 import Reader

from coverage_agents.core.config import COMMAND_TAGS_TOPIC, POSE_TOPICS, command_topic
from coverage_agents.core.density import Density
from coverage_agents.core.density_schedule import density_problem
from coverage_agents.core.validation import (
    StateBounds,
    motion_problem,
    received_state_problem,
    state_problem,
)
from coverage_agents.messages.auth import (
    ODOMETRY,
    POSE,
    TORQUES,
    TWIST,
    TeamKey,
    Verifier,
    odometry_body_of,
    pose_body_of,
    twist_body_of,
)
from coverage_agents.messages.density_msg import update_from_message
from coverage_agents.messages.ros_math import from_stamp, quaternion_to_yaw
from coverage_agents.messages.wire import (
    decode_agent_state,
    decode_odometry,
    decode_pose_stamped,
    decode_status,
    decode_tags,
    decode_twist_stamped,
    decode_wheel_torques,
)
from coverage_sim.record.bagtypes import coverage_typestore
from coverage_sim.record.density_timeline import (
    ReceivedDensity,
    Switch,
    adoption,
    densities_per_tick,
    phases,
    switch_summary,
)
from coverage_sim.record.mcap_stream import StreamResult, iter_messages
from coverage_sim.world.metrics import (
    ContactCounter,
    ContactEvent,
    MotionQuality,
    converged_time,
    coverage_frame,
    finite_or_none,
    motion_quality,
)
from coverage_sim.world.scenario import Scenario, load_scenario
from coverage_sim.world.sim_status import status_dict

SCENARIO_TOPIC = '/coverage/scenario'
SIM_STATUS_TOPIC = '/coverage/sim_status'
STATES_TOPIC = '/coverage/agent_states'
STATUS_TOPIC = '/coverage/status'
ODOMETRY_TAGS_TOPIC = '/coverage/odometry_tags'
DENSITY_TOPIC = '/coverage/density'
#: How many contacts of the bodies summary.json describes (`contact_events`; all are counted).
SUMMARY_CONTACTS = 20
#: The standard messages whose tags stand beside them (coverage_msgs/Tags), by topic suffix:
#: (message kind, decoder, canonical body).
TAGGED_TOPICS: dict[str, tuple[bytes, Callable[[bytes], Any], Callable[[Any], bytes]]] = {
    '/pose': (POSE, decode_pose_stamped, pose_body_of),
    '/odom': (ODOMETRY, decode_odometry, odometry_body_of),
    '/cmd_vel': (TWIST, decode_twist_stamped, twist_body_of)}


class BagError(ValueError):
    """A bag that cannot be analysed; the message says why."""


@dataclass(frozen=True)
class RunData:
    """What a bag holds, per tick: t (T,), states (T, n, 5) of x, y, theta, v, w, the
    commands (T, n, 2) (NaN where none was recorded): ``torques`` (right, left) [N m] of
    torque-commanded robots, or ``velocity_commands`` (v [m/s], w [rad/s]) of
    velocity-commanded ones (the other array all NaN), and the scenario.
    """

    scenario: Scenario
    t: NDArray[np.float64]
    states: NDArray[np.float64]
    torques: NDArray[np.float64]
    topic_counts: dict[str, int]
    warnings: list[str]
    live: NDArray[np.bool_] | None = None   # (T, n): not dropped by the simulator at tick
    #: topic -> reason -> samples left out as not what the graph's own publishers send
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)
    #: the simulator's last status (counts of what it published, lateness, ...), if any
    sim_status: dict[str, Any] = field(default_factory=dict)
    velocity_commands: NDArray[np.float64] | None = None
    #: With a sensing model: the errors of the measurements and of the agents' estimates
    #: against the truth at the same time (:class:`SensingErrors`), else None.
    sensing: dict[str, Any] | None = None
    #: the densities received on /coverage/density (None: the bag has no such topic; the
    #: scenario's density program applies) and, per robot, what its CoverageStatus said of
    #: the density it used: (tick time [s], density_changes, reception [ns wall]) by tick
    densities: list[ReceivedDensity] | None = None
    density_reports: dict[int, list[tuple[float, int, int]]] = field(default_factory=dict)
    #: the states and statuses were checked with the team's key (their tags)
    verified: bool = False
    #: states of the bag that passed every check (with the key)
    states_accepted: int = 0
    #: from each /coverage/sim_status in order: (sim time [s], commands expected so far,
    #: commands within one period so far), the simulator's running counts in real time
    lateness_series: list[tuple[float, int, int]] = field(default_factory=list)


def bag_messages(path: Path, topics: set[str] | None = None
                 ) -> tuple[Iterator[tuple[str, str, bytes]], dict[str, int], list[str]]:
    """(messages as (topic, type, CDR), message count per topic, warnings) of a bag
    (:func:`timed_bag_messages` without the times).

    A complete bag is read through its index (rosbags). A bag whose writer did not finish
    (no metadata.yaml, no MCAP summary, a file cut mid-record) is read sequentially up to
    its last complete record, with a warning.
    """
    records, counts, warnings = timed_bag_messages(path, topics)
    return ((topic, msgtype, raw) for topic, msgtype, _, raw in records), counts, warnings


def timed_bag_messages(path: Path, topics: set[str] | None = None
                       ) -> tuple[Iterator[tuple[str, str, int, bytes]], dict[str, int],
                                  list[str]]:
    """As :func:`bag_messages`, each message with its log time (the recorder's reception,
    ns wall clock): (topic, type, log time, CDR).
    """
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - any index problem: fall back to streaming
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise BagError(f'{path}: not a readable rosbag2 directory ({exc})') from None
        result = StreamResult()
        counts: dict[str, int] = {}
        msgs = []
        for f in files:
            try:
                for topic, msgtype, log_ns, data in iter_messages(f, result):
                    counts[topic] = counts.get(topic, 0) + 1
                    if topics is None or topic in topics:
                        msgs.append((topic, msgtype, log_ns, data))
            except (ValueError, OSError) as err:
                raise BagError(f'{f}: cannot be read as a rosbag2 MCAP file ({err})') from None
        warning = (f'{path}: the bag was not closed ({exc}); read {result.messages} messages '
                   f'sequentially' + (', the file ends mid-record' if result.truncated else ''))
        return iter(msgs), counts, [warning]
    counts = {c.topic: c.msgcount for c in reader.connections}
    conns = [c for c in reader.connections if topics is None or c.topic in topics]

    def gen() -> Iterator[tuple[str, str, int, bytes]]:
        try:
            if not conns:   # rosbags reads every connection when given none
                return
            for conn, log_ns, raw in reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, int(log_ns), raw
        except Exception as err:  # noqa: BLE001 - a damaged file behind a valid index
            raise BagError(f'{path}: the bag cannot be read ({err})') from None
        finally:
            reader.close()
    return gen(), counts, []


def read_bag(path: str | Path, scenario_file: str | Path | None = None,
             key: TeamKey | None = None) -> RunData:
    """Read a rosbag2 directory written by the recorder (or with the same topics), or a run
    directory holding one in bag/. Ticks where some robot's odometry is missing (the end of a
    truncated bag) are left out, each said in ``warnings``, and so is a bag whose first
    complete tick is not tick 0. The scenario is the bag's own (/coverage/scenario), or
    ``scenario_file`` for a bag recorded without one (given for a bag that has one, it is
    used and a warning says when they differ). With the team's ``key`` the states and
    statuses are checked too (:meth:`SampleCheck.agent_state`), each rejection counted.
    """
    path = Path(path)
    if (path / 'bag').is_dir():
        path = path / 'bag'
    if not path.is_dir():
        raise BagError(f'{path}: no such bag directory')
    scenario, counts, warnings = _bag_scenario(path, scenario_file)
    n = scenario.n_robots
    truth = 'odom' if scenario.sensing.exact else 'ground_truth'   # the simulator's truth
    missing = [f'/robot_{i}/{truth}' for i in range(n) if f'/robot_{i}/{truth}' not in counts]
    if missing:
        raise BagError(f'{path}: missing topics {missing}')
    check = SampleCheck(scenario, key)
    if key is not None:
        _check_signed(path, scenario, check)
    samples = _BagSamples(scenario, check, truth)
    samples.read(path)
    if not samples.odom:
        raise BagError(f'{path}: no odometry recorded')
    ticks = sorted({k for k, _ in samples.odom})
    complete = [k for k in ticks if all((k, i) in samples.odom for i in range(n))]
    if len(complete) < len(ticks):
        warnings.append(f"{path}: {len(ticks) - len(complete)} tick(s) without every robot's "
                        f'odometry left out')
    if complete and complete[0] > 0:
        warnings.append(f"{path}: the bag misses the start of the run: its first tick with "
                        f"every robot's odometry is tick {complete[0]} (t = "
                        f'{complete[0] / scenario.control_rate:.2f} s); the initial values '
                        f'(H, MSE) are of that tick')
    states = np.array([[samples.odom[(k, i)] for i in range(n)] for k in complete])
    tq, vel = command_arrays(scenario.command_interface, np.array(
        [[samples.commands.get((k, i), (math.nan, math.nan)) for i in range(n)]
         for k in complete]))
    live = np.ones((len(complete), n), dtype=bool)
    for row, k in enumerate(complete):
        live[row, samples.dropped_at.get(k, [])] = False
    densities, reports = (read_densities(path, scenario, check)
                          if DENSITY_TOPIC in counts else (None, {}))
    errors = samples.errors
    return RunData(scenario=scenario, t=np.array(complete) / scenario.control_rate,
                   states=states, torques=tq, topic_counts=counts, warnings=warnings,
                   live=live, rejected=check.rejected, sim_status=samples.last_status,
                   velocity_commands=vel, densities=densities,
                   lateness_series=samples.lateness, density_reports=reports,
                   verified=key is not None, states_accepted=check.states_accepted,
                   sensing=None if errors is None else errors.summary(samples.odom))


def _bag_scenario(path: Path, scenario_file: str | Path | None
                  ) -> tuple[Scenario, dict[str, int], list[str]]:
    """The scenario of a bag (its own, or ``scenario_file``), the bag's message count per
    topic and the warnings of reading it.
    """
    store = coverage_typestore()
    scenario_msgs, counts, warnings = bag_messages(path, {SCENARIO_TOPIC})
    scenario_text = None
    for _, msgtype, raw in scenario_msgs:
        scenario_text = store.deserialize_cdr(raw, msgtype).data
    if scenario_file is not None:
        given = yaml.safe_load(Path(scenario_file).read_text())
        if scenario_text is not None and yaml.safe_load(scenario_text) != given:
            warnings.append(f'{path}: the bag recorded another scenario than {scenario_file}; '
                            f'using {scenario_file}')
        return load_scenario(given), counts, warnings
    if scenario_text is None:
        raise BagError(f'{path}: no {SCENARIO_TOPIC} message; the bag does not say which '
                       f'scenario it recorded (give it with --scenario FILE)')
    return load_scenario(yaml.safe_load(scenario_text)), counts, warnings


def _measurement_kind(scenario: Scenario) -> bytes:
    """What the robots' drivers sign their measurements as (odometry or a motion-capture
    pose).
    """
    sensed = not scenario.sensing.exact
    return POSE if sensed and scenario.sensing.pose_output == 'pose' else ODOMETRY


def _check_signed(path: Path, scenario: Scenario, check: SampleCheck) -> None:
    """Check the bag's states and statuses with the key in their order of reception, and
    keep the tags of the measurements and velocity commands for :meth:`SampleCheck.authentic`.
    """
    n = scenario.n_robots
    tag_topics = {ODOMETRY_TAGS_TOPIC} | {f'/robot_{i}/{COMMAND_TAGS_TOPIC}' for i in range(n)}
    records, _, _ = timed_bag_messages(path, {STATES_TOPIC, STATUS_TOPIC} | tag_topics)
    kind = _measurement_kind(scenario)
    for topic, _, log_time, raw in records:
        check.start(log_time // 1000)
        if topic == STATES_TOPIC:
            check.agent_state(raw, log_time // 1000)
        elif topic == STATUS_TOPIC:
            check.agent_status(raw, log_time // 1000)
        else:
            check.keep_tags(kind if topic == ODOMETRY_TAGS_TOPIC else TWIST, raw)


class _BagSamples:
    """The samples of one bag that :func:`read_bag` keeps, each checked: the true states
    and the commands by (tick, robot), the simulator's status, and with a sensing model the
    errors of the measurements and the agents' estimates.
    """

    def __init__(self, scenario: Scenario, check: SampleCheck, truth: str) -> None:
        n = scenario.n_robots
        self.check = check
        self.truth = truth
        self.interface = scenario.command_interface
        sensed = not scenario.sensing.exact
        self.measured = {f'/robot_{i}/{POSE_TOPICS[scenario.sensing.pose_output]}': i
                         for i in range(n)} if sensed else {}
        self.errors = SensingErrors(scenario.control_rate) if sensed else None
        self.wanted = {f'/robot_{i}/{truth}' for i in range(n)} | \
            {command_topic(i, self.interface) for i in range(n)} | set(self.measured)
        if sensed:
            self.wanted.add(STATES_TOPIC)
        self.odom: dict[tuple[int, int], tuple[float, ...]] = {}
        self.commands: dict[tuple[int, int], tuple[float, float]] = {}
        self.dropped_at: dict[int, list[int]] = {}
        self.last_status: dict[str, Any] = {}
        #: (sim time [s], commands expected so far, within one period so far) per status
        self.lateness: list[tuple[float, int, int]] = []

    def read(self, path: Path) -> None:
        """Take every wanted message of the bag, in its order."""
        store = coverage_typestore()
        messages, _, _ = bag_messages(path, self.wanted | {SIM_STATUS_TOPIC})
        for topic, msgtype, raw in messages:
            try:
                msg = store.deserialize_cdr(raw, msgtype)
            except Exception:  # noqa: BLE001 - any decoding failure: a malformed sample
                self.check.reject(topic, 'malformed')
                continue
            self.take(topic, msg, raw)

    def take(self, topic: str, msg: Any, raw: bytes) -> None:
        """One decoded message of a wanted topic (``raw``: its CDR, for its tag)."""
        check = self.check
        if topic == SIM_STATUS_TOPIC:
            status = status_dict(msg)
            self.dropped_at[status['tick']] = status['dropped']
            self.last_status = status
            late = status['lateness']
            self.lateness.append((status['t'], late['expected'], late['within_period']))
            return
        if self.errors is not None and topic in self.measured:
            if check.authentic(topic, self.measured[topic], raw):
                self.errors.measurement(self.measured[topic], msg)
            return
        if self.errors is not None and topic == STATES_TOPIC:
            self.errors.estimate(msg)
            return
        i = int(topic.split('/')[1].split('_')[1])
        if not check.authentic(topic, i, raw):
            return
        if topic.endswith(f'/{self.truth}'):
            sample = check.odometry(topic, msg)
            if sample is not None:
                check.keep(topic, self.odom, (sample[0], i), sample[1])
            return
        command = check.torques(topic, i, msg) if self.interface == 'torque' else \
            check.velocities(topic, i, msg)
        if command is not None:
            check.keep(topic, self.commands, (command[0], i), command[1])


def read_densities(path: Path, scenario: Scenario, check: SampleCheck
                   ) -> tuple[list[ReceivedDensity], dict[int, list[tuple[float, int, int]]]]:
    """The densities a bag recorded on /coverage/density, each with the sim time of the
    newest /clock recorded before it (its arrival), checked as the agents check them (with
    the team's key, its signature first; those they reject are left out and counted in
    ``check``); and, when there is any, what every
    robot's CoverageStatus said of the density it used (see RunData.density_reports).
    """
    store = coverage_typestore()
    config = scenario.agent(0)
    verifier = Verifier(check.key, legacy=True) if check.key is not None else None
    received: list[ReceivedDensity] = []
    clock = -math.inf
    messages, _, _ = timed_bag_messages(path, {DENSITY_TOPIC, '/clock'})
    for topic, msgtype, log_ns, raw in messages:
        try:
            msg = store.deserialize_cdr(raw, msgtype)
        except Exception:  # noqa: BLE001 - any decoding failure: a malformed sample
            check.reject(topic, 'malformed')
            continue
        if topic == '/clock':
            clock = from_stamp(msg.clock)
            continue
        forged = verifier.density(msg) if verifier is not None else None
        if forged is not None:
            check.reject(topic, forged)
            continue
        try:
            update = update_from_message(msg)
        except ValueError as exc:
            check.reject(topic, str(exc))
            continue
        problem = density_problem(update, config.frame_id, config.domain,
                                  clock if math.isfinite(clock) else 0.0,
                                  config.density_horizon, config.bounds.max_speed)
        if problem is not None:
            check.reject(topic, problem)
            continue
        received.append(ReceivedDensity(update, clock, log_ns))
    reports: dict[int, list[tuple[float, int, int]]] = {}
    if received:
        statuses, _, _ = timed_bag_messages(path, {STATUS_TOPIC})
        for _, msgtype, log_ns, raw in statuses:
            try:
                msg = store.deserialize_cdr(raw, msgtype)
            except Exception:  # noqa: BLE001 - counted by no metric: skipped
                continue
            reports.setdefault(int(msg.robot_id), []).append(
                (from_stamp(msg.header.stamp), int(msg.density_changes), log_ns))
        for rows in reports.values():
            rows.sort()
    return received, reports


class SensingErrors:
    """What the sensors reported and the agents estimated, against the truth at the same
    tick: RMS position (per coordinate) [m], heading [rad], speed [m/s] and yaw-rate
    [rad/s] errors, how many measurements came and how many ticks came without one (the
    lockstep announcement of a dropout).
    """

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.measured: dict[tuple[int, int], tuple[float, ...]] = {}
        self.estimated: dict[tuple[int, int], tuple[float, ...]] = {}
        self.measurements = 0
        self.absent = 0

    def _tick(self, stamp: Any) -> int | None:
        x = from_stamp(stamp) * self.rate
        k = int(round(x))
        return k if abs(x - k) <= 1e-6 else None

    def measurement(self, robot: int, msg: Any) -> None:
        """One odometry or pose the robot's sensor published."""
        pose = msg.pose.pose if hasattr(msg, 'twist') else msg.pose
        p, q = pose.position, pose.orientation
        if all(math.isnan(v) for v in (p.x, p.y, q.z, q.w)):
            self.absent += 1
            return
        self.measurements += 1
        twist = (msg.twist.twist.linear.x, msg.twist.twist.angular.z) \
            if hasattr(msg, 'twist') else (math.nan, math.nan)
        k = self._tick(msg.header.stamp)
        if k is not None:
            self.measured[(k, robot)] = (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w),
                                         *twist)

    def estimate(self, msg: Any) -> None:
        """One AgentState: what its robot took for its state at that tick."""
        k = self._tick(msg.header.stamp)
        if k is not None:
            self.estimated[(k, int(msg.robot_id))] = (msg.x, msg.y, msg.theta, msg.v, msg.w)

    def summary(self, truth: dict[tuple[int, int], tuple[float, ...]]) -> dict[str, Any]:
        """The summary.json ``sensing`` entry, against ``truth`` by (tick, robot)."""
        def rms(table: dict[tuple[int, int], tuple[float, ...]]) -> dict[str, float | None]:
            keys = [key for key in table if key in truth]
            if not keys:
                return {'position_rms_m': None, 'heading_rms_rad': None, 'speed_rms_mps': None,
                        'yaw_rate_rms_radps': None, 'samples': 0}
            e = np.array([np.subtract(table[key], truth[key]) for key in keys])
            e[:, 2] = np.remainder(e[:, 2] + math.pi, 2.0 * math.pi) - math.pi
            speed = e[np.isfinite(e[:, 3])]
            return {'position_rms_m': float(np.sqrt(np.mean(e[:, :2] ** 2))),
                    'heading_rms_rad': float(np.sqrt(np.mean(e[:, 2] ** 2))),
                    'speed_rms_mps': float(np.sqrt(np.mean(speed[:, 3] ** 2)))
                    if len(speed) else None,
                    'yaw_rate_rms_radps': float(np.sqrt(np.mean(speed[:, 4] ** 2)))
                    if len(speed) else None,
                    'samples': len(keys)}
        return {'measurements': self.measurements, 'ticks_without_measurement': self.absent,
                'measured': rms(self.measured), 'estimated': rms(self.estimated)}


def command_arrays(interface: str, commands: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """RunData's ``torques`` and ``velocity_commands`` from the (T, n, 2) commands of a team
    with ``interface``: torque robots have no velocity commands (None), velocity robots no
    torques (all NaN).
    """
    if interface == 'torque':
        return commands, None
    return np.full_like(commands, math.nan), commands


class SampleCheck:
    """What the graph's own publishers send, so that foreign samples never reach a metric.

    A sample is left out (and counted per topic and reason) when it holds a non-finite value,
    a state no robot can have, a wrong frame id, a stamp that is not a tick of the run, or
    when a sample for the same robot and tick came before it with other values. With the
    team's ``key``, states and statuses are checked as their receivers check them.
    """

    def __init__(self, scenario: Scenario, key: TeamKey | None = None) -> None:
        self.rate = scenario.control_rate
        self.last_tick = scenario.ticks
        self.frame = str(scenario.agent_parameters.get('frame_id', 'world'))
        self.bounds = StateBounds.for_domain(scenario.domain, math.inf, math.inf)
        self.rejected: dict[str, dict[str, int]] = {}
        self.key = key
        self.verifier: Verifier | None = None
        agent = scenario.agent(0)
        self.agent_bounds, self.speed_limit = agent.bounds, agent.speed_limit
        self.motion_slack = agent.motion_slack
        self.team_max = scenario.n_robots - 1
        self.accepted: dict[int, tuple[float, float, float]] = {}   # robot -> x, y, stamp
        self.states_accepted = 0
        #: (kind, robot, sec, nanosec) -> the (sequence, tag) recorded for that message
        self.tags: dict[tuple[bytes, int, int, int], list[tuple[int, bytes]]] = {}

    def keep_tags(self, kind: bytes, raw: bytes) -> None:
        """Keep the tags of a recorded coverage_msgs/Tags (of odometry or velocity commands)."""
        msg = decode_tags(raw)
        if msg is None:
            return
        for robot_id in msg.robot_ids:
            tag = msg.tag_of(robot_id)
            if tag is not None:
                self.tags.setdefault((kind, robot_id, msg.sec, msg.nanosec), []).append(
                    (msg.sequence, tag))

    def authentic(self, topic: str, robot: int, raw: bytes) -> bool:
        """With the team's key: True when a recorded odometry or command of ``robot`` on
        ``topic`` carries (WheelTorques) or has beside it (coverage_msgs/Tags) a tag that
        verifies; else it is counted ('no valid tag'), before any other check. Without a
        key, True.
        """
        key = self.key
        if key is None or topic.endswith('/ground_truth'):   # (read by the recorder only)
            return True
        tagged = next((kinds for suffix, kinds in TAGGED_TOPICS.items()
                       if topic.endswith(suffix)), None)
        if tagged is not None:   # a standard message: a tag beside it must verify over it
            kind, decode, body_of = tagged
            m = decode(raw)
            ok = m is not None and any(
                key.verifies(kind, robot, seq, tag, body_of(m), legacy=True)
                for seq, tag in self.tags.get((kind, robot, m.sec, m.nanosec), ()))
        else:   # wheel torques carry their own tag
            t = decode_wheel_torques(raw)
            ok = t is not None and key.authentic(TORQUES, robot, t, raw, legacy=True)
        if not ok:
            self.reject(topic, 'no valid tag')
        return ok

    def start(self, now_us: int) -> None:
        """The receiver of the bag's states started at ``now_us`` (the first one recorded),
        as the recorder's readers did: a robot's first state must be signed after it.
        """
        if self.verifier is None and self.key is not None:
            self.verifier = Verifier(self.key, start_us=now_us, legacy=True)   # old bags too

    def agent_state(self, raw: bytes, now_us: int) -> bool:
        """Check one recorded AgentState as an agent checks it (recorded at ``now_us``, the
        receiver's clock of its sequence check): its tag, its values, its motion since the
        robot's last accepted state. True when it is accepted; else counted by reason.
        """
        msg = decode_agent_state(raw)
        if msg is None:
            self.reject(STATES_TOPIC, 'malformed')
            return False
        if self.verifier is not None:
            reason = self.verifier.state(msg, raw, now_us)
            if reason is not None:
                self.reject(STATES_TOPIC, reason)
                return False
        problem = received_state_problem(msg, self.frame, self.agent_bounds, self.team_max)
        if problem is not None:
            self.reject(STATES_TOPIC, problem[1])
            return False
        known = self.accepted.get(msg.robot_id)
        if known is not None and motion_problem(*known, msg.x, msg.y, msg.stamp,
                                                self.speed_limit,
                                                self.motion_slack) is not None:
            self.reject(STATES_TOPIC, 'impossible motion')
            return False
        self.accepted[msg.robot_id] = (msg.x, msg.y, msg.stamp)
        self.states_accepted += 1
        return True

    def agent_status(self, raw: bytes, now_us: int) -> bool:
        """Check one recorded CoverageStatus's tag and sequence (as :meth:`agent_state`)."""
        msg = decode_status(raw)
        if msg is None:
            self.reject(STATUS_TOPIC, 'malformed')
            return False
        reason = self.verifier.status(msg, raw, now_us) if self.verifier is not None else None
        if reason is not None:
            self.reject(STATUS_TOPIC, reason)
            return False
        return True

    def reject(self, topic: str, reason: str) -> None:
        """Count one sample of ``topic`` left out for ``reason``."""
        per_topic = self.rejected.setdefault(topic, {})
        per_topic[reason] = per_topic.get(reason, 0) + 1

    def tick(self, topic: str, stamp: Any) -> int | None:
        """The tick of a stamp, or None (counted) when it is not one of the run's ticks."""
        x = from_stamp(stamp) * self.rate
        k = int(round(x))
        if abs(x - k) > 1e-6 or not 0 <= k <= self.last_tick:
            self.reject(topic, 'stamp not a tick')
            return None
        return k

    def odometry(self, topic: str, msg: Any) -> tuple[int, tuple[float, ...]] | None:
        """(tick, (x, y, theta, v, w)) of a trusted odometry sample, else None (counted)."""
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        values = (p.x, p.y, q.x, q.y, q.z, q.w, msg.twist.twist.linear.x,
                  msg.twist.twist.angular.z)
        if not all(math.isfinite(v) for v in values):
            self.reject(topic, 'non-finite')
            return None
        if msg.header.frame_id != self.frame:
            self.reject(topic, 'wrong frame')
            return None
        state = (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w), msg.twist.twist.linear.x,
                 msg.twist.twist.angular.z)
        if state_problem(self.bounds, *state):
            self.reject(topic, 'no robot state')
            return None
        k = self.tick(topic, msg.header.stamp)
        return None if k is None else (k, state)

    def torques(self, topic: str, robot: int, msg: Any) -> tuple[int, tuple[float, float]] | None:
        """(tick, (right, left)) of a trusted torque sample, else None (counted)."""
        return self.command(topic, robot, msg, (msg.right, msg.left), (msg.right, msg.left))

    def velocities(self, topic: str, robot: int,
                   msg: Any) -> tuple[int, tuple[float, float]] | None:
        """(tick, (v, w)) of a trusted velocity command (geometry_msgs/TwistStamped), else
        None (counted).
        """
        lin, ang = msg.twist.linear, msg.twist.angular
        return self.command(topic, robot, msg, (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z),
                            (lin.x, ang.z))

    def command(self, topic: str, robot: int, msg: Any, values: tuple[float, ...],
                kept: tuple[float, float]) -> tuple[int, tuple[float, float]] | None:
        """(tick, kept) of a command whose ``values`` are finite, in the robot's base frame,
        stamped at a tick; else None (counted).
        """
        if not all(math.isfinite(c) for c in values):
            self.reject(topic, 'non-finite')
            return None
        if msg.header.frame_id != f'robot_{robot}/base_link':
            self.reject(topic, 'wrong frame')
            return None
        k = self.tick(topic, msg.header.stamp)
        return None if k is None else (k, kept)

    def keep(self, topic: str, table: dict[tuple[int, int], Any], key: tuple[int, int],
             value: Any) -> None:
        """Store a sample unless one for the same robot and tick came first (a second one
        that disagrees is counted; an identical one, a repeat, is not).
        """
        first = table.get(key)
        if first is None:
            table[key] = value
        elif first != value:
            self.reject(topic, 'conflicts with an earlier sample')


@dataclass(frozen=True)
class Metrics:
    """Per-tick metrics of a run."""

    t: NDArray[np.float64]
    H: NDArray[np.float64]
    mse: NDArray[np.float64]
    min_distance: NDArray[np.float64]
    collisions: NDArray[np.int64]       # cumulative
    boundary_exits: int
    max_error_final: float
    motion: MotionQuality
    min_boundary_distance: float        # smallest distance of a robot centre to the edges [m]
    densities: list[Density] = field(default_factory=list)   # in force at each tick
    switches: list[Switch] = field(default_factory=list)     # changes of the density
    contacts: list[ContactEvent] = field(default_factory=list)   # of the bodies, in order


def progress_bar(done: int, total: int, unit: str) -> None:
    """Redraw the progress bar of ``coverage analyze`` on stderr (about 20 steps; the last,
    ``done == total``, ends the line).
    """
    if done != total and (done - 1) % max(1, total // 20):
        return
    bar = '#' * int(30 * done / total)
    sys.stderr.write(f'\r[coverage analyze] [{bar:<30}] {done}/{total} {unit}'
                     + ('\n' if done == total else ''))
    sys.stderr.flush()


def compute_metrics(data: RunData, progress: bool = False) -> Metrics:
    """H, MSE, minimum distance and collisions at every recorded tick, H and MSE under the
    density in force at the tick (``progress``: a progress bar on stderr for long bags).
    """
    sc = data.scenario
    densities, switches = densities_per_tick(sc, data.densities, data.t)
    total = len(data.states)
    counter = ContactCounter(np.full(sc.n_robots, sc.radius), sc.domain)
    hs, mses, dmins, colls = [], [], [], []
    frame = None
    live = data.live if data.live is not None else np.ones(data.states.shape[:2], dtype=bool)
    for k, s in enumerate(data.states):
        if progress and total > 200:
            progress_bar(k + 1, total, 'ticks')
        # Coverage of the robots still in the team; contacts with dropped ones still count.
        frame = coverage_frame(s[live[k], :2], sc.domain, densities[k])
        counter.update(s[:, :2], float(data.t[k]))
        hs.append(frame.H)
        mses.append(frame.mse)
        dmins.append(frame.min_distance)
        colls.append(counter.collisions)
    assert frame is not None
    return Metrics(t=data.t, H=np.array(hs), mse=np.array(mses), min_distance=np.array(dmins),
                   collisions=np.array(colls), boundary_exits=counter.boundary_exits,
                   max_error_final=float(frame.errors.max()),
                   motion=motion_quality(data.t, data.states),
                   min_boundary_distance=min(sc.domain.boundary_distance(p)
                                             for p in data.states[:, :, :2].reshape(-1, 2)),
                   densities=densities, switches=switches, contacts=counter.events)


def summary(data: RunData, metrics: Metrics, **extra: Any) -> dict[str, Any]:
    """The keys of summary.json (SI units); ``extra`` adds or overrides run facts."""
    out: dict[str, Any] = {
        'scenario': data.scenario.name,
        'n_robots': data.scenario.n_robots,
        'seed': data.scenario.seed,
        'mode': data.scenario.mode,
        'sim_time_s': float(metrics.t[-1]),
        'wall_time_s': None,
        'real_time_factor': None,
        'H_initial': float(metrics.H[0]),
        'H_final': float(metrics.H[-1]),
        'mse_initial': float(metrics.mse[0]),
        'mse_final': float(metrics.mse[-1]),
        'converged_time_s': converged_time(metrics.t, metrics.mse),
        'min_pair_distance_m': finite_or_none(float(metrics.min_distance.min())),
        'collisions': int(metrics.collisions[-1]),
        # which robots touched, when, how deep: the first SUMMARY_CONTACTS contacts
        'contact_events': [
            {'t_s': e.start, 'robots': list(e.pair), 'min_distance_m': e.min_distance,
             'end_s': e.end} for e in metrics.contacts[:SUMMARY_CONTACTS]],
        'boundary_exits': metrics.boundary_exits,
        'min_boundary_distance_m': metrics.min_boundary_distance,
        'max_error_final_m': metrics.max_error_final,
        'dropped_robots': ([] if data.live is None else
                           [int(i) for i in np.nonzero(~data.live.all(axis=0))[0]]),
        'ticks': int(len(metrics.t)),
        'avoidance': data.scenario.agent(0).avoidance,
        'rejected_samples': {topic: sum(reasons.values())
                             for topic, reasons in sorted(data.rejected.items())},
        'rejected_reasons': data.rejected,
        'states_verified': data.verified,
        'states_accepted': data.states_accepted if data.verified else None,
        # the simulator's count of commands whose authentication failed, and the robots whose
        # command topic had a second writer
        'sim_rejected_unauthenticated': data.sim_status.get('rejected_unauthenticated'),
        'contested': data.sim_status.get('contested'),
        'messages': message_counts(data),
    }
    out.update(metrics.motion.summary())
    out.update(lateness_summary(data.lateness_series))
    if data.sensing is not None:
        out['sensing'] = data.sensing
    if metrics.switches or data.densities:
        out['density_switches'] = [switch_summary(sw) for sw in metrics.switches]
        out['density_phases'] = phases(metrics.t, metrics.mse, metrics.motion.tick_abs_w,
                                       metrics.switches)
        if data.density_reports:
            out['density_adoption'] = adoption(metrics.switches, data.density_reports,
                                               data.scenario.period)
    out.update(extra)
    return out


#: [s] of sim time: the first seconds of a real-time run, when every robot starts moving at
#: once, against the rest (``within_one_period_from_start_up``).
START_UP_S = 3.0


def lateness_summary(series: Sequence[tuple[float, int, int]]) -> dict[str, Any]:
    """From the simulator's running counts of commands (:attr:`RunData.lateness_series`;
    real time): ``within_one_period`` (the share of the commands expected that came within
    one period), ``within_one_period_from_start_up`` (the same over the commands due from
    START_UP_S on; None when the run is shorter) and ``commands_late_by_second`` (per second
    of sim time, the commands due that did not come within one period). A status counts the
    commands of its own tick as expected, and they are still on their way: up to the last
    status, the commands due are the ones expected by the status before. Empty when no
    command was expected (lockstep, or no status).
    """
    if not series or series[-1][1] <= 0:
        return {}
    by_second: list[int] = []
    late_before = 0
    at_start_up: tuple[int, int] | None = None
    due = 0
    for j, (t, expected, within) in enumerate(series):
        if j == len(series) - 1:
            due = expected                 # the end: every command is in, or late
        second = max(0, int(math.floor(t)))
        while len(by_second) <= second:
            by_second.append(0)
        late = due - within
        by_second[second] += late - late_before
        late_before = late
        if at_start_up is None and t >= START_UP_S:
            at_start_up = (due, within)
        due = expected
    _, expected, within = series[-1]
    later = None
    if at_start_up is not None and expected > at_start_up[0]:
        later = (within - at_start_up[1]) / (expected - at_start_up[0])
    return {'within_one_period': within / expected,
            'within_one_period_from_start_up': later,
            'commands_late_by_second': by_second}


def message_counts(data: RunData) -> dict[str, dict[str, int | None]]:
    """Per recorded topic: messages in the bag, and how many the graph published when that
    is known (``expected``; None where it is not), from the simulator's count of published
    ticks: one /clock, sim_status and odometry per robot each; in lockstep with no robot
    dropped, also one state, status and command per robot each.
    """
    n = data.scenario.n_robots
    ticks = data.sim_status.get('published_ticks')
    lockstep_whole = (data.scenario.mode == 'lockstep' and data.live is not None and
                      bool(data.live.all()) and not data.sim_status.get('dropped'))
    expected: dict[str, int | None] = {'/clock': ticks, SIM_STATUS_TOPIC: ticks}
    sensing = data.scenario.sensing
    # With a sensing model the agents answer from the first measurement on (latency), and
    # how many measurements go out depends on the dropouts.
    answered = None if ticks is None else \
        max(0, ticks - round(sensing.latency * data.scenario.control_rate))
    for i in range(n):
        if sensing.exact:
            expected[f'/robot_{i}/odom'] = ticks
        else:
            expected[f'/robot_{i}/ground_truth'] = ticks
            expected[f'/robot_{i}/{POSE_TOPICS[sensing.pose_output]}'] = None
        expected[command_topic(i, data.scenario.command_interface)] = \
            answered if lockstep_whole else None
    per_team = answered * n if answered is not None and lockstep_whole else None
    expected[STATES_TOPIC] = per_team
    expected[STATUS_TOPIC] = per_team
    if data.scenario.authentication:   # one per tick; with a sensing model one per stamp
        expected[ODOMETRY_TAGS_TOPIC] = ticks if sensing.exact else None
    out: dict[str, dict[str, int | None]] = {}
    for topic in sorted(set(expected) | set(data.topic_counts)):
        received = data.topic_counts.get(topic, 0)
        want = expected.get(topic)
        out[topic] = {'received': received, 'expected': want,
                      'missing': None if want is None else max(0, want - received)}
    return out


def write_metrics_csv(metrics: Metrics, path: Path) -> None:
    """metrics.csv: t, H, MSE, min distance, collisions so far, and the motion per tick (the
    means over the robots of |v| and |w|, the fraction of robots whose v changed sign, the
    mean path driven so far).
    """
    m = metrics.motion
    rows = np.column_stack([metrics.t, metrics.H, metrics.mse, metrics.min_distance,
                            metrics.collisions, m.tick_abs_v, m.tick_abs_w,
                            m.tick_sign_changes, m.tick_path_m])
    np.savetxt(path, rows, delimiter=',',
               header='t_s,H,mse_m2,min_distance_m,collisions,mean_abs_v_mps,mean_abs_w_radps,'
                      'v_sign_change_fraction,mean_path_m',
               comments='', fmt=['%.6f', '%.12e', '%.12e', '%.9f', '%d', '%.9e', '%.9e',
                                 '%.4f', '%.9f'])


#: What ``coverage run`` measured of a run and the bag cannot tell (its summary.json keeps
#: them when the run is analysed again).
RUN_FACTS = ('wall_time_s', 'simulation_wall_time_s', 'real_time_factor', 'processes',
             'steady_ticks', 'bag_closed', 'recorder_exit_code', 'messages_missing',
             'restarted_robots', 'robots_per_process', 'exit_code', 'key_file')


def run_facts(run_dir: str | Path) -> dict[str, Any]:
    """The RUN_FACTS that ``coverage run`` wrote into run_dir/summary.json (none when there
    is no such file).
    """
    try:
        written = json.loads((Path(run_dir) / 'summary.json').read_text())
    except (OSError, ValueError):
        return {}
    return {k: written[k] for k in RUN_FACTS if k in written} if isinstance(written, dict) \
        else {}
