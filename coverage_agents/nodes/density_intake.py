"""The agents' reception of /coverage/density: check a density once, then per agent, and hand
it to each agent's core (:class:`~coverage_agents.core.density_schedule.DensitySchedule`),
which applies it at the first tick whose time is >= its stamp.

With authentication a density is first checked for the operator's signature
(:meth:`~coverage_agents.messages.auth.Verifier.density`): an unsigned or wrongly signed
one, or a replay, is rejected as any density no robot can use. A density no robot can use
(:func:`~coverage_agents.messages.density_msg.update_from_message`
and :func:`~coverage_agents.core.density_schedule.density_problem`: non-finite numbers, a
covariance that is not positive definite, no mass inside the domain, another frame, a stamp
more than ``density_horizon`` ahead of the agent's clock) is rejected with the reason,
logged and counted in each agent's ``rejected_messages``; the agents keep the density in
force. One intake serves one agent, or all the agents of a container (one reader, one log
line per density).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from coverage_msgs.msg import Density, GaussianComponent
from rclpy.node import Node

from coverage_agents.core.density_schedule import DensityUpdate, density_problem
from coverage_agents.messages.auth import Verifier
from coverage_agents.messages.density_msg import fill_message, update_from_message
from coverage_agents.nodes.ros_common import DENSITY_READER, DENSITY_TOPIC


def density_message(update: DensityUpdate) -> Density:
    """The coverage_msgs/Density of ``update``."""
    msg: Density = fill_message(Density(), update, GaussianComponent)
    return msg


def agent_clock(agent: Any) -> float:
    """The time [s] an agent's checks compare a stamp with: its newest odometry or /clock,
    else (nothing heard yet: a real robot, or before the first tick) the system time.
    """
    newest = max(agent.clock_now, agent.last_odom_stamp)
    return newest if math.isfinite(newest) and newest > 0.0 else time.time()


class DensityIntake:
    """/coverage/density for ``agents`` (CoverageAgent nodes), read by ``node``; with
    ``verifier`` (authentication) only densities the team signed.
    """

    def __init__(self, node: Node, agents: Sequence[Any], verifier: Verifier | None) -> None:
        self.agents = list(agents)
        self.verifier = verifier
        self.log = node.get_logger()
        self.accepted = 0
        self.subscription = node.create_subscription(Density, DENSITY_TOPIC, self.on_density,
                                                     DENSITY_READER)

    def on_density(self, msg: Density) -> None:
        """A density: built and checked once, then checked against each agent's frame,
        domain, clock and bounds; every agent that may use it schedules it.
        """
        forged = self.verifier.density(msg) if self.verifier is not None else None
        if forged is not None:
            return self._reject(f'density: {forged}')
        try:
            update = update_from_message(msg)
        except ValueError as exc:
            return self._reject(f'density: {exc}')
        taken = 0
        for agent in self.agents:
            cfg = agent.config
            problem = density_problem(update, cfg.frame_id, cfg.domain, agent_clock(agent),
                                      cfg.density_horizon, cfg.bounds.max_speed)
            if problem is not None:
                agent.reject(f'density of stamp {update.stamp:.3f} s: {problem}; keeping '
                             f'the density in force', _kind(problem),
                             log=agent is self.agents[0])
                continue
            agent.core.densities.add(update)
            taken += 1
        if taken:
            self.accepted += 1
            moving = ', moving' if update.moving else ''
            count = len(update.density.components)
            self.log.info(f'density of stamp {update.stamp:.3f} s ({count} Gaussian(s){moving}, '
                          f'constant {update.density.constant:g}) '
                          f'accepted by {taken} of {len(self.agents)} agent(s): in force from '
                          f'the first tick at or after its stamp')
        return None

    def _reject(self, what: str) -> None:
        for agent in self.agents:
            agent.reject(f'{what}; keeping the density in force', _kind(what),
                         log=agent is self.agents[0])


def _kind(problem: str) -> str:
    """The kind a rejection is throttled by (CoverageAgent.reject: once per 2 s per kind):
    one per kind of problem, named by its first words, so each reason is logged.
    """
    return 'density ' + ' '.join(problem.split()[:3])
