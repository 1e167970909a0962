"""Settings of one agent: the single table of its parameters, their defaults and checks.

The same names are the agent node's ROS parameters, the keys of a scenario's ``controller``
section and the fields of :class:`AgentConfig`; the domain and the density travel as flat
arrays (``domain_vertices``, ``density_*``) so that they fit ROS parameter types.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from coverage_agents.core.broadcast import BroadcastPolicy
from coverage_agents.core.density import Density, density_from_config
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.estimation import SensorModel
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.core.integration import METHODS
from coverage_agents.core.validation import StateBounds, motion_slack

#: name -> (default, description). Types follow the defaults (float, int, bool, str, list).
AGENT_PARAMETERS: dict[str, tuple[Any, str]] = {
    'robot_id': (0, 'Id of this robot (namespace robot_<id>), >= 0.'),
    'frame_id': ('world', 'World frame of poses, cells and centroids.'),
    'radius': (0.08, 'Physical radius r of the robot disk [m].'),
    'mass': (1.0, "Controller's model of the robot mass m [kg]."),
    'inertia': (0.5, "Controller's model of the yaw inertia I [kg m^2]."),
    'wheel_radius': (0.03, "Controller's model of the wheel radius r_w [m]."),
    'half_wheelbase': (0.0, 'Half wheel base L [m]; 0 means 0.85 * radius (paper).'),
    'friction_v': (0.0, "Controller's model of viscous friction on v [N s/m]."),
    'friction_w': (0.0, "Controller's model of viscous friction on w [N m s/rad]."),
    'k_v': (3.0, 'Linear gain k_v of (18) [1/s], > 0.'),
    'k_w': (6.0, 'Angular gain k_w of (19) [1/s], > 0.'),
    'k_torque': (10.0, 'Velocity tracking gain K of (41) [1/s], > 0.'),
    'command_interface': ('torque', 'What the robot takes: torque (the computed torque (41) '
                                    'on wheel_torques) or velocity (v_d, w_d of the kinematic '
                                    'law after avoidance and limits, as '
                                    'geometry_msgs/TwistStamped on cmd_vel).'),
    'heading_feedforward': (False, 'Add the finite-difference d(theta_d)/dt of Remark 1.'),
    'density_feedforward': (False, 'Track a moving density: steer to C + (dC/dt) / k_v, dC/dt '
                                   'the rate of the centroid of the cell under the moving '
                                   "density (Lee et al., T-RO 2015); off: the paper's law."),
    'centroid_feedforward': (False, 'Steer to C + (dC/dt) / k_v, dC/dt the whole motion of '
                                    "the cell's centroid (the robot's, the neighbours' and the "
                                    "density's: the cell one period ahead along their arcs; "
                                    'Lee et al., T-RO 2015): faster convergence, after a '
                                    'density switch too; not with density_feedforward; off: '
                                    "the paper's law."),
    'density_horizon': (60.0, 'A density on /coverage/density stamped more than this [s] '
                              'ahead of the clock is rejected (far in the future), > 0.'),
    'avoidance': ('none', "Collision avoidance: none, potential (the paper's (26)-(32), with "
                          'the domain edges as obstacles) or barrier (safety filter on v, '
                          'coverage_agents/core/barrier.py).'),
    'avoidance_step': ('implicit', 'Sampling of the potential mode: implicit (stable in the '
                                   'stiff band, README) or explicit (as printed; chatters).'),
    'barrier_gain': (5.0, 'gamma of the barrier mode, dh/dt >= -gamma h [1/s], > 0.'),
    'barrier_margin': (0.01, 'Barrier mode: kept distance beyond contact (2r, or r from an '
                             'edge) [m], >= 0.'),
    'reversing_heading': (True, 'Steer the heading error modulo pi: v_d is bidirectional, a '
                                'robot backs up instead of turning round (README).'),
    'heading_radius': (0.01, 'Below this rho [m] w_d is scaled by rho / heading_radius (the '
                             'heading to a goal mm away is noise); 0: unscaled (paper).'),
    'goal_tolerance': (0.0, 'Stand still while the error rho of the law is below this [m] '
                            '(resume above twice it); 0: never (the paper).'),
    'velocity_reference': ('ramp', 'What (42) tracks: ramp (first-order hold of the commands, '
                                   'exact slope) or difference (backward difference; '
                                   'overshoots a jump of the command).'),
    'repulsion_radius': (0.0, 'R_r [m], 2r < R_r < R_d; 0 means 1.3 * 2r (DESIGN s5).'),
    'detection_radius': (0.0, 'R_d [m], > R_r; 0 means 3r (paper).'),
    'repulsion_gradient_max': (1.0e6, 'Saturation of each pair gradient of V_a [m], > 0: only '
                                      'to keep it finite; a low cap makes near-contact pairs '
                                      'equal, so a robot can be squeezed into one.'),
    'v_max': (0.0, 'Limit on |v_d| [m/s]; 0 means none.'),
    'w_max': (0.0, 'Limit on |w_d| [rad/s]; 0 means none.'),
    'torque_max': (0.0, 'Limit on each |wheel torque| [N m]; 0 means none.'),
    'integration_method': ('exact', 'Cell integrals: exact (Green) or grid (paper).'),
    'grid_resolution': (0.01, 'Grid spacing of the grid method [m], > 0.'),
    'comm_range': (0.0, 'Communication range [m]; 0 means unlimited (paper).'),
    'control_rate': (20.0, 'Control rate [Hz], > 0.'),
    'max_speed_accepted': (10.0, 'States (own odometry, neighbours) claiming |v| above this '
                                 '[m/s] are rejected as no robot state, > 0.'),
    'max_yaw_rate_accepted': (100.0, 'States claiming |w| above this [rad/s] are rejected, '
                                     '> 0.'),
    'staleness': (0.5, 'A neighbour state older than this [s, sim time] no longer counts as '
                       'its robot (an obstacle where it was last heard until it is heard '
                       'again), > 0; an own measurement older than measurement_latency + this '
                       'is rejected.'),
    'broadcast_drift': ([0.0, 0.0, 0.0, 0.0], 'Event-triggered broadcasts: the state goes out '
                                              "when the team's prediction of it drifts beyond "
                                              '[position m, heading rad, speed m/s, yaw rate '
                                              'rad/s]; position 0: every tick.'),
    'broadcast_heartbeat': (0.25, 'Event-triggered broadcasts: the longest silence [s], '
                                  '< staleness.'),
    'pose_input': ('odometry', 'What the robot measures itself by: odometry '
                               '(nav_msgs/Odometry on odom: pose and body velocities) or pose '
                               '(geometry_msgs/PoseStamped on pose, as a motion-capture driver '
                               'publishes it; the velocities are estimated from the poses).'),
    'position_noise': (0.0, "Controller's model of its measurements: standard deviation of "
                            'a measured position per coordinate [m], >= 0. With every *_noise '
                            '0 (and odometry) the measurements are taken as they come; else '
                            'an estimator filters them (docs/sensing.md).'),
    'heading_noise': (0.0, 'Standard deviation of a measured heading [rad], >= 0.'),
    'velocity_noise': (0.0, 'Standard deviation of a measured forward speed [m/s], >= 0.'),
    'yaw_rate_noise': (0.0, 'Standard deviation of a measured yaw rate [rad/s], >= 0.'),
    'measurement_latency': (0.0, 'Age of a measurement when it arrives [s], >= 0: the robot '
                                 'steps for stamp + this, predicting its state over it.'),
    'model_acceleration_noise': (0.0002, 'Estimator: standard deviation of the forward '
                                       'acceleration its drive model does not know, with no '
                                       'torque [m/s^2], > 0.'),
    'model_yaw_acceleration_noise': (0.002, 'Estimator: the same for the yaw acceleration '
                                          '[rad/s^2], > 0.'),
    'model_acceleration_error': (0.1, 'Estimator: the share of a commanded acceleration its '
                                      'drive model may get wrong, >= 0.'),
    'safety_sigmas': (4.0, 'With the estimator: the safety distances of both avoidance modes '
                           'grow by this many standard deviations of the estimated positions, '
                           '>= 0.'),
    'hold_sigmas': (3.0, 'With the estimator: a robot standing still resumes only when its '
                         'error exceeds twice the goal tolerance by this many standard '
                         'deviations of what the noise makes of it, >= 0.'),
    'domain_vertices': ([0.0, 0.0, 2.0, 0.0, 2.0, 2.0, 0.0, 2.0],
                        'Convex domain, flat [x0, y0, x1, y1, ...] [m].'),
    'density_type': ('gaussian_mixture', 'uniform or gaussian_mixture.'),
    'density_normalization': ('paper', 'paper (1/(sigma sqrt(2 pi))), pdf or none.'),
    'density_offset': (0.0, 'Constant added to phi (uniform: its value).'),
    'density_weights': ([1.0], 'Weights of the Gaussian components.'),
    'density_means': ([1.0, 1.0], 'Means, flat [x0, y0, x1, y1, ...] [m].'),
    'density_sigmas': ([0.2], 'Isotropic sigma per component [m]; 0 where a covariance is given.'),
    'density_covariances': ([0.0], 'Full covariances, flat [a, b, b, c] per component, or [0].'),
}

READ_ONLY = {'robot_id', 'frame_id', 'radius', 'control_rate', 'domain_vertices',
             'density_type', 'density_normalization', 'density_offset', 'density_weights',
             'density_means', 'density_sigmas', 'density_covariances', 'integration_method',
             'avoidance', 'avoidance_step', 'velocity_reference', 'command_interface',
             'density_feedforward', 'centroid_feedforward', 'density_horizon',
             'broadcast_drift', 'broadcast_heartbeat', 'pose_input', 'position_noise',
             'heading_noise', 'velocity_noise', 'yaw_rate_noise', 'measurement_latency',
             'model_acceleration_noise', 'model_yaw_acceleration_noise',
             'model_acceleration_error', 'safety_sigmas', 'hold_sigmas'}

#: The parameters that describe the density (a scenario's ``density`` block sets them).
DENSITY_PARAMETERS = ('density_type', 'density_normalization', 'density_offset',
                      'density_weights', 'density_means', 'density_sigmas',
                      'density_covariances')


@dataclass(frozen=True)
class AgentConfig:
    """Validated settings of one agent (see AGENT_PARAMETERS for meanings and units)."""

    robot_id: int
    frame_id: str
    radius: float
    model: DriveModel
    k_v: float
    k_w: float
    k_torque: float
    command_interface: str
    heading_feedforward: bool
    density_feedforward: bool
    centroid_feedforward: bool
    density_horizon: float
    avoidance: str
    avoidance_step: str
    barrier_gain: float
    barrier_margin: float
    reversing_heading: bool
    heading_radius: float
    goal_tolerance: float
    velocity_reference: str
    repulsion_radius: float
    detection_radius: float
    repulsion_gradient_max: float
    v_max: float
    w_max: float
    torque_max: float
    integration_method: str
    grid_resolution: float
    comm_range: float
    control_rate: float
    staleness: float
    broadcast: BroadcastPolicy
    domain: ConvexDomain
    density: Density
    bounds: StateBounds
    pose_input: str = 'odometry'
    sensors: SensorModel = SensorModel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0002, 0.002)
    safety_sigmas: float = 4.0
    hold_sigmas: float = 3.0

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_rate

    @property
    def speed_limit(self) -> float:
        """The fastest a robot of this team moves [m/s]: v_max, or without one the accepted
        bound max_speed_accepted (a received state faster than it is impossible).
        """
        return self.v_max if self.v_max > 0.0 else self.bounds.max_speed

    @property
    def motion_slack(self) -> float:
        """[m] what two states of one robot may differ by beyond its speed limit (round-off
        and, with noisy measurements, the errors of two estimates; :func:`motion_slack`).
        """
        return motion_slack(self.sensors.position)


#: What a robot takes as its command, and the topic (in its namespace) it takes it on.
COMMAND_INTERFACES = ('torque', 'velocity')
COMMAND_TOPICS = {'torque': 'wheel_torques', 'velocity': 'cmd_vel'}
#: Beside cmd_vel (a geometry_msgs/TwistStamped has no room for a tag): the agent's tags of
#: its velocity commands (coverage_msgs/Tags), in the robot's namespace.
COMMAND_TAGS_TOPIC = 'cmd_vel_tags'


def command_topic(robot_id: int, interface: str) -> str:
    """The absolute command topic of robot ``robot_id``: /robot_<id>/wheel_torques
    (coverage_msgs/WheelTorques) or /robot_<id>/cmd_vel (geometry_msgs/TwistStamped).
    """
    return f'/robot_{robot_id}/{COMMAND_TOPICS[interface]}'


#: What a robot measures itself by, and the topic (in its namespace) it takes it on.
POSE_INPUTS = ('odometry', 'pose')
POSE_TOPICS = {'odometry': 'odom', 'pose': 'pose'}

#: The avoidance modes; a scenario's true/false mean potential/none.
AVOIDANCE_MODES = ('none', 'potential', 'barrier')


def avoidance_mode(value: Any) -> str:
    """The avoidance mode named by ``value``: false/'none', true/'potential' or 'barrier'.

    Raises ValueError starting with 'avoidance' for anything else.
    """
    if value is False:
        return 'none'
    if value is True:
        return 'potential'
    if isinstance(value, str) and value in AVOIDANCE_MODES:
        return value
    raise ValueError(f'avoidance must be false, true or one of {AVOIDANCE_MODES}, '
                     f'got {value!r}')


def _choice(params: Mapping[str, Any], name: str, choices: tuple[str, ...]) -> str:
    value = params[name]
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f'{name} must be one of {choices}, got {value!r}')
    return value


def _num(params: Mapping[str, Any], name: str) -> float:
    value = params[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name} must be a number, got {value!r}')
    v = float(value)
    if math.isnan(v) or math.isinf(v):
        raise ValueError(f'{name} must be finite, got {v}')
    return v


def _broadcast(params: Mapping[str, Any], staleness: float) -> BroadcastPolicy:
    """The broadcast policy of ``broadcast_drift`` and ``broadcast_heartbeat``."""
    drift = _floats(params, 'broadcast_drift')
    if len(drift) != 4 or not all(math.isfinite(d) and d >= 0.0 for d in drift):
        raise ValueError(f'broadcast_drift must be 4 numbers >= 0 [position m, heading rad, '
                         f'speed m/s, yaw rate rad/s], got {drift}')
    policy = BroadcastPolicy(drift[0], drift[1], drift[2], drift[3],
                             _positive(params, 'broadcast_heartbeat'))
    if not policy.every_tick and policy.heartbeat >= staleness:
        raise ValueError(f'broadcast_heartbeat must be < staleness = {staleness} (a silent '
                         f'robot would look gone), got {policy.heartbeat}')
    return policy


def _positive(params: Mapping[str, Any], name: str) -> float:
    v = _num(params, name)
    if v <= 0.0:
        raise ValueError(f'{name} must be > 0, got {v}')
    return v


def _non_negative(params: Mapping[str, Any], name: str) -> float:
    v = _num(params, name)
    if v < 0.0:
        raise ValueError(f'{name} must be >= 0 (0 disables it), got {v}')
    return v


def _floats(params: Mapping[str, Any], name: str) -> list[float]:
    value = params[name]
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f'{name} must be a list of numbers, got {value!r}')
    out = []
    for k, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, (int, float)) or \
                not math.isfinite(float(item)):
            raise ValueError(f'{name}[{k}] must be a finite number, got {item!r}')
        out.append(float(item))
    return out


def density_config_from_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """The density configuration mapping encoded by the flat ``density_*`` parameters."""
    kind = params['density_type']
    if kind == 'uniform':
        return {'type': 'uniform', 'value': params['density_offset'] or 1.0}
    weights = _floats(params, 'density_weights')
    means = _floats(params, 'density_means')
    sigmas = _floats(params, 'density_sigmas')
    covs = _floats(params, 'density_covariances')
    n = len(weights)
    if len(means) != 2 * n:
        raise ValueError(f'density_means must hold 2 numbers per component ({2 * n}), '
                         f'got {len(means)}')
    if len(sigmas) != n:
        raise ValueError(f'density_sigmas must hold one number per component ({n}), '
                         f'got {len(sigmas)}')
    has_cov = len(covs) == 4 * n
    if not has_cov and any(c != 0.0 for c in covs):
        raise ValueError(f'density_covariances must be [0] or hold 4 numbers per component '
                         f'({4 * n}), got {len(covs)}')
    comps = []
    for k in range(n):
        comp: dict[str, Any] = {'weight': weights[k], 'mean': means[2 * k:2 * k + 2]}
        if sigmas[k] != 0.0 or not has_cov:
            comp['sigma'] = sigmas[k]
        else:
            c = covs[4 * k:4 * k + 4]
            comp['covariance'] = [c[0:2], c[2:4]]
        comps.append(comp)
    return {'type': kind, 'normalization': params['density_normalization'],
            'offset': params['density_offset'], 'components': comps}


def density_params_from_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """Flat ``density_*`` parameters for a density configuration (validated first)."""
    density_from_config(config)
    if config['type'] == 'uniform':
        return {'density_type': 'uniform', 'density_offset': float(config.get('value', 1.0)),
                'density_normalization': 'none', 'density_weights': [1.0],
                'density_means': [0.0, 0.0], 'density_sigmas': [1.0],
                'density_covariances': [0.0]}
    comps = config['components']
    has_cov = any('covariance' in c for c in comps)
    covs: list[float] = []
    if has_cov:
        for c in comps:
            cov = c.get('covariance', [[0.0, 0.0], [0.0, 0.0]])
            covs.extend(float(v) for row in cov for v in row)
    return {
        'density_type': 'gaussian_mixture',
        'density_normalization': config.get('normalization', 'paper'),
        'density_offset': float(config.get('offset', 0.0)),
        'density_weights': [float(c.get('weight', 1.0)) for c in comps],
        'density_means': [float(v) for c in comps for v in c['mean']],
        'density_sigmas': [float(c.get('sigma', 0.0)) for c in comps],
        'density_covariances': covs or [0.0],
    }


def agent_config(params: Mapping[str, Any]) -> AgentConfig:
    """Validate a full or partial parameter mapping (defaults fill the rest).

    Raises ValueError whose message starts with the name of the offending parameter.
    """
    unknown = sorted(set(params) - set(AGENT_PARAMETERS))
    if unknown:
        raise ValueError(f'unknown agent parameter(s) {unknown}')
    p = {name: default for name, (default, _) in AGENT_PARAMETERS.items()}
    p.update(params)
    robot_id = p['robot_id']
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 0:
        raise ValueError(f'robot_id must be an integer >= 0, got {robot_id!r}')
    radius = _positive(p, 'radius')
    half_wheelbase = _non_negative(p, 'half_wheelbase') or 0.85 * radius
    model = DriveModel(mass=_positive(p, 'mass'), inertia=_positive(p, 'inertia'),
                       wheel_radius=_positive(p, 'wheel_radius'), half_wheelbase=half_wheelbase,
                       friction_v=_non_negative(p, 'friction_v'),
                       friction_w=_non_negative(p, 'friction_w'))
    repulsion = _non_negative(p, 'repulsion_radius') or 1.3 * 2.0 * radius
    detection = _non_negative(p, 'detection_radius') or 3.0 * radius
    if repulsion <= 2.0 * radius:
        raise ValueError(f'repulsion_radius must be > 2 * radius = {2 * radius}, got {repulsion}')
    if detection <= repulsion:
        raise ValueError(f'detection_radius must be > repulsion_radius = {repulsion}, '
                         f'got {detection}')
    method = p['integration_method']
    if method not in METHODS:
        raise ValueError(f'integration_method must be one of {METHODS}, got {method!r}')
    for flag in ('heading_feedforward', 'density_feedforward', 'centroid_feedforward',
                 'reversing_heading'):
        if not isinstance(p[flag], bool):
            raise ValueError(f'{flag} must be true or false, got {p[flag]!r}')
    if p['density_feedforward'] and p['centroid_feedforward']:
        raise ValueError('density_feedforward and centroid_feedforward are both true: choose '
                         "one (the centroid's measured motion includes the density's)")
    if not isinstance(p['frame_id'], str) or not p['frame_id']:
        raise ValueError(f'frame_id must be a non-empty string, got {p["frame_id"]!r}')
    flat = _floats(p, 'domain_vertices')
    if len(flat) % 2:
        raise ValueError(f'domain_vertices must hold x, y pairs, got {len(flat)} numbers')
    try:
        domain = ConvexDomain.from_vertices(
            [flat[k:k + 2] for k in range(0, len(flat), 2)], name='domain_vertices')
        density = density_from_config(density_config_from_params(p), name='density')
    except KeyError as exc:  # pragma: no cover - defaults fill every key
        raise ValueError(f'missing parameter {exc}') from None
    comm = _non_negative(p, 'comm_range')
    pose_input = _choice(p, 'pose_input', POSE_INPUTS)
    sensors = SensorModel(
        position=_non_negative(p, 'position_noise'), heading=_non_negative(p, 'heading_noise'),
        velocity=_non_negative(p, 'velocity_noise'),
        yaw_rate=_non_negative(p, 'yaw_rate_noise'),
        latency=_non_negative(p, 'measurement_latency'),
        acceleration=_positive(p, 'model_acceleration_noise'),
        yaw_acceleration=_positive(p, 'model_yaw_acceleration_noise'),
        pose_only=pose_input == 'pose',
        acceleration_error=_non_negative(p, 'model_acceleration_error'))
    staleness = _positive(p, 'staleness')
    return AgentConfig(
        robot_id=robot_id, frame_id=p['frame_id'], radius=radius, model=model,
        k_v=_positive(p, 'k_v'), k_w=_positive(p, 'k_w'), k_torque=_positive(p, 'k_torque'),
        command_interface=_choice(p, 'command_interface', COMMAND_INTERFACES),
        heading_feedforward=p['heading_feedforward'],
        density_feedforward=p['density_feedforward'],
        centroid_feedforward=p['centroid_feedforward'],
        density_horizon=_positive(p, 'density_horizon'), avoidance=avoidance_mode(p['avoidance']),
        avoidance_step=_choice(p, 'avoidance_step', ('implicit', 'explicit')),
        barrier_gain=_positive(p, 'barrier_gain'),
        barrier_margin=_non_negative(p, 'barrier_margin'),
        reversing_heading=p['reversing_heading'],
        heading_radius=_non_negative(p, 'heading_radius'),
        goal_tolerance=_non_negative(p, 'goal_tolerance'),
        velocity_reference=_choice(p, 'velocity_reference', ('ramp', 'difference')),
        repulsion_radius=repulsion, detection_radius=detection,
        repulsion_gradient_max=_positive(p, 'repulsion_gradient_max'),
        v_max=_non_negative(p, 'v_max'), w_max=_non_negative(p, 'w_max'),
        torque_max=_non_negative(p, 'torque_max'), integration_method=method,
        grid_resolution=_positive(p, 'grid_resolution'),
        comm_range=comm if comm > 0.0 else math.inf,
        control_rate=_positive(p, 'control_rate'), staleness=staleness,
        broadcast=_broadcast(p, staleness), domain=domain, density=density,
        bounds=StateBounds.for_domain(domain, _positive(p, 'max_speed_accepted'),
                                      _positive(p, 'max_yaw_rate_accepted')),
        pose_input=pose_input, sensors=sensors,
        safety_sigmas=_non_negative(p, 'safety_sigmas'),
        hold_sigmas=_non_negative(p, 'hold_sigmas'))

