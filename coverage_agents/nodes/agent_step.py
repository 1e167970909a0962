"""An agent's step: the tick's state broadcast, the wait for the neighbours' states of the
tick, the step of the core, and the command and CoverageStatus it publishes.

:class:`Stepper` is a part of :class:`~coverage_agents.nodes.agent_node.CoverageAgent` (a
mixin of the node). A measurement that starts a control tick pends its step
(:meth:`Stepper.start_step`); each neighbour state kept for that tick is :meth:`Stepper.heard`;
the last one awaited, or the deadline, takes the step. The agent container takes the due
steps of its agents together (:meth:`Stepper.take_step`, :meth:`Stepper.finish_step`): in
lockstep those the last awaited state completes, in real time those whose measurements came
within a few milliseconds of each other (:class:`StepBatch`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Protocol

from coverage_agents.core.agent_core import StepJob, StepResult
from coverage_agents.core.neighbours import IMPLAUSIBLE
from coverage_agents.core.state import RobotState
from coverage_agents.nodes.rejections import AUTH


class StepBatch(Protocol):
    """Who takes an agent's due real-time steps together with others' (a container)."""

    def defer(self, agent: Stepper) -> None:
        """``agent``'s step is due: take it, with the others due, soon."""

    def flush(self) -> None:
        """Take every step deferred so far, now."""


class Stepper:
    """The steps of an agent (a mixin of the node; see the module docstring)."""

    def init_step(self) -> None:
        """Set up the step: none pending, no robot awaited or given up on, the team not yet
        heard.
        """
        self.absent: set[int] = set()   # robots given up on until they are heard again
        self.pending: tuple[RobotState, int, float, float] | None = None
        self.state_after_step: bytes | None = None   # serialized (coverage_agents.messages.wire)
        self.awaiting: set[int] | None = None   # robots still awaited for the pending tick
        self.team_heard = False   # real time: every expected robot heard (or given up on)
        # Real time in a container: the container that steps this agent's due steps together
        # with its other agents' (AgentContainer.defer); None: this agent steps alone.
        self.batch: StepBatch | None = None
        # The sim time and what was notable (status_notable) of the last status sent.
        self.status_sent: tuple[float, tuple[object, ...]] | None = None

    def broadcast_state(self, own: RobotState, now: float, tick: int) -> None:
        """Broadcast the state of the tick stepped at ``now`` when it is due (every tick, or
        when the team would mispredict it): in lockstep at once, in real time after the
        step's command.
        """
        # The state broadcast is what the robot steps on: its measurement, or with noisy
        # sensors its estimate (standing: the pose it stopped at).
        if self.broadcaster.due(own):   # every tick, or when the team would mispredict it
            told = self.broadcaster.message(own)
            self.broadcaster.sent(told)
            state = self.signer.state(now, self.config.frame_id, self.robot_id, self.name,
                                      tick, told.x, told.y, told.theta, told.v, told.w,
                                      told.radius, self.impersonated())
            self.remember_own(now, own, state, self.signer.sequencer.last)
            # Lockstep: the state goes out first, the neighbours wait for it. Real time: the
            # torques go out first (publish), so the step's answer does not queue behind the
            # team's state traffic of this tick.
            if self.neighbour_timeout > 0:
                self.state_pub.publish(state)
            else:
                self.state_after_step = state

    def start_step(self, own: RobotState, now: float, tick: int, interval: float) -> None:
        """Pend the step of the tick stepped at ``now``: it waits for the neighbours' states
        of the tick (:meth:`neighbour_wait`), or goes at once when none is awaited.
        """
        batch = self.batch if self.neighbour_timeout == 0.0 else None
        if batch is not None and self.pending is not None:
            batch.flush()   # a backlog: the step of its earlier measurement goes first
        self.pending = (own, tick, time.monotonic() + self.neighbour_wait(now), interval)
        self.awaiting = None
        if batch is not None:
            return batch.defer(self)
        self.try_step()

    def brake_now(self, own: RobotState, tick: int, reason: str, interval: float) -> None:
        """Answer the tick with a braking command at once (``reason``: why); no step pends."""
        self.pending = None
        self.awaiting = None
        self.publish(own, tick, self.core.brake(own, reason), interval)

    def neighbour_wait(self, stamp: float) -> float:
        """Wall seconds the step of the odometry stamped ``stamp`` waits for its neighbours:
        ``neighbour_timeout``, or in lockstep for the first step ``first_tick_timeout``
        (discovery may still be matching); real time never waits (0; try_step brakes until
        the team is heard instead).
        """
        if stamp == self.first_odom_stamp and self.neighbour_timeout > 0:
            return self.first_tick_timeout
        return self.neighbour_timeout

    def heard(self, robot_id: int, tick: int) -> bool:
        """A state of robot ``robot_id`` at control tick ``tick`` was kept (here, or by the
        container that shares its table with this agent): a robot given up on is back.
        True when it was the last awaited state of
        the pending step's tick: the step is due (:meth:`try_step`, or the container steps
        its due agents together). O(1): most states complete nothing.
        """
        if self.absent and robot_id in self.absent:
            self.absent.discard(robot_id)
            self.get_logger().info(f'robot {robot_id} is back')
        awaiting = self.awaiting
        if awaiting and robot_id in awaiting and self.pending is not None and \
                tick >= self.pending[1]:
            awaiting.discard(robot_id)
            return not awaiting
        return False

    def on_deadline(self) -> None:
        """The neighbour wait of the pending step is over (the timer is the deadline: a
        re-check of the clock could re-arm it for a whole period if it fired a hair early),
        unless the step is the first one, whose longer wait spans several periods.
        """
        if self.pending is not None and \
                time.monotonic() < self.pending[2] - 0.5 * self.neighbour_timeout:
            return   # the first tick's wait: the timer fires again one period later
        self.deadline_timer.cancel()
        self.deadline_armed = False
        self.try_step(deadline_passed=True)

    def try_step(self, deadline_passed: bool = False) -> None:
        """Step once every expected neighbour's state of this tick is in, or at the deadline."""
        job = self.take_step(deadline_passed)
        if job is not None:
            (core, own, others, now, dt), tick, interval = job
            self.finish_step(own, tick, interval, core.step(own, others, now, dt))

    def take_step(self, deadline_passed: bool = False
                  ) -> tuple[StepJob, int, float] | None:
        """The pending step, taken, when it is due: every expected neighbour's state of its
        tick is in, or its wait is over; with its tick and measured interval. None while it
        waits (or when it was answered with a braking command: a real-time robot that has
        not yet heard its team).

        The robots still awaited for the pending tick are kept in a set computed once per
        tick, so each arriving state costs O(1), not a scan of the team.
        """
        self.read_states()
        if self.pending is None:
            return None
        own, tick, deadline, interval = self.pending
        if self.awaiting is None:
            waiting = (self.expected | set(self.table.states)) - self.absent - {self.robot_id}
            ticks = self.table.ticks
            self.awaiting = {j for j in waiting if ticks.get(j, -1) < tick}
        missing = self.awaiting
        if missing and not deadline_passed and time.monotonic() < deadline:
            if not self.deadline_armed:
                self.deadline_timer.reset()   # fires neighbour_timeout from now
                self.deadline_armed = True
            return None
        if self.deadline_armed:
            self.deadline_timer.cancel()
            self.deadline_armed = False
        if missing and self.neighbour_timeout > 0:
            self.absent.update(missing)
            self.get_logger().warning(f'tick {tick}: no state from robot(s) {sorted(missing)} '
                                      f'within {self.neighbour_wait(own.stamp)} s; not '
                                      f'waiting for them until they are heard again')
        self.awaiting = None
        self.pending = None
        if not self.team_heard:
            # Real time: never drive blind. A robot that has not yet heard every team mate
            # (at start-up, discovery may still be matching) stands still, for at most
            # first_tick_timeout; a robot 4 mm away it does not know of would be hit.
            # (Heard robots stay in the table, so once every one is, it stays so.)
            unheard = self.expected - set(self.table.states) - self.absent
            if unheard and self.neighbour_timeout == 0.0:
                if time.monotonic() - self.first_odom_wall < self.first_tick_timeout:
                    reason = f'waiting for the first states of robot(s) {sorted(unheard)}'
                    self.publish(own, tick, self.core.brake(own, reason), interval)
                    return None
                self.absent.update(unheard)
                self.get_logger().warning(f'no state from robot(s) {sorted(unheard)} within '
                                          f'{self.first_tick_timeout} s of the first '
                                          f'odometry; covering without them until they are '
                                          f'heard')
            self.team_heard = True
        return ((self.core, own, self.table.snapshot(), own.stamp,
                 interval if math.isfinite(interval) else None), tick, interval)

    def finish_step(self, own: RobotState, tick: int, interval: float,
                    result: StepResult) -> None:
        """Say why a step brakes (throttled), and publish it."""
        if result.braking:
            self.get_logger().warning(f'tick {tick}: braking: {result.braking}',
                                      throttle_duration_sec=2.0)
        self.publish(own, tick, result, interval)

    def publish(self, own: RobotState, tick: int, result: StepResult, interval: float) -> None:
        """Send the command and the diagnostics of a step (``interval`` [s]: the measured
        time since the previous odometry, inf for the first).
        """
        # Serialized here (coverage_agents.messages.wire): a few us instead of building rclpy
        # messages.
        frame = f'{self.name}/base_link'
        if self.config.command_interface == 'velocity':
            v, w = result.command.v, result.command.w
            if not (math.isfinite(v) and math.isfinite(w)):
                self.get_logger().error(f'tick {tick}: non-finite velocity command; sending '
                                        f'zero')
                v = w = 0.0
            twist, tags = self.signer.twist(self.robot_id, own.stamp, frame, v, w)
            self.command_pub.publish(twist)
            if tags is not None and self.command_tags_pub is not None:
                self.command_tags_pub.publish(tags)
        else:
            right, left = result.tau_right, result.tau_left
            if not (math.isfinite(right) and math.isfinite(left)):
                self.get_logger().error(f'tick {tick}: non-finite torque; sending zero')
                right = left = 0.0
            self.command_pub.publish(self.signer.torques(self.robot_id, own.stamp, frame, right,
                                                         left))
        if self.state_after_step is not None:
            self.state_pub.publish(self.state_after_step)
            self.state_after_step = None
        self.publish_status(own, tick, result, interval)

    def status_notable(self, result: StepResult, suspects: Sequence[int]
                       ) -> tuple[object, ...]:
        """What a status says beyond its step (``suspects``: the suspect robots it lists):
        when any of it changes, the status goes out at once whatever ``status_period`` says.
        """
        return (result.braking, result.neighbour_count, result.cell.exact, self.rejected,
                self.rejected_by_kind[AUTH], self.rejected_by_kind[IMPLAUSIBLE],
                self.core.density_update.stamp, self.core.densities.changes,
                self.impersonations, tuple(suspects), self.odometry_writers)

    def publish_status(self, own: RobotState, tick: int, result: StepResult,
                       interval: float) -> None:
        """Send the CoverageStatus of a step: every tick, or in real time with a
        ``status_period`` when that much sim time has passed since the last one or what it
        says beyond the step changed (:meth:`status_notable`).
        """
        suspects = self.table.suspects() if self.table.evidence else ()
        if self.status_period > 0.0:
            notable = self.status_notable(result, suspects)
            last = self.status_sent
            if last is not None and notable == last[1] and \
                    own.stamp - last[0] < self.status_period - 1e-9:
                return
            self.status_sent = (own.stamp, notable)
        ages = [own.stamp - s.stamp for s in self.table.states.values()
                if own.stamp - s.stamp <= self.config.staleness and
                s.robot_id != self.robot_id]
        self.status_pub.publish(self.signer.status(
            stamp=own.stamp, frame_id=self.config.frame_id, robot_id=self.robot_id, tick=tick,
            polygon=result.cell.polygon, cell_mass=result.moments.mass,
            centroid=(result.target[0], result.target[1]),
            position_error=result.position_error, cell_cost=result.moments.cost,
            neighbour_count=result.neighbour_count, cell_exact=result.cell.exact,
            v_desired=result.command.v, w_desired=result.command.w,
            repulsing_neighbours=result.repulsing, compute_time=result.compute_time,
            rejected_messages=self.rejected, braking=result.braking,
            step_interval=interval if math.isfinite(interval) else 0.0,
            max_neighbour_age=max(ages) if ages else 0.0,
            density_stamp=max(0.0, self.core.density_update.stamp),
            density_changes=self.core.densities.changes, impersonations=self.impersonations,
            suspect_robots=suspects,
            rejected_unauthenticated=self.rejected_by_kind[AUTH],
            rejected_implausible=self.rejected_by_kind[IMPLAUSIBLE],
            odometry_writers=self.odometry_writers))
