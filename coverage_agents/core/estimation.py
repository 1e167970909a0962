"""A robot's estimate of its own state from noisy, late and missing measurements (no ROS).

What a robot measures of itself (odometry: pose and body velocities; a motion-capture pose:
the pose alone) is noisy, arrives ``latency`` seconds after it was taken and is sometimes
missing. :class:`Estimator` is an extended Kalman filter over s = (x, y, theta, v, w) whose
process model is the robot's own drive model (8) driven by the commands the controller sent:

* the wheel torques of the computed-torque law give the forward force and yaw torque
  (:meth:`DriveModel.wrench`), hence the accelerations, exactly on a matched robot; a
  velocity-commanded robot is taken to follow its command at once. The process noise is what
  the model does not know: white accelerations held over each interval, of standard
  deviation sqrt(a0^2 + (e a)^2) for a commanded acceleration a (``acceleration`` a0 and
  ``yaw_acceleration``: friction, slip, a floor; ``acceleration_error`` e: a torque that does
  not give quite the acceleration the model says). A robot standing without torque is then
  known to stand, and one that accelerates is not trusted to do exactly what it was told;
* a measurement stamped t (its time of capture) updates the estimate at t, one scalar
  component after the other (the noises are independent); the estimate at the step time
  t + latency is the prediction over the latency through the commands sent since. Predicting
  from the newest measurement means no measurement needs to be applied twice, and one that
  is missing costs only a longer prediction;
* a pose alone (no velocities) still gives the velocities: the filter infers them from the
  poses through the same model.

Nothing here raises on finite input. An innovation beyond GATE standard deviations (the robot
was moved, or the model is wrong) restarts the filter from that measurement.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from coverage_agents.core.control import wrap_angle
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.messages.ros_math import observed_stamp

#: State components.
X, Y, THETA, V, W = range(5)
#: An innovation beyond this many standard deviations restarts the filter at the measurement.
GATE = 8.0
#: Standard deviations of the velocities before anything is known of them (a pose input's
#: first measurement) [m/s, rad/s].
UNKNOWN_SPEED = 0.1
UNKNOWN_YAW_RATE = 1.0
#: What a robot's filter takes of its velocities before its first measurement: at rest, up to
#: these standard deviations [m/s, rad/s], unless the first measurement's velocity is beyond
#: REST_TEST standard deviations of rest (the robot was moving when its agent started).
REST_SPEED = 1e-3
REST_YAW_RATE = 1e-2
REST_TEST = 3.0
#: The smallest noise a pose input is weighed with [m, rad] (a perfect pose still needs a
#: filter: it gives the velocities).
POSE_FLOOR = (1e-4, 1e-3)

#: Slack [periods] of :func:`step_tick` for stamps rounded to the nanosecond.
TICK_SLACK = 1e-6

Matrix = list[list[float]]


def step_time(stamp: float, latency: float) -> float:
    """The time [s] a robot steps for on a measurement stamped ``stamp`` that arrives
    ``latency`` [s] after it was taken: ``stamp + latency``, rounded as a ROS stamp (so that
    the states and commands stamped with it carry it exactly).
    """
    return observed_stamp(stamp + latency) if latency else stamp


def step_tick(now: float, rate: float) -> int:
    """The control tick a step time ``now`` [s] falls in (k for k / rate <= now <
    (k + 1) / rate, up to TICK_SLACK): a robot steps on the first measurement of each tick.
    """
    return math.floor(now * rate + TICK_SLACK)


@dataclass(frozen=True)
class Measurement:
    """What a robot's sensor reported at time ``stamp`` [s]: its ``pose`` (x [m], y [m],
    theta [rad], in the world frame) and, for odometry, its body ``twist`` (v [m/s],
    w [rad/s]; None for a pose). ``pose`` None: the sensor had no measurement at that time
    (a dropout the simulator announces in lockstep, so that the step of the tick still runs).
    """

    stamp: float
    pose: tuple[float, float, float] | None
    twist: tuple[float, float] | None = None


@dataclass(frozen=True)
class SensorModel:
    """The controller's model of its sensors and of what its drive model does not know:
    standard deviations of a measurement's position [m] (per coordinate), heading [rad],
    forward speed [m/s] and yaw rate [rad/s]; the latency [s] from capture to arrival; the
    process noise, white accelerations [m/s^2, rad/s^2]; ``pose_only``: the sensor gives the
    pose alone (motion capture).
    """

    position: float
    heading: float
    velocity: float
    yaw_rate: float
    latency: float
    acceleration: float
    yaw_acceleration: float
    pose_only: bool = False
    acceleration_error: float = 0.1

    @property
    def trusted(self) -> bool:
        """True when the measurements are taken as they come (no noise in the model and
        the velocities measured): no filter, the controller of the paper.
        """
        return not self.pose_only and self.position == 0.0 and self.heading == 0.0 and \
            self.velocity == 0.0 and self.yaw_rate == 0.0


@dataclass(frozen=True)
class Estimate:
    """The state (x, y, theta, v, w) at ``stamp`` [s] and the standard deviations of its
    position [m] (along the worst direction), forward speed [m/s], yaw rate [rad/s] and
    heading [rad].
    """

    stamp: float
    state: tuple[float, float, float, float, float]
    position_sigma: float
    speed_sigma: float
    yaw_rate_sigma: float
    heading_sigma: float = 0.0


#: One command as the filter applies it from ``start`` [s] on: the forward force [N] and
#: yaw torque [N m] of a torque-commanded robot, or the commanded (v, w) of a velocity one.
_Input = tuple[float, float, float]


class Estimator:
    """The filter of one robot (see the module docstring)."""

    def __init__(self, sensors: SensorModel, drive: DriveModel, velocity_commanded: bool
                 ) -> None:
        self.sensors = sensors
        self.drive = drive
        self.velocity_commanded = velocity_commanded
        position, heading = sensors.position, sensors.heading
        if sensors.pose_only:
            position, heading = max(position, POSE_FLOOR[0]), max(heading, POSE_FLOOR[1])
        self._noise = (position ** 2, position ** 2, heading ** 2, sensors.velocity ** 2,
                       sensors.yaw_rate ** 2)
        self._s: list[float] | None = None   # the estimate at self._t, after its update
        self._p: Matrix = []
        self._t = -math.inf
        self._inputs: list[_Input] = []      # commands by start time, the first covers _t
        self.restarts = 0                    # measurements that restarted the filter
        self.taken = 0                       # measurements taken since the (re)start

    @property
    def started(self) -> bool:
        """True once a measurement has been taken."""
        return self._s is not None

    @property
    def time(self) -> float:
        """Time [s] of the newest measurement taken (-inf before the first)."""
        return self._t

    def observe(self, measurement: Measurement) -> bool:
        """Take a measurement; False (nothing changes) when it is older than the newest one
        taken, or has no pose (a dropout).
        """
        pose = measurement.pose
        if pose is None or measurement.stamp < self._t:
            return False
        twist = None if self.sensors.pose_only else measurement.twist
        values = (*pose, *(twist if twist is not None else ()))
        self.taken += 1
        if self._s is None:
            self._start(measurement.stamp, values, rest=True)
            return True
        s, p = self._predict(self._s, self._p, self._t, measurement.stamp)
        if not self._update(s, p, values):
            self.restarts += 1
            self.taken = 1
            self._start(measurement.stamp, values, velocities=(s[V], s[W]))
            return True
        self._s, self._p, self._t = s, p, measurement.stamp
        # The commands before the newest measurement are spent, but the one covering it.
        while len(self._inputs) > 1 and self._inputs[1][0] <= self._t:
            self._inputs.pop(0)
        return True

    def estimate(self, now: float) -> Estimate | None:
        """The state predicted to ``now`` [s] (not before the newest measurement), or None
        before the first measurement.
        """
        if self._s is None:
            return None
        s, p = self._predict(self._s, self._p, self._t, max(now, self._t))
        a, b, c = p[X][X], p[X][Y], p[Y][Y]
        worst = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)
        return Estimate(stamp=max(now, self._t), state=(s[X], s[Y], s[THETA], s[V], s[W]),
                        position_sigma=math.sqrt(max(worst, 0.0)),
                        speed_sigma=math.sqrt(max(p[V][V], 0.0)),
                        yaw_rate_sigma=math.sqrt(max(p[W][W], 0.0)),
                        heading_sigma=math.sqrt(max(p[THETA][THETA], 0.0)))

    def speed_range(self, now: float) -> tuple[float, float] | None:
        """The least and the greatest forward speed [m/s] the robot may have at ``now``,
        whichever of the commands no measurement has confirmed yet were applied, or None when
        every command sent is confirmed (or nothing is known yet, or the robot is
        velocity-commanded).

        A command is confirmed by a measurement taken after it started; one starting at or
        after the newest measurement is not. A torque driver applies a command only when it
        came in time: a late or lost one leaves the robot coasting, no torque at all.
        :meth:`estimate` takes every command as applied (as it almost always is), and its
        speed lies in the range.
        """
        if self._s is None or self.velocity_commanded or \
                not any(entry[0] >= self._t for entry in self._inputs):
            return None
        drive = self.drive
        low = high = self._s[V]
        for h, entry in self._spans(self._t, now):
            force = 0.0 if entry is None else entry[1]
            if entry is not None and entry[0] >= self._t:   # applied, or not at all
                up, down = max(force, 0.0), min(force, 0.0)
            else:                                           # confirmed (or coasting)
                up = down = force
            high += h * (up - drive.friction_v * high) / drive.mass
            low += h * (down - drive.friction_v * low) / drive.mass
        return low, high

    def command(self, start: float, first: float, second: float) -> None:
        """The command applied from ``start`` [s] on: wheel torques (right, left) [N m], or
        for a velocity-commanded robot (v [m/s], w [rad/s]). A command that does not start
        after the last one replaces it.
        """
        if self.velocity_commanded:
            entry = (start, first, second)
        else:
            force, torque = self.drive.wrench(first, second)
            entry = (start, force, torque)
        while self._inputs and self._inputs[-1][0] >= start:
            self._inputs.pop()
        self._inputs.append(entry)

    # -- the filter ---------------------------------------------------------------------------
    def _start(self, stamp: float, values: tuple[float, ...],
               velocities: tuple[float, float] = (0.0, 0.0), rest: bool = False) -> None:
        """(Re)start at a measurement: its values, its noise; velocities not measured are
        ``velocities`` with the uncertainty of an unknown speed. ``rest`` (the first
        measurement): the robot is taken to start at rest (REST_SPEED, REST_YAW_RATE), and a
        measured velocity is weighed against that, unless it shows the robot moving.
        """
        measured = len(values) == 5
        v, w = (values[3], values[4]) if measured else velocities
        self._s = [values[0], values[1], values[2], v, w]
        var = list(self._noise)
        if not measured:
            var[V], var[W] = UNKNOWN_SPEED ** 2, UNKNOWN_YAW_RATE ** 2
        if rest:
            # A robot starts at rest (a restarted agent's too: its driver stopped it when the
            # commands did). A first velocity taken as it came (1 cm/s of noise) left a young
            # estimate 7.5 mm/s off; tracking it drove a robot placed 0.2 mm from another
            # into it at 4 mm/s.
            for j, prior in ((V, REST_SPEED), (W, REST_YAW_RATE)):
                p = prior * prior
                if not measured:
                    self._s[j], var[j] = 0.0, p
                elif values[j] * values[j] <= REST_TEST * REST_TEST * (p + var[j]):
                    self._s[j], var[j] = values[j] * p / (p + var[j]), p * var[j] / (p + var[j])
        self._p = [[var[i] if i == j else 0.0 for j in range(5)] for i in range(5)]
        self._t = stamp
        while len(self._inputs) > 1 and self._inputs[1][0] <= stamp:
            self._inputs.pop(0)

    def _update(self, s: list[float], p: Matrix, values: tuple[float, ...]) -> bool:
        """Update (s, p) in place with the measured components ``values`` (x, y, theta and
        maybe v, w), one after the other; False (s, p spoilt) when an innovation is beyond
        the gate.
        """
        for j, z in enumerate(values):
            r = self._noise[j]
            innovation = wrap_angle(z - s[j]) if j == THETA else z - s[j]
            spread = p[j][j] + r
            if not spread > 0.0:
                continue   # a component known exactly and measured exactly: nothing to do
            if innovation * innovation > GATE * GATE * spread:
                return False
            column = [p[a][j] for a in range(5)]
            gain = [c / spread for c in column]
            for a in range(5):
                s[a] += gain[a] * innovation
                row = p[a]
                for b in range(5):
                    row[b] -= gain[a] * column[b]
            s[THETA] = wrap_angle(s[THETA])
        return True

    def _input_at(self, k: int) -> _Input | None:
        return self._inputs[k] if 0 <= k < len(self._inputs) else None

    def _predict(self, s0: list[float], p0: Matrix, t0: float, t1: float
                 ) -> tuple[list[float], Matrix]:
        """(s, P) moved from ``t0`` to ``t1`` through the commands (copies)."""
        s, p = list(s0), [list(row) for row in p0]
        for h, entry in self._spans(t0, t1):
            s, p = self._propagate(s, p, h, entry)
        return s, p

    def _spans(self, t0: float, t1: float) -> Iterator[tuple[float, _Input | None]]:
        """The intervals from ``t0`` to ``t1`` over which one command holds: (length [s],
        the command, or None before the first: the robot coasts), in order. The first is
        covered by the last command starting at or before ``t0``.
        """
        t = t0
        k = -1
        while k + 1 < len(self._inputs) and self._inputs[k + 1][0] <= t0:
            k += 1
        while t < t1:
            nxt = self._inputs[k + 1][0] if k + 1 < len(self._inputs) else math.inf
            end = min(t1, nxt)
            if end > t:
                yield end - t, self._input_at(k)
            t = end
            k += 1 if end == nxt else 0

    def _propagate(self, s: list[float], p: Matrix, h: float, command: _Input | None
                   ) -> tuple[list[float], Matrix]:
        """One interval of ``h`` [s] with ``command`` held (None: no command, the robot
        coasts; a velocity-commanded one keeps its velocities).
        """
        x, y, th, v, w = s
        drive = self.drive
        if self.velocity_commanded:
            v1, w1 = (v, w) if command is None else (command[1], command[2])
            vm, wm, dv, dw = v1, w1, 0.0, 0.0   # the velocities over the interval
            th_m = th + 0.5 * wm * h
            th1 = th + wm * h
            acc, yaw_acc = (v1 - v) / h, (w1 - w) / h
        else:
            force, torque = (0.0, 0.0) if command is None else (command[1], command[2])
            acc = (force - drive.friction_v * v) / drive.mass
            yaw_acc = (torque - drive.friction_w * w) / drive.inertia
            v1, w1 = v + acc * h, w + yaw_acc * h
            vm = v + 0.5 * acc * h
            th_m = th + 0.5 * w * h + 0.125 * yaw_acc * h * h
            th1 = th + w * h + 0.5 * yaw_acc * h * h
            dv = 1.0 - drive.friction_v * h / drive.mass       # d v1 / d v
            dw = 1.0 - drive.friction_w * h / drive.inertia    # d w1 / d w
        c, sn = math.cos(th_m), math.sin(th_m)
        out = [x + vm * h * c, y + vm * h * sn, wrap_angle(th1), v1, w1]
        # Jacobian F = I + E: the identity but for these entries (the others are 0)
        dvm = 0.0 if self.velocity_commanded else 1.0 - 0.5 * drive.friction_v * h / drive.mass
        dth_w = 0.0 if self.velocity_commanded else 0.5 * h
        fxt, fxv, fxw = 0.0 + -vm * h * sn, 0.0 + h * c * dvm, 0.0 + -vm * h * sn * dth_w
        fyt, fyv, fyw = 0.0 + vm * h * c, 0.0 + h * sn * dvm, 0.0 + vm * h * c * dth_w
        ftw = 0.0 + (0.0 if self.velocity_commanded else h)
        fvv, fww = 1.0 + (dv - 1.0), 1.0 + (dw - 1.0)
        q = _sandwich(p, fxt, fxv, fxw, fyt, fyv, fyw, ftw, fvv, fww)
        sensors = self.sensors
        error = sensors.acceleration_error
        qa = sensors.acceleration ** 2 + (error * acc) ** 2
        qw = sensors.yaw_acceleration ** 2 + (error * yaw_acc) ** 2
        h2, h3, h4 = h * h, h * h * h, h * h * h * h
        q[X][X] += 0.25 * qa * h4 * c * c
        q[X][Y] += 0.25 * qa * h4 * c * sn
        q[Y][X] += 0.25 * qa * h4 * c * sn
        q[Y][Y] += 0.25 * qa * h4 * sn * sn
        q[X][V] += 0.5 * qa * h3 * c
        q[V][X] += 0.5 * qa * h3 * c
        q[Y][V] += 0.5 * qa * h3 * sn
        q[V][Y] += 0.5 * qa * h3 * sn
        q[V][V] += qa * h2
        q[THETA][THETA] += 0.25 * qw * h4
        q[THETA][W] += 0.5 * qw * h3
        q[W][THETA] += 0.5 * qw * h3
        q[W][W] += qw * h2
        return out, q


def _sandwich(p: Matrix, fxt: float, fxv: float, fxw: float, fyt: float, fyv: float,
              fyw: float, ftw: float, fvv: float, fww: float) -> Matrix:
    """F P F^T for the Jacobian F of :meth:`Estimator._propagate`: rows (1, 0, fxt, fxv,
    fxw), (0, 1, fyt, fyv, fyw), (0, 0, 1, 0, ftw), (0, 0, 0, fvv, 0), (0, 0, 0, 0, fww).

    Each entry is summed as ``sum(F[i][m] * P[m][j] for m in range(5))`` sums it (from 0, in
    the order of m) without the products by F's zeros: such a product is +-0.0, and adding
    +-0.0 leaves a sum that starts at 0 as it is (the sum is never -0.0), so the result is
    bit for bit the full product's.
    """
    p0, p1, p2, p3, p4 = p
    fp = [[0.0 + p0[j] + fxt * p2[j] + fxv * p3[j] + fxw * p4[j] for j in range(5)],
          [0.0 + p1[j] + fyt * p2[j] + fyv * p3[j] + fyw * p4[j] for j in range(5)],
          [0.0 + p2[j] + ftw * p4[j] for j in range(5)],
          [0.0 + fvv * p3[j] for j in range(5)],
          [0.0 + fww * p4[j] for j in range(5)]]
    return [[0.0 + r[0] + r[2] * fxt + r[3] * fxv + r[4] * fxw,
             0.0 + r[1] + r[2] * fyt + r[3] * fyv + r[4] * fyw,
             0.0 + r[2] + r[4] * ftw,
             0.0 + r[3] * fvv,
             0.0 + r[4] * fww] for r in fp]
