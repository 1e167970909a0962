"""How the simulator node is built: its parameters, checked, the plant, the sensors, and its
ROS endpoints.

:class:`SimSetup` is a part of :class:`~coverage_sim.world.simulator_node.Simulator` (a mixin
of the node). It reads :data:`PARAMETERS` (the robots and their plant, the command interface,
the waits and the modes' timing, authentication, the sensing model) and creates the writers,
readers and timers the other parts use, in one fixed order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from coverage_msgs.msg import SimStatus, Tags, WheelTorques
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

from coverage_agents.core.config import COMMAND_INTERFACES, COMMAND_TAGS_TOPIC, command_topic
from coverage_agents.core.density_schedule import program_of
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.messages.auth import (
    AUTH_PARAMETERS,
    OFF_WARNING,
    TWIST,
    Signer,
    TaggedStream,
    Verifier,
    key_from_parameters,
)
from coverage_agents.messages.wire import TwistFields
from coverage_agents.nodes.ros_common import (
    FIRST_TICK_TIMEOUT,
    ODOMETRY_TAGS_TOPIC,
    RELIABLE,
    SIM_STATUS_TOPIC,
    STREAM_LATCHED,
    robot_name,
)
from coverage_sim.world.density_feed import DensityFeed
from coverage_sim.world.metrics import ContactCounter
from coverage_sim.world.plant import Plant
from coverage_sim.world.sensing import SensingConfig, Sensors, sensing_config
from coverage_sim.world.sim_commands import WRITER_CHECK_PERIOD

PARAMETERS = {
    'robot_count': (1, 'Number of robots, ids 0..n-1.'),
    'initial_poses': ([1.0, 1.0, 1.5707963267948966], 'Flat [x, y, theta] per robot [m, rad].'),
    'radius': (0.08, 'Physical radius of every robot [m].'),
    'mass': (1.0, 'Mass of every robot [kg].'),
    'inertia': (0.5, 'Yaw inertia [kg m^2].'),
    'wheel_radius': (0.03, 'Wheel radius [m].'),
    'half_wheelbase': (0.0, 'Half wheel base [m]; 0 means 0.85 * radius.'),
    'friction_v': (0.0, 'Viscous friction on v [N s/m].'),
    'friction_w': (0.0, 'Viscous friction on w [N m s/rad].'),
    'control_rate': (20.0, 'Tick rate [Hz].'),
    'substeps': (10, 'RK4 steps per tick.'),
    'mode': ('lockstep', 'lockstep or realtime.'),
    'barrier_timeout': (2.0, 'Wall seconds a tick waits for a silent robot before dropping it.'),
    'startup_timeout': (30.0, 'Wall seconds to wait for every agent to connect at start.'),
    'first_tick_timeout': (FIRST_TICK_TIMEOUT, 'Lockstep: extra wall seconds tick 0 waits '
                                               'before dropping a silent robot (the agents '
                                               'wait this long for the first states of the others '
                                               'while discovery matches).'),
    'agent_processes': (0, 'Processes hosting the agents (container mode; 0: one per robot): '
                           'each subscribes once to the agent states.'),
    'recorder': (False, 'Also wait at start until a recorder subscribes to every topic.'),
    'status_subscribers': (0, 'Also wait at start until this many nodes subscribe to '
                              '/coverage/sim_status (coverage run: its progress watcher and the '
                              'recorder; a short run could end before they were matched).'),
    'settle_time': (1.0, 'Wall seconds to wait after everyone is connected, so that every '
                         'peer has matched every other before tick 0.'),
    'duration': (0.0, 'Sim seconds after which the simulator exits (0: run until stopped).'),
    'realtime_factor': (1.0, 'Realtime mode: sim seconds per wall second.'),
    'frame_id': ('world', 'World frame of the odometry poses.'),
    'domain_vertices': ([0.0, 0.0, 2.0, 0.0, 2.0, 2.0, 0.0, 2.0], 'Domain, for boundary exits.'),
    'torque_limit_accepted': (1e3, 'Commands with |torque| above this [N m] are rejected.'),
    'command_interface': ('torque', 'What the robots take: torque (coverage_msgs/WheelTorques '
                                    'on wheel_torques) or velocity (geometry_msgs/TwistStamped '
                                    'on cmd_vel, followed by the velocity loop of each robot).'),
    'velocity_time_constant': (0.0, 'Velocity interface: first-order lag T [s] of (v, w) '
                                    'toward the command; 0: ideal (the command at once).'),
    'velocity_limits': ([10.0, 100.0], 'Velocity interface: commands with |v| above the first '
                                       '[m/s] or |w| above the second [rad/s] are rejected.'),
    'command_timeout': (0.0, 'Realtime: a robot whose latest command answers odometry older '
                             'than this [s, sim time] is stopped until a fresh one comes; 0: '
                             'one control period (a command two ticks old would close the '
                             'velocity loop over a two-tick delay).'),
    'max_catchup_ticks': (5, 'Realtime: at most this many ticks integrated per wake-up when '
                             'the process was late (beyond, sim time falls behind the wall).'),
    'max_realtime_factor': (0.0, 'Lockstep: at most this many sim seconds per wall second (a '
                                 'tick waits for its wall time at that pace); 0: as fast as '
                                 'the robots answer.'),
    'sensing_position_noise': (0.0, 'Sensing model: std dev of a measured x and y [m].'),
    'sensing_heading_noise': (0.0, 'Sensing model: std dev of a measured heading [rad].'),
    'sensing_velocity_noise': (0.0, 'Sensing model: std dev of a measured v [m/s].'),
    'sensing_yaw_rate_noise': (0.0, 'Sensing model: std dev of a measured w [rad/s].'),
    'sensing_latency': (0.0, 'Sensing model: capture to publication [s], whole periods.'),
    'sensing_dropout': (0.0, 'Sensing model: probability a measurement is not published.'),
    'sensing_seed': (0, 'Sensing model: seed of the noise and dropouts.'),
    'sensing_pose_output': ('odometry', 'Sensing model: odometry (nav_msgs/Odometry on odom) '
                                        'or pose (geometry_msgs/PoseStamped on pose).'),
    'sensing_rate': (0.0, 'Sensing model: measurements per second and robot [Hz] (0: one per '
                          'tick).'),
    'scenario_seed': (0, 'The scenario seed (with sensing_seed, of the noise).'),
    'density_program': ('', 'The densities to publish on /coverage/density, JSON '
                            '(coverage_sim.world.density_feed; coverage run writes it from the '
                            "scenario's density_schedule and moving density); '': none."),
    **AUTH_PARAMETERS,
}


class SimSetup:
    """The construction of the simulator node (a mixin of it; see the module docstring)."""

    def read_robots(self, p: dict[str, Any]) -> None:
        """From the parameters ``p``: the robots (count, initial poses, drive model), the
        domain and its frame, the mode and the rate, checked; builds the plant and the
        contact counter. ValueError names a bad parameter.
        """
        n = int(p['robot_count'])
        if n < 1:
            raise ValueError(f'robot_count must be >= 1, got {n}')
        poses = np.asarray(p['initial_poses'], dtype=float)
        if poses.shape != (3 * n,) or not np.all(np.isfinite(poses)):
            raise ValueError(f'initial_poses must hold 3 finite numbers per robot ({3 * n}), '
                             f'got {poses.size}')
        if p['mode'] not in ('lockstep', 'realtime'):
            raise ValueError(f'mode must be lockstep or realtime, got {p["mode"]!r}')
        for k in ('control_rate', 'barrier_timeout', 'realtime_factor', 'radius'):
            if not (math.isfinite(float(p[k])) and float(p[k]) > 0):
                raise ValueError(f'{k} must be > 0, got {p[k]}')
        radius = float(p['radius'])
        model = DriveModel(float(p['mass']), float(p['inertia']), float(p['wheel_radius']),
                           float(p['half_wheelbase']) or 0.85 * radius,
                           float(p['friction_v']), float(p['friction_w']))
        flat = list(p['domain_vertices'])
        self.domain = ConvexDomain.from_vertices(
            [flat[i:i + 2] for i in range(0, len(flat), 2)], name='domain_vertices')
        state = np.column_stack([poses.reshape(n, 3), np.zeros((n, 2))])
        self.plant = Plant([model] * n, state, int(p['substeps']))
        self.n = n
        self.rate = float(p['control_rate'])
        self.dt = 1.0 / self.rate
        self.mode = p['mode']
        self.frame_id = p['frame_id']
        self.counter = ContactCounter(np.full(n, radius), self.domain)

    def read_interface(self, p: dict[str, Any]) -> None:
        """From the parameters ``p``: the command interface and the bounds of an accepted
        command (torque, velocity), and the velocity loop's lag, checked.
        """
        self.torque_limit = float(p['torque_limit_accepted'])
        self.interface = p['command_interface']
        if self.interface not in COMMAND_INTERFACES:
            raise ValueError(f'command_interface must be one of {COMMAND_INTERFACES}, got '
                             f'{self.interface!r}')
        self.lag = float(p['velocity_time_constant'])
        if not (math.isfinite(self.lag) and self.lag >= 0.0):
            raise ValueError(f'velocity_time_constant must be >= 0, got {self.lag}')
        limits = [float(v) for v in p['velocity_limits']]
        if len(limits) != 2 or not all(math.isfinite(v) and v > 0.0 for v in limits):
            raise ValueError(f'velocity_limits must be [|v| m/s, |w| rad/s] > 0, got {limits}')
        self.velocity_limits = (limits[0], limits[1])

    def read_timing(self, p: dict[str, Any]) -> None:
        """From the parameters ``p``: the waits (barrier, start-up, first tick), the
        duration, and real time's factor, command timeout and catch-up, checked.
        """
        self.barrier_timeout = float(p['barrier_timeout'])
        self.startup_timeout = float(p['startup_timeout'])
        self.first_tick_timeout = float(p['first_tick_timeout'])
        self.duration = float(p['duration'])
        self.command_timeout = float(p['command_timeout']) or self.dt
        if not (math.isfinite(self.command_timeout) and self.command_timeout > 0):
            raise ValueError(f'command_timeout must be >= 0, got {p["command_timeout"]}')
        self.max_catchup = int(p['max_catchup_ticks'])
        if self.max_catchup < 1:
            raise ValueError(f'max_catchup_ticks must be >= 1, got {self.max_catchup}')
        self.factor = float(p['realtime_factor'])
        self.max_factor = float(p['max_realtime_factor'])
        if not (math.isfinite(self.max_factor) and self.max_factor >= 0.0):
            raise ValueError(f'max_realtime_factor must be a number >= 0, got '
                             f'{p["max_realtime_factor"]}')

    def read_key(self, p: dict[str, Any]) -> None:
        """From the parameters ``p``: the team key (None: authentication off), its signer
        and its verifier.
        """
        # ValueError names the parameter (no key, an unusable key file, a robot off its team)
        self.key = key_from_parameters(p['authentication'], p['key_file'], range(self.n))
        self.signer = Signer(self.key)
        self.verifier = Verifier(self.key) if self.key is not None else None

    def make_sensors(self, p: dict[str, Any]) -> SensingConfig:
        """From the parameters ``p``: the sensing model (checked) and the sensors, which
        take the measurements of tick 0; no robot asked yet. Returns the model.
        """
        n = self.n
        sensing = sensing_config({key: p[f'sensing_{key}'] for key in (
            'position_noise', 'heading_noise', 'velocity_noise', 'yaw_rate_noise', 'latency',
            'dropout', 'seed', 'pose_output', 'rate')}, self.rate, int(p['substeps']))
        # None: the sensors report the truth on odom, every tick, at once (as before).
        self.sensors = None if sensing.exact else \
            Sensors(sensing, n, self.rate, int(p['scenario_seed']),
                    markers=self.mode == 'lockstep')
        if self.sensors is not None:
            if self.sensors.samples_per_tick > 1:
                self.plant.trace(self.sensors.samples_per_tick)
            self.sensors.take(0, self.plant.state[None])
        self.asked = np.zeros(n, dtype=bool)   # robots whose tick measurement went out
        self.first_asked = self.sensors.delay if self.sensors is not None else 0
        return sensing

    def make_writers(self, p: dict[str, Any], pose: bool) -> None:
        """Create the writers: /clock, every robot's measurements (``pose``: PoseStamped on
        pose, else Odometry on odom) and ground truth (with a sensing model), the status,
        the density feed (its program in ``p``) and, with authentication, the odometry tags.
        """
        n = self.n
        self.clock_pub = self.create_publisher(ClockMsg, '/clock',
                                               QoSProfile(depth=10,
                                                          reliability=ReliabilityPolicy.RELIABLE))
        self.odom_pubs = [self.create_publisher(PoseStamped if pose else Odometry,
                                                f'/{robot_name(i)}/{"pose" if pose else "odom"}',
                                                RELIABLE) for i in range(n)]
        self.truth_pubs = [] if self.sensors is None else [
            self.create_publisher(Odometry, f'/{robot_name(i)}/ground_truth', RELIABLE)
            for i in range(n)]
        self.status_pub = self.create_publisher(SimStatus, SIM_STATUS_TOPIC, STREAM_LATCHED)
        self.density_feed = DensityFeed(self, program_of(p['density_program']),
                                        self.mode == 'lockstep', self.barrier_timeout,
                                        self.signer)
        self.odometry_tags_pub = None
        if self.key is not None:
            self.odometry_tags_pub = self.create_publisher(Tags, ODOMETRY_TAGS_TOPIC, RELIABLE)
        self.child_frames = [f'{robot_name(i)}/base_link' for i in range(n)]

    def make_command_readers(self) -> None:
        """Create the readers of every robot's commands and, for velocity commands with
        authentication, of their tags.
        """
        n = self.n
        # Raw subscriptions: every command is decoded from its CDR bytes
        # (coverage_agents.messages.wire),
        # and the odometry is published serialized, without rclpy message objects.
        command_type, on_command = ((WheelTorques, self.on_torques) if self.interface == 'torque'
                                    else (TwistStamped, self.on_velocity))
        self.command_subs = [
            self.create_subscription(command_type, command_topic(i, self.interface),
                                     lambda data, i=i: on_command(i, data), RELIABLE, raw=True)
            for i in range(n)]
        # A velocity command counts once a tag beside it verifies (with authentication).
        self.velocity_streams: list[TaggedStream[TwistFields]] = []
        self.tag_subs = []
        if self.interface == 'velocity' and self.verifier is not None:
            self.velocity_streams = [TaggedStream(self.verifier, TWIST, i) for i in range(n)]
            self.tag_subs = [
                self.create_subscription(Tags, f'/{robot_name(i)}/{COMMAND_TAGS_TOPIC}',
                                         lambda data, i=i: self.on_velocity_tags(i, data),
                                         RELIABLE, raw=True)
                for i in range(n)]

    def make_timers(self) -> None:
        """Create the wall-clock timers: in lockstep the start-up poll and the barrier
        deadline (cancelled until tick 0 is out), in real time the tick timer; and the check
        of the command topics' writers.
        """
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        if self.mode == 'lockstep':
            # Start-up polling, then a barrier deadline timer reset at every tick: no idle
            # wake-ups in between (each costs milliseconds of rclpy's Python executor).
            self.startup_timer = self.create_timer(0.05, self.on_lockstep_timer, clock=wall)
            self.barrier_timer = self.create_timer(self.barrier_timeout, self.on_barrier_timeout,
                                                   clock=wall)
            self.barrier_timer.cancel()
            if self.max_factor > 0.0:   # the pace: its period is set to each tick's wait
                self.pace_timer = self.create_timer(self.dt / self.max_factor,
                                                    self.on_pace_timer, clock=wall)
                self.pace_timer.cancel()
        else:
            self.create_timer(self.dt / self.factor, self.on_realtime_timer, clock=wall)
        self.create_timer(WRITER_CHECK_PERIOD, self.check_writers, clock=wall)

    def log_start(self) -> None:
        """Log the robots, the mode, the rate and the key (without one, the warning that
        nothing is authenticated).
        """
        if self.key is None:
            self.get_logger().error(OFF_WARNING)
        self.get_logger().info(f'{self.n} robots, {self.mode}, {self.rate} Hz, '
                               + (f'commands signed with the key of {self.key.team_text()}, '
                                  if self.key is not None else '') + 'waiting for agents')
