"""One robot's control step, free of ROS: neighbours -> cell -> centroid -> law -> torques.

The agent node and the reference simulation both call :meth:`AgentCore.step`, so what runs on
the ROS graph is exactly what the oracle runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

from coverage_agents import avoidance
from coverage_agents.config import AgentConfig
from coverage_agents.control import (
    KinematicCommand,
    clamp,
    computed_torque,
    heading_rate,
    holds,
    kinematic_law,
    velocity_reference,
)
from coverage_agents.geometry import Cell, Point, voronoi_cell
from coverage_agents.integration import CellMoments, cell_moments


@dataclass(frozen=True)
class RobotState:
    """What is known of a robot at time ``stamp`` [s]: planar pose [m, rad] in the world
    frame, body velocities [m/s, rad/s] and physical radius [m].
    """

    robot_id: int
    x: float
    y: float
    theta: float
    v: float = 0.0
    w: float = 0.0
    radius: float = 0.0
    stamp: float = 0.0

    def is_finite(self) -> bool:
        """True when every number is finite."""
        return all(math.isfinite(value) for value in
                   (self.x, self.y, self.theta, self.v, self.w, self.radius, self.stamp))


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


class AgentCore:
    """The decentralized controller of one robot, with the little memory it needs
    (the previous desired velocities and heading, for the finite differences).
    """

    def __init__(self, config: AgentConfig) -> None:
        self.config = config
        self._previous: tuple[float, float, float] | None = None  # v_d, w_d, theta_d
        self._holding = False   # standing within the goal tolerance

    def reset(self) -> None:
        """Forget the finite-difference memory (after a restart or a long gap)."""
        self._previous = None
        self._holding = False

    def visible(self, own: RobotState, others: Sequence[RobotState],
                now: float) -> list[RobotState]:
        """The neighbour states this robot may use at ``now``: other ids, finite, not older
        than the staleness bound, within the communication range.
        """
        cfg = self.config
        out = []
        for s in others:
            if s.robot_id == own.robot_id or not s.is_finite():
                continue
            if now - s.stamp > cfg.staleness:
                continue
            if math.hypot(s.x - own.x, s.y - own.y) > cfg.comm_range:
                continue
            out.append(s)
        out.sort(key=lambda s: s.robot_id)
        return out

    def step(self, own: RobotState, others: Sequence[RobotState],
             now: float | None = None) -> StepResult:
        """One control step for the robot in state ``own`` given the neighbour states it has.

        ``now`` [s] is the time of the step (default ``own.stamp``); neighbours are filtered
        by :meth:`visible`. Returns the wheel torques and the diagnostics of the step.
        """
        start = time.perf_counter()
        cfg = self.config
        now = own.stamp if now is None else now
        neighbours = self.visible(own, others, now)
        cell = voronoi_cell((own.x, own.y), [(s.x, s.y) for s in neighbours], cfg.domain,
                            robot_id=own.robot_id,
                            neighbour_ids=[s.robot_id for s in neighbours],
                            known_range=cfg.comm_range)
        moments = cell_moments(cell.polygon, cell.generator, cfg.density,
                               cfg.integration_method, cfg.grid_resolution)
        if moments.centroid is not None:
            target = moments.centroid
        else:
            # An empty cell: outside the domain (go back in) or squeezed out (stay put).
            target = cfg.domain.project((own.x, own.y))
        dt = cfg.period
        # Avoidance hook (coverage_agents/avoidance.py): the potential enters the errors.
        others_xy = [(s.x, s.y) for s in neighbours]
        gx = gy = 0.0
        repulsing = 0
        if cfg.avoidance == 'potential':
            gx, gy, repulsing = avoidance.potential((own.x, own.y), target, others_xy,
                                                    own.robot_id,
                                                    [s.robot_id for s in neighbours], cfg)
        command = kinematic_law(own.x, own.y, own.theta, target, cfg.k_v, cfg.k_w, (gx, gy),
                                reversing=cfg.reversing_heading,
                                heading_radius=cfg.heading_radius)
        if cfg.heading_feedforward and command.rho > 0.0:
            rate = heading_rate(command.theta_d,
                                self._previous[2] if self._previous else None, dt)
            command = replace(command, w=command.w + rate)
        self._holding = holds(command.rho, self._holding, cfg.goal_tolerance)
        if self._holding:
            command = replace(command, v=0.0, w=0.0)
        v_d = clamp(command.v, cfg.v_max)
        w_d = clamp(command.w, cfg.w_max)
        # Avoidance hook: the barrier mode filters the desired speed.
        if cfg.avoidance == 'barrier':
            safe = avoidance.barrier((own.x, own.y), own.theta, others_xy, v_d, cfg)
            v_d, repulsing = safe.v, safe.active
        command = replace(command, v=v_d, w=w_d)
        ref_v, ref_w, dv_d, dw_d = velocity_reference(
            self._previous[:2] if self._previous else None, (v_d, w_d), (own.v, own.w), dt,
            ramp=cfg.velocity_reference == 'ramp')
        self._previous = (v_d, w_d, command.theta_d)
        tau_r, tau_l = computed_torque(cfg.model, own.v, own.w, ref_v, ref_w, dv_d, dw_d,
                                       cfg.k_torque)
        tau_r = clamp(tau_r, cfg.torque_max)
        tau_l = clamp(tau_l, cfg.torque_max)
        return StepResult(
            tau_right=tau_r, tau_left=tau_l, cell=cell, moments=moments, target=target,
            position_error=math.hypot(own.x - target[0], own.y - target[1]), command=command,
            neighbour_count=len(neighbours), repulsing=repulsing,
            compute_time=time.perf_counter() - start)
