"""The barrier-certificate avoidance mode: a decentralized safety filter on the forward speed.

Beyond the paper (its avoidance is the potential (26)-(32)), in the spirit of the Robotarium's
barrier certificates. Each robot i keeps, for every neighbour j within its detection range,

    h_ij = |p_i - p_j|^2 - D^2 >= 0,   D = 2r + margin,

and for every domain edge k (inward unit normal n_k, distance e_k of the centre to the line)

    h_k = e_k - (r + margin) >= 0.

For the unicycle p' = v (cos theta, sin theta), theta' = w, these depend on the positions
only, so dh/dt is linear in the forward speeds and free of w: the constraint has relative
degree one in v. Robot i asks of its own speed half of the pair's condition
dh_ij/dt >= -gamma h_ij (the neighbour asks the other half of itself, the responsibility is
shared), and of each edge the whole condition:

    2 (p_i - p_j) . u_i v_i >= -gamma h_ij / 2,     n_k . u_i v_i >= -gamma h_k,

u_i the heading. Minimally changing the desired (v_d, w_d) of the coverage law, i.e. the
QP  min (v - v_d)^2 + (w - w_d)^2  subject to these, keeps w = w_d and is solved in closed form:
the constraints on the scalar v are an interval, and v is v_d clamped to it. In the safe set
every constraint admits v = 0, so the interval holds 0 and is never empty; if a state is
already unsafe (h < 0) and the constraints conflict, v is the middle of the conflict
(the least worst violation). Nothing here imports rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from coverage_agents.geometry import ConvexDomain

#: |a| below which a constraint a v >= b does not involve the speed (round-off of a cosine).
PARALLEL = 1e-9


@dataclass(frozen=True)
class BarrierResult:
    """The filtered speed, the interval the constraints allow, how many were active (bounding
    the desired speed) and the smallest barrier value h (pairs [m^2] scaled to metres as
    h / (2 D), edges [m]) for the diagnostics.
    """

    v: float
    lower: float
    upper: float
    active: int
    constraints: int
    min_barrier: float


def speed_constraints(position: Sequence[float], theta: float,
                      neighbours: Sequence[Sequence[float]], domain: ConvexDomain | None,
                      radius: float, margin: float, gain: float
                      ) -> list[tuple[float, float, float]]:
    """The constraints a v >= b on this robot's speed, as (a, b, h_in_metres).

    One per neighbour position in ``neighbours`` (the caller passes those within detection
    range) and one per edge of ``domain`` (None: no edges).
    """
    px, py = float(position[0]), float(position[1])
    ux, uy = math.cos(theta), math.sin(theta)
    out = []
    safe = 2.0 * radius + margin
    for q in neighbours:
        dx, dy = px - float(q[0]), py - float(q[1])
        h = dx * dx + dy * dy - safe * safe
        out.append((2.0 * (dx * ux + dy * uy), -0.5 * gain * h, h / (2.0 * safe)))
    if domain is not None:
        for e, nx, ny in domain.edge_distances((px, py)):
            h = e - (radius + margin)
            out.append((nx * ux + ny * uy, -gain * h, h))
    return out


def filter_speed(v_desired: float, constraints: Sequence[tuple[float, float, float]],
                 v_max: float = 0.0) -> BarrierResult:
    """The speed nearest ``v_desired`` (first limited to |v| <= ``v_max`` when > 0) with
    a v >= b for every constraint (a, b, h). A constraint with a = 0 and b > 0 can not be met
    by v and is left out (only turning helps it); so is one with |a| <= PARALLEL (a heading
    perpendicular to the constraint up to round-off). Conflicting constraints give the middle of
    the conflict, still limited to |v| <= v_max. Never raises on finite input.
    """
    lower, upper = -math.inf, math.inf
    for a, b, _ in constraints:
        if a > PARALLEL:
            lower = max(lower, b / a)
        elif a < -PARALLEL:
            upper = min(upper, b / a)
    v = v_desired
    if v_max > 0.0:
        v = max(-v_max, min(v_max, v))
    if lower <= upper:
        v = max(lower, min(upper, v))
    else:
        v = 0.5 * (lower + upper)
    if v_max > 0.0:
        v = max(-v_max, min(v_max, v))
    active = sum(1 for a, b, _ in constraints if abs(a) > PARALLEL and a * v_desired < b)
    h_min = min((h for _, _, h in constraints), default=math.inf)
    return BarrierResult(v=v, lower=lower, upper=upper, active=active,
                         constraints=len(constraints), min_barrier=h_min)
