"""What a robot knows of a robot: :class:`RobotState`, and what stands for a robot gone
silent (:func:`silent_robot`). Free of ROS, imported by every part of the core.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RobotState:
    """What is known of a robot at time ``stamp`` [s]: planar pose [m, rad] in the world
    frame, body velocities [m/s, rad/s] and physical radius [m]. ``obstacle``: a position
    claimed for a suspect robot (coverage_agents.core.neighbours), or where a robot gone
    silent stands (:func:`silent_robot`), kept clear of but no generator of the Voronoi cells
    (no robot covers from there for sure).
    """

    robot_id: int
    x: float
    y: float
    theta: float
    v: float = 0.0
    w: float = 0.0
    radius: float = 0.0
    stamp: float = 0.0
    obstacle: bool = False

    def is_finite(self) -> bool:
        """True when every number is finite."""
        return all(math.isfinite(value) for value in
                   (self.x, self.y, self.theta, self.v, self.w, self.radius, self.stamp))

    def predicted(self, now: float) -> RobotState:
        """The state moved on to ``now`` along its own unicycle arc (constant v, w): what a
        receiver knows of a robot from a state ``now - stamp`` seconds old. Itself when the
        state is not older than ``now``.
        """
        age = now - self.stamp
        if not age > 0.0:
            return self
        heading = self.theta + self.w * age
        if abs(self.w * age) < 1e-9:
            dx = self.v * age * math.cos(self.theta + 0.5 * self.w * age)
            dy = self.v * age * math.sin(self.theta + 0.5 * self.w * age)
        else:
            dx = self.v / self.w * (math.sin(heading) - math.sin(self.theta))
            dy = -self.v / self.w * (math.cos(heading) - math.cos(self.theta))
        return RobotState(self.robot_id, self.x + dx, self.y + dy, heading, self.v, self.w,
                          self.radius, now, self.obstacle)


def silent_robot(last: RobotState, staleness: float, now: float) -> RobotState:
    """What is known at ``now`` of a robot last heard in ``last``, more than ``staleness``
    seconds before: an obstacle (avoided, no generator of the cells), standing, that covers
    its last position and where the team predicted it at the staleness bound (the disk
    through both, its radius grown by half their distance). Its body is still there: an agent
    that died or lost its link stops its robot (the driver's command timeout; in lockstep
    the barrier), and a team that forgot it would drive into it.
    """
    ahead = last.predicted(last.stamp + staleness)
    half = 0.5 * math.hypot(ahead.x - last.x, ahead.y - last.y)
    return RobotState(last.robot_id, 0.5 * (last.x + ahead.x), 0.5 * (last.y + ahead.y),
                      last.theta, 0.0, 0.0, last.radius + half, now, obstacle=True)
