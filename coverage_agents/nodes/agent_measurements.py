"""An agent's intake of its own measurements: odometry or a motion-capture pose, its tags
(with authentication), the simulator's clock, and the odometry watchdog.

:class:`MeasurementIntake` is a part of
:class:`~coverage_agents.nodes.agent_node.CoverageAgent` (a mixin of the node). The message
itself is decoded and checked by :class:`~coverage_agents.nodes.pose_intake.PoseIntake`;
here, with authentication, a measurement waits until the driver's tag beside it verifies
(:class:`TaggedStream`), then it is taken: the core observes it and, on the first measurement
of a control tick, the tick's state is broadcast and its step started
(:mod:`coverage_agents.nodes.agent_step`).
"""

from __future__ import annotations

import math
import time

from coverage_agents.core.state import RobotState
from coverage_agents.core.validation import state_problem
from coverage_agents.messages.auth import (
    ODOMETRY,
    POSE,
    TaggedStream,
    odometry_body_of,
    pose_body_of,
)
from coverage_agents.messages.ros_math import tick_of
from coverage_agents.messages.wire import OdometryFields, TagsFields, decode_clock, decode_tags
from coverage_agents.nodes.pose_intake import PoseIntake, Refused
from coverage_agents.nodes.rejections import AUTH
from coverage_agents.nodes.ros_common import end_process


class MeasurementIntake:
    """The own measurements of an agent (a mixin of the node; see the module docstring)."""

    def init_measurements(self) -> None:
        """Set up the intake (after :meth:`AgentSetup.read_parameters`): nothing measured,
        no clock heard.
        """
        # With authentication, a measurement is taken once the driver's tag beside it
        # (coverage_msgs/Tags on /coverage/odometry_tags) verifies over it.
        self.odometry: TaggedStream[OdometryFields] | None = None
        if self.verifier is not None:
            self.odometry = TaggedStream(
                self.verifier, POSE if self.config.pose_input == 'pose' else ODOMETRY,
                self.robot_id)
        # Its own measurements: odometry, or a motion-capture pose (pose_intake).
        self.intake = PoseIntake(self.config)
        self.last_odom_stamp = -math.inf
        self.first_odom_stamp: float | None = None
        self.first_odom_wall = math.inf
        self.last_odom_wall: float | None = None
        self.own: RobotState | None = None   # this robot's state at its newest odometry
        self.odometry_writers = 0          # writers matched to the odometry reader
        self.clock_now = 0.0   # newest /clock [s, sim time]; 0: none heard (a real robot)

    def on_odom(self, data: bytes) -> None:
        """Own measurement (serialized odometry, or a motion-capture pose: see
        :mod:`coverage_agents.nodes.pose_intake`). With authentication it waits for its tag
        (:class:`TaggedStream`: a measurement no tag verifies over, a second writer's, is
        refused), then :meth:`take_measurement`.
        """
        fields = self.intake.decode(data)
        if isinstance(fields, Refused):
            return self.reject(fields.reason, fields.kind)
        if self.odometry is None:
            return self.take_measurement(fields)
        body = pose_body_of(fields) if self.intake.kind == 'pose' else odometry_body_of(fields)
        return self.settle_odometry(self.odometry.message((fields.sec, fields.nanosec), body,
                                                          fields))

    def on_odometry_tags_data(self, data: bytes) -> None:
        """The driver's tags of a tick's measurements (serialized coverage_msgs/Tags)."""
        self.on_odometry_tags(decode_tags(data))

    def on_odometry_tags(self, msg: TagsFields | None) -> None:
        """The driver's tags of a stamp's measurements (decoded; None: malformed): this
        robot's one, for its measurement of that stamp.
        """
        if msg is None:
            return self.reject('malformed odometry tags', 'malformed')
        tag = msg.tag_of(self.robot_id)
        if tag is None or self.odometry is None:
            return None
        return self.settle_odometry(self.odometry.tags((msg.sec, msg.nanosec), msg.sequence,
                                                       tag))

    def settle_odometry(self, decided: list[tuple[OdometryFields, str | None]]) -> None:
        """Take the measurement whose tag verified, refuse the rest (named, counted)."""
        name = self.intake.name
        for msg, reason in decided:
            if reason is not None:
                self.reject(f'{name} stamped {msg.stamp:.3f} s: {reason}', AUTH)
        for msg, reason in decided:
            if reason is None and self.odometry is not None:
                for old, why in self.odometry.forget_before((msg.sec, msg.nanosec)):
                    self.reject(f'{name} stamped {old.stamp:.3f} s: {why}', AUTH)
                self.take_measurement(msg)

    def take_measurement(self, fields: OdometryFields) -> None:
        """Own measurement (decoded; its tag verified, with authentication): take it and, on
        the first of its control tick, broadcast the state of the tick and start the step.

        A message :class:`PoseIntake` refuses (malformed, non-finite, another frame, a stamp
        not after the last, from the future, too old) is rejected: it may be a foreign
        publisher's; the next one comes. A measurement that is well-formed but states no robot
        can have (a position far outside the domain, |v| or |w| beyond the accepted bounds) is
        this robot's driver reporting a runaway: the agent answers it with a braking command,
        never silence. A tick announced without a measurement (a dropout) is stepped on what
        the robot knows of itself then.
        """
        taken = self.intake.check(fields, self.clock_now)
        if isinstance(taken, Refused):
            return self.reject(taken.reason, taken.kind)
        m, now = taken.measurement, taken.now
        self.last_odom_wall = time.monotonic()
        problem = None
        if m.pose is not None:
            v, w = m.twist if m.twist is not None else (0.0, 0.0)
            problem = state_problem(self.config.bounds, *m.pose, v, w)
            refused = '' if problem else self.core.observe(m)
            if refused:
                self.reject(f'own {self.intake.name}: {refused}')
        if not taken.steps and not problem:
            return None
        own = RobotState(self.robot_id, *m.pose, v, w, self.config.radius, now) \
            if problem and m.pose is not None else self.core.own_state(now)
        if own is None:
            return self.reject(f'a tick without a measurement at {now:.3f} s before the first '
                               f'one; nothing to step on')
        self.own = own
        interval = now - self.last_odom_stamp
        self.last_odom_stamp = now
        self.table.newest_odometry = max(self.table.newest_odometry, now)
        if self.first_odom_stamp is None:
            self.first_odom_stamp = now
            self.first_odom_wall = self.last_odom_wall
        tick = tick_of(now, self.config.control_rate)
        if problem:
            self.reject(f'own {self.intake.name}: {problem}; braking', 'runaway')
            return self.brake_now(own, tick, f'own {self.intake.name}: {problem}', interval)
        self.read_states()   # what came since the last step, before this tick's state
        self.broadcast_state(own, now, tick)
        self.start_step(own, now, tick, interval)
        return None

    def on_clock_data(self, data: bytes) -> None:
        """The simulator's /clock (serialized rosgraph_msgs/Clock)."""
        self.on_clock(decode_clock(data))

    def on_clock(self, seconds: float | None) -> None:
        """The newest sim time (None: the bytes were not a Clock; rejected and counted)."""
        if seconds is None or not math.isfinite(seconds):
            return self.reject('malformed clock', 'malformed')
        self.clock_now = seconds
        return None

    def on_watchdog(self) -> None:
        """Exit (3) when the odometry stopped for longer than odom_timeout (> 0); report a
        second writer of this robot's odometry (its samples are refused with
        authentication, one by one: they carry no tag).
        """
        writers = self.odom_sub.get_publisher_count()
        if writers > self.odometry_writers and writers > 1:
            names = sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in
                           self.get_publishers_info_by_topic(self.odom_sub.topic_name))
            self.get_logger().warning(
                f'{writers} writers of {self.odom_sub.topic_name} ({", ".join(names)}): one is '
                f"this robot's driver; " + ('only the odometry it signed is used'
                                              if self.key is not None else
                                              'without authentication any of them steers it'))
        self.odometry_writers = writers
        if self.odom_timeout > 0 and self.last_odom_wall is not None and \
                time.monotonic() - self.last_odom_wall > self.odom_timeout:
            self.get_logger().error(f'no odometry for {self.odom_timeout:.1f} s: the simulator '
                                    f'(or the robot driver) is gone; exiting')
            end_process(self, 3)
