"""The avoidance stage of a control step: one object per mode, chosen once from the config.

A control step is a pipeline (:class:`~coverage_agents.core.agent_core.AgentCore`):
measurements -> cell -> goal -> law -> safety filter -> command. Avoidance acts at two of its
stages, and each mode is one :class:`Avoidance` with the same two methods:

* :meth:`Avoidance.steer`, before the law: what the kinematic law steers by. The paper's
  potential (:class:`Potential`) gives the repulsion that enters the errors (28)-(29) and, with
  the implicit step, the speed of (31); the barrier mode (:class:`Barrier`) moves the goal to
  where its constraints let the robot go;
* :meth:`Avoidance.filter`, after the law and its limits: the barrier mode filters the desired
  forward speed (:mod:`coverage_agents.core.barrier`); the others pass it through.

:class:`Avoidance` itself is the mode ``none`` (the paper's scenarios 1 and 2). Every mode sees
only the neighbours within the detection radius R_d. A new mode is a subclass registered in
:data:`MODES`.

Both stages take the ``spread`` of the step [m]: the standard deviation of each position it
uses, own or a neighbour's, when they are estimates of noisy measurements (0: exact). The
bodies, not only the estimates, must not touch, so each mode keeps its distances larger by
``safety_sigmas`` standard deviations of what it measures (:func:`margins`), as the
probabilistic barrier certificates of Luo, Sun and Kapoor (NeurIPS 2020) tighten a chance
constraint on a Gaussian relative position into a deterministic one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from coverage_agents.core.barrier import (
    BarrierResult,
    filter_speed,
    safe_velocity,
    speed_constraints,
    velocity_constraints,
)
from coverage_agents.core.config import AgentConfig
from coverage_agents.core.control import (
    implicit_repulsion,
    implicit_speed,
    repulsion,
    wall_repulsion,
)
from coverage_agents.core.geometry import Point


@dataclass(frozen=True)
class Steering:
    """What the kinematic law steers by: the ``goal`` (the centroid, or where the barrier
    constraints let the robot go), the repulsion term ``gradient`` of (28)-(29) [m], the
    forward speed [m/s] that replaces k_v rho cos(E_theta) (None: the law's own) and how many
    avoidance terms act.
    """

    goal: Point
    gradient: tuple[float, float] = (0.0, 0.0)
    speed: float | None = None
    active: int = 0
    #: How much the law's error moves per metre the positions move (1: as the positions;
    #: the potential's implicit step divides a step by k_v dt), by all its terms and by one.
    noise_gain: float = 1.0
    term_gain: float = 1.0


class Avoidance:
    """No avoidance: the law steers to the target and its speed passes unfiltered. The base
    of every mode, and the interface a control step uses.
    """

    #: The name of the mode in the configuration (``avoidance``).
    name = 'none'

    def __init__(self, config: AgentConfig) -> None:
        self.config = config
        self._last: tuple[tuple[object, ...], Steering] | None = None

    def steer(self, position: Point, theta: float, own_id: int, target: Point,
              others: Sequence[Point], other_ids: Sequence[int],
              spread: float = 0.0) -> Steering:
        """What the law steers by, for the robot at ``position`` with heading ``theta`` [rad]
        whose cell's target is ``target``, with the neighbours at ``others`` (ids
        ``other_ids``); ``spread`` [m] see the module docstring. A function of its arguments
        (``spread`` among them: it grows the margins): the steering of a step whose arguments
        equal the last step's is the last one's (a settled swarm's steps are, tick after tick,
        and the potential's implicit step is the dearest part of them).
        """
        key = (position, theta, own_id, target, tuple(others), tuple(other_ids), spread)
        last = self._last
        if last is not None and last[0] == key:
            return last[1]
        steering = self._steer(position, theta, own_id, target, others, other_ids, spread)
        self._last = (key, steering)
        return steering

    def _steer(self, position: Point, theta: float, own_id: int, target: Point,
               others: Sequence[Point], other_ids: Sequence[int],
               spread: float = 0.0) -> Steering:
        """:meth:`steer`, computed."""
        return Steering(goal=target)

    def filter(self, position: Point, theta: float, v_desired: float,
               others: Sequence[Point], steering: Steering,
               spread: float = 0.0, w_desired: float = 0.0) -> tuple[float, int]:
        """The forward speed [m/s] to command instead of ``v_desired`` (the law's, limited,
        with the yaw rate ``w_desired`` [rad/s] beside it), and how many avoidance terms
        acted in the step (``steering`` is this step's :meth:`steer`).
        """
        return v_desired, steering.active


class Potential(Avoidance):
    """The paper's repulsive potential (26)-(32), with the domain edges as obstacles."""

    name = 'potential'

    def _steer(self, position: Point, theta: float, own_id: int, target: Point,
               others: Sequence[Point], other_ids: Sequence[int],
               spread: float = 0.0) -> Steering:
        c = self.config
        gx, gy, count, speed = potential(position, theta, target, others, own_id, other_ids,
                                         c, margins(c, spread)[0])
        # With its terms acting, the implicit step's error is where the step lands (a pair's
        # balance, which moves by half their distance's error) over k_v dt, for each term.
        term = 1.0 / (2.0 * c.k_v * c.period) \
            if count and c.avoidance_step == 'implicit' else 1.0
        return Steering(goal=target, gradient=(gx, gy), speed=speed, active=count,
                        noise_gain=max(1.0, term * count), term_gain=max(1.0, term))

    def filter(self, position: Point, theta: float, v_desired: float,
               others: Sequence[Point], steering: Steering,
               spread: float = 0.0, w_desired: float = 0.0) -> tuple[float, int]:
        """No speed toward a neighbour the potential finds in contact: closer than twice
        its grown radius (:func:`grown_radius`; the bodies themselves without uncertainty).
        There V_a is infinite and its term saturated, so the law's speed along the heading
        saturates too, whatever the angle between the heading and the way out, and a robot
        turning fast while it drives (reversing at 0.2 m/s and 8.6 rad/s in a run seen) went
        into the neighbour it should leave. The heading at the tick's start and at its end
        are checked (the motion of the tick lies between them, a turn of less than a half
        turn); the robot turns in place until its way leads out.
        """
        if v_desired == 0.0 or not others:
            return v_desired, steering.active
        c = self.config
        contact = 2.0 * grown_radius(c, margins(c, spread)[0])
        px, py = float(position[0]), float(position[1])
        sign = 1.0 if v_desired > 0.0 else -1.0
        near = [(float(q[0]) - px, float(q[1]) - py) for q in others]
        near = [(dx, dy) for dx, dy in near if dx * dx + dy * dy <= contact * contact]
        for heading in (theta, theta + w_desired * c.period):
            ux, uy = sign * math.cos(heading), sign * math.sin(heading)
            if any(dx * ux + dy * uy > 0.0 for dx, dy in near):
                return 0.0, steering.active
        return v_desired, steering.active


class Barrier(Avoidance):
    """The barrier-certificate safety filter on the forward speed, beyond the paper."""

    name = 'barrier'

    def _steer(self, position: Point, theta: float, own_id: int, target: Point,
               others: Sequence[Point], other_ids: Sequence[int],
               spread: float = 0.0) -> Steering:
        return Steering(goal=barrier_goal(position, target, others, self.config,
                                          margins(self.config, spread)))

    def filter(self, position: Point, theta: float, v_desired: float,
               others: Sequence[Point], steering: Steering,
               spread: float = 0.0, w_desired: float = 0.0) -> tuple[float, int]:
        safe = barrier(position, theta, others, v_desired, self.config,
                       margins(self.config, spread))
        return safe.v, safe.active


#: The avoidance modes by their configuration name.
MODES: dict[str, type[Avoidance]] = {mode.name: mode for mode in (Avoidance, Potential, Barrier)}


def avoidance_for(config: AgentConfig) -> Avoidance:
    """The avoidance stage ``config.avoidance`` names (the config validated the name)."""
    return MODES[config.avoidance](config)


def margins(config: AgentConfig, spread: float) -> tuple[float, float]:
    """How much farther [m] than without uncertainty a robot keeps (pair, edge): a pair's
    relative position has the standard deviation sqrt(2) ``spread`` (two estimates, the
    neighbour's as uncertain as one's own), an edge is exact, so ``safety_sigmas`` times
    those; and with event-triggered broadcasts a neighbour's predicted state may be as far
    as its drift threshold from its own estimate (``broadcast.position``; a team broadcasts
    by one policy), which the pair's margin adds. (0, 0) for exact positions sent every tick.
    """
    drift = config.broadcast.position
    if not spread > 0.0:
        return (drift, 0.0) if drift > 0.0 else (0.0, 0.0)
    z = config.safety_sigmas
    return z * math.sqrt(2.0) * spread + drift, z * spread


def detected(position: Sequence[float], others: Sequence[Sequence[float]],
             config: AgentConfig) -> list[int]:
    """Indices of the ``others`` within the detection radius R_d of ``position``."""
    px, py = float(position[0]), float(position[1])
    return [k for k, q in enumerate(others)
            if math.hypot(float(q[0]) - px, float(q[1]) - py) <= config.detection_radius]


def grown_radius(config: AgentConfig, margin: float) -> float:
    """The radius [m] V_a takes a robot to have with the pair margin ``margin`` [m]: grown by
    half of it (the contact distance 2r by all of it), by at most a quarter of the band
    R_r - 2r, so that the band stays as wide as it can.
    """
    if not margin > 0.0:
        return config.radius
    return config.radius + min(0.5 * margin,
                               0.25 * (config.repulsion_radius - 2.0 * config.radius))


def potential(position: Sequence[float], theta: float, target: Sequence[float],
              others: Sequence[Sequence[float]], own_id: int, other_ids: Sequence[int],
              config: AgentConfig, margin: float = 0.0) -> tuple[float, float, int, float | None]:
    """The repulsion term (gx, gy) of (28)-(29) from V_a of the detected neighbours (26)-(27)
    and of the domain edges, how many terms act, and the speed v_d that replaces
    k_v rho cos(E_theta) (None: the law's own). Explicit (as printed) or implicit
    (:func:`~coverage_agents.core.control.implicit_repulsion` for the heading,
    :func:`~coverage_agents.core.control.implicit_speed` for v_d), as ``avoidance_step`` says.

    ``margin`` [m]: the contact distance 2r of V_a grows by it (the radius by half of it, at
    most a quarter of the band R_r - 2r): V_a then repels from where the estimated positions
    may put the bodies in contact, with its band as wide as it can stay.
    """
    near = detected(position, others, config)
    xy = [others[k] for k in near]
    ids = [other_ids[k] for k in near]
    c = config
    radius = grown_radius(c, margin)
    if c.avoidance_step == 'implicit':
        gx, gy, count = implicit_repulsion(position, target, xy, c.domain, radius,
                                           c.repulsion_radius, c.repulsion_gradient_max,
                                           c.k_v, c.period, own_id, ids)
        speed = implicit_speed(position, theta, target, xy, c.domain, radius,
                               c.repulsion_radius, c.repulsion_gradient_max, c.k_v, c.period,
                               own_id, ids) if count else None
        return gx, gy, count, speed
    rep = repulsion(position, xy, radius, c.repulsion_radius, c.repulsion_gradient_max,
                    own_id, ids)
    rep = rep + wall_repulsion(position, c.domain, radius, c.repulsion_radius,
                               c.repulsion_gradient_max)
    return rep.gx, rep.gy, rep.count, None


def barrier(position: Sequence[float], theta: float, others: Sequence[Sequence[float]],
            v_desired: float, config: AgentConfig,
            extra: tuple[float, float] = (0.0, 0.0)) -> BarrierResult:
    """The desired speed filtered by the barrier constraints of the detected neighbours and
    of the domain edges (|v| <= v_max kept); ``extra`` [m]: the (pair, edge) margins for
    uncertain positions (:func:`margins`), added to ``barrier_margin``.
    """
    near = detected(position, others, config)
    pair, edge = _barrier_margins(config, extra)
    constraints = speed_constraints(position, theta, [others[k] for k in near], config.domain,
                                    config.radius, pair, config.barrier_gain, edge)
    return filter_speed(v_desired, constraints, config.v_max,
                        edges=len(config.domain.vertices))


def _barrier_margins(config: AgentConfig, extra: tuple[float, float]
                     ) -> tuple[float, float]:
    """The barrier's kept distance beyond contact [m], for pairs and for edges."""
    if extra == (0.0, 0.0):
        return config.barrier_margin, config.barrier_margin
    return config.barrier_margin + extra[0], config.barrier_margin + extra[1]


def barrier_goal(position: Sequence[float], target: Sequence[float],
                 others: Sequence[Sequence[float]], config: AgentConfig,
                 extra: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    """Where the coverage law should steer in the barrier mode: p + u / k_v, u the planar
    velocity nearest the coverage law's -k_v (p - C) that the barrier constraints allow
    (:func:`~coverage_agents.core.barrier.safe_velocity`). A robot whose centroid lies behind a
    neighbour then turns to slide past it instead of pushing against the filter forever.
    """
    near = detected(position, others, config)
    pair, edge = _barrier_margins(config, extra)
    cons = velocity_constraints(position, [others[k] for k in near], config.domain,
                                config.radius, pair, config.barrier_gain, edge)
    px, py = float(position[0]), float(position[1])
    ux, uy = safe_velocity(-config.k_v * (px - float(target[0])),
                           -config.k_v * (py - float(target[1])), cons)
    return px + ux / config.k_v, py + uy / config.k_v
