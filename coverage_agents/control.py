"""Controllers of the paper, as pure functions of a robot's state and its cell.

* :func:`kinematic_law`: (18)-(19) with the sign of (18) corrected (DESIGN s5), and with the
  avoidance-modified errors of (28)-(32) when a repulsion gradient is given;
* :func:`heading_rate`: the feed-forward d(theta_d)/dt of Remark 1 by finite differences;
* :func:`repulsion_gradient`: the gradient of V_a (26)-(27), saturated near contact;
* :func:`computed_torque`: the dynamic controller (34)-(42).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from coverage_agents.dynamics import DriveModel
from coverage_agents.geometry import separation_direction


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
                  theta_d_rate: float = 0.0) -> KinematicCommand:
    """Desired [v_d, w_d] steering the robot at (x, y, theta) toward ``target`` (its centroid).

    With X_e = x - C_x + dV_a/dx and Y_e = y - C_y + dV_a/dy ((28)-(29); the gradient is zero
    without avoidance), theta_d = atan2(-Y_e, -X_e), E_theta = wrap(theta - theta_d) and
    rho = |(X_e, Y_e)|, the law is v_d = +k_v rho cos(E_theta) (the sign printed in (18) and
    (31) drives the robot away, see DESIGN s5) and w_d = -k_w E_theta + theta_d_rate
    ((19), (21)). At rho = 0 the robot is where it should be and both are 0.
    """
    xe = x - float(target[0]) + float(gradient[0])
    ye = y - float(target[1]) + float(gradient[1])
    rho = math.hypot(xe, ye)
    if rho == 0.0:
        return KinematicCommand(v=0.0, w=0.0, rho=0.0, e_theta=0.0, theta_d=0.0)
    theta_d = math.atan2(-ye, -xe)
    e_theta = wrap_angle(theta - theta_d)
    return KinematicCommand(v=k_v * rho * math.cos(e_theta), w=-k_w * e_theta + theta_d_rate,
                            rho=rho, e_theta=e_theta, theta_d=theta_d)


def heading_rate(theta_d: float, theta_d_previous: float | None, dt: float) -> float:
    """Finite-difference estimate of d(theta_d)/dt over one control period ((22), (24)-(25)).

    The difference is wrapped, so crossing +-pi gives the short way round; 0 on the first step.
    """
    if theta_d_previous is None:
        return 0.0
    return wrap_angle(theta_d - theta_d_previous) / dt


def repulsion_gradient(position: Sequence[float], others: Sequence[Sequence[float]],
                       radius: float, repulsion_radius: float, gradient_max: float,
                       own_id: int = 0, other_ids: Sequence[int] | None = None
                       ) -> tuple[float, float, int]:
    """Sum over the others of dV_aij/dp_i, and how many are within the repulsion radius R_r.

    V_aij = (min{0, (d^2 - R_r^2) / (d^2 - 4 r^2)})^2 (27) has, for 2r < d < R_r, the gradient
    4 (R_r^2 - 4r^2)(d^2 - R_r^2) / (d^2 - 4r^2)^3 (p_i - p_j); it is 0 for d >= R_r. It grows
    without bound as d -> 2r, so each pair's gradient is saturated to a magnitude of at most
    ``gradient_max`` [m], and the saturated value is kept for d <= 2r (robots in contact are
    still pushed apart: never zero, never a division by zero). Robots at the very same point
    are pushed apart along a direction fixed by their ids.
    """
    px, py = float(position[0]), float(position[1])
    four_r2 = 4.0 * radius * radius
    rr2 = repulsion_radius * repulsion_radius
    gx = gy = 0.0
    count = 0
    ids = list(other_ids) if other_ids is not None else list(range(1, len(others) + 1))
    for k, q in enumerate(others):
        dx, dy = px - float(q[0]), py - float(q[1])
        d2 = dx * dx + dy * dy
        if d2 >= rr2:
            continue
        count += 1
        d = math.sqrt(d2)
        if d2 > four_r2:
            magnitude = 4.0 * (rr2 - four_r2) * (rr2 - d2) / (d2 - four_r2) ** 3 * d
            magnitude = min(magnitude, gradient_max)
        else:
            magnitude = gradient_max
        if d > 0.0:
            ux, uy = dx / d, dy / d
        else:
            ux, uy = separation_direction(own_id, ids[k])
        # dV/dp_i points toward j (the coefficient is negative): the robot descends it, away.
        gx -= magnitude * ux
        gy -= magnitude * uy
    return gx, gy, count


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
