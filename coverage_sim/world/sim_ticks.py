"""When the simulator integrates a tick: the start-up wait, the lockstep barrier, the
real-time timer, and the integration of the plant over one tick.

:class:`TickLoop` is a part of :class:`~coverage_sim.world.simulator_node.Simulator` (a mixin
of the node). Lockstep: a tick is integrated once every live robot asked for a command has
answered (:meth:`TickLoop.try_advance`), or at the barrier deadline without the silent ones
(:meth:`TickLoop.on_barrier_timeout`). Real time: every tick the wall clock has reached is
integrated (:meth:`TickLoop.on_realtime_timer`), with the commands held then. Each integrated
tick is published (:meth:`SimOutput.publish_tick`, :mod:`coverage_sim.world.sim_publish`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from std_msgs.msg import String

from coverage_agents.core.config import command_topic
from coverage_agents.nodes.ros_common import (
    AGENT_STATES_TOPIC,
    CLOCK_TOPIC,
    DISCOVERY_PERIOD,
    LATCHED,
    RECORDER_READY_TOPIC,
    SIM_STATUS_TOPIC,
    end_process,
)

#: Exit code of a lockstep run whose barrier has no robot left to wait for.
EXIT_NO_ROBOTS = 4
#: Exit code of a simulator that found another one on its ROS domain for all of its start-up
#: wait (``startup_timeout``): it never published a tick.
EXIT_ANOTHER_SIMULATOR = 5
#: [s] wall clock between the warnings of a start held by another simulator.
ANOTHER_SIMULATOR_WARNING_PERIOD = 5.0


class TickLoop:
    """The ticks of the simulator (a mixin of the simulator node; see the module docstring)."""

    def init_ticks(self) -> None:
        """Start at tick 0, every robot live and none stopped."""
        n = self.n
        self.tick = 0
        self.live = np.ones(n, dtype=bool)
        self.dropped: set[int] = set()
        self.stopped = np.zeros(n, dtype=bool)              # realtime: command timed out
        self.command_timeouts = 0                           # robots stopped so far (events)
        self.ticks_behind = 0                               # ticks integrated unpublished
        self.pace_timer: Any = None                         # lockstep, max_realtime_factor

    def init_start(self, p: dict[str, Any]) -> None:
        """Set up the start-up wait from the parameters ``p`` (whom tick 0 waits for, how
        long it settles); with a recorder expected, listen for its readiness.
        """
        self.started = False
        self.connected_at: float | None = None
        self.stall_tick = -1   # the tick whose deadline passed once with no robot answering
        self.expect_recorder = bool(p['recorder'])
        self.agent_processes = int(p['agent_processes']) or self.n
        self.settle_time = float(p['settle_time'])
        self.status_subscribers = int(p['status_subscribers'])
        self.recorder_ready = False
        self.another_warned = -float('inf')   # when another simulator was last warned of
        if self.expect_recorder:
            self.create_subscription(String, RECORDER_READY_TOPIC, self.on_recorder_ready,
                                     LATCHED)
        self.start_wall = time.monotonic()
        self.barrier_tick = -1

    def on_recorder_ready(self, msg: String) -> None:
        """The recorder has discovered every robot's publishers."""
        self.recorder_ready = True

    # -- lockstep -----------------------------------------------------------------------------
    def connected(self) -> bool:
        """Every robot's agent subscribes to its odometry, publishes its commands and its state
        (and the recorder, if one is expected, subscribes to them all).
        """
        rec = 1 if self.expect_recorder else 0
        if self.expect_recorder and not self.recorder_ready:
            return False
        if self.count_subscribers(SIM_STATUS_TOPIC) < self.status_subscribers:
            return False
        if self.count_publishers(AGENT_STATES_TOPIC) < self.n or \
                self.count_subscribers(AGENT_STATES_TOPIC) < self.agent_processes + rec:
            return False
        # This node's own endpoints by their matches, not by the graph: a reader the graph
        # shows may not be matched to this writer yet, and odometry is volatile.
        if self.status_pub.get_subscription_count() < self.status_subscribers or \
                not self.density_feed.connected(self.agent_processes + rec):
            return False
        if self.odometry_tags_pub is not None and \
                self.odometry_tags_pub.get_subscription_count() < self.agent_processes + rec:
            return False
        if any(sub.get_publisher_count() < 1 for sub in self.tag_subs) or \
                not all(pub.get_subscription_count() >= rec for pub in self.truth_pubs):
            return False
        return all(self.odom_pubs[i].get_subscription_count() >= 1 + rec and
                   self.command_subs[i].get_publisher_count() >= 1 and
                   self.count_subscribers(command_topic(i, self.interface)) >= 1 + rec
                   for i in range(self.n))

    def wait_for_start(self) -> bool:
        """Before tick 0 (both modes): True once everyone is connected and settled (or the
        startup timeout passed); then publishes tick 0.
        """
        if self.started:
            return True
        now = time.monotonic()
        if self.another_simulator(now):
            return False
        if self.connected_at is None and self.connected():
            self.connected_at = now
            self.get_logger().info('every agent is connected')
        if self.connected_at is not None and now - self.connected_at >= self.settle_time and \
                now - self.start_wall >= DISCOVERY_PERIOD:
            # Another simulator is looked for for at least DISCOVERY_PERIOD: on a loaded
            # machine a second run's simulator had its own agents matched, had not yet seen
            # the first run's /clock publisher, and started.
            self.started = True
        elif now - self.start_wall > self.startup_timeout:
            self.get_logger().warning('not every agent connected; starting anyway')
            self.started = True
        if self.started:
            self.start_wall = now
            self.publish_tick()
        return False

    def another_simulator(self, now: float) -> bool:
        """True while another node publishes the clock on this ROS domain (another run started
        on the same ROS_DOMAIN_ID, a bag played with its clock): its robots' readers would pass
        for this run's (:meth:`connected`), its recorder would seem this run's, and the two
        runs' odometry, states and commands would mix. The start waits (the remains of a
        simulator killed moments ago leave the graph within their DDS lease) with a warning
        every ANOTHER_SIMULATOR_WARNING_PERIOD; past ``startup_timeout`` the simulator ends
        with EXIT_ANOTHER_SIMULATOR, never having published a tick.
        """
        others = self.count_publishers(CLOCK_TOPIC) - 1
        if others <= 0:
            return False
        self.connected_at = None
        what = (f'{others} other publisher(s) of {CLOCK_TOPIC} on ROS_DOMAIN_ID '
                f'{self.context.get_domain_id()}: another run (or a bag played with its '
                f'clock) is on this domain')
        if now - self.start_wall > self.startup_timeout:
            self.get_logger().error(f'{what}; not starting (give this run a ROS_DOMAIN_ID of '
                                    f'its own); ending with code {EXIT_ANOTHER_SIMULATOR}')
            end_process(self, EXIT_ANOTHER_SIMULATOR)
        elif now - self.another_warned >= ANOTHER_SIMULATOR_WARNING_PERIOD:
            self.another_warned = now
            self.get_logger().warning(f'{what}; tick 0 waits until it is gone (at most '
                                      f'startup_timeout, {self.startup_timeout:g} s)')
        return True

    def on_lockstep_timer(self) -> None:
        """Start once connected."""
        if self.wait_for_start():
            self.startup_timer.cancel()

    def on_barrier_timeout(self) -> None:
        """Drop the robots that missed the barrier deadline of this tick (tick 0: also
        ``first_tick_timeout``; the timer fires every ``barrier_timeout`` until then). A tick
        that no robot answered by its deadline waits one ``barrier_timeout`` more first.
        """
        if self.started and self.barrier_tick == self.tick == self.first_asked and \
                time.monotonic() - self.published_wall[self.tick] < \
                self.barrier_timeout * 0.5 + self.first_tick_timeout:
            return
        self.barrier_timer.cancel()
        # The timer is this tick's deadline (armed by publish_tick); a fire left over from a
        # tick already integrated is ignored by the tick check.
        if self.started and self.barrier_tick == self.tick:
            missing = [i for i in range(self.n)
                       if self.live[i] and self.asked[i] and i not in self.arrived]
            if missing and not self.arrived and self.stall_tick != self.tick:
                # Not one robot answered: a stall of the host (or of its DDS) rather than of
                # one robot, since each answers within neighbour_timeout (half the deadline).
                # Dropping them all would end the run; the tick waits one deadline more.
                self.stall_tick = self.tick
                self.get_logger().warning(f'tick {self.tick}: no robot answered within '
                                          f'{self.barrier_timeout} s; waiting '
                                          f'{self.barrier_timeout} s more before dropping '
                                          f'robot(s) {missing}')
                self.barrier_timer.reset()
                return
            waited = time.monotonic() - self.published_wall[self.tick]
            self.get_logger().warning(f'tick {self.tick}: no command from robot(s) {missing} '
                                      f'within {waited:.1f} s; dropped from the barrier, they '
                                      f'stay where they are')
            for i in missing:
                self.live[i] = False
                self.dropped.add(i)
            if not self.live.any():
                # Nothing left to wait for: every later tick would wait barrier_timeout for
                # nobody. The run ends with an error instead.
                self.get_logger().error(
                    f'tick {self.tick}: every robot has left the barrier (dropped: '
                    f'{sorted(self.dropped)}): no agent answers; ending the run with code '
                    f'{EXIT_NO_ROBOTS}')
                end_process(self, EXIT_NO_ROBOTS)
                return
            self.try_advance()

    def try_advance(self) -> None:
        """Integrate the tick once every live robot has answered."""
        if not self.started or any(self.live[i] and self.asked[i] and i not in self.arrived
                                   for i in range(self.n)):
            return
        self.advance()

    def advance(self) -> None:
        """Integrate one tick, then publish the next (or finish): at once, or with
        ``max_realtime_factor`` no sooner than its wall time at that pace (:meth:`on_pace_timer`).
        """
        self.integrate()
        if self.pace_timer is not None:
            wait = self.start_wall + self.tick * self.dt / self.max_factor - time.monotonic()
            if wait > 0.0:
                self.pace_timer.timer_period_ns = max(1, int(wait * 1e9))
                self.pace_timer.reset()
                return
        self.publish_tick()

    def on_pace_timer(self) -> None:
        """Lockstep with ``max_realtime_factor``: the integrated tick's wall time has come."""
        assert self.pace_timer is not None
        self.pace_timer.cancel()
        self.publish_tick()

    def integrate(self) -> None:
        """Integrate the plant over one tick with the held commands; dropped and stopped
        robots stand still.
        """
        moving = self.live & ~self.stopped
        self.plant.state[~moving, 3:5] = 0.0
        if self.interface == 'torque':
            # A torque command is for the tick of the odometry it answers. Held over a later
            # tick (its answer came late, real time only) it would apply its feed-forward
            # again and drive the robot past its command (3 v_max after a jump of v_d from
            # -v_max to +v_max); the driver applies no torque then, so the robot keeps the
            # velocity the command brought it to, as a velocity driver holding its last
            # cmd_vel does. A late command never accelerates a robot.
            fresh = self.command_tick == self.tick
            torques = self.commands if fresh.all() else np.where(fresh[:, None],
                                                                 self.commands, 0.0)
            self.plant.step(torques, self.dt, active=moving)
        else:
            self.plant.follow(self.commands, self.dt, self.lag, active=moving)
        self.tick += 1
        self.arrived = set()
        if self.sensors is not None:
            samples = self.plant.samples if self.sensors.samples_per_tick > 1 else \
                self.plant.state[None]
            self.sensors.take(self.tick, samples)

    # -- realtime ---------------------------------------------------------------------------
    def on_realtime_timer(self) -> None:
        """Integrate the ticks the wall clock has reached, then publish the newest."""
        if not self.wait_for_start():
            return
        now = time.monotonic()
        # Rounded: the timer's phase lags start_wall by the start-up callback's latency, so
        # each wake-up comes a hair before its tick's wall time; a truncation would see no
        # tick due, then two.
        due = round((now - self.start_wall) * self.rate * self.factor) - self.tick
        if due <= 0:
            return
        steps = min(due, self.max_catchup)
        self.ticks_behind += steps - 1
        for i in range(self.n):
            silent = now - self.received.get(i, self.start_wall) > self.barrier_timeout
            if silent and self.live[i]:
                self.get_logger().warning(f'robot {i}: no command for {self.barrier_timeout} '
                                          f's; dropped')
                self.live[i] = False
                self.dropped.add(i)
        for step in range(steps):
            self.enforce_command_timeout()
            self.integrate()
            if step < steps - 1:
                self.counter.update(self.plant.state[:, :2])   # contacts of skipped ticks
        self.publish_tick()

    def enforce_command_timeout(self) -> None:
        """Stop every robot whose held command answers odometry older than command_timeout
        (a robot driver's command timeout): v = w = 0 and no torque until a fresh command.
        A torque robot counts from the last command that drove it on time: a late torque
        command is not applied (:meth:`integrate`), and one whose commands all came a tick
        late coasted on at its velocity for as long as they came (0.2 m/s and 5.5 rad/s for
        0.45 s, into a neighbour, in a loaded real-time run).
        """
        last = self.on_time_tick if self.interface == 'torque' else self.command_tick
        age = (self.tick - last) * self.dt
        late = age > self.command_timeout + 1e-9     # dropped robots are stopped too
        newly = late & ~self.stopped
        if newly.any():
            self.command_timeouts += int(newly.sum())
            self.get_logger().warning(
                f'tick {self.tick}: robot(s) {np.nonzero(newly)[0].tolist()} stopped: their '
                f'latest command on time is older than {self.command_timeout} s',
                throttle_duration_sec=2.0)
        self.stopped = late
