"""What the swarm looks like, free of ROS: the latest accepted state and cell of every robot,
who has gone silent, colours per robot and the outlines that markers and animations draw.

The visualization node (:mod:`coverage_sim.view.visualizer_node`) feeds it what the agents
publish and turns :meth:`SwarmView.frame` into visualization_msgs markers
(:mod:`coverage_sim.view.markers`);
the animation of a run (:mod:`coverage_sim.view.animation`) uses the same colours and outlines.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from coverage_agents.core.density import Density
from coverage_agents.core.state import RobotState, silent_robot
from coverage_agents.core.validation import (
    MOTION_SLACK,
    StateBounds,
    motion_problem,
    state_problem,
)

Point = tuple[float, float]
Colour = tuple[float, float, float]

#: Points of a drawn circle (closed: the first point is repeated at the end).
CIRCLE_POINTS = 24
_GOLDEN = 0.618033988749895


def robot_colour(robot_id: int) -> Colour:
    """A distinct, saturated RGB colour in [0, 1] for a robot id, the same everywhere
    (golden-ratio steps of hue, so neighbouring ids differ strongly).
    """
    hue = (0.05 + robot_id * _GOLDEN) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.9)
    return (r, g, b)


def circle(centre: Point, radius: float, count: int = CIRCLE_POINTS) -> list[Point]:
    """A closed polyline of ``count`` segments on the circle about ``centre``."""
    cx, cy = centre
    return [(cx + radius * math.cos(2 * math.pi * k / count),
             cy + radius * math.sin(2 * math.pi * k / count)) for k in range(count + 1)]


def ellipse(centre: Point, covariance: Sequence[Sequence[float]], scale: float,
            count: int = CIRCLE_POINTS) -> list[Point]:
    """A closed polyline of the ``scale``-sigma ellipse of a 2-D Gaussian with ``covariance``
    (the points q with (q - centre)^T S^-1 (q - centre) = scale^2).
    """
    values, vectors = np.linalg.eigh(np.asarray(covariance, dtype=float))
    axes = vectors * np.sqrt(np.maximum(values, 0.0)) * scale
    cx, cy = centre
    out = []
    for k in range(count + 1):
        a = 2 * math.pi * k / count
        dx, dy = axes @ np.array([math.cos(a), math.sin(a)])
        out.append((cx + float(dx), cy + float(dy)))
    return out


def closed(polygon: Sequence[Point]) -> list[Point]:
    """The polygon's vertices with the first repeated at the end (empty stays empty)."""
    pts = [(float(x), float(y)) for x, y in polygon]
    return pts + pts[:1]


def heading_tip(x: float, y: float, theta: float, length: float) -> Point:
    """The end of a heading arrow of ``length`` from (x, y) along ``theta``."""
    return (x + length * math.cos(theta), y + length * math.sin(theta))


def density_rings(density: Density, scales: Sequence[float] = (1.0, 2.0)
                  ) -> list[tuple[Point, list[list[Point]]]]:
    """Per Gaussian component of the density: its mean and its ``scales``-sigma ellipses."""
    return [(comp.mean, [ellipse(comp.mean, comp.covariance, s) for s in scales])
            for comp in density.components]


@dataclass(frozen=True)
class StateView:
    """An accepted AgentState: pose [m, rad] in the world frame, radius [m], stamp [s],
    body velocities [m/s, rad/s].
    """

    x: float
    y: float
    theta: float
    radius: float
    stamp: float
    v: float = 0.0
    w: float = 0.0


@dataclass(frozen=True)
class CellView:
    """An accepted CoverageStatus: the cell the robot computed, its centroid, its stamp."""

    polygon: tuple[Point, ...]
    centroid: Point
    stamp: float


@dataclass(frozen=True)
class RobotFrame:
    """What to draw of one robot: its state and (once it published one) its cell. A robot
    gone ``silent`` is drawn where it was last heard, with the ``obstacle`` its team keeps
    clear of (:func:`coverage_agents.core.state.silent_robot`), and no cell; ``revived``: the
    first frame of a robot heard again after it was silent.
    """

    robot_id: int
    state: StateView
    cell: CellView | None
    obstacle: StateView | None = None
    revived: bool = False

    @property
    def silent(self) -> bool:
        """The robot has gone silent (it is drawn as its team's obstacle)."""
        return self.obstacle is not None


@dataclass
class SwarmView:
    """The latest accepted state and cell per robot, and which robots have left.

    A state or status is accepted only when an agent would accept it: in ``frame_id``, a
    name matching its id, an id in the team when ``team_size`` > 0, a finite stamp, and
    values a robot can have (:func:`coverage_agents.core.validation.state_problem` with the
    agents' ``bounds``; every cell vertex and the centroid within the bounds' box), a move from
    the robot's last accepted state no faster than ``speed_limit`` [m/s]
    (:func:`~coverage_agents.core.validation.motion_problem`). Anything
    else is counted in ``rejected`` with its reason in ``last_rejection`` and draws nothing.
    A robot is silent when its newest state is ``stale_after`` [s] older than the newest
    state of any robot (the swarm's own time, so a viewer that lags behind the clock, its
    queue of states backing up on a loaded machine, does not take everyone for silent): its
    body still stands in the arena, and its team keeps clear of it, as the agents do with
    the same bound (their ``staleness``).
    """

    frame_id: str
    bounds: StateBounds
    stale_after: float
    team_size: int = 0
    speed_limit: float = math.inf
    motion_slack: float = MOTION_SLACK  # [m] (AgentConfig.motion_slack)
    rejected: int = 0
    last_rejection: str = ''
    newest: float = -math.inf
    states: dict[int, StateView] = field(default_factory=dict)
    cells: dict[int, CellView] = field(default_factory=dict)
    silent: set[int] = field(default_factory=set)

    def reject(self, why: str) -> bool:
        """Count a message that is not drawn (``why``: the reason); False."""
        self.rejected += 1
        self.last_rejection = why
        return False

    def _id_problem(self, robot_id: int, frame_id: str) -> str | None:
        if frame_id != self.frame_id:
            return f'robot {robot_id}: frame {frame_id!r}, not {self.frame_id!r}'
        if self.team_size > 0 and not 0 <= robot_id < self.team_size:
            return f'unknown robot {robot_id} (the team is 0..{self.team_size - 1})'
        return None

    def add_state(self, robot_id: int, name: str, frame_id: str, x: float, y: float,
                  theta: float, v: float, w: float, radius: float, stamp: float) -> bool:
        """Take an AgentState's fields; True when accepted (newer states replace older)."""
        problem = self._id_problem(robot_id, frame_id)
        if problem is not None:
            return self.reject(problem)
        if name != f'robot_{robot_id}':
            return self.reject(f'robot {robot_id}: name {name!r} does not match the id')
        problem = state_problem(self.bounds, x, y, theta, v, w, radius)
        if problem is not None or not math.isfinite(stamp):
            return self.reject(f'robot {robot_id}: {problem or f"non-finite stamp {stamp}"}')
        known = self.states.get(robot_id)
        if known is not None and stamp < known.stamp:
            return self.reject(f'robot {robot_id}: a state older than the one known')
        if known is not None and self.speed_limit < math.inf:
            problem = motion_problem(known.x, known.y, known.stamp, x, y, stamp,
                                     self.speed_limit, self.motion_slack)
            if problem is not None:
                return self.reject(f'robot {robot_id}: {problem}')
        self.states[robot_id] = StateView(x, y, theta, radius, stamp, v, w)
        self.newest = max(self.newest, stamp)
        return True

    def add_status(self, robot_id: int, frame_id: str, polygon: Sequence[Point],
                   centroid: Point, stamp: float) -> bool:
        """Take a CoverageStatus's cell and centroid; True when accepted."""
        problem = self._id_problem(robot_id, frame_id)
        if problem is not None:
            return self.reject(problem)
        if not math.isfinite(stamp):
            return self.reject(f'robot {robot_id}: cell with a non-finite stamp {stamp}')
        for x, y in [*polygon, centroid]:
            problem = state_problem(self.bounds, x, y, 0.0, 0.0, 0.0)
            if problem is not None:
                return self.reject(f'robot {robot_id}: cell or centroid with {problem}')
        known = self.cells.get(robot_id)
        if known is not None and stamp < known.stamp:
            return self.reject(f'robot {robot_id}: a cell older than the one known')
        self.cells[robot_id] = CellView(tuple((float(x), float(y)) for x, y in polygon),
                                        (float(centroid[0]), float(centroid[1])), stamp)
        return True

    def frame(self) -> tuple[list[RobotFrame], list[int]]:
        """(the robots to draw, sorted by id; the ids that went silent since the last call).

        A silent robot is drawn without its cell, where it was last heard and with the
        obstacle its team keeps clear of; it is reported once, and drawn as before when a
        fresh state of it arrives.
        """
        robots = []
        went_silent = []
        for i in sorted(self.states):
            s = self.states[i]
            if self.newest - s.stamp <= self.stale_after:
                revived = i in self.silent
                self.silent.discard(i)
                robots.append(RobotFrame(i, s, self.cells.get(i), revived=revived))
                continue
            if i not in self.silent:
                self.silent.add(i)
                went_silent.append(i)
            kept = silent_robot(RobotState(i, s.x, s.y, s.theta, s.v, s.w, s.radius, s.stamp),
                                self.stale_after, self.newest)
            robots.append(RobotFrame(i, s, None, obstacle=StateView(
                kept.x, kept.y, kept.theta, kept.radius, kept.stamp)))
        return robots, went_silent
