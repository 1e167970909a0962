"""Controllers of the paper, as pure functions of a robot's state and its cell.

* :func:`kinematic_law`: (18)-(19) with the sign of (18) corrected (DESIGN s5), and with the
  avoidance-modified errors of (28)-(32) when a repulsion gradient is given;
* :func:`heading_rate`: the feed-forward d(theta_d)/dt of Remark 1 by finite differences;
* :func:`repulsion`: the gradient and Hessian of V_a (26)-(27), saturated near contact, and
  :func:`wall_repulsion`, the same potential against each domain edge (a robot's mirror image);
* :func:`implicit_repulsion`: the repulsion term of (28)-(29) for a sampled loop, stable in
  the stiff band (an implicit step);
* :func:`velocity_reference`: what (42) tracks over the coming tick;
* :func:`computed_torque`: the dynamic controller (34)-(42).

The sampled-loop corrections (README "Avoidance in a sampled loop") keep the laws of the paper
as the laws: they change how a law is discretized, not what it converges to.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.geometry import ConvexDomain, separation_direction


def wrap_angle(angle: float) -> float:
    """The angle wrapped to (-pi, pi]."""
    r = math.remainder(angle, 2.0 * math.pi)
    return math.pi if r == -math.pi else r


@dataclass(frozen=True)
class KinematicCommand:
    """Output of the kinematic law: desired velocities and the errors they came from."""

    v: float          # desired forward speed v_d [m/s]
    w: float          # desired yaw rate w_d [rad/s]
    rho: float        # |(X_e, Y_e)| [m]
    e_theta: float    # heading error E_theta [rad]
    theta_d: float    # desired heading [rad] (0 when rho = 0)


def kinematic_law(x: float, y: float, theta: float, target: Sequence[float], k_v: float,
                  k_w: float, gradient: Sequence[float] = (0.0, 0.0),
                  theta_d_rate: float = 0.0, reversing: bool = False,
                  heading_radius: float = 0.0) -> KinematicCommand:
    """Desired [v_d, w_d] steering the robot at (x, y, theta) toward ``target`` (its centroid).

    With X_e = x - C_x + dV_a/dx and Y_e = y - C_y + dV_a/dy ((28)-(29); the gradient is zero
    without avoidance), theta_d = atan2(-Y_e, -X_e), E_theta = wrap(theta - theta_d) and
    rho = |(X_e, Y_e)|, the law is v_d = +k_v rho cos(E_theta) (the sign printed in (18) and
    (31) drives the robot away, see DESIGN s5) and w_d = -k_w E_theta + theta_d_rate
    ((19), (21)). At rho = 0 the robot is where it should be and both are 0.

    ``reversing``: since v_d is bidirectional, w_d steers the heading error taken modulo pi
    (wrapped to (-pi/2, pi/2]): a robot with the goal behind it backs up instead of turning
    round, and w_d does not jump by 2 k_w pi when theta_d turns over. ``heading_radius`` > 0:
    for rho below it w_d is scaled by rho / heading_radius, so that the direction to a goal a
    few millimetres away (which turns over as rho -> 0) does not spin the robot. Neither
    changes v_d, dH/dt = -k_v rho^2 cos^2(E_theta) nor the invariant set of Theorem 1.
    """
    xe = x - float(target[0]) + float(gradient[0])
    ye = y - float(target[1]) + float(gradient[1])
    rho = math.hypot(xe, ye)
    if rho == 0.0:
        return KinematicCommand(v=0.0, w=0.0, rho=0.0, e_theta=0.0, theta_d=0.0)
    theta_d = math.atan2(-ye, -xe)
    e_theta = wrap_angle(theta - theta_d)
    steer = half_turn(e_theta) if reversing else e_theta
    w = -k_w * steer
    if heading_radius > 0.0 and rho < heading_radius:
        w *= rho / heading_radius
    return KinematicCommand(v=k_v * rho * math.cos(e_theta), w=w + theta_d_rate,
                            rho=rho, e_theta=e_theta, theta_d=theta_d)


def holds(rho: float, holding: bool, tolerance: float, noise: float = 0.0,
          sigmas: float = 0.0, settle: float | None = None) -> bool:
    """True when a robot with error ``rho`` [m] should stand still: below ``tolerance``, or
    below twice it while already standing (hysteresis, so it does not flicker at the edge).
    A tolerance of 0 never holds (the paper's asymptotic convergence).

    ``noise`` [m]: the standard deviation of what the measurement noise alone makes of rho
    (0: exact measurements), ``settle`` [m] that of a single one of its sources (None:
    ``noise``). An error below ``settle`` is not told from none: the robot stands within
    max(tolerance, settle), and standing resumes only beyond twice that plus ``sigmas``
    times ``noise``, an error the noise does not explain.
    """
    near = max(tolerance, noise if settle is None else settle)
    if not near > 0.0:
        return False
    return rho < (2.0 * near + sigmas * noise if holding else near)


def half_turn(angle: float) -> float:
    """The angle modulo pi, wrapped to (-pi/2, pi/2] (the heading error of a robot that may
    drive either way).
    """
    r = math.remainder(angle, math.pi)
    return math.pi / 2 if r == -math.pi / 2 else r


def heading_rate(theta_d: float, theta_d_previous: float | None, dt: float) -> float:
    """Finite-difference estimate of d(theta_d)/dt over one control period ((22), (24)-(25)).

    The difference is wrapped, so crossing +-pi gives the short way round; 0 on the first step.
    """
    if theta_d_previous is None:
        return 0.0
    return wrap_angle(theta_d - theta_d_previous) / dt


@dataclass(frozen=True)
class Repulsion:
    """Sum of the saturated pair gradients of V_a [m] (2,), its Hessian [1] (2, 2, flat
    xx, xy, yy; saturated pairs contribute none), the number of terms within R_r and V_a.
    """

    gx: float = 0.0
    gy: float = 0.0
    hxx: float = 0.0
    hxy: float = 0.0
    hyy: float = 0.0
    count: int = 0
    value: float = 0.0   # V_a itself; inf for a term in contact (d <= 2r)

    def __add__(self, other: Repulsion) -> Repulsion:
        return Repulsion(self.gx + other.gx, self.gy + other.gy, self.hxx + other.hxx,
                         self.hxy + other.hxy, self.hyy + other.hyy,
                         self.count + other.count, self.value + other.value)

    def curvature(self, ux: float, uy: float) -> float:
        """u^T Hess u along the unit vector (ux, uy)."""
        return self.hxx * ux * ux + 2.0 * self.hxy * ux * uy + self.hyy * uy * uy


#: One term of V_a: (gx, gy, hxx, hxy, hyy, V).
_Term = tuple[float, float, float, float, float, float]


def _term(d2: float, ux: float, uy: float, radius: float, repulsion_radius: float,
          gradient_max: float) -> _Term:
    """One term of V_a at squared distance d2 < R_r^2 (the caller checks) along the unit
    vector u (from the other to this robot): (gx, gy, hxx, hxy, hyy, V) (see
    :func:`repulsion`).
    """
    four_r2 = 4.0 * radius * radius
    rr2 = repulsion_radius * repulsion_radius
    if d2 > four_r2:
        # V = g(s)^2, s = d^2, g = (s - R_r^2) / (s - 4r^2) < 0: grad V = 4 g g' (p_i - p_j)
        # (the paper's formula), Hess V = 4 g g' I + 8 (g'^2 + g g'') (p_i - p_j)(p_i - p_j)^T.
        a = d2 - four_r2
        g = (d2 - rr2) / a
        g1 = (rr2 - four_r2) / (a * a)
        g2 = -2.0 * g1 / a
        d = math.sqrt(d2)
        magnitude = -4.0 * g * g1 * d
        if magnitude <= gradient_max:
            iso = 4.0 * g * g1
            rad = 8.0 * (g1 * g1 + g * g2) * d2
            # dV/dp_i points toward j (4 g g' < 0): the robot descends it, away.
            return (-magnitude * ux, -magnitude * uy, iso + rad * ux * ux, rad * ux * uy,
                    iso + rad * uy * uy, g * g)
        return -gradient_max * ux, -gradient_max * uy, 0.0, 0.0, 0.0, g * g
    return -gradient_max * ux, -gradient_max * uy, 0.0, 0.0, 0.0, math.inf


def _sum(terms: list[_Term]) -> Repulsion:
    """The terms summed in their order, as Repulsion() + Repulsion(*term) + ... adds them (a
    term beyond R_r adds zeros, which change no sum that starts at +0.0: left out).
    """
    gx = gy = hxx = hxy = hyy = value = 0.0
    for t in terms:
        gx += t[0]
        gy += t[1]
        hxx += t[2]
        hxy += t[3]
        hyy += t[4]
        value += t[5]
    return Repulsion(gx, gy, hxx, hxy, hyy, len(terms), value)


def _robot_terms(px: float, py: float, others: Sequence[tuple[float, float]],
                 ids: Sequence[int], own_id: int, radius: float, repulsion_radius: float,
                 gradient_max: float) -> list[_Term]:
    """The terms of the ``others`` (x, y as floats) within R_r of (px, py), in their order."""
    rr2 = repulsion_radius * repulsion_radius
    out = []
    for k, (qx, qy) in enumerate(others):
        dx, dy = px - qx, py - qy
        d2 = dx * dx + dy * dy
        if d2 >= rr2:
            continue
        d = math.sqrt(d2)
        ux, uy = (dx / d, dy / d) if d > 0.0 else separation_direction(own_id, ids[k])
        out.append(_term(d2, ux, uy, radius, repulsion_radius, gradient_max))
    return out


def _wall_terms(position: Sequence[float], domain: ConvexDomain, radius: float,
                repulsion_radius: float, gradient_max: float
                ) -> list[_Term]:
    """The terms of the domain's edges within reach (see :func:`wall_repulsion`)."""
    rr2 = repulsion_radius * repulsion_radius
    out = []
    for e, nx, ny in domain.edge_distances(position):
        d2 = 4.0 * e * e if e > 0.0 else 0.0
        if d2 >= rr2:
            continue
        out.append(_term(d2, nx, ny, radius, repulsion_radius, gradient_max))
    return out


def repulsion(position: Sequence[float], others: Sequence[Sequence[float]],
              radius: float, repulsion_radius: float, gradient_max: float,
              own_id: int = 0, other_ids: Sequence[int] | None = None) -> Repulsion:
    """Sum over the others of dV_aij/dp_i and its Hessian, and how many are within R_r.

    V_aij = (min{0, (d^2 - R_r^2) / (d^2 - 4 r^2)})^2 (27) has, for 2r < d < R_r, the gradient
    4 (R_r^2 - 4r^2)(d^2 - R_r^2) / (d^2 - 4r^2)^3 (p_i - p_j); it is 0 for d >= R_r. It grows
    without bound as d -> 2r, so each pair's gradient is saturated to a magnitude of at most
    ``gradient_max`` [m], and the saturated value is kept for d <= 2r (robots in contact are
    still pushed apart: never zero, never a division by zero). Robots at the very same point
    are pushed apart along a direction fixed by their ids.
    """
    ids = list(other_ids) if other_ids is not None else list(range(1, len(others) + 1))
    xy = [(float(q[0]), float(q[1])) for q in others]
    return _sum(_robot_terms(float(position[0]), float(position[1]), xy, ids, own_id, radius,
                             repulsion_radius, gradient_max))


def repulsion_gradient(position: Sequence[float], others: Sequence[Sequence[float]],
                       radius: float, repulsion_radius: float, gradient_max: float,
                       own_id: int = 0, other_ids: Sequence[int] | None = None
                       ) -> tuple[float, float, int]:
    """(dV_a/dx, dV_a/dy, repulsing count) of :func:`repulsion`."""
    rep = repulsion(position, others, radius, repulsion_radius, gradient_max, own_id,
                    other_ids)
    return rep.gx, rep.gy, rep.count


def wall_repulsion(position: Sequence[float], domain: ConvexDomain, radius: float,
                   repulsion_radius: float, gradient_max: float) -> Repulsion:
    """V_a against the domain's edges: each edge repels like the robot's mirror image in it
    (a fixed robot at distance 2e for a centre at distance e from the edge's line), so that
    contact (2e = 2r) is the body touching the edge and the repulsion starts at e = R_r / 2.
    A centre on or outside an edge's line gets the saturated push along its inward normal.
    """
    return _sum(_wall_terms(position, domain, radius, repulsion_radius, gradient_max))


#: How much farther [m] than a term can reach :func:`implicit_repulsion` still looks at the
#: edges (far above the rounding of distances of a few metres, ~1e-15 m).
REACH_MARGIN = 1e-6
#: The step length [m] beyond twice the explicit step's under which :func:`implicit_repulsion`
#: looks only at the edges near enough to act (any length gives the same result).
REACH_STEP = 0.01

#: Newton steps of the implicit step end below this step length [m] (far below any motion),
#: or below 1e-7 k_v dt (short ticks: the error term it makes is then below 0.1 micrometre).
STEP_TOLERANCE = 1e-8


def _psd_solve(rep: Repulsion, diagonal: float, bx: float, by: float) -> tuple[float, float]:
    """(diagonal I + 2 Hess+)^-1 b, Hess+ the Hessian of ``rep`` with its negative
    eigenvalues clamped at 0 (so the matrix is positive definite for diagonal > 0).
    """
    a, b, c = rep.hxx, rep.hxy, rep.hyy
    mean, half = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    l1, l2 = mean + half, mean - half
    if half > 0.0:
        ux, uy = (a - l2, b) if a >= c else (b, c - l2)
        norm = math.hypot(ux, uy)
        ux, uy = ux / norm, uy / norm
    else:
        ux, uy = 1.0, 0.0
    # components along the eigenvectors u and u_perp = (-uy, ux)
    p1 = (bx * ux + by * uy) / (diagonal + 2.0 * max(l1, 0.0))
    p2 = (-bx * uy + by * ux) / (diagonal + 2.0 * max(l2, 0.0))
    return p1 * ux - p2 * uy, p1 * uy + p2 * ux


def implicit_repulsion(position: Sequence[float], target: Sequence[float],
                       others: Sequence[Sequence[float]], domain: ConvexDomain | None,
                       radius: float, repulsion_radius: float, gradient_max: float,
                       k_v: float, dt: float, own_id: int = 0,
                       other_ids: Sequence[int] | None = None, heading: float | None = None,
                       iterations: int = 20) -> tuple[float, float, int]:
    """The repulsion term of (28)-(29) for a loop sampled every ``dt``: (gx, gy, count).

    The explicit term (:func:`repulsion`, :func:`wall_repulsion` at the current position) is
    stiff: in the band the gradient rises by ~1 m per mm, so the sampled law, which moves the
    robot k_v dt |(X_e, Y_e)| per tick, overshoots the equilibrium by orders of magnitude and
    chatters at the speed bound. Here the repulsion is taken implicitly and the coverage term
    explicitly (an IMEX Euler step of the flow p' = -k_v (X_e, Y_e)): the step delta solves

        delta / (k_v dt) + (p - C) + grad V_a(p + delta) = 0,

    with each pair's share (the neighbour moves too: a pair's distance changes by 2 delta, an
    edge's mirror image likewise), i.e. delta minimizes
    |delta|^2 / (2 k_v dt) + (p - C).delta + V_a(shifted) / 2, found by damped Newton steps.
    The returned term is then -delta / (k_v dt) - (p - C): with it the law steers to where the
    implicit step lands (a robot outside the band sees the band its step would enter). It is
    0 without repulsion, tends to the explicit gradient as dt -> 0 (the continuous-time law
    and Theorem 2 are unchanged) and has the same equilibria. A robot already in contact
    (V_a infinite) gets the explicit, saturated term.

    ``heading`` [rad]: the step is restricted to the line the robot can drive along,
    delta = s (cos heading, sin heading) (see :func:`implicit_speed`).
    """
    px, py = float(position[0]), float(position[1])
    ex, ey = px - float(target[0]), py - float(target[1])
    c = k_v * dt
    xy = [(float(q[0]), float(q[1])) for q in others]
    ids = list(other_ids) if other_ids is not None else list(range(1, len(others) + 1))
    # The search below evaluates the field many times, nearly always (99 % of the
    # evaluations of a noisy s3_bimodal run) at steps shorter than ``reach``; an edge farther
    # than R_r / 2 + reach from p has no term at such a step (REACH_MARGIN is far above the
    # rounding of the distances), so the edges are looked at only when one is that near, or
    # for a longer step: the sums are the same to the bit.
    explicit = c * math.hypot(ex, ey)   # the length of the explicit step
    edge = domain.boundary_distance((px, py)) if domain is not None else math.inf
    reach = 2.0 * explicit + REACH_STEP
    walls_near = edge < 0.5 * repulsion_radius + reach + REACH_MARGIN

    def field(dx: float, dy: float) -> Repulsion:
        # repulsion(p + 2 delta) + wall_repulsion(p + delta), added as those two sums are
        rep = _sum(_robot_terms(px + 2.0 * dx, py + 2.0 * dy, xy, ids, own_id, radius,
                                repulsion_radius, gradient_max))
        if domain is not None and (walls_near or dx * dx + dy * dy > reach * reach):
            walls = _wall_terms((px + dx, py + dy), domain, radius, repulsion_radius,
                                gradient_max)
            if walls:
                rep = rep + _sum(walls)
        return rep

    def objective(dx: float, dy: float, rep: Repulsion) -> float:
        return (dx * dx + dy * dy) / (2.0 * c) + ex * dx + ey * dy + 0.5 * rep.value

    rep0 = field(0.0, 0.0)
    if not math.isfinite(rep0.value):
        return rep0.gx, rep0.gy, rep0.count
    if not others and edge >= 0.5 * repulsion_radius + explicit:
        return 0.0, 0.0, 0   # nothing within reach of this tick's step
    # The explicit step (along the heading, if given): where no term acts, it is the minimizer
    # (V_a >= 0 only adds to the quadratic, whose minimum it is).
    if heading is None:
        dx, dy = -c * ex, -c * ey
    else:
        ux, uy = math.cos(heading), math.sin(heading)
        s0 = -c * (ex * ux + ey * uy)
        dx, dy = s0 * ux, s0 * uy
    if field(dx, dy).count == 0:
        return -dx / c - ex, -dy / c - ey, rep0.count
    dx = dy = 0.0
    rep, phi = rep0, objective(0.0, 0.0, rep0)
    for _ in range(iterations):
        grad_x, grad_y = dx / c + ex + rep.gx, dy / c + ey + rep.gy
        if heading is None:
            sx, sy = _psd_solve(rep, 1.0 / c, -grad_x, -grad_y)
        else:   # Newton along the heading u: -(g.u) / (1 / c + 2 max(0, u^T Hess u)) u
            ux, uy = math.cos(heading), math.sin(heading)
            curvature = 1.0 / c + 2.0 * max(0.0, rep.curvature(ux, uy))
            step = -(grad_x * ux + grad_y * uy) / curvature
            sx, sy = step * ux, step * uy
        slope = grad_x * sx + grad_y * sy
        if slope >= 0.0 or math.hypot(sx, sy) < min(STEP_TOLERANCE, 1e-7 * c):
            break
        t = 1.0
        for _ in range(20):
            trial = field(dx + t * sx, dy + t * sy)
            phi_t = objective(dx + t * sx, dy + t * sy, trial)
            if phi_t <= phi + 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            break
        dx, dy, rep, phi = dx + t * sx, dy + t * sy, trial, phi_t
    return -dx / c - ex, -dy / c - ey, rep0.count


def implicit_speed(position: Sequence[float], theta: float, target: Sequence[float],
                   others: Sequence[Sequence[float]], domain: ConvexDomain | None,
                   radius: float, repulsion_radius: float, gradient_max: float, k_v: float,
                   dt: float, own_id: int = 0, other_ids: Sequence[int] | None = None) -> float:
    """v_d of (31) for a loop sampled every ``dt``: the implicit step of
    :func:`implicit_repulsion` restricted to the robot's heading, divided by dt.

    A unicycle moves along its heading, not along the step the 2-D solution asks for; the
    explicit v_d = k_v rho cos(E_theta) = -k_v (X_e, Y_e).u is the first-order minimizer of the
    step's objective along u, and this is its exact minimizer, so a robot whose heading points
    into a neighbour stops where the pair would balance instead of driving in. It tends to the
    explicit v_d as dt -> 0.
    """
    gx, gy, _ = implicit_repulsion(position, target, others, domain, radius,
                                   repulsion_radius, gradient_max, k_v, dt, own_id, other_ids,
                                   heading=theta)
    ex = float(position[0]) - float(target[0]) + gx
    ey = float(position[1]) - float(target[1]) + gy
    return -k_v * (ex * math.cos(theta) + ey * math.sin(theta))


def velocity_reference(previous: Sequence[float] | None, desired: Sequence[float],
                       measured: Sequence[float], dt: float, ramp: bool = True
                       ) -> tuple[float, float, float, float]:
    """(v_ref, w_ref, dv_ref/dt, dw_ref/dt) for (42) over the coming tick of length ``dt``,
    given the previous and the ``desired`` commands (v_d, w_d) and the ``measured`` (v, w).

    The torque law needs dv_d/dt; a backward difference of the sampled command
    (``ramp=False``: reference = desired, slope = (desired - previous) / dt) is an impulse
    applied one tick late: a command that jumps by D in one tick drives v by D past it. With
    ``ramp`` the reference is the first-order hold of the commands: over the tick it ramps
    from the previous command to ``desired``, and the slope is exact for the signal tracked.
    Without a previous command (a first step, or after a gap) the reference is ``desired``
    with no slope in either way: a feed-forward held past a late next command would keep
    accelerating. On a matched plant v then
    equals the command of the tick before: no overshoot, |v| <= v_max, one tick of delay.
    """
    if previous is None:   # a first step (or after a gap): no feed-forward in either way
        return float(desired[0]), float(desired[1]), 0.0, 0.0
    start = previous
    slope_v = (desired[0] - start[0]) / dt
    slope_w = (desired[1] - start[1]) / dt
    if ramp:
        return float(start[0]), float(start[1]), slope_v, slope_w
    return float(desired[0]), float(desired[1]), slope_v, slope_w


def computed_torque(model: DriveModel, v: float, w: float, v_d: float, w_d: float,
                    dv_d: float, dw_d: float, gain: float) -> tuple[float, float]:
    """Wheel torques (right, left) [N m] of (42): tau = B^-1 (M (dv_d/dt + K e_d) + F(v)).

    ``v, w`` are the measured body velocities, ``v_d, w_d`` the desired ones and
    ``dv_d, dw_d`` their time derivatives; ``gain`` is K (K = k I_2). On a plant equal to
    ``model`` the velocity error e_d = v_d - v then obeys de_d/dt = -K e_d (44).
    """
    fv, fw = model.friction(v, w)
    force = model.mass * (dv_d + gain * (v_d - v)) + fv
    torque = model.inertia * (dw_d + gain * (w_d - w)) + fw
    return model.torques(force, torque)


def clamp(value: float, limit: float) -> float:
    """``value`` limited to [-limit, limit]; a limit <= 0 or infinite means no limit."""
    if limit <= 0.0 or math.isinf(limit):
        return value
    return max(-limit, min(limit, value))
