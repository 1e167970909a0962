"""Scenario files: load, validate, resolve (seeded initial poses) and derive node parameters.

A scenario is a YAML mapping (see config/scenarios/). :func:`load_scenario` checks every key
before anything starts and raises :class:`ScenarioError` naming the offending field.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from coverage_agents.core.config import (
    AGENT_PARAMETERS,
    COMMAND_INTERFACES,
    DENSITY_PARAMETERS,
    AgentConfig,
    agent_config,
    avoidance_mode,
    density_params_from_config,
)
from coverage_agents.core.density import Density
from coverage_agents.core.density_schedule import (
    DensitySchedule,
    DensityUpdate,
    density_problem,
    density_program,
    split_motion,
    still,
    update_config,
    update_from_config,
)
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.core.integration import cell_moments
from coverage_agents.messages.ros_math import observed_stamp
from coverage_sim.world.sensing import SensingConfig, sensing_config


class ScenarioError(ValueError):
    """An invalid scenario; the message starts with the dotted name of the field."""


TOP_KEYS = {'name', 'description', 'seed', 'duration', 'control_rate', 'domain', 'density',
            'density_schedule', 'robots', 'robot', 'controller', 'simulator', 'network',
            'authentication', 'sensing'}
#: Fault injection on the agents' reception of neighbour states (realtime experiments).
NETWORK_KEYS = {'drop_probability', 'delay', 'seed'}
ROBOTS_KEYS = {'count', 'initial_heading', 'positions', 'clearance'}
ROBOT_KEYS = {'radius', 'mass', 'inertia', 'wheel_radius', 'half_wheelbase', 'friction_v',
              'friction_w'}
#: How the robots are commanded (one interface for the whole team) and the limits of a
#: velocity-commanded robot's driver.
ROBOT_INTERFACE_KEYS = {'command_interface', 'velocity_time_constant', 'max_speed',
                        'max_yaw_rate'}
SIMULATOR_KEYS = {'mode', 'substeps', 'barrier_timeout', 'realtime_factor', 'startup_timeout',
                  'command_timeout', 'max_catchup_ticks', 'max_realtime_factor'}
MODES = ('lockstep', 'realtime')
#: Agent parameters a scenario's controller section may not set (they come from elsewhere).
_CONTROLLER_FORBIDDEN = {'robot_id', 'radius', 'control_rate', 'domain_vertices',
                         'command_interface', 'pose_input', 'measurement_latency',
                         *DENSITY_PARAMETERS}
#: The controller's model of its sensors, from the sensing block unless the controller
#: section says otherwise (0 there: the measurements taken as they come, no estimator).
SENSOR_MODEL_KEYS = ('position_noise', 'heading_noise', 'velocity_noise', 'yaw_rate_noise')


@dataclass(frozen=True)
class Scenario:
    """A validated, resolved scenario: everything a run needs, with seeded initial poses."""

    raw: dict[str, Any]                 # the resolved mapping (what scenario.yaml stores)
    name: str
    seed: int
    duration: float                     # [s] sim time
    control_rate: float                 # [Hz]
    domain: ConvexDomain
    density: Density                    # the density at t = 0
    plant: DriveModel                   # the simulated robots' true parameters
    radius: float                       # [m]
    initial_poses: np.ndarray           # (n, 3): x [m], y [m], theta [rad]
    agent_parameters: dict[str, Any]    # parameters shared by every agent node
    mode: str
    substeps: int
    barrier_timeout: float              # [s] wall clock
    startup_timeout: float              # [s] wall clock the simulator waits for everyone
    realtime_factor: float
    network: dict[str, float]           # drop_probability, delay [s wall], seed
    command_timeout: float = 0.0        # [s] sim time, real time: older commands stop a robot
    #                                     (0: one control period)
    max_catchup_ticks: int = 5          # real time: ticks integrated per late wake-up at most
    max_realtime_factor: float = 0.0    # lockstep: sim seconds per wall second at most (0: any)
    command_interface: str = 'torque'   # torque or velocity (robot.command_interface)
    velocity_time_constant: float = 0.0  # [s] velocity robots' first-order lag (0: ideal)
    velocity_limits: tuple[float, float] = (math.inf, math.inf)  # |v| [m/s], |w| [rad/s]
    #                                     a velocity-commanded robot's driver accepts
    sensing: SensingConfig = SensingConfig()   # what the sensors report (sensing.py)
    #: The density updates of the run (density_schedule, moving components), stamps as the
    #: agents receive them (:func:`observed_stamp`); empty: the density of t = 0 throughout.
    density_program: tuple[DensityUpdate, ...] = ()
    authentication: bool = True         # sign and verify with the team's key (docs/security.md)

    @property
    def n_robots(self) -> int:
        """Number of robots."""
        return len(self.initial_poses)

    def densities(self) -> DensitySchedule:
        """A schedule of the run's densities: the one of t = 0 and every update of the
        program, as each agent holds them (:meth:`DensitySchedule.in_force` gives the one
        at a tick).
        """
        schedule = DensitySchedule(still(self.density, frame_id=self.frame_id))
        for update in self.density_program:
            schedule.add(update)
        return schedule

    @property
    def frame_id(self) -> str:
        """The world frame of the run."""
        return str(self.agent_parameters.get('frame_id', 'world'))

    def agent(self, robot_id: int) -> AgentConfig:
        """The validated configuration of agent ``robot_id``."""
        return agent_config({**self.agent_parameters, 'robot_id': robot_id})

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_rate

    @property
    def ticks(self) -> int:
        """Number of control ticks in the duration."""
        return int(round(self.duration * self.control_rate))


def _require(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in mapping:
        raise ScenarioError(f'{where}{key} is missing')
    return mapping[key]


def _check_keys(mapping: Any, allowed: set[str], where: str) -> None:
    if not isinstance(mapping, Mapping):
        raise ScenarioError(f'{where.rstrip(".") or "scenario"} must be a mapping, '
                            f'got {mapping!r}')
    unknown = sorted(set(mapping) - allowed)
    if unknown:
        raise ScenarioError(f'{where}{unknown[0]} is not a known key '
                            f'(allowed here: {sorted(allowed)})')


def _number(value: Any, name: str, *, positive: bool = False, minimum: float | None = None,
            integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f'{name} must be a number, got {value!r}')
    if integer and not isinstance(value, int):
        raise ScenarioError(f'{name} must be an integer, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(f'{name} must be finite, got {value!r}')
    if positive and v <= 0:
        raise ScenarioError(f'{name} must be > 0, got {value!r}')
    if minimum is not None and v < minimum:
        raise ScenarioError(f'{name} must be >= {minimum}, got {value!r}')
    return v


def load_scenario(source: str | Path | Mapping[str, Any],
                  overrides: Sequence[str] = (), seed: int | None = None) -> Scenario:
    """Read (a path) or take (a mapping) a scenario, apply ``key.sub=value`` overrides
    (values parsed as YAML) and the seed, validate it and resolve the initial poses.
    """
    if isinstance(source, Mapping):
        raw: Any = copy.deepcopy(dict(source))
    else:
        path = Path(source)
        try:
            raw = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ScenarioError(f'scenario file {path}: {exc.strerror}') from None
        except yaml.YAMLError as exc:
            raise ScenarioError(f'scenario file {path} is not valid YAML: {exc}') from None
    if not isinstance(raw, dict):
        raise ScenarioError(f'scenario must be a mapping, got {type(raw).__name__}')
    for item in overrides:
        apply_override(raw, item)
    if seed is not None:
        raw['seed'] = seed
    return resolve(raw)


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Set ``a.b.c=value`` in the mapping (value parsed as YAML)."""
    if '=' not in item:
        raise ScenarioError(f'override {item!r} must look like key.sub=value')
    key, text = item.split('=', 1)
    parts = key.strip().split('.')
    if not all(parts):
        raise ScenarioError(f'override {item!r} has an empty key')
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f'override {key}: value is not valid YAML: {exc}') from None
    node = raw
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def resolve(raw: dict[str, Any]) -> Scenario:
    """Validate a scenario mapping and resolve it (see :func:`load_scenario`).

    The sections are checked in the order of the file's documentation (header, domain,
    density, robot, controller, simulator, sensing, network, robots, authentication), so a
    scenario with several faults always names the same first one.
    """
    _check_keys(raw, TOP_KEYS, '')
    name, seed, duration, rate = _header(raw)
    domain = _domain(raw)
    density, program, static_density_cfg = _density(raw, domain)
    robot = _robot(raw)
    params, first = _controller(raw, robot, rate, domain, static_density_cfg)
    program = _checked_program(program, first, duration)
    sim = _simulator(raw, first)
    sensing = _sensing(raw, params, rate, sim.substeps)
    network = _network(raw)
    xy, heading = _positions(raw, domain, robot.radius, seed)
    authentication = _authentication(raw)

    resolved = copy.deepcopy(raw)
    resolved['seed'] = seed
    resolved.setdefault('robots', {})['positions'] = [[float(x), float(y)] for x, y in xy]
    resolved['robots']['count'] = len(xy)
    return Scenario(raw=resolved, name=name, seed=seed, duration=duration, control_rate=rate,
                    domain=domain, density=density, plant=robot.plant, radius=robot.radius,
                    initial_poses=np.column_stack([xy, np.full(len(xy), heading)]),
                    agent_parameters=params, mode=sim.mode, substeps=sim.substeps,
                    barrier_timeout=sim.barrier_timeout, startup_timeout=sim.startup_timeout,
                    realtime_factor=sim.realtime_factor, network=network,
                    command_timeout=sim.command_timeout,
                    max_catchup_ticks=sim.max_catchup_ticks,
                    max_realtime_factor=sim.max_realtime_factor,
                    command_interface=robot.interface, velocity_time_constant=robot.lag,
                    velocity_limits=robot.velocity_limits, density_program=tuple(program),
                    authentication=authentication, sensing=sensing)


def _header(raw: Mapping[str, Any]) -> tuple[str, int, float, float]:
    """name, seed, duration [s] and control_rate [Hz]."""
    name = raw.get('name', 'scenario')
    if not isinstance(name, str) or not name:
        raise ScenarioError(f'name must be a non-empty string, got {name!r}')
    if 'description' in raw and not isinstance(raw['description'], str):
        raise ScenarioError('description must be a string')
    seed = int(_number(raw.get('seed', 0), 'seed', minimum=0, integer=True))
    duration = _number(_require(raw, 'duration', ''), 'duration', positive=True)
    rate = _number(_require(raw, 'control_rate', ''), 'control_rate', positive=True)
    return name, seed, duration, rate


def _domain(raw: Mapping[str, Any]) -> ConvexDomain:
    """The domain section: a convex polygon."""
    domain_cfg = _require(raw, 'domain', '')
    _check_keys(domain_cfg, {'vertices'}, 'domain.')
    vertices = _require(domain_cfg, 'vertices', 'domain.')
    if not isinstance(vertices, list) or not all(isinstance(v, list) for v in vertices):
        raise ScenarioError('domain.vertices must be a list of [x, y] pairs')
    try:
        return ConvexDomain.from_vertices(vertices, name='domain.vertices')
    except (ValueError, TypeError) as exc:
        raise ScenarioError(str(exc)) from None


def _density(raw: Mapping[str, Any], domain: ConvexDomain
             ) -> tuple[Density, list[DensityUpdate], Any]:
    """The density of t = 0, the run's program of updates (unchecked), and the density
    section without its motion (what the agents' parameters carry); refused when it has no
    mass over the domain.
    """
    density_cfg = _require(raw, 'density', '')
    try:
        density, program = density_program(density_cfg, raw.get('density_schedule'))
        static_density_cfg = split_motion(density_cfg, 0.0, 'density')[0]
    except (ValueError, TypeError) as exc:
        raise ScenarioError(str(exc)) from None
    mass = cell_moments(domain.vertices, (0.0, 0.0), density).mass
    if not (math.isfinite(mass) and mass > 0.0):
        raise ScenarioError(f'density has zero mass over the domain (mass {mass}): every cell '
                            f'would be empty; move the components into domain.vertices')
    return density, list(program), static_density_cfg


@dataclass(frozen=True)
class _Robot:
    """The robot section: the simulated robots and how they are commanded."""

    interface: str                      # torque or velocity
    lag: float                          # [s] velocity robots' time constant
    limit_v: float                      # [m/s] driver's |v| limit (0: none)
    limit_w: float                      # [rad/s] driver's |w| limit (0: none)
    numbers: dict[str, float]           # radius, mass, ... as the file (or the default) says
    plant: DriveModel

    @property
    def radius(self) -> float:
        """[m]"""
        return self.numbers['radius']

    @property
    def velocity_limits(self) -> tuple[float, float]:
        """What a velocity-commanded robot's driver accepts (inf: anything)."""
        if self.interface != 'velocity':
            return (math.inf, math.inf)
        return (self.limit_v or math.inf, self.limit_w or math.inf)


_ROBOT_DEFAULTS = {'radius': 0.08, 'mass': 1.0, 'inertia': 0.5, 'wheel_radius': 0.03,
                   'half_wheelbase': 0.0, 'friction_v': 0.0, 'friction_w': 0.0}


def _robot(raw: Mapping[str, Any]) -> _Robot:
    """The robot section, checked."""
    robot = raw.get('robot', {})
    _check_keys(robot, ROBOT_KEYS | ROBOT_INTERFACE_KEYS, 'robot.')
    interface = robot.get('command_interface', 'torque')
    if isinstance(interface, list):
        raise ScenarioError(f'robot.command_interface must be one of {COMMAND_INTERFACES} for '
                            f'the whole team (robots with different interfaces in one team '
                            f'are not supported), got {interface!r}')
    if interface not in COMMAND_INTERFACES:
        raise ScenarioError(f'robot.command_interface must be one of {COMMAND_INTERFACES}, '
                            f'got {interface!r}')
    lag = _number(robot.get('velocity_time_constant', 0.0), 'robot.velocity_time_constant',
                  minimum=0.0)
    limit_v = _number(robot.get('max_speed', 0.0), 'robot.max_speed', minimum=0.0)
    limit_w = _number(robot.get('max_yaw_rate', 0.0), 'robot.max_yaw_rate', minimum=0.0)
    velocity_only = sorted(set(robot) & (ROBOT_INTERFACE_KEYS - {'command_interface'}))
    if interface == 'torque' and velocity_only:
        raise ScenarioError(f'robot.{velocity_only[0]} is for velocity-commanded robots; this '
                            f'team is torque-commanded (robot.command_interface)')
    rp = {k: _number(robot.get(k, d), f'robot.{k}',
                     positive=k in ('radius', 'mass', 'inertia', 'wheel_radius'), minimum=0.0)
          for k, d in _ROBOT_DEFAULTS.items()}
    plant = DriveModel(mass=rp['mass'], inertia=rp['inertia'], wheel_radius=rp['wheel_radius'],
                       half_wheelbase=rp['half_wheelbase'] or 0.85 * rp['radius'],
                       friction_v=rp['friction_v'], friction_w=rp['friction_w'])
    return _Robot(interface, lag, limit_v, limit_w, rp, plant)


def _controller(raw: Mapping[str, Any], robot: _Robot, rate: float, domain: ConvexDomain,
                static_density_cfg: Any) -> tuple[dict[str, Any], AgentConfig]:
    """The agents' shared parameters (the controller section over the robot's model, the
    rate, the interface, the domain and the density) and the configuration they give.
    """
    controller = raw.get('controller', {})
    _check_keys(controller, set(AGENT_PARAMETERS) - _CONTROLLER_FORBIDDEN, 'controller.')
    params: dict[str, Any] = {k: robot.numbers[k] for k in ROBOT_KEYS}  # model = plant
    params.update(controller)                                          # unless overridden
    try:   # a scenario may say true/false; the agent's ROS parameter is the mode's name
        params['avoidance'] = avoidance_mode(params.get('avoidance', 'none'))
    except ValueError as exc:
        raise ScenarioError(f'controller.{exc}') from None
    params['control_rate'] = rate
    params['command_interface'] = robot.interface
    if robot.interface == 'velocity':
        # The agents clamp their commands to what the robots' drivers accept.
        for key, limit, robot_key in (('v_max', robot.limit_v, 'max_speed'),
                                      ('w_max', robot.limit_w, 'max_yaw_rate')):
            wanted = params.get(key, 0.0)
            if limit > 0.0 and isinstance(wanted, (int, float)) and wanted > limit:
                raise ScenarioError(f'controller.{key} = {wanted} exceeds robot.{robot_key} = '
                                    f'{limit}: the robots would reject the commands')
            if limit > 0.0 and not wanted:
                params[key] = limit
    params['domain_vertices'] = [float(c) for v in domain.vertices for c in v]
    params.update(density_params_from_config(static_density_cfg))
    return params, _agent_config(params)


def _agent_config(params: Mapping[str, Any]) -> AgentConfig:
    """The agents' configuration, its faults named as the controller section's."""
    try:
        return agent_config(params)
    except ValueError as exc:
        raise ScenarioError(f'controller.{exc}') from None


@dataclass(frozen=True)
class _Simulator:
    """The simulator section, checked."""

    mode: str
    substeps: int
    barrier_timeout: float              # [s] wall clock
    realtime_factor: float
    startup_timeout: float              # [s] wall clock
    command_timeout: float              # [s] sim time
    max_catchup_ticks: int
    max_realtime_factor: float


def _simulator(raw: Mapping[str, Any], first: AgentConfig) -> _Simulator:
    """The simulator section; event-triggered broadcasts (``first``) need real time."""
    sim = raw.get('simulator', {})
    _check_keys(sim, SIMULATOR_KEYS, 'simulator.')
    mode = sim.get('mode', 'lockstep')
    if mode not in MODES:
        raise ScenarioError(f'simulator.mode must be one of {MODES}, got {mode!r}')
    if mode == 'lockstep' and not first.broadcast.every_tick:
        raise ScenarioError('controller.broadcast_drift: event-triggered broadcasts need '
                            'simulator.mode realtime (in lockstep every robot waits for every '
                            'state of every tick)')
    return _Simulator(
        mode=mode,
        substeps=int(_number(sim.get('substeps', 10), 'simulator.substeps', minimum=1,
                             integer=True)),
        barrier_timeout=_number(sim.get('barrier_timeout', 2.0), 'simulator.barrier_timeout',
                                positive=True),
        realtime_factor=_number(sim.get('realtime_factor', 1.0), 'simulator.realtime_factor',
                                positive=True),
        startup_timeout=_number(sim.get('startup_timeout', 60.0), 'simulator.startup_timeout',
                                positive=True),
        command_timeout=_number(sim.get('command_timeout', 0.0), 'simulator.command_timeout',
                                minimum=0.0),
        max_catchup_ticks=int(_number(sim.get('max_catchup_ticks', 5),
                                      'simulator.max_catchup_ticks', minimum=1, integer=True)),
        max_realtime_factor=_number(sim.get('max_realtime_factor', 0.0),
                                    'simulator.max_realtime_factor', minimum=0.0))


def _sensing(raw: Mapping[str, Any], params: dict[str, Any], rate: float,
             substeps: int) -> SensingConfig:
    """The sensing section; with a sensor model the agents' parameters get its noise (unless
    the controller section sets its own), latency and pose input (``params`` updated).
    """
    try:
        sensing = sensing_config(raw.get('sensing'), rate, substeps)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if not sensing.exact:
        for key in SENSOR_MODEL_KEYS:
            params.setdefault(key, getattr(sensing, key))
        params['measurement_latency'] = sensing.latency
        params['pose_input'] = sensing.pose_output
        _agent_config(params)
    return sensing


def _network(raw: Mapping[str, Any]) -> dict[str, float]:
    """The network section (fault injection on the reception of states)."""
    net = raw.get('network', {})
    _check_keys(net, NETWORK_KEYS, 'network.')
    network = {'drop_probability': _number(net.get('drop_probability', 0.0),
                                           'network.drop_probability', minimum=0.0),
               'delay': _number(net.get('delay', 0.0), 'network.delay', minimum=0.0),
               'seed': _number(net.get('seed', 0), 'network.seed', minimum=0, integer=True)}
    if network['drop_probability'] >= 1.0:
        raise ScenarioError(f'network.drop_probability must be < 1, got '
                            f'{network["drop_probability"]}')
    return network


def _positions(raw: Mapping[str, Any], domain: ConvexDomain, radius: float,
               seed: int) -> tuple[np.ndarray, float]:
    """The robots section: (n, 2) initial positions [m] (seeded random ones, or the listed
    ones checked inside the domain and apart) and the initial heading [rad].
    """
    robots = _require(raw, 'robots', '')
    _check_keys(robots, ROBOTS_KEYS, 'robots.')
    heading = _number(robots.get('initial_heading', math.pi / 2), 'robots.initial_heading')
    clearance = _number(robots.get('clearance', 0.0), 'robots.clearance', minimum=0.0)
    positions = robots.get('positions', 'random')
    if positions == 'random':
        count = int(_number(_require(robots, 'count', 'robots.'), 'robots.count', minimum=1,
                            integer=True))
        return random_safe_positions(domain, count, radius, clearance, seed), heading
    if not isinstance(positions, list) or not positions:
        raise ScenarioError('robots.positions must be "random" or a list of [x, y]')
    pts = []
    for k, p in enumerate(positions):
        if not isinstance(p, list) or len(p) != 2:
            raise ScenarioError(f'robots.positions[{k}] must be [x, y], got {p!r}')
        pts.append([_number(p[0], f'robots.positions[{k}][0]'),
                    _number(p[1], f'robots.positions[{k}][1]')])
    xy = np.array(pts)
    for k, p in enumerate(xy):
        if not domain.contains(p):
            raise ScenarioError(f'robots.positions[{k}] {list(p)} is outside the domain')
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            if math.dist(xy[i], xy[j]) < 2 * radius:
                raise ScenarioError(f'robots.positions[{i}] and [{j}] overlap (distance '
                                    f'{math.dist(xy[i], xy[j]):.4f} < 2r = {2 * radius})')
    if 'count' in robots and robots['count'] != len(xy):
        raise ScenarioError(f'robots.count is {robots["count"]} but robots.positions '
                            f'lists {len(xy)}')
    return xy, heading


def _authentication(raw: Mapping[str, Any]) -> bool:
    """Whether the team signs and verifies (on unless the scenario says off)."""
    authentication = raw.get('authentication', True)
    if authentication in ('on', 'off'):   # YAML 1.1 reads a bare on/off as true/false
        authentication = authentication == 'on'
    if not isinstance(authentication, bool):
        raise ScenarioError(f'authentication must be on or off, got {authentication!r}')
    return authentication


def _checked_program(program: Sequence[DensityUpdate], config: AgentConfig,
                     duration: float) -> list[DensityUpdate]:
    """The program's updates as the agents receive them: in the world frame, stamps rounded
    as a stamp on the wire is (:func:`observed_stamp`), each rebuilt from its message fields
    and checked as an agent checks it (:func:`density_problem`: bounds of the numbers, mass
    in the domain at its start and at the end of its time in force).
    """
    out = []
    frame, domain, speed = config.frame_id, config.domain, config.bounds.max_speed
    for j, update in enumerate(program):
        where = f'density in force from t = {update.stamp:g} s'
        fields = update_config(replace(update, frame_id=frame,
                                       stamp=observed_stamp(update.stamp)))
        try:
            checked = update_from_config(fields)
        except ValueError as exc:
            raise ScenarioError(f'{where}: {exc}') from None
        problem = density_problem(checked, frame, domain, checked.stamp, math.inf, speed)
        end = min(program[j + 1].stamp if j + 1 < len(program) else duration, duration)
        if problem is None and checked.moving and end > checked.stamp:
            problem = density_problem(still(checked.at(end), frame_id=frame), frame, domain,
                                      end, math.inf, speed)
            problem = problem and f'at t = {end:g} s: {problem}'
        if problem is not None:
            raise ScenarioError(f'{where}: {problem}')
        out.append(checked)
    return out


def random_safe_positions(domain: ConvexDomain, count: int, radius: float, clearance: float,
                          seed: int, attempts: int = 200000) -> np.ndarray:
    """``count`` uniformly random positions whose disks lie in the domain and do not overlap
    (centre distance >= 2r + clearance); reproducible from ``seed``. ScenarioError at once
    when no placement can exist (more than :func:`packing_bound` robots), else after
    ``attempts`` draws.
    """
    spacing = 2 * radius + clearance
    most = packing_bound(domain, spacing)
    if count > most:
        raise ScenarioError(f'robots.count: {count} robots of radius {radius} cannot stand in '
                            f'the domain without overlap (at most {most} centres '
                            f'{spacing:g} m apart fit in it)')
    rng = np.random.default_rng(seed)
    verts = np.asarray(domain.vertices)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    pts = np.empty((count, 2))
    placed = 0
    for _ in range(attempts):
        p = rng.uniform(lo, hi)
        if domain.boundary_distance(p) < radius:
            continue
        if placed == 0 or bool(np.all(np.hypot(pts[:placed, 0] - p[0],
                                               pts[:placed, 1] - p[1]) >= spacing)):
            pts[placed] = p
            placed += 1
            if placed == count:
                return pts
    raise ScenarioError(f'robots.count: could not place {count} robots of radius {radius} '
                        f'without overlap in the domain')


def packing_bound(domain: ConvexDomain, spacing: float) -> int:
    """An upper bound of how many points at least ``spacing`` [m] apart a convex domain can
    hold (Groemer: area / (sqrt(3)/2 spacing^2) + perimeter / (2 spacing) + 1).
    """
    verts = np.asarray(domain.vertices)
    perimeter = float(np.sum(np.hypot(*(np.roll(verts, -1, axis=0) - verts).T)))
    return int(domain.area / (0.5 * math.sqrt(3.0) * spacing ** 2) +
               perimeter / (2.0 * spacing) + 1.0)
