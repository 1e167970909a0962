"""The live view: the running graph's markers and odometry served to the Foxglove app over
its WebSocket protocol (foxglove-sdk), so a run can be watched without a ROS install.

Messages are taken serialized (CDR) from DDS and forwarded as they are, on channels named
after their topics with the ROS 2 message definitions as schemas (``ros2msg``), as a
ros-foxglove-bridge would. Open the Foxglove app, "Open connection", ws://HOST:PORT.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from nav_msgs.msg import Odometry
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from coverage_agents.nodes.ros_common import (
    MARKERS_TOPIC,
    RELIABLE,
    declare,
    node_options,
    robot_name,
    run_node,
)
from coverage_sim.record.bagtypes import coverage_typestore

PARAMETERS = {
    'robot_count': (1, 'Robots whose odometry is served (/robot_<i>/odom), >= 1.'),
    'host': ('127.0.0.1', 'Address the WebSocket server binds to (0.0.0.0: every interface).'),
    'port': (8765, 'TCP port of the WebSocket server (0: any free port, logged).'),
}


def served_topics(n: int) -> list[tuple[str, Any, str]]:
    """(topic, rclpy type, ROS type name) of every topic the live view serves."""
    return [(MARKERS_TOPIC, MarkerArray, 'visualization_msgs/msg/MarkerArray'),
            *[(f'/{robot_name(i)}/odom', Odometry, 'nav_msgs/msg/Odometry')
              for i in range(n)]]


class LiveView(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        import foxglove

        super().__init__('live_view', **node_options())
        p = {k: declare(self, k, d, text, read_only=True) for k, (d, text) in PARAMETERS.items()}
        n, port = int(p['robot_count']), int(p['port'])
        if n < 1:
            raise ValueError(f'robot_count must be >= 1, got {n}')
        if not 0 <= port <= 65535:
            raise ValueError(f'port must be in 0..65535, got {port}')
        store = coverage_typestore()
        self.forwarded = 0
        for topic, msg_type, type_name in served_topics(n):
            definition, _ = store.generate_msgdef(type_name, ros_version=2)
            channel = foxglove.Channel(topic, message_encoding='cdr', schema=foxglove.Schema(
                name=type_name, encoding='ros2msg', data=definition.encode()))
            self.create_subscription(msg_type, topic,
                                     lambda data, c=channel: self.forward(c, data), RELIABLE,
                                     raw=True)
        # After the channels: a client then sees them all in the first advertisement.
        try:
            self.server = foxglove.start_server(name='nonholonomic_coverage', host=p['host'],
                                                port=port)
        except RuntimeError as exc:   # the port is taken, the host is not this machine's
            raise ValueError(f'host {p["host"]!r}, port {port}: {exc}') from None
        self.get_logger().info(f'Foxglove live view on ws://{p["host"]}:{self.server.port} '
                               f'(markers and the odometry of {n} robots)')

    def forward(self, channel: Any, data: bytes) -> None:
        """Send one serialized message to the connected Foxglove clients."""
        channel.log(data, log_time=time.time_ns())
        self.forwarded += 1

    def farewell(self) -> None:
        """Stop the WebSocket server and say what was forwarded (run_node calls it as the
        process ends).
        """
        self.server.stop()
        print(f'[live_view] forwarded {self.forwarded} messages', file=sys.stderr)


def main(args: list[str] | None = None) -> int:
    """Entry point: ``live_view --ros-args -p robot_count:=N -p port:=8765``."""
    return run_node(LiveView, 'live_view', args)


if __name__ == '__main__':
    sys.exit(main())
