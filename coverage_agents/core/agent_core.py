"""One robot's control step, free of ROS, as the pipeline it is:

measurements -> cell -> goal -> law -> safety filter -> command

* measurements: the own state (:meth:`AgentCore.observe` takes what the robot measures of
  itself, :meth:`AgentCore.own_state` gives its state at the step time: the measurement as it
  came, or with noisy sensors the estimate of :mod:`coverage_agents.core.estimation` and how
  uncertain it is) and the neighbour states a robot may use (:func:`admissible`: checked, not
  stale, predicted to the step time; within range);
* cell: its Voronoi cell and the cell's integrals (:mod:`coverage_agents.core.integration`)
  under the density in force at the step (:attr:`AgentCore.densities`);
* goal: the centroid, or the nearest domain point for an empty cell; with
  ``density_feedforward`` and a moving density, ahead by the density's motion; with
  ``centroid_feedforward``, ahead by the whole motion of the centroid;
* law: the kinematic law (18)-(19) with what the avoidance mode steers by
  (:meth:`~coverage_agents.core.avoidance.Avoidance.steer`), the goal tolerance and limits;
* safety filter: the avoidance mode's filter of the forward speed
  (:meth:`~coverage_agents.core.avoidance.Avoidance.filter`);
* command: the computed torques (42), or the desired velocities for a velocity-commanded
  robot.

The agent node, the container and the reference simulation all call :meth:`AgentCore.step`
(or :func:`step_together`), so what runs on the ROS graph is exactly what the oracle runs.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

from coverage_agents.core.avoidance import Steering, avoidance_for
from coverage_agents.core.config import AgentConfig
from coverage_agents.core.control import (
    KinematicCommand,
    clamp,
    computed_torque,
    heading_rate,
    holds,
    kinematic_law,
    velocity_reference,
    wrap_angle,
)
from coverage_agents.core.density import Density
from coverage_agents.core.density_schedule import DensitySchedule, DensityUpdate, still
from coverage_agents.core.estimation import Estimator, Measurement
from coverage_agents.core.geometry import Cell, Point, Polygon, voronoi_cell
from coverage_agents.core.integration import CellMoments, cell_moments, cells_moments
from coverage_agents.core.state import RobotState, silent_robot
from coverage_agents.core.validation import StateBounds, state_problem

#: A step longer than this many control periods after the previous one does not
#: difference the commands across the gap (the finite-difference memory is reset).
MAX_GAP_PERIODS = 3.0
#: [m] centroid_feedforward: under a still density, a robot this close to its centroid gets
#: no feed-forward: the paper's law finishes the approach and the robot settles as under it
#: (with no second cell to integrate per step).
FEEDFORWARD_MIN_ERROR = 0.01
#: The ramp of the velocity reference starts afresh (as on a first step) when the measured
#: (v [m/s], w [rad/s]) is further than this from where the previous ramp ended: the robot
#: did not follow it (its driver stopped it, a late command was held for two ticks, a
#: wheel slipped). On a matched plant the two agree to round-off, so lockstep is unchanged.
TRACKING_LOST = (0.05, 0.5)
#: [s] With an estimate, a robot standing still judges its error by its mean over the last
#: this long (its ticks while standing, at most this many periods' worth): the noise of one
#: estimate averages out, an error that lasts does not, and a new one counts in full within
#: this time (an exponential average crept toward an error just beyond the resumption band
#: for seconds).
HOLD_AVERAGING = 1.0
#: With an estimate, a robot standing still keeps the pose it stopped at while its estimate
#: stays within this many standard deviations of it.
HOLD_POSE_SIGMAS = 2.0
#: With an estimate and avoidance, a robot standing still takes its pose as no more certain
#: than when it stopped (for its margins, its hold band and the pose it keeps), or than after
#: this many measurements when it stopped on a younger filter (about as certain as a driving
#: robot's): the filter of a robot at rest grows ever more certain (about 1 / sqrt(t)), and
#: margins and bands that shrink with it move its goal and its team mates' (the barrier's
#: goals and the potential's balance points, by more than the margin) until one drives again.
MATURE_MEASUREMENTS = 20
#: [s] With an estimate, a robot standing still damps the velocity it estimates, where that is
#: within its noise, with this time constant: the plant has no friction to end a drift the
#: estimate cannot tell from noise, and a slow damping feeds the wheels little of the noise.
HOLD_DAMPING = 1.0
#: [s] With an estimate, a robot standing still also steers back to the pose it keeps
#: (HOLD_POSE_SIGMAS), along its heading and in heading, with this time constant: damping
#: alone lets the velocity the estimate cannot tell from noise integrate into a drift (up to
#: 1 cm in 10 s in s3_gaussian, seed 36, with the issue's target noise), which moves the
#: potential's balance points of its team mates until one of them drives again late.
HOLD_POSE_SPRING = 2.0
#: With an estimate and avoidance, a robot drives only once its filter has taken this many
#: measurements: the first ones leave it about as uncertain as a single measurement, and
#: random starts put pairs millimetres from contact.
START_MEASUREMENTS = 10


@dataclass(frozen=True)
class StepResult:
    """Everything one control step decided and the quantities it came from."""

    tau_right: float
    tau_left: float
    cell: Cell
    moments: CellMoments
    target: Point              # the centroid (or the nearest domain point if the cell is empty)
    position_error: float      # |p_i - target| [m]
    command: KinematicCommand  # desired velocities after saturation
    neighbour_count: int
    repulsing: int
    compute_time: float        # [s] wall clock
    braking: str = ''          # why the step brakes instead of covering ('' when it covers)


@dataclass(frozen=True)
class Spread:
    """How uncertain the state a step starts from is: standard deviations of a position
    (the robot's own, and by the symmetry of a team with the same sensors each neighbour's)
    [m], of the forward speed [m/s] and of the yaw rate [rad/s]. All 0 when the measurements
    are taken as they come.
    """

    position: float = 0.0
    speed: float = 0.0
    yaw_rate: float = 0.0


CERTAIN = Spread()


def _within_noise(velocity: float, sigma: float, sigmas: float) -> bool:
    """Whether an estimated ``velocity`` is within ``sigmas`` standard deviations ``sigma`` of
    its noise (``hold_sigmas``: what a robot standing on an estimate does not brake).
    """
    return abs(velocity) <= sigmas * sigma


#: Share of the speed limit below which the spread of the speeds a robot may have (the
#: outcomes of its unconfirmed commands) is left to the law
#: (:meth:`AgentCore._within_speed_limit`).
SPEED_RANGE_TOLERANCE = 0.05
#: With an estimate, a robot's forward speed is bounded within its speed limit (and the share
#: above) this many standard deviations of its estimated speed away
#: (:meth:`AgentCore._within_speed_limit`).
SPEED_SIGMAS = 2.0
#: The noise [m, rad, m/s, rad/s] with which exact, late measurements are carried over the
#: latency (AgentCore._carrier): weighed as exact, within round-off.
EXACT_FLOOR = (1e-6, 1e-6, 1e-6, 1e-6)


def _standing_force(velocity: float, sigma: float, sigmas: float, dt: float, inertia: float,
                    friction: float, damping: float, reference: float = 0.0) -> float:
    """The force [N] (torque [N m]) on one axis of a robot standing on an estimate, whose
    ``inertia`` is a mass [kg] (a moment of inertia [kg m^2]) and ``friction`` its viscous
    coefficient: a ``velocity`` beyond ``sigmas`` standard deviations ``sigma`` is stopped
    within the tick ``dt``; one within them decays toward ``reference`` with the time
    constant ``damping`` [s], friction included (none is added where friction alone is
    faster).
    """
    if not _within_noise(velocity, sigma, sigmas):
        return -inertia * velocity / dt + friction * velocity
    return (reference - velocity) * max(0.0, inertia / damping - friction)


def averaged_ticks(config: AgentConfig) -> int:
    """How many of its latest errors a robot standing averages: HOLD_AVERAGING of periods,
    at least one.
    """
    return max(1, round(HOLD_AVERAGING / config.period))


def _moved(state: RobotState, seconds: float) -> RobotState:
    """``state`` moved on from where it is for ``seconds`` along its arc (its v and w)."""
    if state.v == 0.0 and state.w == 0.0:
        return state
    return replace(state, stamp=0.0).predicted(seconds)


class AgentCore:
    """The decentralized controller of one robot, with the little memory it needs
    (the previous desired velocities and heading, for the finite differences).
    """

    def __init__(self, config: AgentConfig) -> None:
        self.config = config
        self.avoidance = avoidance_for(config)   # the mode's stage, chosen once
        # What the robot knows of itself: its newest measurement as it came, or with noisy
        # sensors (or a pose without velocities) the estimate of a filter.
        sensors = config.sensors
        velocity = config.command_interface == 'velocity'
        self.estimator = None if sensors.trusted else Estimator(sensors, config.model, velocity)
        # Exact but late measurements are taken as they come and carried over the latency
        # through the commands sent since (a filter that weighs them as exact): moved on with
        # their own velocities, the torque computed on them repeated the last tick's
        # acceleration, and with a latency of one tick s3_bimodal never settled (0.50 m/s,
        # mean |w| 3.8 rad/s over the last half) and s3_bimodal_barrier's bodies touched.
        self._carrier = Estimator(replace(sensors, position=EXACT_FLOOR[0],
                                          heading=EXACT_FLOOR[1], velocity=EXACT_FLOOR[2],
                                          yaw_rate=EXACT_FLOOR[3]), config.model, velocity) \
            if sensors.trusted and sensors.latency > 0.0 else None
        self._measured: Measurement | None = None
        self.spread = CERTAIN   # of the state of the coming step (own_state)
        self._previous: tuple[float, float, float] | None = None  # v_d, w_d, theta_d
        self._holding = False   # standing within the goal tolerance
        # with an estimate: the law's error vectors of the last HOLD_AVERAGING standing
        self._held_errors: deque[tuple[float, float]] = deque(maxlen=averaged_ticks(config))
        self._held_noise = 0.0          # and the most noise seen in it since standing
        self._held_pose: tuple[float, float, float] | None = None   # the pose standing at
        self._estimated_pose: tuple[float, float, float] | None = None   # and its estimate
        self._stood_sigmas: tuple[float, float] | None = None   # position, heading at the stop
        self._driven = False   # a torque (a velocity) other than zero sent since the start
        # The densities: the parameters' one, and those received (add() them to it); the
        # update in force at a step and its time (set by step_together before the cell).
        self.densities = DensitySchedule(still(config.density, frame_id=config.frame_id))
        self._update: DensityUpdate = self.densities.current
        self._time = 0.0
        # The last cell integrated and its integrals: a swarm at rest has the same cells tick
        # after tick (positions that stop changing are bit-identical), and the integrals are
        # most of a step (a pure function of the cell under a density and this core's method).
        self._last_cell: tuple[Polygon, Point, Density, CellMoments] | None = None

    @property
    def density_update(self) -> DensityUpdate:
        """The density update of the current (or last) step."""
        return self._update

    @property
    def density(self) -> Density:
        """The density of the current (or last) step."""
        return self._update.at(self._time)

    def use_density_at(self, now: float) -> Density:
        """Take the density in force at the step at time ``now`` [s]
        (:meth:`DensitySchedule.in_force`) for this step, and return it.
        """
        self._update = self.densities.in_force(now)
        self._time = now
        return self.density

    def known_moments(self, cell: Cell, density: Density) -> CellMoments | None:
        """The integrals of ``cell`` under ``density`` if they are the last ones this core
        computed, else None (a density that changed invalidates them).
        """
        last = self._last_cell
        if last is not None and last[1] == cell.generator and last[0] == cell.polygon and \
                last[2] is density:
            return last[3]
        return None

    def remember_moments(self, cell: Cell, density: Density, moments: CellMoments) -> None:
        """Keep ``moments``, the integrals of ``cell`` under ``density``, for
        :meth:`known_moments`.
        """
        self._last_cell = (cell.polygon, cell.generator, density, moments)

    def reset(self) -> None:
        """Forget the finite-difference memory (after a restart or a long gap)."""
        self._previous = None
        self._holding = False
        self._held_pose = None
        self._stood_sigmas = None

    def observe(self, measurement: Measurement) -> str:
        """Take a measurement of this robot; '' when it was taken, else why not (the caller
        counts it): a state no robot can have, or older than the newest one taken. A
        measurement without a pose (a dropout) is nothing new: '' too.
        """
        if measurement.pose is None:
            return ''
        x, y, theta = measurement.pose
        v, w = measurement.twist if measurement.twist is not None else (0.0, 0.0)
        problem = state_problem(self.config.bounds, x, y, theta, v, w)
        if problem:
            return problem
        newest = self._measured.stamp if self._measured is not None else -math.inf
        if self.estimator is not None:
            newest = self.estimator.time
        if not measurement.stamp >= newest:
            return (f'a measurement older than the newest one ({measurement.stamp:.3f} s < '
                    f'{newest:.3f} s)')
        if self.estimator is not None:
            self.estimator.observe(measurement)
        else:
            self._measured = measurement
            if self._carrier is not None:
                self._carrier.observe(measurement)
        return ''

    def own_state(self, now: float) -> RobotState | None:
        """The robot's own state at the step time ``now`` [s] (stamped ``now``), or None before
        its first measurement; sets :attr:`spread` for the step.

        Taken as it comes: the newest measurement, moved on along its arc when it is older
        (a dropout); a late one carried over the latency through the commands sent since.
        Estimated: the filter's prediction to ``now``, and its standard deviations.
        """
        cfg = self.config
        if self.estimator is None:
            m = self._measured
            if m is None or m.pose is None:
                return None
            if self._carrier is not None:
                carried = self._carrier.estimate(now)
                if carried is not None:
                    self.spread = CERTAIN
                    return RobotState(cfg.robot_id, *carried.state, cfg.radius, now)
            v, w = m.twist if m.twist is not None else (0.0, 0.0)
            stamp = m.stamp + cfg.sensors.latency if cfg.sensors.latency else m.stamp
            self.spread = CERTAIN
            return RobotState(cfg.robot_id, *m.pose, v, w, cfg.radius, stamp).predicted(now)
        est = self.estimator.estimate(now)
        if est is None:
            return None
        x, y, theta, v, w = est.state
        position_sigma, heading_sigma = est.position_sigma, est.heading_sigma
        if not (self._holding and cfg.avoidance != 'none'):
            self._stood_sigmas = None
        elif self._stood_sigmas is None or self.estimator.taken < MATURE_MEASUREMENTS:
            self._stood_sigmas = (position_sigma, heading_sigma)
        else:
            position_sigma = max(position_sigma, self._stood_sigmas[0])
            heading_sigma = max(heading_sigma, self._stood_sigmas[1])
        self.spread = Spread(position_sigma, est.speed_sigma, est.yaw_rate_sigma)
        held = self._held_pose
        self._estimated_pose = (x, y, theta)
        if not self._holding:
            self._held_pose = None
        elif held is None or \
                math.hypot(x - held[0], y - held[1]) > HOLD_POSE_SIGMAS * position_sigma or \
                abs(wrap_angle(theta - held[2])) > HOLD_POSE_SIGMAS * heading_sigma:
            self._held_pose = (x, y, theta)
        else:
            # Standing, and not measurably moved: the pose it stopped at. The estimate of a
            # robot at rest wanders within its noise, and the goals of its team mates (the
            # potential's balance above all) would wander with it.
            x, y, theta = held
        return RobotState(cfg.robot_id, x, y, theta, v, w, cfg.radius, now)

    def visible(self, own: RobotState, others: Sequence[RobotState],
                now: float) -> list[RobotState]:
        """The neighbour states this robot may use at ``now``: other ids, states a robot can
        have (:func:`state_problem`), not older than the staleness bound, predicted to ``now``
        (:meth:`RobotState.predicted`), within the communication range.
        """
        return self._in_range(own, admissible(self.config, others, now))

    def _in_range(self, own: RobotState, admitted: Sequence[RobotState]) -> list[RobotState]:
        """Of the :func:`admissible` states, those of the other robots within range of
        ``own``, in their order.
        """
        reach = self.config.comm_range
        own_id, x, y = own.robot_id, own.x, own.y
        if reach == math.inf:
            return [s for s in admitted if s.robot_id != own_id]
        return [s for s in admitted
                if s.robot_id != own_id and math.hypot(s.x - x, s.y - y) <= reach]

    def step(self, own: RobotState, others: Sequence[RobotState],
             now: float | None = None, dt: float | None = None) -> StepResult:
        """One control step for the robot in state ``own`` given the neighbour states it has.

        ``now`` [s] is the time of the step (default ``own.stamp``); neighbours are filtered
        and predicted by :meth:`visible`. ``dt`` [s] is the measured time since the previous
        step (default the nominal period): the finite differences of Remark 1 and of the
        commands use it, and after a gap longer than MAX_GAP_PERIODS periods (or a
        non-positive one) they start afresh. Returns the command (the wheel torques; with the
        velocity interface, the desired velocities in ``command`` and zero torques) and the
        diagnostics.

        Never raises on finite input: an own state no robot can have, or a computation that
        fails, gives a braking step (:meth:`brake`) that says why.
        """
        return step_together([(self, own, others, now, dt)])[0]

    def _cell(self, own: RobotState, admitted: Sequence[RobotState]
              ) -> tuple[list[RobotState], Cell]:
        """The first part of a step: the neighbours it uses (of the :func:`admissible`
        states) and its Voronoi cell (of the neighbours that are no obstacle only).
        """
        neighbours = self._in_range(own, admitted)
        return neighbours, self._voronoi(own, neighbours)

    def _voronoi(self, own: RobotState, neighbours: Sequence[RobotState]) -> Cell:
        """The Voronoi cell of ``own`` among the ``neighbours`` that are no obstacle (phantoms
        and silent robots are avoided only: no generators of the cells).
        """
        cfg = self.config
        generators = neighbours
        if any(s.obstacle for s in neighbours):
            generators = [s for s in neighbours if not s.obstacle]
        return voronoi_cell((own.x, own.y), [(s.x, s.y) for s in generators], cfg.domain,
                            robot_id=own.robot_id,
                            neighbour_ids=[s.robot_id for s in generators],
                            known_range=cfg.comm_range)

    def _finish(self, own: RobotState, neighbours: list[RobotState], cell: Cell,
                moments: CellMoments, dt: float | None, spent: float) -> StepResult:
        """The rest of a step, from the cell's integrals (``spent`` [s]: the step's compute
        time before this part): goal -> law -> safety filter -> command.
        """
        start = time.perf_counter() - spent
        target = self._target(own, moments)
        goal = self._centroid_feedforward(own, neighbours, moments, target) \
            if self.config.centroid_feedforward else self._feedforward(cell, moments, target)
        dt = self._interval(dt)
        position = (own.x, own.y)
        others = [(s.x, s.y) for s in neighbours]
        if self.estimator is not None and self.config.avoidance != 'none' and \
                self.estimator.taken < START_MEASUREMENTS:
            # Starting on a young estimate: stand, with no torque at all. A robot starts at
            # rest (a restarted agent's too: the driver stopped it when the commands did),
            # and the first estimates' noise passes for motion: damping it moved pairs placed
            # 0.2 mm apart into contact, and stopping a velocity of 2.7 of its young standard
            # deviations drove a robot at rest backward at 2 cm/s (3 cm noise).
            tau_r, tau_l = self._stand(own, 0.0, dt, damp=False, stop=False)
            return StepResult(
                tau_right=tau_r, tau_left=tau_l, cell=cell, moments=moments, target=target,
                position_error=math.hypot(own.x - target[0], own.y - target[1]),
                command=KinematicCommand(v=0.0, w=0.0, rho=0.0, e_theta=0.0, theta_d=0.0),
                neighbour_count=len(neighbours), repulsing=0,
                compute_time=time.perf_counter() - start)
        spread = self.spread.position
        steering = self.avoidance.steer(position, own.theta, own.robot_id, goal, others,
                                        [s.robot_id for s in neighbours], spread=spread)
        command = self._law(own, steering, dt)
        v_d, repulsing = self.avoidance.filter(position, own.theta, command.v, others,
                                               steering, spread=spread, w_desired=command.w)
        command = replace(command, v=v_d)
        back = (0.0, 0.0)
        if self._holding and self.estimator is not None and not self._at_rest:
            # The way back to the pose it keeps passes the safety filter too: a robot
            # standing on a wrong estimate is never steered toward a neighbour it would not
            # drive to (two robots placed 4 mm apart, each steered to its kept pose, came
            # 11.5 mm into each other over 10 s with 3 cm noise). A robot at rest gets no
            # torque from it (_stand), so it has none.
            v_back, w_back = self._back_to_held_pose()
            if v_back != 0.0:
                v_back = self.avoidance.filter(position, own.theta, v_back, others, steering,
                                               spread=spread, w_desired=w_back)[0]
            back = (v_back, w_back)
        tau_r, tau_l = self._actuate(own, command, dt, back)
        return StepResult(
            tau_right=tau_r, tau_left=tau_l, cell=cell, moments=moments, target=target,
            position_error=math.hypot(own.x - target[0], own.y - target[1]), command=command,
            neighbour_count=len(neighbours), repulsing=repulsing,
            compute_time=time.perf_counter() - start)

    def _target(self, own: RobotState, moments: CellMoments) -> Point:
        """The goal stage: the cell's centroid; for an empty cell (outside the domain, or
        squeezed out) the nearest point of the domain (go back in, or stay put).
        """
        if moments.centroid is not None:
            return moments.centroid
        return self.config.domain.project((own.x, own.y))

    def _feedforward(self, cell: Cell, moments: CellMoments, target: Point) -> Point:
        """The goal stage's feed-forward of a moving density (``density_feedforward``):
        the goal C + u / k_v, so that the law's planar velocity k_v (goal - p) is
        k_v (C - p) + u, with u the velocity of the density over the cell, each moving
        component's velocity weighted by its share of the cell's mass (the constant part
        and still components move at 0). u is the motion dC/dt of the centroid when the
        team moves with the density: the time-varying law of Lee, Diaz-Mercado and Egerstedt
        (T-RO 2015), dp/dt = k (C - p) + dC/dt, which for a translating Gaussian in the
        plane is solved by every robot moving at its velocity. At most the accepted speed;
        the goal is kept in the domain. ``target`` itself when the option is off, the
        density still or the cell empty.
        """
        cfg = self.config
        update = self._update
        if not (cfg.density_feedforward and update.moving and moments.mass > 0.0):
            return target
        density = update.at(self._time)
        rate_x = rate_y = 0.0
        alone = not density.constant and len(density.components) == 1
        for comp, (vx, vy) in zip(density.components, update.velocities, strict=True):
            if vx == 0.0 and vy == 0.0:
                continue
            share = 1.0 if alone else cell_moments(
                cell.polygon, cell.generator, Density(0.0, (comp,)), cfg.integration_method,
                cfg.grid_resolution).mass / moments.mass
            rate_x += share * vx
            rate_y += share * vy
        return self._ahead(target, rate_x, rate_y)

    def _ahead(self, target: Point, rate_x: float, rate_y: float) -> Point:
        """The goal C + u / k_v of a feed-forward of the centroid's velocity u [m/s] (at most
        the robot's speed limit: v_max, else the accepted speed), kept in the domain.
        """
        cfg = self.config
        speed, limit = math.hypot(rate_x, rate_y), cfg.speed_limit
        if speed > limit:
            rate_x, rate_y = rate_x * limit / speed, rate_y * limit / speed
        goal = (target[0] + rate_x / cfg.k_v, target[1] + rate_y / cfg.k_v)
        return goal if cfg.domain.contains(goal) else cfg.domain.project(goal)

    def _centroid_feedforward(self, own: RobotState, neighbours: Sequence[RobotState],
                              moments: CellMoments, target: Point) -> Point:
        """The goal stage's feed-forward of the centroid's motion (``centroid_feedforward``):
        the goal C + u / k_v with u = dC/dt, whatever moves the centroid: the density, the
        neighbours, the robot itself. This is the total derivative in Lee, Diaz-Mercado and
        Egerstedt's law dp/dt = k (C - p) + dC/dt, under which the error C - p decays at the
        rate k of the law instead of k (1 - dC/dp). u is (C' - C) / T over one period T, C'
        the centroid of the cell the robot would have if it and every neighbour moved on for
        T along its arc (its v and w) under the density T later: the states of this step
        only, so it needs no memory and a state that arrives late or a broadcast that moves a
        neighbour's prediction does not make it jump. C itself (no second cell to integrate)
        under a still density within FEEDFORWARD_MIN_ERROR of C (the paper's law finishes the
        approach, and a team that has converged settles as under it), and when the cell or
        the moved cell is empty.
        """
        cfg = self.config
        if moments.mass <= 0.0:
            return target
        period = cfg.period
        if not self._update.moving and \
                math.hypot(target[0] - own.x, target[1] - own.y) < FEEDFORWARD_MIN_ERROR:
            return target
        ahead = self._update.at(self._time + period)
        cell = self._voronoi(_moved(own, period),
                             [_moved(s, period) for s in neighbours if not s.obstacle])
        later = cell_moments(cell.polygon, cell.generator, ahead, cfg.integration_method,
                             cfg.grid_resolution)
        if later.centroid is None or later.mass <= 0.0:
            return target
        return self._ahead(target, (later.centroid[0] - target[0]) / period,
                           (later.centroid[1] - target[1]) / period)

    def _interval(self, dt: float | None) -> float:
        """The interval [s] the finite differences span: the measured ``dt`` (None: the
        nominal period); after a gap longer than MAX_GAP_PERIODS periods, or a clock that went
        back, the nominal period, and the difference memory is forgotten.
        """
        period = self.config.period
        dt = period if dt is None else dt
        if not 0.0 < dt <= MAX_GAP_PERIODS * period:
            self._previous = None
            dt = period
        return dt

    def _law(self, own: RobotState, steering: Steering, dt: float) -> KinematicCommand:
        """The law stage: the kinematic law (18)-(19) toward the steering's goal with its
        repulsion term, its speed where avoidance sets one, the heading feed-forward of
        Remark 1, the goal tolerance (hysteresis) and the speed limits.
        """
        cfg = self.config
        command = kinematic_law(own.x, own.y, own.theta, steering.goal, cfg.k_v, cfg.k_w,
                                steering.gradient, reversing=cfg.reversing_heading,
                                heading_radius=cfg.heading_radius)
        if steering.speed is not None:
            command = replace(command, v=steering.speed)
        if cfg.heading_feedforward and command.rho > 0.0:
            rate = heading_rate(command.theta_d,
                                self._previous[2] if self._previous else None, dt)
            command = replace(command, w=command.w + rate)
        # With an estimate, the error the noise alone makes of rho (own and goal positions)
        self._holding = self._holds(command, steering)
        if self._holding:
            command = replace(command, v=0.0, w=0.0)
        return replace(command, v=clamp(command.v, cfg.v_max), w=clamp(command.w, cfg.w_max))

    def _holds(self, command: KinematicCommand, steering: Steering) -> bool:
        """Whether the robot stands still this step (:func:`holds`). With an estimate, the
        error the noise makes of rho is sqrt(2) times the spread of a position (its own and
        its goal's), times how much the goal moves with the positions
        (:attr:`Steering.noise_gain`); a robot standing judges by the mean of its errors over
        the last HOLD_AVERAGING (the law's error vectors, not their lengths: noise does not add
        up) against the most noise seen since it stands.
        """
        cfg = self.config
        if self.estimator is None:
            return holds(command.rho, self._holding, cfg.goal_tolerance)
        spread = math.sqrt(2.0) * self.spread.position
        noise, settle = spread * steering.noise_gain, spread * steering.term_gain
        ex, ey = -command.rho * math.cos(command.theta_d), -command.rho * math.sin(command.theta_d)
        errors = self._held_errors
        if self._holding:
            errors.append((ex, ey))
            ex = math.fsum(e[0] for e in errors) / len(errors)
            ey = math.fsum(e[1] for e in errors) / len(errors)
            # a neighbour leaving the band of the potential for a tick leaves its noise in
            # the average: the noise of the average is the most seen while standing
            noise = max(noise, self._held_noise)
        else:
            errors.clear()
            errors.append((ex, ey))
        self._held_noise = noise
        return holds(math.hypot(ex, ey), self._holding, cfg.goal_tolerance, noise,
                     cfg.hold_sigmas, settle)

    def _actuate(self, own: RobotState, command: KinematicCommand, dt: float,
                 back: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
        """The command stage: the wheel torques (right, left) [N m] that track the desired
        velocities over the coming tick (computed torque (42) on the reference ramp), or, with
        the velocity interface, zero torques (the robot's own loop tracks ``command``).
        Remembers the command for the next step's differences.
        """
        cfg = self.config
        v_d, w_d = command.v, command.w
        if cfg.command_interface == 'velocity':
            self._previous = (v_d, w_d, command.theta_d)
            self._sent(own.stamp, v_d, w_d)
            return 0.0, 0.0
        if self._holding and self.estimator is not None:
            return self._stand(own, command.theta_d, dt, damp=not self._at_rest, back=back)
        # The ramp spans the coming tick, as long as the measured last one (a backward
        # difference spans the last one).
        ramp = cfg.velocity_reference == 'ramp'
        if self._previous is not None and (
                abs(own.v - self._previous[0]) > TRACKING_LOST[0] or
                abs(own.w - self._previous[1]) > TRACKING_LOST[1]):
            # A feed-forward ramp from a velocity the robot is not at would drive it past the
            # command (measured: v = 3 v_max in one real-time run under load).
            self._previous = None
        ref_v, ref_w, dv_d, dw_d = velocity_reference(
            self._previous[:2] if self._previous else None, (v_d, w_d), (own.v, own.w), dt,
            ramp=ramp)
        if ramp and self._previous is None:
            # No feed-forward on a first step: the next ramp starts where this tick's
            # tracking leaves the robot, so the ramps after it carry no error.
            share = min(1.0, cfg.k_torque * dt)
            self._previous = (own.v + share * (v_d - own.v), own.w + share * (w_d - own.w),
                              command.theta_d)
        else:
            self._previous = (v_d, w_d, command.theta_d)
        tau_r, tau_l = computed_torque(cfg.model, own.v, own.w, ref_v, ref_w, dv_d, dw_d,
                                       cfg.k_torque)
        tau_r, tau_l = self._within_speed_limit(own, tau_r, tau_l, dt)
        tau_r = clamp(tau_r, cfg.torque_max)
        tau_l = clamp(tau_l, cfg.torque_max)
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            raise ArithmeticError(f'non-finite torques ({tau_r}, {tau_l})')
        self._sent(own.stamp, tau_r, tau_l)
        return tau_r, tau_l

    def _stand(self, own: RobotState, theta_d: float, dt: float, damp: bool = True,
               stop: bool = True, back: tuple[float, float] = (0.0, 0.0)
               ) -> tuple[float, float]:
        """The torques of a robot standing still on an estimate: on each axis (v, w), what
        stops it within the tick by the estimate when its estimated velocity is beyond what
        its noise explains (``hold_sigmas`` standard deviations; never unless ``stop``), else
        a slow damping of it (time constant HOLD_DAMPING; none unless ``damp``) toward
        ``back``, the velocities (v, w) that take it back to the pose it keeps
        (:meth:`_back_to_held_pose`, through the safety filter).
        Stopping within the tick an axis that does not measurably move would feed the noise
        of the estimate to the wheels (and move a robot that stands); no torque at all would
        let a drift within the noise go on for ever (the plant need not have friction).
        """
        cfg = self.config
        spread = self.spread
        model = cfg.model
        damping = HOLD_DAMPING if damp else math.inf
        self._previous = (0.0, 0.0, theta_d)
        sigmas = cfg.hold_sigmas if stop else math.inf
        v_ref, w_ref = back
        force = _standing_force(own.v, spread.speed, sigmas, dt, model.mass,
                                model.friction_v, damping, v_ref)
        torque = _standing_force(own.w, spread.yaw_rate, sigmas, dt, model.inertia,
                                 model.friction_w, damping, w_ref)
        tau_r, tau_l = (0.0, 0.0) if force == torque == 0.0 else model.torques(force, torque)
        if stop:
            tau_r, tau_l = self._within_speed_limit(own, tau_r, tau_l, dt)
        tau_r, tau_l = clamp(tau_r, cfg.torque_max), clamp(tau_l, cfg.torque_max)
        self._sent(own.stamp, tau_r, tau_l)
        return tau_r, tau_l

    def _back_to_held_pose(self) -> tuple[float, float]:
        """The velocities (v [m/s], w [rad/s]) that take a standing robot's estimate back to
        the pose it keeps, with the time constant HOLD_POSE_SPRING: its offset along the
        heading and in heading (a unicycle has no other way back). (0, 0) before it keeps one.
        """
        held, est = self._held_pose, self._estimated_pose
        if held is None or est is None:
            return 0.0, 0.0
        along = (est[0] - held[0]) * math.cos(est[2]) + (est[1] - held[1]) * math.sin(est[2])
        return -along / HOLD_POSE_SPRING, -wrap_angle(est[2] - held[2]) / HOLD_POSE_SPRING

    def _within_speed_limit(self, own: RobotState, tau_r: float, tau_l: float, dt: float
                            ) -> tuple[float, float]:
        """The torques (right, left) [N m], their forward force limited so that the robot ends
        the tick within its speed limit whichever of the commands no measurement has
        confirmed yet were applied (:meth:`Estimator.speed_range`), and within it and
        SPEED_RANGE_TOLERANCE more for every speed within SPEED_SIGMAS standard deviations
        of the estimate (the yaw torque is kept). Without an estimate, nothing changes.

        With late measurements the estimate takes the last commands as applied. A real-time
        driver applies none that came late (or was lost), and the robot's speed is then
        another: s3_bimodal_barrier in real time with the target noise, a robot's stop came
        late, its estimate took it as done, and the start that followed took the robot from
        0.2 to 0.4 m/s, twice its limit.
        """
        cfg = self.config
        if self.estimator is None or not dt > 0.0:
            return tau_r, tau_l
        model = cfg.model
        limit = cfg.speed_limit
        speeds = self.estimator.speed_range(own.stamp)
        sure = (own.v, own.v) if speeds is None else speeds
        sigma = SPEED_SIGMAS * self.spread.speed
        if not (math.isfinite(sure[0]) and math.isfinite(sure[1]) and math.isfinite(sigma)):
            return tau_r, tau_l
        force, torque = model.wrench(tau_r, tau_l)

        def bounds(slowest: float, fastest: float, top: float) -> tuple[float, float]:
            # the forces that keep v + (force - friction v) dt / mass within [-top, top]
            # for every v in [slowest, fastest]
            return (model.mass * (-top - slowest) / dt + model.friction_v * slowest,
                    model.mass * (top - fastest) / dt + model.friction_v * fastest)

        bounded = force
        if speeds is not None and speeds[1] - speeds[0] > SPEED_RANGE_TOLERANCE * limit:
            # Whichever of its unconfirmed commands were applied, within the limit (a range
            # narrower than the tolerance changes less than tracking on a noisy estimate
            # does: the law's own command stands, a robot cruising at v_max whose estimate
            # reads a hair above it is not braked for it). A range wider than twice the
            # limit: the force that leaves it centred on zero.
            low, high = bounds(speeds[0], speeds[1], limit)
            bounded = 0.5 * (low + high) if low > high else min(high, max(low, force))
        # And whatever the estimate does not know of the speed: for every speed within
        # SPEED_SIGMAS of it that a robot kept within its limit can have, the robot ends the
        # tick within the limit and what tracking on a noisy estimate adds to it. A pose
        # without velocities tells a speed only through the poses that follow: a reversal
        # commanded at 5 N took a robot's estimate from 0.20 to an uncertainty of 0.27 m/s,
        # and the torques computed on it drove the robot to 0.39 m/s (2 mm noise at 20 Hz:
        # 0.29). A speed not known at all leaves the robot to coast.
        top = limit * (1.0 + SPEED_RANGE_TOLERANCE)
        slowest = min(top, max(-top, sure[0] - sigma))
        fastest = min(top, max(-top, sure[1] + sigma))
        low, high = bounds(slowest, fastest, top)
        bounded = min(high, max(low, bounded))
        if bounded == force:
            return tau_r, tau_l
        return model.torques(bounded, torque)

    @property
    def _at_rest(self) -> bool:
        """With an estimate: whether the robot is known to stand where it started, at rest:
        nothing but zero has been sent to it, and no measurement has restarted its filter (it
        was not found moved). A robot starts at rest (a restarted agent's too: its driver
        stopped it when the commands did) and on a plant at rest no torque keeps it at rest
        exactly, whatever its estimate says; damping the velocity a young estimate reads
        (2 of its standard deviations, 7.5 mm/s with 3 cm noise) drove a robot placed 0.2 mm
        from another into it at 3.5 mm/s.
        """
        return not self._driven and self.estimator is not None and \
            self.estimator.restarts == 0

    def _sent(self, stamp: float, first: float, second: float) -> None:
        """Tell the estimator the command sent at ``stamp`` (torques, or velocities)."""
        if first != 0.0 or second != 0.0:
            self._driven = True
        if self.estimator is not None:
            self.estimator.command(stamp, first, second)
        if self._carrier is not None:
            self._carrier.command(stamp, first, second)

    def brake(self, own: RobotState | None, reason: str,
              start: float | None = None) -> StepResult:
        """A step that stops the robot: the command v = w = 0 and, with the torque interface,
        the computed torque toward it (no feed-forward), limited by ``torque_max``, from the
        measured velocities when they are finite (however fast: a runaway robot is braked, as
        hard as at the accepted bounds), else zero torques. With an estimate, a velocity within
        what its noise explains (``hold_sigmas`` standard deviations, as :meth:`_stand`) counts
        as 0: braking the noise of a young estimate drove standing robots at 6 mm/s (real time,
        waiting for the team at start-up). Forgets the finite-difference memory.
        ``own`` None: nothing is known of the robot (zero torques).
        """
        start = time.perf_counter() if start is None else start
        cfg = self.config
        self._previous = None
        tau_r = tau_l = 0.0
        x = y = 0.0
        if own is not None:
            if math.isfinite(own.x) and math.isfinite(own.y):
                x, y = own.x, own.y
            if math.isfinite(own.v) and math.isfinite(own.w) and \
                    cfg.command_interface == 'torque':
                # Velocities beyond the accepted bounds brake as hard as at the bounds.
                v = clamp(own.v, cfg.bounds.max_speed)
                w = clamp(own.w, cfg.bounds.max_yaw_rate)
                if self.estimator is not None:
                    if _within_noise(v, self.spread.speed, cfg.hold_sigmas):
                        v = 0.0
                    if _within_noise(w, self.spread.yaw_rate, cfg.hold_sigmas):
                        w = 0.0
                tau_r, tau_l = computed_torque(cfg.model, v, w, 0.0, 0.0, 0.0, 0.0,
                                               cfg.k_torque)
                tau_r, tau_l = clamp(tau_r, cfg.torque_max), clamp(tau_l, cfg.torque_max)
            if math.isfinite(own.stamp):
                self._sent(own.stamp, tau_r, tau_l)
        return StepResult(
            tau_right=tau_r, tau_left=tau_l,
            cell=Cell(polygon=(), generator=(x, y), radius=0.0, exact=False, neighbours_used=0),
            moments=CellMoments(mass=0.0, first_moment=(0.0, 0.0), centroid=None, cost=0.0),
            target=(x, y), position_error=0.0,
            command=KinematicCommand(v=0.0, w=0.0, rho=0.0, e_theta=0.0, theta_d=0.0),
            neighbour_count=0, repulsing=0, compute_time=time.perf_counter() - start,
            braking=reason)


def admissible(config: AgentConfig, others: Sequence[RobotState],
               now: float) -> list[RobotState]:
    """The states of ``others`` a robot may use at ``now``: finite stamps, states a robot can
    have (:func:`state_problem`), not older than the staleness bound predicted to ``now``
    (:meth:`RobotState.predicted`), older ones as the obstacles of :func:`silent_robot`;
    sorted by robot id (stably). Which of them a robot uses is :meth:`AgentCore.visible`'s
    business (not its own, within range).
    """
    bounds, staleness = config.bounds, config.staleness
    out = []
    for s in others:
        if not math.isfinite(s.stamp) or \
                state_problem(bounds, s.x, s.y, s.theta, s.v, s.w, s.radius):
            continue
        if not now - s.stamp > staleness:
            out.append(s.predicted(now))
        elif not s.obstacle:
            out.append(silent_robot(s, staleness, now))
    out.sort(key=lambda s: s.robot_id)
    return out


#: One robot's step, as :func:`step_together` takes it: (its core, its own state, the
#: neighbour states it has, the time of the step or None, the measured interval or None).
StepJob = tuple[AgentCore, RobotState, Sequence[RobotState], float | None, float | None]


def step_together(jobs: Sequence[StepJob]) -> list[StepResult]:
    """The steps of several robots at one time (a container's agents at a tick), each bit for
    bit what :meth:`AgentCore.step` gives it alone: the exact integrals of all their cells in
    one vectorized pass (:func:`cells_moments` with ``alone``), which saves the per-call cost
    of the integration (most of a step at 100 robots), the rest robot by robot.

    Never raises on finite input: a robot whose state or computation fails gets a braking
    step (:meth:`AgentCore.brake`) that says why; the others are not affected.
    """
    results: list[StepResult | None] = [None] * len(jobs)
    started: list[tuple[int, list[RobotState], Cell, float]] = []
    # Robots that step on the same list of states at the same time under the same checks
    # (a container's agents, the reference's robots) share its checked, predicted copy.
    shared: dict[tuple[int, float, StateBounds, float], list[RobotState]] = {}
    for i, (core, own, others, now, _) in enumerate(jobs):
        start = time.perf_counter()
        problem = state_problem(core.config.bounds, own.x, own.y, own.theta, own.v, own.w)
        if problem:
            results[i] = core.brake(own, f'own state: {problem}', start)
            continue
        at = own.stamp if now is None else now
        key = (id(others), at, core.config.bounds, core.config.staleness)
        core.use_density_at(at)
        try:
            admitted = shared.get(key)
            if admitted is None:
                admitted = shared[key] = admissible(core.config, others, at)
            neighbours, cell = core._cell(own, admitted)
        except (ArithmeticError, ValueError) as exc:
            results[i] = core.brake(own, f'control step failed: {exc!r}', start)
            continue
        started.append((i, neighbours, cell, time.perf_counter() - start))
    start = time.perf_counter()
    cores = [jobs[i][0] for i, _, _, _ in started]
    densities = [core.density for core in cores]
    known = [core.known_moments(cell, density)
             for core, (_, _, cell, _), density in zip(cores, started, densities)]
    fresh = iter(_moments_together([(core.config, density, cell)
                                    for core, (_, _, cell, _), density, m
                                    in zip(cores, started, densities, known) if m is None]))
    moments: list[CellMoments | ArithmeticError | ValueError] = []
    for core, (_, _, cell, _), density, m in zip(cores, started, densities, known):
        got = m if m is not None else next(fresh)
        if m is None and isinstance(got, CellMoments):
            core.remember_moments(cell, density, got)
        moments.append(got)
    share = (time.perf_counter() - start) / max(1, len(started))
    for (i, neighbours, cell, spent), got in zip(started, moments, strict=True):
        core, own, _, _, dt = jobs[i]
        try:
            if isinstance(got, Exception):
                raise got
            results[i] = core._finish(own, neighbours, cell, got, dt, spent + share)
        except (ArithmeticError, ValueError) as exc:
            results[i] = core.brake(own, f'control step failed: {exc!r}',
                                    time.perf_counter() - spent - share)
    return [r for r in results if r is not None]


def _moments_together(cells: Sequence[tuple[AgentConfig, Density, Cell]]
                      ) -> list[CellMoments | ArithmeticError | ValueError]:
    """The integrals of each (config, density, cell): the exact ones of one density in one
    pass, each as the cell alone gives them; any other, or a pass that fails, cell by cell (a
    failure is returned in the cell's place).
    """
    out: list[CellMoments | ArithmeticError | ValueError | None] = [None] * len(cells)
    exact = [k for k, (cfg, _, _) in enumerate(cells) if cfg.integration_method == 'exact']
    first = cells[exact[0]][1] if exact else None
    if len(exact) > 1 and all(cells[k][1] is first or cells[k][1] == first for k in exact):
        try:
            batch = cells_moments([cells[k][2].polygon for k in exact],
                                  [cells[k][2].generator for k in exact],
                                  cells[exact[0]][1], alone=True)
            for k, m in zip(exact, batch, strict=True):
                out[k] = m
        except (ArithmeticError, ValueError):
            pass   # each cell on its own below: the failure is that cell's
    for k, (cfg, density, cell) in enumerate(cells):
        if out[k] is None:
            try:
                out[k] = cell_moments(cell.polygon, cell.generator, density,
                                      cfg.integration_method, cfg.grid_resolution)
            except (ArithmeticError, ValueError) as exc:
                out[k] = exc
    return [m for m in out if m is not None]
