"""The simulator's intake of the robots' commands: wheel torques or velocity commands, their
tags (with authentication), their checks, the writers of each command topic, and the command
each robot holds.

:class:`CommandIntake` is a part of :class:`~coverage_sim.world.simulator_node.Simulator` (a
mixin of the node). A valid command is held (:meth:`CommandIntake.hold`) for the tick of the
odometry it answers; in lockstep the last one awaited integrates the tick
(:meth:`TickLoop.try_advance`, :mod:`coverage_sim.world.sim_ticks`). Every command's lateness
(wall seconds from the publication of its odometry) goes into a histogram the status reports.
"""

from __future__ import annotations

import math
import time

import numpy as np

from coverage_agents.messages.auth import twist_body_of
from coverage_agents.messages.ros_math import tick_of
from coverage_agents.messages.wire import (
    TwistFields,
    decode_tags,
    decode_twist_stamped,
    decode_wheel_torques,
)

#: Wall seconds between two checks of the writers of every robot's command topic.
WRITER_CHECK_PERIOD = 1.0

#: Command lateness histogram: bins of this width [s] up to LATENESS_MAX, plus one overflow.
LATENESS_BIN = 5e-4
LATENESS_MAX = 2.0


class CommandIntake:
    """The robots' commands (a mixin of the simulator node; see the module docstring)."""

    def init_commands(self) -> None:
        """Set up the intake (after the robot count is read): no command held, none rejected,
        no command topic contested, an empty lateness histogram.
        """
        n = self.n
        self.rejected = 0
        self.rejected_unauthenticated = 0
        self.contested: dict[int, set[str]] = {}   # robot -> the writers of its command topic
        self.commands = np.zeros((n, 2))   # torques (right, left) or velocities (v, w) held
        self.command_tick = np.full(n, -1, dtype=np.int64)   # tick each held command answers
        self.on_time_tick = np.full(n, -1, dtype=np.int64)   # last tick answered before its end
        self.received: dict[int, float] = {}        # robot -> wall time of its last command
        self.arrived: set[int] = set()              # robots whose tick-k command is in
        self.lateness = np.zeros(int(LATENESS_MAX / LATENESS_BIN) + 1, dtype=np.int64)

    def on_torques(self, i: int, data: bytes) -> None:
        """A robot's wheel torques (serialized): its tag verified (with authentication),
        validated, then held (:meth:`hold`).
        """
        msg = decode_wheel_torques(data)
        if msg is None:
            return self.reject_command(i, f'malformed wheel torques ({len(data)} bytes)')
        if self.verifier is not None:
            reason = self.verifier.torques(i, msg, data)
            if reason is not None:
                return self.reject_command(i, f'wheel torques: {reason}', authentication=True)
        right, left = msg.right, msg.left
        if not (math.isfinite(right) and math.isfinite(left)) or \
                max(abs(right), abs(left)) > self.torque_limit:
            return self.reject_command(i, f'torques right={right} left={left}')
        return self.hold(i, msg.stamp, right, left)

    def on_velocity(self, i: int, data: bytes) -> None:
        """A robot's velocity command (serialized geometry_msgs/TwistStamped); with
        authentication it waits for its tag (:meth:`on_velocity_tags`).
        """
        msg = decode_twist_stamped(data)
        if msg is None:
            return self.reject_command(i, f'malformed velocity command ({len(data)} bytes)')
        if not self.velocity_streams:
            return self.take_velocity(i, msg)
        return self.settle_velocity(i, self.velocity_streams[i].message(
            (msg.sec, msg.nanosec), twist_body_of(msg), msg))

    def on_velocity_tags(self, i: int, data: bytes) -> None:
        """The tag of a robot's velocity command (serialized coverage_msgs/Tags)."""
        msg = decode_tags(data)
        tag = msg.tag_of(i) if msg is not None else None
        if msg is None or tag is None:
            return self.reject_command(i, 'malformed velocity command tags',
                                       authentication=True)
        return self.settle_velocity(i, self.velocity_streams[i].tags(
            (msg.sec, msg.nanosec), msg.sequence, tag))

    def settle_velocity(self, i: int, decided: list[tuple[TwistFields, str | None]]) -> None:
        """Take the velocity command whose tag verified; refuse the others (counted)."""
        for msg, reason in decided:
            if reason is not None:
                self.reject_command(i, f'velocity command stamped {msg.stamp:.3f} s: {reason}',
                                    authentication=True)
        for msg, reason in decided:
            if reason is None:
                for old, why in self.velocity_streams[i].forget_before((msg.sec, msg.nanosec)):
                    self.reject_command(i, f'velocity command stamped {old.stamp:.3f} s: {why}',
                                        authentication=True)
                self.take_velocity(i, msg)

    def take_velocity(self, i: int, msg: TwistFields) -> None:
        """A robot's velocity command (its tag verified, with authentication): validated,
        then held (:meth:`hold`). Only v (linear.x) and w (angular.z) are what a
        differential drive can do; the other components are ignored, as diff_drive_controller
        does, but must be finite.
        """
        twist = msg.twist
        v, w = twist[0], twist[5]
        if not all(math.isfinite(c) for c in twist):
            return self.reject_command(i, f'velocity command with a non-finite component '
                                          f'(v={v}, w={w})')
        if abs(v) > self.velocity_limits[0] or abs(w) > self.velocity_limits[1]:
            return self.reject_command(i, f'velocity command v={v} m/s w={w} rad/s beyond '
                                          f'the limits {list(self.velocity_limits)}')
        return self.hold(i, msg.stamp, v, w)

    def reject_command(self, i: int, what: str, authentication: bool = False) -> None:
        """Count and log (throttled) a command that never reaches the plant
        (``authentication``: its authentication failed).
        """
        self.rejected += 1
        self.rejected_unauthenticated += authentication
        self.get_logger().warning(f'rejected {what} of robot {i}', throttle_duration_sec=2.0)

    def check_writers(self) -> None:
        """Report every new writer of a robot's command topic beyond the first (by node
        name; the list is in sim_status' ``contested``).
        """
        for i, sub in enumerate(self.command_subs):
            if sub.get_publisher_count() <= 1 and i not in self.contested:
                continue
            writers = {f'{w.node_namespace.rstrip("/")}/{w.node_name}'
                       for w in self.get_publishers_info_by_topic(sub.topic_name)}
            if len(writers) <= 1 and i not in self.contested:
                continue
            new = writers - self.contested.get(i, set())
            self.contested.setdefault(i, set()).update(writers)
            if new and len(self.contested[i]) > 1:
                self.get_logger().warning(
                    f'robot {i}: {len(writers)} writers of {sub.topic_name} '
                    f'({", ".join(sorted(writers))}); '
                    + ('only the commands signed with the team key move it'
                       if self.key is not None else
                       'without authentication any of them steers it'))

    def hold(self, i: int, stamp: float, first: float, second: float) -> None:
        """Hold a robot's valid command (``stamp`` [s]: of the odometry it answers); in
        lockstep, only the one for this tick.
        """
        k = tick_of(stamp, self.rate)
        now = time.monotonic()
        published = self.published_wall.get(k)
        if published is not None:
            self.lateness[min(int((now - published) / LATENESS_BIN),
                              len(self.lateness) - 1)] += 1
        if self.mode == 'lockstep' and k != self.tick:
            return  # a late answer to a tick already integrated, or not yet asked for
        if k > self.tick or k < self.command_tick[i]:
            return  # a tick not asked for yet, or older than the command held
        self.commands[i] = (first, second)
        self.command_tick[i] = k
        if k == self.tick:   # in time to drive its tick (a torque command drives no other)
            self.on_time_tick[i] = k
        self.received[i] = now
        if i in self.dropped:
            self.dropped.discard(i)
            self.live[i] = True
            self.get_logger().info(f'robot {i} is back in the barrier')
        self.arrived.add(i)
        if self.mode == 'lockstep':
            self.try_advance()
