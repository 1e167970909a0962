"""What a robot's state can be: the bounds every received state is checked against.

Finite is not valid: a state with x = 1e308 is finite, yet no robot is there, and squaring
it overflows. Every state an agent (or the visualization, or the analysis) takes from the
graph passes :func:`state_problem` first; the agent core applies the same check to the
states it is given, so it never works on a value no robot can have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from coverage_agents.geometry import ConvexDomain

#: Headings are wrapped to (-pi, pi] by every publisher; a little slack for other conventions.
MAX_ABS_HEADING = 4.0 * math.pi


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
