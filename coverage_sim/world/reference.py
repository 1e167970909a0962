"""Reference simulation in one process, no ROS: the oracle the ROS system is checked against.

Every tick k (t_k = k / control_rate, as the agents read it from a stamp) each agent sees
its own state and the states of all others at t_k (the information timing of the lockstep
ROS graph; headings as they arrive through the odometry quaternion) under the density in
force at t_k (the scenario's density program, as the agents receive it), runs
:meth:`AgentCore.step`, and the plant integrates its command over the tick (zero-order hold):
the wheel torques, or with the scenario's velocity interface the desired velocities through
the robots' velocity response (:meth:`Plant.follow`).

With a sensing model (the scenario's ``sensing:`` block, :mod:`coverage_sim.world.sensing`)
each agent takes, at tick k, what its sensor published (:meth:`AgentCore.observe`), steps
for the time its tick measurement gives (:func:`step_time`) on what it knows of itself then
(:meth:`AgentCore.own_state`), and its team mates see that state, as in the lockstep graph:
the same stamps (rounded to the nanosecond) and measured intervals as the agent nodes. An
agent that has nothing yet (the first ticks of a latency) sends no command. Metrics are of
the true states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coverage_agents.core.agent_core import AgentCore, StepJob, step_together
from coverage_agents.core.estimation import Measurement, step_time
from coverage_agents.core.state import RobotState
from coverage_agents.messages.ros_math import observed_stamp, observed_yaw
from coverage_sim.world.metrics import ContactCounter, coverage_frame
from coverage_sim.world.plant import Plant
from coverage_sim.world.scenario import Scenario
from coverage_sim.world.sensing import Sensors


@dataclass(frozen=True)
class ReferenceResult:
    """Trajectories and metrics; arrays indexed by tick (T + 1 samples, T torque rows)."""

    t: NDArray[np.float64]          # (T+1,) [s]
    states: NDArray[np.float64]     # (T+1, n, 5): x, y, theta, v, w
    torques: NDArray[np.float64]    # (T, n, 2): right, left [N m] (0: velocity interface)
    commands: NDArray[np.float64]   # (T, n, 2): the desired v [m/s], w [rad/s] of each step
    H: NDArray[np.float64]          # (T+1,)
    mse: NDArray[np.float64]        # (T+1,) [m^2]
    min_distance: NDArray[np.float64]  # (T+1,) [m]
    collisions: int
    boundary_exits: int
    max_error_final: float          # max_i |p_i - C_Vi| at the end [m]
    #: With a sensing model: (T, n, 5) what each agent took for its state at each step
    #: (x, y, theta, v, w; NaN where it did not step), and the errors of the measurements
    #: published (:meth:`Sensors.errors`).
    estimates: NDArray[np.float64] | None = None
    measured_errors: dict[str, float] | None = None


def initial_state(scenario: Scenario) -> NDArray[np.float64]:
    """(n, 5) initial plant state: the scenario's poses at rest."""
    n = scenario.n_robots
    return np.column_stack([scenario.initial_poses, np.zeros((n, 2))])


def simulate(scenario: Scenario, ticks: int | None = None, metrics_every: int = 1,
             kinematic: bool = False) -> ReferenceResult:
    """Run the scenario for ``ticks`` control ticks (default: its duration).

    Metrics (H, MSE, min distance) are computed every ``metrics_every`` ticks and held in
    between; collisions are counted at every tick. ``kinematic`` replaces the dynamics by
    perfect velocity tracking (Assumption 4): each tick the robots move with the desired
    velocities of the kinematic law, held over the tick (torques are then reported as 0), as
    velocity-commanded robots with a zero time constant do.
    """
    n = scenario.n_robots
    ticks = scenario.ticks if ticks is None else ticks
    dt = scenario.period
    agents = [AgentCore(scenario.agent(i)) for i in range(n)]
    for agent in agents:   # the run's densities, as each agent receives them
        for update in scenario.density_program:
            agent.densities.add(update)
    densities = scenario.densities()   # the one in force, for the metrics
    velocity = kinematic or scenario.command_interface == 'velocity'
    lag = 0.0 if kinematic else scenario.velocity_time_constant
    plant = Plant([scenario.plant] * n, initial_state(scenario), scenario.substeps)
    counter = ContactCounter(np.full(n, scenario.radius), scenario.domain)
    states = np.empty((ticks + 1, n, 5))
    torques = np.empty((ticks, n, 2))
    commands = np.empty((ticks, n, 2))
    hs = np.empty(ticks + 1)
    mses = np.empty(ticks + 1)
    dmin = np.empty(ticks + 1)
    frame = None
    sensors = None if scenario.sensing.exact else \
        Sensors(scenario.sensing, n, scenario.control_rate, scenario.seed)
    if sensors is not None and sensors.samples_per_tick > 1:
        plant.trace(sensors.samples_per_tick)
    estimates = np.full((ticks, n, 5), np.nan) if sensors is not None else None
    last_step: list[float | None] = [None] * n   # [s] each agent's previous step (sensing)
    for k in range(ticks + 1):
        s = plant.state
        states[k] = s
        counter.update(s[:, :2])
        # The time of tick k as the agents read it from their odometry's stamp.
        t = observed_stamp(k * dt)
        density = densities.in_force(t).at(t)
        if frame is None or k % metrics_every == 0 or k == ticks:
            frame = coverage_frame(s[:, :2], scenario.domain, density)
        hs[k], mses[k], dmin[k] = frame.H, frame.mse, frame.min_distance
        if k == ticks:
            break
        if sensors is None:
            robots = [RobotState(i, float(s[i, 0]), float(s[i, 1]),
                                 observed_yaw(float(s[i, 2])), float(s[i, 3]), float(s[i, 4]),
                                 radius=scenario.radius, stamp=t) for i in range(n)]
            # All robots' steps in one call, each bit for bit its step alone
            # (step_together): the cells integrated in one pass, the states checked once.
            jobs: list[StepJob] = [(agent, robots[i], robots, t, None)
                                   for i, agent in enumerate(agents)]
            stepping = list(range(n))
        else:
            samples = plant.samples if sensors.samples_per_tick > 1 else s[None]
            jobs, stepping = _sensed_jobs(agents, sensors.tick(k, samples), last_step,
                                          scenario.sensing.latency)
            assert estimates is not None
            for job, i in zip(jobs, stepping, strict=True):
                own = job[1]
                estimates[k, i] = (own.x, own.y, own.theta, own.v, own.w)
        steps = step_together(jobs)
        torques[k] = 0.0
        for i, res in zip(stepping, steps, strict=True):
            torques[k, i] = (res.tau_right, res.tau_left)
            commands[k, i] = (res.command.v, res.command.w)
        if k > 0:   # a robot that did not step keeps its last command (a velocity driver)
            held = np.setdiff1d(np.arange(n), stepping)
            commands[k, held] = commands[k - 1, held]
        elif len(stepping) < n:
            commands[k, np.setdiff1d(np.arange(n), stepping)] = 0.0
        if velocity:
            torques[k] = 0.0
            plant.follow(commands[k], dt, lag)
        else:
            plant.step(torques[k], dt)
    assert frame is not None
    return ReferenceResult(t=np.arange(ticks + 1, dtype=np.float64) * dt, states=states,
                           torques=torques, commands=commands, H=hs,
                           mse=mses, min_distance=dmin, collisions=counter.collisions,
                           boundary_exits=counter.boundary_exits,
                           max_error_final=float(frame.errors.max()), estimates=estimates,
                           measured_errors=None if sensors is None else sensors.errors())


def received(measurement: Measurement) -> Measurement:
    """A published measurement as its receiver decodes it: the heading through the
    quaternion (stamps are rounded to the nanosecond already).
    """
    pose = measurement.pose
    if pose is None:
        return measurement
    return Measurement(measurement.stamp, (pose[0], pose[1], observed_yaw(pose[2])),
                       measurement.twist)


def _sensed_jobs(agents: list[AgentCore], published: list[list[Measurement]],
                 last_step: list[float | None], latency: float
                 ) -> tuple[list[StepJob], list[int]]:
    """The steps of one tick with a sensing model, as the agent nodes take them: each agent
    takes what was published to it and, on its tick measurement (the last, with or without
    a pose), steps for its :func:`step_time` on :meth:`AgentCore.own_state`; the team sees
    the states of those that step. Returns the jobs and the ids of the robots stepping.
    """
    owns: list[tuple[int, RobotState, float]] = []
    for i, agent in enumerate(agents):
        if not published[i]:
            continue
        for m in published[i]:
            agent.observe(received(m))
        now = step_time(published[i][-1].stamp, latency)
        own = agent.own_state(now)
        if own is not None:
            owns.append((i, own, now))
    team = [own for _, own, _ in owns]
    jobs: list[StepJob] = []
    for i, own, now in owns:
        previous = last_step[i]
        jobs.append((agents[i], own, team, now, None if previous is None else now - previous))
        last_step[i] = now
    return jobs, [i for i, _, _ in owns]
