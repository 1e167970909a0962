"""How an agent node is built: its parameters, checked, and its ROS endpoints.

:class:`AgentSetup` is a part of :class:`~coverage_agents.nodes.agent_node.CoverageAgent`
(a mixin of the node). It reads the core's parameters (:data:`AGENT_PARAMETERS`) and the
node's own (:data:`EXTRA_PARAMETERS`: the team, the waits, fault injection, the readers' QoS,
authentication), and creates the writers, readers and timers the other parts use, in one
fixed order.
"""

from __future__ import annotations

import math
from typing import Any

from coverage_msgs.msg import AgentState, CoverageStatus, Tags, WheelTorques
from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.broadcast import Broadcaster
from coverage_agents.core.config import (
    AGENT_PARAMETERS,
    COMMAND_TAGS_TOPIC,
    COMMAND_TOPICS,
    READ_ONLY,
    agent_config,
)
from coverage_agents.messages.auth import (
    AUTH_PARAMETERS,
    OFF_WARNING,
    Signer,
    Verifier,
    key_from_parameters,
)
from coverage_agents.nodes.density_intake import DensityIntake
from coverage_agents.nodes.pose_intake import MEASUREMENT_READERS
from coverage_agents.nodes.ros_common import (
    AGENT_STATES_TOPIC,
    CLOCK_READER,
    CLOCK_TOPIC,
    FIRST_TICK_TIMEOUT,
    ODOMETRY_TAGS_TOPIC,
    RELIABLE,
    STATE_READERS,
    STATUS_TOPIC,
    STREAM_LATCHED,
    declare,
    robot_name,
)

EXTRA_PARAMETERS = {
    'expected_robots': (0, 'Team size: at tick 0 wait for robots 0..n-1 (0: only those heard).'),
    'neighbour_timeout': (1.0, 'Wall seconds to wait for the neighbours of a tick; 0: no wait.'),
    'first_tick_timeout': (FIRST_TICK_TIMEOUT, 'Wall seconds the first step waits for the '
                                               'expected robots (used when neighbour_timeout '
                                               '> 0): discovery may still be matching.'),
    'odom_timeout': (10.0, 'Wall seconds without odometry after which the agent exits (3).'),
    'status_period': (0.0, 'Real time: seconds of sim time between two CoverageStatus of the '
                           'agent, which also goes out at once when what it counts or says '
                           'beyond its step changes (braking, density, rejections, '
                           'impersonations, suspects, writers, neighbours); 0: every tick '
                           '(lockstep always).'),
    'state_drop_probability': (0.0, 'Fault injection: fraction of received neighbour states '
                                    'dropped at random, in [0, 1).'),
    'state_delay': (0.0, 'Fault injection: wall seconds a received neighbour state is held '
                         'before it is used, >= 0.'),
    'fault_seed': (0, 'Seed of the random drops (combined with robot_id).'),
    'state_reliability': ('reliable', 'QoS of the reader of /coverage/agent_states: reliable '
                                      '(every state, and the latest at once on a restart; '
                                      'lockstep needs it) or best_effort (the newest only, no '
                                      'acknowledgements: cheaper in real time).'),
    **AUTH_PARAMETERS,
    'measurement_reliability': ('reliable', 'QoS of the reader of its own measurements (odom '
                                            'or pose): reliable (lockstep needs every one; '
                                            'matches reliable writers only) or best_effort '
                                            '(matches every writer: motion-capture drivers '
                                            'publish with the sensor-data QoS).'),
}


#: Read once, when the node's endpoints are made: a change at run time would do nothing.
EXTRA_READ_ONLY = {'expected_robots', 'state_reliability', 'measurement_reliability',
                   *AUTH_PARAMETERS}


class AgentSetup:
    """The construction of an agent node (a mixin of it; see the module docstring)."""

    def read_parameters(self) -> dict[str, Any]:
        """Declare and check every parameter; set the configuration, the core, the team, the
        waits, the fault injection, the readers' QoS and the key. Returns the node's own
        parameters (:data:`EXTRA_PARAMETERS`) by name. ValueError names a bad parameter.
        """
        params = {name: declare(self, name, default, text, name in READ_ONLY)
                  for name, (default, text) in AGENT_PARAMETERS.items()}
        extra = {name: declare(self, name, default, text, name in EXTRA_READ_ONLY)
                 for name, (default, text) in EXTRA_PARAMETERS.items()}
        self.config = agent_config(params)  # ValueError names the bad parameter
        self.core = AgentCore(self.config)
        self.broadcaster = Broadcaster(self.config.broadcast)
        self.robot_id = self.config.robot_id
        self.name = robot_name(self.robot_id)
        self.read_waits(extra)
        self.read_fault_injection(extra)
        self.read_readers(extra)
        # ValueError names the parameter: no key, an unusable key file, a robot not its team's
        self.key = key_from_parameters(extra['authentication'], extra['key_file'],
                                       [self.robot_id])
        self.signer = Signer(self.key)
        self.verifier = Verifier(self.key) if self.key is not None else None
        return extra

    def read_waits(self, extra: dict[str, Any]) -> None:
        """Set whom the agent waits for (the robots expected, the highest id of the team) and
        how long (wall seconds: the neighbours, the first tick, the odometry); a lockstep
        wait refuses event-triggered broadcasts.
        """
        self.expected = set(range(int(extra['expected_robots']))) - {self.robot_id}
        # The highest id of the team (None: the team is whoever is heard), for every state.
        self.team_max = max(self.expected | {self.robot_id}) if self.expected else None
        self.neighbour_timeout = float(extra['neighbour_timeout'])
        if self.neighbour_timeout > 0 and not self.config.broadcast.every_tick:
            raise ValueError('broadcast_drift: event-triggered broadcasts need real time '
                             '(neighbour_timeout 0): in lockstep every robot waits for every '
                             'state of every tick')
        self.first_tick_timeout = max(float(extra['first_tick_timeout']), self.neighbour_timeout)
        self.odom_timeout = float(extra['odom_timeout'])
        self.status_period = float(extra['status_period'])
        if not (math.isfinite(self.status_period) and self.status_period >= 0.0):
            raise ValueError(f'status_period must be a number of seconds >= 0, got '
                             f'{self.status_period}')
        if self.status_period > 0.0 and self.neighbour_timeout > 0:
            raise ValueError('status_period: a lockstep agent answers every tick with its '
                             'status (neighbour_timeout > 0: the runner waits for them); only '
                             'real time (neighbour_timeout 0) may send fewer')

    def read_fault_injection(self, extra: dict[str, Any]) -> None:
        """Set the fraction of neighbour states dropped and their delay, both checked."""
        self.drop_probability = float(extra['state_drop_probability'])
        self.delay = float(extra['state_delay'])
        if not 0.0 <= self.drop_probability < 1.0:
            raise ValueError(f'state_drop_probability must be in [0, 1), got '
                             f'{self.drop_probability}')
        if not (math.isfinite(self.delay) and self.delay >= 0.0):
            raise ValueError(f'state_delay must be >= 0, got {self.delay}')

    def read_readers(self, extra: dict[str, Any]) -> None:
        """Set the QoS of the reader of the states and of the own measurements, both checked."""
        if extra['state_reliability'] not in STATE_READERS:
            raise ValueError(f'state_reliability must be one of {sorted(STATE_READERS)}, got '
                             f'{extra["state_reliability"]!r}')
        self.states_qos = STATE_READERS[extra['state_reliability']]
        if extra['measurement_reliability'] not in MEASUREMENT_READERS:
            raise ValueError(f'measurement_reliability must be one of '
                             f'{sorted(MEASUREMENT_READERS)}, got '
                             f'{extra["measurement_reliability"]!r}')
        self.measurement_qos = MEASUREMENT_READERS[extra['measurement_reliability']]

    def make_writers(self) -> None:
        """Create the writers: the command (and its tags), the state and the status."""
        # The command: wheel torques, or for a velocity-commanded robot (v_d, w_d) on cmd_vel
        # (diff_drive_controller's default topic in Jazzy), its tags on cmd_vel_tags beside.
        self.command_pub = self.create_publisher(
            *((TwistStamped, COMMAND_TOPICS['velocity'])
              if self.config.command_interface == 'velocity'
              else (WheelTorques, COMMAND_TOPICS['torque'])), RELIABLE)
        self.command_tags_pub = None
        if self.config.command_interface == 'velocity' and self.key is not None:
            self.command_tags_pub = self.create_publisher(Tags, COMMAND_TAGS_TOPIC, RELIABLE)
        self.state_pub = self.create_publisher(AgentState, AGENT_STATES_TOPIC,
                                              STREAM_LATCHED)
        # Latched: a reader whose match reaches this writer only after the run (a lockstep
        # run of 5 robots may be over in 0.7 s wall) still gets the last STREAM_DEPTH statuses;
        # volatile, coverage run's watcher heard nothing from 1 to 4 of 5 robots in 5 of 14
        # such runs and waited 10 s for their answer to the last tick.
        self.status_pub = self.create_publisher(CoverageStatus, STATUS_TOPIC, STREAM_LATCHED)

    def make_readers(self, subscribe_states: bool) -> None:
        """Create the readers: the own measurements and, unless a container reads them for
        its agents (``subscribe_states`` False), the densities, the states and the clock (or
        with authentication the odometry's tags).
        """
        # Raw subscriptions: the two messages of every tick are decoded by
        # coverage_agents.messages.wire (a few us) instead of rclpy building message objects
        # (43 us and 270 us).
        # Its own measurements: odometry, or a motion-capture pose (pose_intake).
        self.odom_sub = self.create_subscription(
            self.intake.message_type, self.intake.topic, self.on_odom, self.measurement_qos,
            raw=True)
        if subscribe_states:   # (a container has one intake for its agents)
            self.density_intake = DensityIntake(self, [self], self.verifier)
            self.create_subscription(AgentState, AGENT_STATES_TOPIC, self.on_state_data,
                                     self.states_qos, raw=True)
            # With authentication the odometry's tags are the clock (as many receptions).
            if self.key is None:
                self.create_subscription(ClockMsg, CLOCK_TOPIC, self.on_clock_data,
                                         CLOCK_READER, raw=True)
            else:
                self.create_subscription(Tags, ODOMETRY_TAGS_TOPIC, self.on_odometry_tags_data,
                                         RELIABLE, raw=True)

    def make_timers(self) -> None:
        """Create the wall-clock timers: the neighbour deadline (cancelled until a step
        waits), the odometry watchdog and, with delayed states, their release.
        """
        # Wall-clock timers, few wake-ups: every idle wake-up of an rclpy executor costs
        # milliseconds of Python, and N agents share two cores. The neighbour deadline timer
        # runs only while a step waits; the watchdog checks the odometry a few times per
        # timeout; delayed states (fault injection only) are released every 10 ms.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.deadline_timer = self.create_timer(max(self.neighbour_timeout, 1e-3),
                                                self.on_deadline, clock=steady)
        self.deadline_timer.cancel()
        self.deadline_armed = False   # mirrors the timer (is_canceled() costs a lock and a call)
        self.create_timer(min(1.0, max(0.05, self.odom_timeout / 4)) if self.odom_timeout > 0
                          else 1.0, self.on_watchdog, clock=steady)
        if self.delay > 0:
            self.create_timer(0.01, self.on_delayed, clock=steady)

    def log_start(self) -> None:
        """Log the gains, the rate and the key (without one, the warning that nothing is
        authenticated).
        """
        if self.key is None:
            self.get_logger().error(OFF_WARNING)
        self.get_logger().info(
            f'{self.name}: k_v={self.config.k_v} k_w={self.config.k_w} '
            f'K={self.config.k_torque} avoidance={self.config.avoidance} '
            f'rate={self.config.control_rate} Hz, '
            + (f'signing with the key of {self.key.team_text()} ({self.key.path}), '
               if self.key is not None else '') + 'waiting for odometry')
