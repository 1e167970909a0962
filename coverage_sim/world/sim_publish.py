"""What the simulator publishes each tick: /clock, every robot's measurements (with
authentication their tags first), the ground truth beside a sensing model, and the SimStatus.

:class:`SimOutput` is a part of :class:`~coverage_sim.world.simulator_node.Simulator` (a
mixin of the node). A lockstep tick waits for the robots whose tick measurement went out
(:attr:`asked`, set here).
"""

from __future__ import annotations

import math
import resource
import time

import numpy as np
from builtin_interfaces.msg import Time
from coverage_msgs.msg import SimStatus
from rosgraph_msgs.msg import Clock as ClockMsg

from coverage_agents.messages.auth import ODOMETRY, POSE, odometry_body, pose_body
from coverage_agents.messages.ros_math import split_seconds, yaw_to_quaternion
from coverage_agents.messages.wire import encode_odometry, encode_pose_stamped
from coverage_agents.nodes.ros_common import end_process, to_time
from coverage_sim.world.sim_commands import LATENESS_BIN


class SimOutput:
    """The publications of the simulator (a mixin of the node; see the module docstring)."""

    def init_output(self) -> None:
        """Nothing published yet, no command expected."""
        self.published_wall: dict[int, float] = {}          # tick -> wall time of its odometry
        self.commands_expected = 0
        self.published_ticks: set[int] = set()              # ticks whose odometry went out

    def publish_tick(self) -> None:
        """Publish /clock, odometry and the status of the current tick; exit at the end."""
        t = self.tick * self.dt
        stamp = to_time(t)
        self.published_wall[self.tick] = time.monotonic()
        self.published_ticks.add(self.tick)
        if len(self.published_wall) > 20 * self.rate:   # keep the last 10 s of ticks
            horizon = self.tick - 10 * self.rate
            self.published_wall = {k: w for k, w in self.published_wall.items() if k >= horizon}
        self.density_feed.before_tick(t)
        self.clock_pub.publish(ClockMsg(clock=stamp))
        new_c, new_e = self.counter.update(self.plant.state[:, :2])
        if new_c:
            self.get_logger().info(f't={t:.2f} s: {new_c} new collision(s)',
                                   throttle_duration_sec=1.0)
        self.publish_measurements(t)
        final = self.duration > 0 and t >= self.duration - 1e-9
        if not final:   # the answers to the last tick come after the simulator has ended
            self.commands_expected += int((self.live & self.asked).sum())
        self.status_pub.publish(self.status_message(stamp))
        if self.mode == 'lockstep':
            self.barrier_tick = self.tick
            self.barrier_timer.reset()
        if final:
            self.get_logger().info(f'reached {self.duration} s sim time: done')
            end_process(self, 0)
        elif self.mode == 'lockstep' and not self.asked.any():
            self.advance()   # the first ticks of a latency: no measurement is out yet

    def publish_measurements(self, t: float) -> None:
        """Each robot's measurements of this tick (the truth, or with a sensing model what
        its sensor reports, and the truth on ground_truth); sets :attr:`asked`.
        """
        frame = self.frame_id
        state = self.plant.state.tolist()
        # (robot, stamp, serialized message, the values its tag covers)
        measured: list[tuple[int, float, bytes, tuple[float, ...]]] = []
        if self.sensors is None:
            for i, (x, y, theta, v, w) in enumerate(state):
                qz, qw = yaw_to_quaternion(theta)
                measured.append((i, t, encode_odometry(t, frame, self.child_frames[i], x, y,
                                                       qz, qw, v, w),
                                 (x, y, 0.0, 0.0, 0.0, qz, qw, v, 0.0, 0.0, 0.0, 0.0, w)))
            self.asked[:] = True
            return self.publish_measured(measured, pose=False)
        due = self.sensors.due(self.tick)
        pose = self.sensors.config.pose_output == 'pose'
        tick_stamp = self.sensors.stamp(self.tick - self.sensors.delay,
                                        self.sensors.samples_per_tick)
        nan = math.nan
        for i, (x, y, theta, v, w) in enumerate(state):
            qz, qw = yaw_to_quaternion(theta)
            self.truth_pubs[i].publish(encode_odometry(t, frame, self.child_frames[i], x, y,
                                                       qz, qw, v, w))
            for m in due[i]:
                if m.pose is None:
                    mx = my = mz = mw = nan
                else:
                    mx, my = m.pose[0], m.pose[1]
                    mz, mw = yaw_to_quaternion(m.pose[2])
                if pose:
                    measured.append((i, m.stamp, encode_pose_stamped(m.stamp, frame, mx, my,
                                                                     mz, mw),
                                     (mx, my, 0.0, 0.0, 0.0, mz, mw)))
                else:
                    mv, mo = m.twist if m.twist is not None else (nan, nan)
                    measured.append((i, m.stamp, encode_odometry(
                        m.stamp, frame, self.child_frames[i], mx, my, mz, mw, mv, mo),
                        (mx, my, 0.0, 0.0, 0.0, mz, mw, mv, 0.0, 0.0, 0.0, 0.0, mo)))
            self.asked[i] = bool(due[i]) and due[i][-1].stamp == tick_stamp
        return self.publish_measured(measured, pose)

    def publish_measured(self, measured: list[tuple[int, float, bytes, tuple[float, ...]]],
                         pose: bool) -> None:
        """Publish the measurements; with authentication their tags first, one
        coverage_msgs/Tags per stamp (an agent's measurement usually finds its tag waiting).
        """
        if self.odometry_tags_pub is not None:
            by_stamp: dict[float, list[tuple[int, bytes]]] = {}
            for i, stamp, _, values in measured:
                sec, nanosec = split_seconds(stamp)
                by_stamp.setdefault(stamp, []).append(
                    (i, pose_body(sec, nanosec, self.frame_id, values) if pose else
                     odometry_body(sec, nanosec, self.frame_id, self.child_frames[i], values)))
            # In stamp order: a robot takes a measurement once its tag verifies and gives up
            # on its older ones then (a robot's dropout leaves a stamp out of another's list).
            for stamp, bodies in sorted(by_stamp.items()):
                tags = self.signer.odometry_tags(stamp, self.frame_id, bodies,
                                                 POSE if pose else ODOMETRY)
                if tags is not None:
                    self.odometry_tags_pub.publish(tags)
        for i, _, data, _ in measured:
            self.odom_pubs[i].publish(data)

    def status_message(self, stamp: Time) -> SimStatus:
        """The SimStatus of the current tick (see msg_defs/msg/SimStatus.msg)."""
        msg = SimStatus(tick=self.tick, collisions=self.counter.collisions,
                        boundary_exits=self.counter.boundary_exits,
                        dropped=sorted(self.dropped),
                        stopped=np.nonzero(self.stopped)[0].tolist(),
                        rejected_commands=self.rejected, command_timeouts=self.command_timeouts,
                        ticks_behind=self.ticks_behind,
                        published_ticks=len(self.published_ticks),
                        rejected_unauthenticated_commands=self.rejected_unauthenticated,
                        contested=sorted(i for i, w in self.contested.items() if len(w) > 1))
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        total = int(self.lateness.sum())
        period = self.dt / self.factor
        msg.commands_received = total
        msg.commands_expected = self.commands_expected
        msg.commands_within_period = int(self.lateness[:int(period / LATENESS_BIN)].sum())
        if total:   # upper edges of the histogram bins
            cum = np.cumsum(self.lateness)
            msg.lateness_p50 = (int(np.searchsorted(cum, 0.5 * total)) + 1) * LATENESS_BIN
            msg.lateness_p99 = (int(np.searchsorted(cum, 0.99 * total)) + 1) * LATENESS_BIN
            msg.lateness_max = (int(np.nonzero(self.lateness)[0][-1]) + 1) * LATENESS_BIN
        usage = resource.getrusage(resource.RUSAGE_SELF)
        msg.wall_time = time.monotonic() - self.start_wall
        msg.cpu_time = usage.ru_utime + usage.ru_stime
        msg.peak_memory_mb = usage.ru_maxrss / 1024
        return msg
