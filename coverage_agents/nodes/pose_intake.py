"""What an agent measures of itself, as it arrives: nav_msgs/Odometry or a motion-capture pose.

The agent parameter ``pose_input`` chooses the message: ``odometry`` (nav_msgs/Odometry on
``odom``: pose in the world frame, body velocities v = twist.linear.x, w = twist.angular.z)
or ``pose`` (geometry_msgs/PoseStamped on ``pose``, as vrpn_mocap and mocap_optitrack publish
it, typically at 100-200 Hz; the velocities come from the estimator,
:mod:`coverage_agents.core.estimation`). A lab remaps the driver's topic onto the robot's
``pose`` (``coverage params`` prints the remapping).

:class:`PoseIntake` decodes (:meth:`PoseIntake.decode`) and checks (:meth:`PoseIntake.check`)
each message: malformed bytes, a non-finite value, another frame, a stamp not after the last,
one from the future or, against the simulator's clock, one older than ``measurement_latency``
+ ``staleness`` allows are rejected (the caller counts them). A message whose pose is NaN
(:func:`no_pose`) is the simulator's announcement, in lockstep, that the sensor had nothing at
that time: no measurement, but the tick still comes.
The agent steps for stamp + latency on the first message of each control tick
(:func:`~coverage_agents.core.estimation.step_tick`); later ones of the same tick (a
motion-capture rate above the control rate) only update the estimate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from coverage_agents.core.config import POSE_TOPICS, AgentConfig
from coverage_agents.core.estimation import Measurement, step_tick, step_time
from coverage_agents.messages.ros_math import quaternion_to_yaw
from coverage_agents.messages.wire import OdometryFields, decode_odometry, decode_pose_stamped
from coverage_agents.nodes.ros_common import RELIABLE

#: How far [s, sim time] a measurement's stamp may lead the simulator's clock (/clock).
FUTURE_TOLERANCE = 1.0
#: The readers of the ``measurement_reliability`` parameter: reliable (the simulator's
#: writers; lockstep needs every measurement), or best effort as rclcpp's SensorDataQoS
#: (keep last 5), which matches every writer, the motion-capture drivers' too.
MEASUREMENT_READERS = {
    'reliable': RELIABLE,
    'best_effort': QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)}


@dataclass(frozen=True)
class Taken:
    """A measurement the agent takes: its content (pose None: none at that time), the step
    time [s] it gives (stamp + latency) and whether the agent steps on it (the first of its
    control tick).
    """

    measurement: Measurement
    now: float
    steps: bool


@dataclass(frozen=True)
class Refused:
    """A message the agent rejects: why (for the log), the kind of fault (log throttling)."""

    reason: str
    kind: str = 'input'


def no_pose(fields: OdometryFields) -> bool:
    """True for the announcement of a measurement that did not come: x, y and the
    orientation (z, w) NaN.
    """
    return all(math.isnan(v) for v in (fields.x, fields.y, fields.qz, fields.qw))


class PoseIntake:
    """The reception of one robot's own measurements (see the module docstring)."""

    def __init__(self, config: AgentConfig) -> None:
        self.config = config
        self.kind = config.pose_input
        self.latency = config.sensors.latency
        self.last_stamp = -math.inf
        self.last_tick: int | None = None   # the control tick of the last step

    @property
    def topic(self) -> str:
        """The relative topic of the input: odom or pose."""
        return POSE_TOPICS[self.kind]

    @property
    def message_type(self) -> Any:
        """The rclpy message class of the input."""
        return PoseStamped if self.kind == 'pose' else Odometry

    @property
    def name(self) -> str:
        """What the log calls one message of the input."""
        return 'pose' if self.kind == 'pose' else 'odometry'

    def decode(self, data: bytes) -> OdometryFields | Refused:
        """The fields of one serialized message (a pose has v = w = NaN), or why not."""
        fields = decode_pose_stamped(data) if self.kind == 'pose' else decode_odometry(data)
        if fields is None:
            return Refused(f'malformed {self.name} ({len(data)} bytes)', 'malformed')
        return fields

    def check(self, fields: OdometryFields, clock_now: float) -> Taken | Refused:
        """Check one decoded message and take it; ``clock_now`` [s]: the newest sim time (0:
        none heard; the system time is the clock then).
        """
        name = self.name
        stamp = fields.stamp
        absent = no_pose(fields)
        values = fields[2:8] if self.kind == 'pose' else fields[2:10]   # x .. qw (v, w)
        if not absent and not all(math.isfinite(v) for v in values):
            return Refused(f'{name} with a non-finite value')
        if fields.frame_id != self.config.frame_id:
            return Refused(f'{name} in frame {fields.frame_id!r} (expected '
                           f'{self.config.frame_id!r})')
        if stamp <= self.last_stamp:
            return Refused(f'{name} from the past (stamp {stamp:.3f} s <= '
                           f'{self.last_stamp:.3f} s)')
        clock = clock_now or time.time()
        if stamp > clock + FUTURE_TOLERANCE:
            return Refused(f'{name} from the future (stamp {stamp:.3f} s, clock {clock:.3f} s)')
        if clock_now and clock_now - stamp > self.latency + self.config.staleness:
            return Refused(f'{name} older than its latency allows (stamp {stamp:.3f} s, clock '
                           f'{clock:.3f} s, latency {self.latency} s)')
        self.last_stamp = stamp
        if absent:
            measurement = Measurement(stamp, None)
        else:
            pose = (fields.x, fields.y,
                    quaternion_to_yaw(fields.qx, fields.qy, fields.qz, fields.qw))
            measurement = Measurement(stamp, pose, None if self.kind == 'pose' else
                                      (fields.v, fields.w))
        now = step_time(stamp, self.latency)
        tick = step_tick(now, self.config.control_rate)
        steps = self.last_tick is None or tick > self.last_tick
        if steps:
            self.last_tick = tick
        return Taken(measurement, now, steps)
