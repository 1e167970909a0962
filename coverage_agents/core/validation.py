"""What a robot's state can be: the bounds every received state is checked against.

Finite is not valid: a state with x = 1e308 is finite, yet no robot is there, and squaring
it overflows. Every state an agent (or the visualization, or the analysis) takes from the
graph passes :func:`state_problem` first; the agent core applies the same check to the
states it is given, so it never works on a value no robot can have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.messages.ros_math import robot_name
from coverage_agents.messages.wire import StateFields

#: Headings are wrapped to (-pi, pi] by every publisher; a little slack for other conventions.
MAX_ABS_HEADING = 4.0 * math.pi
#: A received state is impossible when it puts its robot further from its last accepted state
#: than MOTION_MARGIN times the robot's speed limit over the time between their stamps, plus
#: MOTION_SLACK [m]. The margin covers a torque-driven robot's overshoot of its v_max (at most
#: a few percent here) and the slack round-off and sensing noise; a robot of the run moves a
#: hundredth of the bound between two of its states (s3: v_max 0.2 m/s, 1 cm per tick).
MOTION_MARGIN = 1.5
MOTION_SLACK = 0.05
#: With noisy measurements two states of one robot are its estimates, each off by up to a few
#: standard deviations of the measured position: the slack grows by NOISE_SIGMAS of them, so
#: a correction of an estimate is never taken for a jump (:func:`motion_slack`).
NOISE_SIGMAS = 6.0


def motion_slack(position_noise: float) -> float:
    """The slack [m] of :func:`motion_problem` for a team whose measured positions have the
    standard deviation ``position_noise`` [m] per coordinate (0: exact poses, MOTION_SLACK).
    """
    return MOTION_SLACK + NOISE_SIGMAS * position_noise


@dataclass(frozen=True)
class StateBounds:
    """The box a robot's state lies in: its centre within ``margin`` [m] of the domain's
    bounding box, |v| <= ``max_speed`` [m/s], |w| <= ``max_yaw_rate`` [rad/s],
    0 <= radius <= ``max_radius`` [m] (0: a point robot), |theta| <= MAX_ABS_HEADING [rad].
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    max_speed: float
    max_yaw_rate: float
    max_radius: float

    @staticmethod
    def for_domain(domain: ConvexDomain, max_speed: float,
                   max_yaw_rate: float) -> StateBounds:
        """Bounds for robots working in ``domain``: a centre at most one domain diameter
        outside its bounding box, a radius at most half the diameter.
        """
        xs = [v[0] for v in domain.vertices]
        ys = [v[1] for v in domain.vertices]
        diameter = math.hypot(max(xs) - min(xs), max(ys) - min(ys))
        return StateBounds(x_min=min(xs) - diameter, x_max=max(xs) + diameter,
                           y_min=min(ys) - diameter, y_max=max(ys) + diameter,
                           max_speed=max_speed, max_yaw_rate=max_yaw_rate,
                           max_radius=0.5 * diameter)


def state_problem(bounds: StateBounds, x: float, y: float, theta: float, v: float, w: float,
                  radius: float | None = None) -> str | None:
    """None when the state is one a robot can have, else what is wrong with it (a phrase that
    names the field and its value). ``radius`` None skips the radius (odometry has none).
    Never raises for any float input.
    """
    # The usual case in one expression (every agent checks every state it uses): NaN fails
    # every comparison and the bounds of x, y, theta and radius are finite; a v or w beyond
    # finite bounds fails too. Anything else takes the path below, which names the problem.
    if bounds.x_min <= x <= bounds.x_max and bounds.y_min <= y <= bounds.y_max and \
            -MAX_ABS_HEADING <= theta <= MAX_ABS_HEADING and \
            -bounds.max_speed <= v <= bounds.max_speed and \
            -bounds.max_yaw_rate <= w <= bounds.max_yaw_rate and \
            math.isfinite(v) and math.isfinite(w) and \
            (radius is None or 0.0 <= radius <= bounds.max_radius):
        return None
    named = (('x', x), ('y', y), ('theta', theta), ('v', v), ('w', w)) + \
        ((('radius', radius),) if radius is not None else ())
    for name, value in named:
        if not math.isfinite(value):
            return f'non-finite {name} ({value})'
    if not (bounds.x_min <= x <= bounds.x_max and bounds.y_min <= y <= bounds.y_max):
        return (f'position ({x:.6g}, {y:.6g}) m outside [{bounds.x_min:.3g}, '
                f'{bounds.x_max:.3g}] x [{bounds.y_min:.3g}, {bounds.y_max:.3g}]')
    if abs(theta) > MAX_ABS_HEADING:
        return f'heading theta = {theta:.6g} rad beyond +-{MAX_ABS_HEADING:.3g}'
    if abs(v) > bounds.max_speed:
        return f'speed v = {v:.6g} m/s beyond +-{bounds.max_speed:.3g}'
    if abs(w) > bounds.max_yaw_rate:
        return f'yaw rate w = {w:.6g} rad/s beyond +-{bounds.max_yaw_rate:.3g}'
    if radius is not None and not 0.0 <= radius <= bounds.max_radius:
        return f'radius {radius:.6g} m not in [0, {bounds.max_radius:.3g}]'
    return None


def received_state_problem(msg: StateFields, frame_id: str, bounds: StateBounds,
                           team_max: int | None) -> tuple[str, str] | None:
    """None when a received AgentState is one a team mate can have sent, else (what is
    wrong, the kind of fault) for the receiver's rejection log: a non-finite value, another
    frame than ``frame_id``, a name that is not its id's, a state no robot can have
    (:func:`state_problem`; kind ``absurd``), an id above ``team_max`` (None: any id; kind
    ``unknown``). What depends on the receiver (its own id, its clock) is its own business.
    Never raises.
    """
    robot_id = msg.robot_id
    if not math.isfinite(msg.stamp) or not all(
            math.isfinite(v) for v in (msg.x, msg.y, msg.theta, msg.v, msg.w, msg.radius)):
        return f'agent state of robot {robot_id} with a non-finite value', 'input'
    if msg.frame_id != frame_id:
        return f'agent state of robot {robot_id} in frame {msg.frame_id!r}', 'input'
    if msg.name != robot_name(robot_id):
        return (f'agent state whose name {msg.name!r} does not match its id {robot_id}',
                'input')
    problem = state_problem(bounds, msg.x, msg.y, msg.theta, msg.v, msg.w, msg.radius)
    if problem:
        return f'agent state of robot {robot_id}: {problem}', 'absurd'
    if team_max is not None and robot_id > team_max:
        return (f'agent state of unknown robot {robot_id} (the team is 0..{team_max})',
                'unknown')
    return None


def motion_problem(x0: float, y0: float, t0: float, x1: float, y1: float, t1: float,
                   speed_limit: float, slack: float = MOTION_SLACK) -> str | None:
    """None when a robot at (x0, y0) [m] at t0 [s] can be at (x1, y1) at t1 (either order)
    moving at most ``speed_limit`` [m/s] (MOTION_MARGIN; ``slack`` [m], :func:`motion_slack`),
    else what it would have done (a phrase with the distance, the time and the limit). Never
    raises.
    """
    distance = math.hypot(x1 - x0, y1 - y0)
    dt = abs(t1 - t0)
    if distance <= MOTION_MARGIN * speed_limit * dt + slack:
        return None
    return (f'a move of {distance:.3g} m in {dt:.3g} s, faster than its speed limit '
            f'{speed_limit:.3g} m/s')
