"""Container mode: one process hosting several agent nodes, as ROS 2 composition does.

Each agent is still its own rclpy Node with its own namespace (/robot_<id>) and parameters
(the shared --params-file, plus its robot_id). The process has one DDS participant, so the
container subscribes once to /coverage/agent_states (and /clock, or with authentication the
odometry tags). A state is checked once, as each agent would check it alone (its tag, then
:func:`received_state_problem`, its own id, its clock, its motion, older than the one
known), and kept in one table its agents share; when an agent injects faults of
its own (dropped or delayed states), each agent gets every state itself. What an agent knows
does not depend on how many share its process (test: the same lockstep run at K = 1 and 2).

``agent_container --ros-args --params-file agents.yaml -p robot_ids:=[0,1,2]``
"""

from __future__ import annotations

import sys

from coverage_msgs.msg import AgentState, Tags
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from coverage_agents.core.agent_core import step_together
from coverage_agents.core.validation import received_state_problem
from coverage_agents.messages.auth import Verifier
from coverage_agents.messages.wire import decode_agent_state, decode_clock, decode_tags
from coverage_agents.nodes.agent_node import AUTH, CoverageAgent, neighbour_state, verify_state
from coverage_agents.nodes.agent_step import Stepper
from coverage_agents.nodes.density_intake import DensityIntake
from coverage_agents.nodes.ros_common import (
    AGENT_STATES_TOPIC,
    CLOCK_READER,
    CLOCK_TOPIC,
    NEWEST_QOS,
    NO_SIM_TIME,
    ODOMETRY_TAGS_TOPIC,
    RELIABLE,
    STATES_QOS,
    declare,
    node_options,
    robot_name,
    run_node,
)

#: [s] Real time: wall time the container waits, after an agent's step is due, for more of
#: its agents' to take them together (the driver publishes a tick's measurements within
#: about a millisecond; a command is due within a period, 50 ms).
BATCH_WINDOW = 0.003


class AgentContainer(Node):
    """Hosts the agents of ``robot_ids`` and shares one reception of the state topic."""

    def __init__(self) -> None:
        super().__init__('agent_container', **node_options(NO_SIM_TIME))
        ids = declare(self, 'robot_ids', [0], 'Robots hosted by this process.', read_only=True)
        if not ids or len(set(ids)) != len(ids) or any(int(i) < 0 for i in ids):
            raise ValueError(f'robot_ids must be distinct ids >= 0, got {ids}')
        self.agents = [CoverageAgent(namespace=f'/{robot_name(int(i))}', robot_id=int(i),
                                     subscribe_states=False) for i in ids]
        self.hosted_nodes = self.agents
        self.by_id = {agent.robot_id: agent for agent in self.agents}
        # One table for all: when the agents check a state alike (one parameter file: the
        # same frame, bounds, team and rate) and none injects faults of its own, the state is
        # checked once and kept once, and each agent is only told (CoverageAgent.heard).
        # At N = 100 in containers of 10, that is 100 checks per tick and process instead
        # of 1,000. Otherwise every agent gets every state (CoverageAgent.on_state).
        first = self.agents[0]
        alike = {(a.config.frame_id, a.config.bounds, a.team_max, a.config.control_rate,
                  a.config.staleness, a.config.speed_limit, a.key) for a in self.agents}
        self.shared = len(alike) == 1 and \
            all(a.drop_probability == 0.0 and a.delay == 0.0 for a in self.agents)
        self.table = first.table
        if self.shared:
            for agent in self.agents:
                agent.table = self.table
        self.frame_id, self.bounds = first.config.frame_id, first.config.bounds
        self.team_max = first.team_max
        # One verification for all: the first agent's key (shared mode: every agent's).
        self.verifier = Verifier(first.key) if first.key is not None else None
        # One reader for all: reliable when any hosted agent asks for it.
        reliable = any(a.states_qos is STATES_QOS for a in self.agents)
        self.create_subscription(AgentState, AGENT_STATES_TOPIC, self.on_state,
                                 STATES_QOS if reliable else NEWEST_QOS, raw=True)
        if any(a.key is None for a in self.agents):
            self.create_subscription(Clock, CLOCK_TOPIC, self.on_clock, CLOCK_READER, raw=True)
        if any(a.key is not None for a in self.agents):
            self.create_subscription(Tags, ODOMETRY_TAGS_TOPIC, self.on_odometry_tags, RELIABLE,
                                     raw=True)
        self.density_intake = DensityIntake(self, self.agents, self.verifier)
        # Real time: the steps of the agents whose measurements of a tick come together (the
        # driver publishes them one after the other) are taken together, their cells
        # integrated in one pass (10 cells: 1.1 ms instead of 5.3), after BATCH_WINDOW or once
        # every hosted agent's is due.
        self.deferred: list[CoverageAgent] = []
        self.batch_timer = self.create_timer(BATCH_WINDOW, self.flush,
                                             clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.batch_timer.cancel()
        self.batch_armed = False
        self.batches = self.batched_steps = 0
        for agent in self.agents:
            agent.batch = self
        self.get_logger().info(f'hosting robots {list(ids)}' +
                               ('' if self.shared else ' (each checks every state itself)'))

    def reject(self, what: str, kind: str, but: int | None = None) -> None:
        """A state every hosted agent rejects (but robot ``but``): each counts it, one logs."""
        for agent in self.agents:
            if agent.robot_id != but:
                agent.reject(what, kind, log=agent is self.agents[0])

    def on_state(self, data: bytes) -> None:
        """One reception, decoded once; checked and kept once, or handed to every agent."""
        msg = decode_agent_state(data)
        if not self.shared:
            for agent in self.agents:
                agent.on_state(msg, data=data)
            return None
        if msg is None:
            return self.reject(f'malformed agent state ({len(data)} bytes)', 'malformed')
        forged, replayed = verify_state(self.verifier, msg, data=data)
        if forged is not None:
            return self.reject(forged, AUTH)
        problem = received_state_problem(msg, self.frame_id, self.bounds, self.team_max)
        if problem:
            return self.reject(*problem)
        robot_id = msg.robot_id
        state = neighbour_state(msg)
        owner = self.by_id.get(robot_id)
        if owner is not None:
            own = owner.own_state(state, replayed)
            if own is None:
                return None     # another process's: reported (and kept as an obstacle)
            # The owner's own echo is its state for the others, wherever another one is.
            tick = self.table.keep(state, force=own)
            if tick is None:
                return None     # an earlier life's, older than the one known
            due = [agent for agent in self.agents
                   if agent is not owner and agent.heard(robot_id, tick)]
            if due:
                self.step_together(due)
            return None
        if msg.impersonated and not replayed:
            self.table.mark_suspect(robot_id, msg.stamp)
        # Against the newest odometry of the process: its agents share one clock.
        if self.table.from_future(msg.stamp):
            return self.reject(f'agent state of robot {robot_id} from the future '
                               f'({msg.stamp:.3f} s)', 'input')
        tick, why, kind = self.table.admit(state, replayed)
        if tick is None:
            return self.reject(why, kind or AUTH)
        due = [agent for agent in self.agents if agent.heard(robot_id, tick)]
        if due:
            self.step_together(due)
        return None

    def defer(self, agent: Stepper) -> None:
        """A hosted agent's real-time step is due: taken with the others due at the end of
        the batch window, or now when every hosted agent's is due.
        """
        if agent not in self.deferred and isinstance(agent, CoverageAgent):
            self.deferred.append(agent)
        if len(self.deferred) == len(self.agents):
            return self.flush()
        if not self.batch_armed:
            self.batch_timer.reset()
            self.batch_armed = True
        return None

    def flush(self) -> None:
        """Take every deferred step now, together."""
        if self.batch_armed:
            self.batch_timer.cancel()
            self.batch_armed = False
        due, self.deferred = self.deferred, []
        if due:
            self.batches += 1
            self.batched_steps += len(due)
            self.step_together(due)

    def farewell(self) -> None:
        """Say how the real-time steps were batched (run_node calls it as the process ends)."""
        if self.batches:
            self.get_logger().info(f'real time: {self.batched_steps} steps taken in '
                                   f'{self.batches} batches '
                                   f'({self.batched_steps / self.batches:.2f} a batch)')

    def step_together(self, agents: list[CoverageAgent]) -> None:
        """The due steps of ``agents`` (the last awaited state of their tick just came), in
        one :func:`step_together`: their cells integrated in one pass, each result bit for
        bit the agent's alone.
        """
        taken = [(agent, job) for agent in agents if (job := agent.take_step()) is not None]
        results = step_together([job for _, (job, _, _) in taken])
        for (agent, (job, tick, interval)), result in zip(taken, results, strict=True):
            agent.finish_step(job[1], tick, interval, result)

    def on_clock(self, data: bytes) -> None:
        """The simulator's clock, decoded once, to every hosted agent (without
        authentication).
        """
        seconds = decode_clock(data)
        for agent in self.agents:
            if agent.key is None:
                agent.on_clock(seconds)

    def on_odometry_tags(self, data: bytes) -> None:
        """The driver's odometry tags of a tick, decoded once, to every hosted agent (with
        authentication).
        """
        msg = decode_tags(data)
        for agent in self.agents:
            if agent.key is not None:
                agent.on_odometry_tags(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point; exit codes as the agent's (2: invalid parameter, 3: no odometry)."""
    return run_node(AgentContainer, 'agent_container', args)


if __name__ == '__main__':
    sys.exit(main())
