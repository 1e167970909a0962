"""When a robot broadcasts its state: every tick, or when its team would mispredict it.

Every receiver predicts a neighbour's state from the newest one it has
(:meth:`~coverage_agents.core.state.RobotState.predicted`: along the unicycle arc of its
v and w). A robot that runs the same prediction from its own last broadcast knows what its team
believes of it, and needs to broadcast only when that belief has drifted from what it measures
by more than a threshold (send-on-delta against a shared model, as dead reckoning in
distributed simulation), and at least every ``heartbeat`` so that its team knows it is alive
(the heartbeat must be shorter than the receivers' staleness). A robot at rest, or driving a
steady arc, is silent; a settled swarm sends one state per robot per heartbeat instead of one
per tick.

The error a receiver makes is then at most the position threshold (plus what latency adds, as
with every-tick broadcasts), which the avoidance modes take as part of a neighbour's
uncertainty. A threshold of 0 broadcasts every tick (the paper's Assumption 2 read literally;
lockstep runs use it, so that every robot knows every state of every tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from coverage_agents.core.control import wrap_angle
from coverage_agents.core.state import RobotState


@dataclass(frozen=True)
class BroadcastPolicy:
    """The thresholds of a robot's broadcasts: how far [m] its team's prediction of its
    position, heading [rad], speed [m/s] and yaw rate [rad/s] may drift before it broadcasts,
    and the longest silence [s]. ``position`` 0: every tick.
    """

    position: float = 0.0
    heading: float = 0.0
    speed: float = 0.0
    yaw_rate: float = 0.0
    heartbeat: float = 0.0

    @property
    def every_tick(self) -> bool:
        """True when the robot broadcasts at every tick."""
        return self.position <= 0.0


def drift(last: RobotState, own: RobotState) -> tuple[float, float, float, float]:
    """How far the prediction of ``last`` at ``own``'s stamp is from ``own``: position [m],
    heading [rad], speed [m/s] and yaw rate [rad/s].
    """
    guess = last.predicted(own.stamp)
    return (math.hypot(guess.x - own.x, guess.y - own.y),
            abs(wrap_angle(guess.theta - own.theta)), abs(guess.v - own.v),
            abs(guess.w - own.w))


class Broadcaster:
    """Decides, tick after tick, whether a robot broadcasts its state (:meth:`due`), and
    remembers what it last broadcast (:meth:`sent`).
    """

    def __init__(self, policy: BroadcastPolicy) -> None:
        self.policy = policy
        self.last: RobotState | None = None
        self.sent_count = 0
        self.skipped_count = 0

    def due(self, own: RobotState) -> bool:
        """True when the state ``own`` must be broadcast: every tick, the first state, after
        a heartbeat of silence, a clock that went back, or a drift of the team's prediction
        beyond a threshold (a non-finite state always: receivers reject it, and the robot must
        not go silent on its own account).
        """
        p, last = self.policy, self.last
        if p.every_tick or last is None or not own.stamp - last.stamp < p.heartbeat or \
                own.stamp < last.stamp:
            return True
        d_pos, d_heading, d_speed, d_rate = drift(last, own)
        due = not (d_pos <= p.position and d_heading <= p.heading and d_speed <= p.speed and
                   d_rate <= p.yaw_rate)
        if not due:
            self.skipped_count += 1
        return due

    def message(self, own: RobotState) -> RobotState:
        """What to broadcast of ``own`` when :meth:`due`: ``own``, its velocities made 0 when
        they are within the speed and yaw-rate thresholds (event-triggered only). The team then
        predicts a creeping robot where it is, not drifting on (a prediction that moves by
        round-off changes the receivers' cells every tick, and every tick they integrate them
        again), and the error stays within the thresholds: the next broadcast comes when it
        would not.
        """
        p = self.policy
        if not p.every_tick and abs(own.v) <= p.speed and abs(own.w) <= p.yaw_rate and \
                (own.v != 0.0 or own.w != 0.0):
            return replace(own, v=0.0, w=0.0)
        return own

    def sent(self, state: RobotState) -> None:
        """``state`` (a :meth:`message`) was broadcast: the team now predicts from it."""
        self.last = state
        self.sent_count += 1
