"""Container mode: one process hosting several agent nodes, as ROS 2 composition does.

Each agent is still its own rclpy Node with its own namespace (/robot_<id>) and parameters
(the shared --params-file, plus its robot_id). The process has one DDS participant, so the
container subscribes once to /coverage/agent_states (and /clock) and hands every message to
each of its agents; each agent then filters it exactly as it would alone (staleness, communication
range, its own id), so what an agent knows does not depend on how many share its process.

``agent_container --ros-args --params-file agents.yaml -p robot_ids:=[0,1,2]``
"""

from __future__ import annotations

import sys

from coverage_msgs.msg import AgentState
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from coverage_agents.agent_node import CoverageAgent
from coverage_agents.ros_common import (
    AGENT_STATES_TOPIC,
    CLOCK_READER,
    CLOCK_TOPIC,
    NO_SIM_TIME,
    STATES_QOS,
    declare,
    robot_name,
    run_node,
)
from coverage_agents.wire import decode_agent_state, decode_clock


class AgentContainer(Node):
    """Hosts the agents of ``robot_ids`` and fans the shared state topic out to them."""

    def __init__(self) -> None:
        super().__init__('agent_container', parameter_overrides=[NO_SIM_TIME])
        ids = declare(self, 'robot_ids', [0], 'Robots hosted by this process.', read_only=True)
        if not ids or len(set(ids)) != len(ids) or any(int(i) < 0 for i in ids):
            raise ValueError(f'robot_ids must be distinct ids >= 0, got {ids}')
        self.agents = [CoverageAgent(namespace=f'/{robot_name(int(i))}', robot_id=int(i),
                                     subscribe_states=False) for i in ids]
        self.hosted_nodes = self.agents
        self.create_subscription(AgentState, AGENT_STATES_TOPIC, self.on_state, STATES_QOS,
                                 raw=True)
        self.create_subscription(Clock, CLOCK_TOPIC, self.on_clock, CLOCK_READER, raw=True)
        self.get_logger().info(f'hosting robots {list(ids)}')

    def on_state(self, data: bytes) -> None:
        """One reception, decoded once, every hosted agent."""
        msg = decode_agent_state(data)
        for agent in self.agents:
            agent.on_state(msg)

    def on_clock(self, data: bytes) -> None:
        """The simulator's clock, decoded once, to every hosted agent."""
        seconds = decode_clock(data)
        for agent in self.agents:
            agent.on_clock(seconds)


def main(args: list[str] | None = None) -> int:
    """Entry point; exit codes as the agent's (2: invalid parameter, 3: no odometry)."""
    return run_node(AgentContainer, 'agent_container', args)


if __name__ == '__main__':
    sys.exit(main())
