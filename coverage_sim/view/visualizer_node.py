"""The visualization node: the swarm as visualization_msgs markers on /coverage/markers.

Listens to what the agents publish (their states on /coverage/agent_states, their cells and
centroids on /coverage/status) and publishes a MarkerArray at ``marker_rate`` Hz on its clock
(the sim clock with use_sim_time): see :mod:`coverage_sim.view.markers` for what is drawn. It reads
the agents' parameter file (frame, radius, avoidance radii, domain, density, team size), so
it draws what the agents use, and the density in force on /coverage/density as it changes;
only states, cells and densities an agent would accept are drawn (with authentication, states
and cells signed with the team's key first: coverage_agents.messages.auth), the others are
counted and logged.
"""

from __future__ import annotations

import math
import sys
import time

from coverage_msgs.msg import AgentState, CoverageStatus, Density
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from coverage_agents.core.config import AGENT_PARAMETERS, DENSITY_PARAMETERS, agent_config
from coverage_agents.core.density_schedule import DensitySchedule, density_problem, still
from coverage_agents.messages.auth import (
    AUTH_PARAMETERS,
    OFF_WARNING,
    Verifier,
    key_from_parameters,
)
from coverage_agents.messages.density_msg import update_from_message
from coverage_agents.messages.inbox import Inbox
from coverage_agents.messages.wire import (
    StateFields,
    StatusFields,
    decode_agent_state,
    decode_status,
)
from coverage_agents.nodes.agent_node import EXTRA_PARAMETERS
from coverage_agents.nodes.ros_common import (
    AGENT_STATES_TOPIC,
    DENSITY_READER,
    DENSITY_TOPIC,
    MARKERS_TOPIC,
    NEWEST_QOS,
    RELIABLE,
    STATUS_TOPIC,
    declare,
    node_options,
    run_node,
)
from coverage_sim.view.marker_wire import encode_marker_array
from coverage_sim.view.markers import swarm_markers, world_markers
from coverage_sim.view.swarm_view import SwarmView

#: The agents' parameters the drawing needs (the same names and meanings as theirs).
SHARED = ('frame_id', 'radius', 'avoidance', 'repulsion_radius', 'detection_radius',
          'staleness', 'max_speed_accepted', 'max_yaw_rate_accepted', 'v_max', 'domain_vertices',
          'density_horizon', 'position_noise', *DENSITY_PARAMETERS)
PARAMETERS = {
    'marker_rate': (10.0, 'Marker arrays published per second (on the node clock), > 0.'),
    'stale_after': (0.0, 'A robot whose newest state is older than this [s] is silent: drawn '
                         'grey where it was last heard, with the obstacle its team keeps '
                         "clear of; 0 means the agents' staleness."),
    'expected_robots': EXTRA_PARAMETERS['expected_robots'],
    **AUTH_PARAMETERS,
}


class Visualizer(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__('visualizer', **node_options())
        shared = {name: declare(self, name, AGENT_PARAMETERS[name][0], AGENT_PARAMETERS[name][1],
                                read_only=True) for name in SHARED}
        own = {name: declare(self, name, default, text, read_only=True)
               for name, (default, text) in PARAMETERS.items()}
        self.config = agent_config(shared)    # ValueError names the bad parameter
        rate = float(own['marker_rate'])
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f'marker_rate must be > 0, got {rate}')
        stale = float(own['stale_after']) or self.config.staleness
        if not (math.isfinite(stale) and stale > 0):
            raise ValueError(f'stale_after must be >= 0, got {own["stale_after"]}')
        team = int(own['expected_robots'])
        if team < 0:
            raise ValueError(f'expected_robots must be >= 0, got {team}')
        key = key_from_parameters(own['authentication'], own['key_file'])
        self.verifier = Verifier(key) if key is not None else None
        if key is None:
            self.get_logger().error(OFF_WARNING)
        self.view = SwarmView(frame_id=self.config.frame_id, bounds=self.config.bounds,
                              stale_after=stale, team_size=team,
                              speed_limit=self.config.speed_limit,
                              motion_slack=self.config.motion_slack)
        self.last_warning = -math.inf
        self.published = 0
        # The density in force (as the agents apply it: /coverage/density), drawn anew when
        # it changes or moves.
        self.densities = DensitySchedule(still(self.config.density,
                                               frame_id=self.config.frame_id))
        self.drawn = self.config.density
        self.world = world_markers(self.config.domain, self.drawn, self.config.frame_id)
        # Bytes (coverage_sim.view.marker_wire), not a MarkerArray: rclpy's conversion of hundreds
        # of Marker objects and thousands of Points cost most of this node's time at N = 100.
        self.pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, RELIABLE)
        # Raw: kept as bytes per robot and decoded (coverage_agents.messages.wire: a few us
        # instead of rclpy's message objects) and verified only when drawn (Inbox: of the 40
        # messages per tick at N = 20, those a drawing at marker_rate uses).
        verifier = self.verifier
        self.states: Inbox[StateFields] = Inbox(
            decode_agent_state, verifier.state if verifier is not None else None,
            'agent state', team=team)
        self.statuses: Inbox[StatusFields] = Inbox(
            decode_status, verifier.status if verifier is not None else None,
            'coverage status', team=team)
        # Best effort: a drawing needs the newest state and cell of each robot, and the
        # agents' writers need not wait for a display's acknowledgements.
        self.create_subscription(AgentState, AGENT_STATES_TOPIC, self.on_state, NEWEST_QOS,
                                 raw=True)
        self.create_subscription(CoverageStatus, STATUS_TOPIC, self.on_status, NEWEST_QOS,
                                 raw=True)
        self.create_subscription(Density, DENSITY_TOPIC, self.on_density, DENSITY_READER)
        self.create_timer(1.0 / rate, self.on_timer)
        self.get_logger().info(f'markers on {MARKERS_TOPIC} at {rate} Hz in frame '
                               f'{self.config.frame_id!r}')

    def _count(self, accepted: bool) -> None:
        if accepted:
            return
        now = time.monotonic()
        if now - self.last_warning >= 2.0:
            self.last_warning = now
            self.get_logger().warning(f'not drawn: {self.view.last_rejection} (total '
                                      f'{self.view.rejected})')

    def on_state(self, data: bytes) -> None:
        """A robot's state (serialized): kept until the next drawing (:meth:`read`)."""
        refused = self.states.add(data)
        if refused is not None:
            self._count(self.view.reject(refused))

    def on_status(self, data: bytes) -> None:
        """A robot's diagnostics (serialized): kept until the next drawing."""
        refused = self.statuses.add(data)
        if refused is not None:
            self._count(self.view.reject(refused))

    def read(self) -> None:
        """Take each robot's newest state (disk, heading) and status (cell, centroid) that
        decode and, with the team's key, verify (:class:`Inbox`); count what was refused.
        """
        states, refused = self.states.take()
        for msg in states:
            self._count(self.view.add_state(msg.robot_id, msg.name, msg.frame_id, msg.x, msg.y,
                                            msg.theta, msg.v, msg.w, msg.radius, msg.stamp))
        statuses, refused_statuses = self.statuses.take()
        for status in statuses:
            cell = status.cell()
            self._count(self.view.add_status(cell.robot_id, cell.frame_id, cell.polygon,
                                             cell.centroid, cell.stamp))
        for reason in refused + refused_statuses:
            self._count(self.view.reject(reason))

    def on_density(self, msg: Density) -> None:
        """A density: drawn from the first tick at or after its stamp, if an agent would
        take it (its signature first, with authentication; else counted and logged as the
        states that are not drawn).
        """
        cfg = self.config
        forged = self.verifier.density(msg) if self.verifier is not None else None
        if forged is not None:
            return self._count(self.view.reject(f'density: {forged}'))
        try:
            update = update_from_message(msg)
        except ValueError as exc:
            return self._count(self.view.reject(f'density: {exc}'))
        now = self.get_clock().now().nanoseconds * 1e-9
        problem = density_problem(update, cfg.frame_id, cfg.domain, now, cfg.density_horizon,
                                  cfg.bounds.max_speed)
        if problem is not None:
            return self._count(self.view.reject(f'density: {problem}'))
        self.densities.add(update)
        return None

    def on_timer(self) -> None:
        """Publish the markers of every robot, live or silent."""
        self.read()
        now = self.get_clock().now().nanoseconds * 1e-9
        density = self.densities.in_force(now).at(now)
        if density is not self.drawn:
            self.world = world_markers(self.config.domain, density, self.config.frame_id,
                                       drawn_before=len(self.drawn.components))
            self.drawn = density
        robots, went_silent = self.view.frame()
        for robot_id in went_silent:
            self.get_logger().info(f'robot {robot_id} is silent (its newest state is more than '
                                   f"{self.view.stale_after} s older than the swarm's); drawn "
                                   f'grey where it was last heard, with the obstacle its team '
                                   f'keeps clear of')
        cfg = self.config
        self.pub.publish(encode_marker_array(swarm_markers(
            robots, frame_id=cfg.frame_id, stamp=now, world=self.world,
            avoidance=cfg.avoidance, repulsion_radius=cfg.repulsion_radius,
            detection_radius=cfg.detection_radius)))
        self.published += 1

    def farewell(self) -> None:
        """Say what was drawn and refused (to stderr: the context may be shut down; run_node
        calls it as the process ends).
        """
        print(f'[visualizer] {self.published} marker arrays published; {self.view.rejected} '
              f'states or cells not drawn', file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    """Entry point: ``visualizer --ros-args --params-file agents.yaml``."""
    return run_node(Visualizer, 'visualizer', args)


if __name__ == '__main__':
    sys.exit(main())
