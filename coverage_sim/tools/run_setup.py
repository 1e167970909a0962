"""What a run is made of, before anything starts: the environment of its processes, its
directory with the resolved scenario and the ROS parameter files, and the command of each
process (what ``coverage run`` starts, and what ``coverage params`` prints for by-hand runs).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from coverage_agents.core.density_schedule import program_text
from coverage_agents.messages.auth import KeyFileError, TeamKey, load_key, new_key, write_key
from coverage_sim.tools.hosts import LOCALHOST_PROFILE, named_profile, use_profile
from coverage_sim.world.scenario import Scenario

AGENT_MODULE = 'coverage_agents.nodes.agent_node'
CONTAINER_MODULE = 'coverage_agents.nodes.agent_container'
#: With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps (Jazzy) sets Fast DDS'
#: maxInitialPeersRange to 32: about 32 processes on one host discover each other, no more.
LOCALHOST_PARTICIPANTS = 32
#: How rmw_fastrtps (Jazzy) sends, per mode of the run. Its default, ASYNCHRONOUS, hands each
#: sample to a sender thread; SYNCHRONOUS sends it in the publishing thread. Lockstep is bound
#: by CPU, and SYNCHRONOUS took 10 to 25 % less of it per tick in every role (N = 100, K = 50).
#: Real time is bound by latency and keeps the asynchronous default (an agent's thread is
#: not held while its state fans out to every team mate): in pairs (s3_bimodal, N = 20,
#: seeds 1-4) neither brought more commands within one period on a quiet machine (72-95 %
#: synchronous, 73-97 % asynchronous); beside a CPU hog, asynchronous did (80-93 % against
#: 63-81 %). (300 kB samples go over UDP in both.) A user's RMW_FASTRTPS_PUBLICATION_MODE is
#: kept.
PUBLICATION_MODE = {'lockstep': 'SYNCHRONOUS', 'realtime': 'ASYNCHRONOUS'}
#: The event-triggered broadcasts of a real-time run's agents (core/broadcast.py): a state
#: goes out when the team's prediction of the robot drifts beyond 2 mm, 0.02 rad, 0.01 m/s or
#: 0.5 rad/s, and at least every broadcast_heartbeat (0.25 s). A settled swarm then sends
#: one state per robot per heartbeat instead of one per tick; lockstep sends every tick. A
#: yaw-rate error of 0.5 rad/s moves the predicted position by v dw dt^2 / 2 = 0.13 mm over a
#: tick at 0.2 m/s, and the heading and position thresholds catch it a tick later; with
#: 0.05 rad/s, the noise of an estimated yaw rate and every change of a turn triggered a
#: broadcast (a fifth of a noisy barrier run's states), each received by every other process.
REALTIME_BROADCAST_DRIFT = (0.002, 0.02, 0.01, 0.5)
REALTIME_BROADCAST_HEARTBEAT = 0.25
#: [s] A real-time run's agents take a neighbour for gone (an obstacle, no generator) when
#: nothing of it came for four heartbeats: with best-effort states a link that loses a share
#: p of them silences a settled neighbour in a share p^4 of the heartbeats (at 20 % loss 0.16 %
#: of them; with the agents' default 0.5 s, two heartbeats, 4 %: a 5-robot run's cells jumped
#: about 25 times in 8 s, and the robots with them).
REALTIME_STALENESS = 4 * REALTIME_BROADCAST_HEARTBEAT
#: [s] Real time: an agent's CoverageStatus goes out every this much sim time (and at once
#: when what it counts or says beyond its step changes): its three readers (recorder,
#: visualizer, the runner's progress line) took 60 receptions a tick at N = 20 for diagnostics
#: nobody reads at 20 Hz.
REALTIME_STATUS_PERIOD = 0.2
#: A real-time run's estimators (a sensing model) take a commanded acceleration as known to
#: within all of it, not a tenth: the driver applies a command from its arrival and holds the
#: one before until then, so what was applied over a tick can differ from what the agent sent
#: by a whole command. With a tenth, a standing robot's filter, sure its last brake stopped it,
#: learnt from the measured speeds in about 20 s that it had not: pairs standing back to back
#: drifted into contact at 2-7 mm/s (s3_bimodal_barrier, target noise).
REALTIME_ACCELERATION_ERROR = 1.0
#: config/fastdds/localhost_many.xml: localhost discovery of up to this many processes.
MANY_PARTICIPANTS = 100
MANY_PROFILE = LOCALHOST_PROFILE.with_name('localhost_many.xml')
#: The profiles of a run on one host (a test process names localhost.xml for its nodes).
OWN_PROFILES = (str(LOCALHOST_PROFILE), str(MANY_PROFILE))
SIMULATOR_MODULE = 'coverage_sim.world.simulator_node'
RECORDER_MODULE = 'coverage_sim.record.recorder_node'
VISUALIZER_MODULE = 'coverage_sim.view.visualizer_node'
LIVE_MODULE = 'coverage_sim.view.live_node'


def ros_params_file(path: Path, params: dict[str, Any]) -> None:
    """Write a ROS 2 parameter file that applies ``params`` to every node (/**)."""
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=True))


def one_host_graph(env: dict[str, str], participants: int = 0) -> None:
    """Give the processes started with ``env`` a graph of their host, over UDP on 127.0.0.1
    and no shared memory (config/fastdds/localhost.xml says why), when ``env`` asks for
    localhost discovery: ROS_AUTOMATIC_DISCOVERY_RANGE becomes SYSTEM_DEFAULT, so that
    rmw_fastrtps keeps the profile's transports, with localhost.xml (up to
    LOCALHOST_PARTICIPANTS processes, ``participants``) or localhost_many.xml (up to
    MANY_PARTICIPANTS; beyond, ValueError says which --robots-per-process fits). A profile
    the user names keeps LOCALHOST as it is, up to LOCALHOST_PARTICIPANTS processes. An
    ``env`` that already has a graph of this function's (a test's, a parent run's) is given
    the one its ``participants`` need.
    """
    named = named_profile(env)
    ours = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'SYSTEM_DEFAULT' and named in OWN_PROFILES
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST' and not ours:
        return
    if named and named not in OWN_PROFILES and participants <= LOCALHOST_PARTICIPANTS:
        return
    if participants > MANY_PARTICIPANTS:
        raise ValueError(
            f'{participants} ROS processes, but localhost discovery finds at most '
            f'{MANY_PARTICIPANTS} on one host: use --robots-per-process '
            f'{-(-(participants - 3) // (MANY_PARTICIPANTS - 3))} or more')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'   # rmw keeps the profile's
    use_profile(env, MANY_PROFILE if participants > LOCALHOST_PARTICIPANTS else
                LOCALHOST_PROFILE)


def run_environment(domain_id: int | None = None, participants: int = 0,
                    mode: str = 'lockstep') -> dict[str, str]:
    """The environment of the run's processes: a private domain, localhost discovery, the
    publication mode that suits the run's ``mode`` (PUBLICATION_MODE).

    Localhost discovery becomes the graph of :func:`one_host_graph` (``participants``
    processes).
    """
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    elif 'ROS_DOMAIN_ID' not in env:
        env['ROS_DOMAIN_ID'] = str(os.getpid() % 100 + 1)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '1')
    env.setdefault('RMW_FASTRTPS_PUBLICATION_MODE', PUBLICATION_MODE[mode])
    # The run's nodes are configured by their parameter files: no parameter services
    # (COVERAGE_NODE_SERVICES=on keeps them for ros2 param).
    from coverage_agents.nodes.ros_common import NODE_SERVICES_ENV
    env.setdefault(NODE_SERVICES_ENV, 'off')
    env['PYTHONUNBUFFERED'] = '1'
    one_host_graph(env, participants)
    return env


@dataclass(frozen=True)
class NodeCommand:
    """One process of a run: its name (and log file), role, Python module, installed
    executable (``ros2 run nonholonomic_coverage <executable>``), ROS arguments and robots.
    """

    name: str
    role: str
    module: str
    executable: str
    ros_args: tuple[str, ...]
    robots: tuple[int, ...] = ()


def agent_groups(n: int, robots_per_process: int) -> list[tuple[int, ...]]:
    """The robots of each agent process: consecutive ids, ``robots_per_process`` at a time."""
    return [tuple(range(a, min(a + robots_per_process, n)))
            for a in range(0, n, robots_per_process)]


def agent_command(ids: tuple[int, ...], agents_params: Path, container: bool) -> NodeCommand:
    """The process hosting the agents of ``ids``: one agent node, or a container."""
    if len(ids) == 1 and not container:
        return NodeCommand(f'robot_{ids[0]}', 'agent', AGENT_MODULE, 'agent',
                           ('-r', f'__ns:=/robot_{ids[0]}', '--params-file', str(agents_params),
                            '-p', f'robot_id:={ids[0]}'), ids)
    return NodeCommand(f'agents_{ids[0]}-{ids[-1]}', 'agent', CONTAINER_MODULE,
                       'agent_container',
                       ('--params-file', str(agents_params),
                        '-p', f'robot_ids:=[{",".join(map(str, ids))}]'), ids)


def node_commands(scenario: Scenario, out: Path, paths: dict[str, Path],
                  robots_per_process: int = 1, markers: bool = True,
                  scenario_in_bag: bool = True) -> list[NodeCommand]:
    """Every process of a run of ``scenario`` into ``out`` (parameter files ``paths`` from
    :func:`prepare`), in start order: recorder, agents, visualizer, simulator last.
    """
    n = scenario.n_robots
    rec = ['-p', f'output:={out / "bag"}', '-p', f'robot_count:={n}']
    if scenario.command_interface != 'torque':
        rec += ['-p', f'command_interface:={scenario.command_interface}']
    if not scenario.sensing.exact:   # what the sensors report, and the truth beside it
        rec += ['-p', f'pose_output:={scenario.sensing.pose_output}', '-p',
                'ground_truth:=true']
    if scenario_in_bag:
        rec += ['-p', f'scenario_file:={out / "scenario.yaml"}']
    # The recorder stamps messages with the wall clock and never reads ROS time: no
    # use_sim_time, whose TimeSource would build a message of every /clock it also records.
    commands = [NodeCommand('recorder', 'recorder', RECORDER_MODULE, 'recorder', tuple(rec))]
    commands += [agent_command(ids, paths['agents'], robots_per_process > 1)
                 for ids in agent_groups(n, robots_per_process)]
    if markers:
        commands.append(NodeCommand('visualizer', 'visualizer', VISUALIZER_MODULE,
                                    'visualizer', ('--params-file', str(paths['agents']))))
    commands.append(NodeCommand('simulator', 'simulator', SIMULATOR_MODULE, 'simulator',
                                ('--params-file', str(paths['simulator']))))
    return commands

#: The run's own team key, in the run directory, when the run is not given one.
KEY_NAME = 'team.key'


def team_key(scenario: Scenario, out: Path, key_file: str | Path | None = None
             ) -> TeamKey | None:
    """The team key of a run of ``scenario`` into ``out``: None without authentication; the
    key in ``key_file``, which must cover the scenario's robots; else a new one written to
    out/team.key (mode 0600). Raises ValueError naming the problem (a key file that cannot
    be used, or whose team lacks a robot of the scenario).
    """
    if not scenario.authentication:
        return None
    n = scenario.n_robots
    try:
        if key_file is not None:
            key = load_key(Path(key_file).resolve())
        else:
            key = write_key(out / KEY_NAME, new_key(scenario.name, 0, n - 1))
    except KeyFileError as exc:
        raise ValueError(f'--key: {exc}') from None
    if not (key.in_team(0) and key.in_team(n - 1)):
        raise ValueError(f'--key: the team of {key.path} is {key.team_text()}; the scenario has '
                         f'robots 0..{n - 1}')
    return key


def auth_parameters(key: TeamKey | None) -> dict[str, bool | str]:
    """The authentication parameters of every node (the key's path, never the key)."""
    if key is None:
        return {'authentication': False, 'key_file': ''}
    return {'authentication': True, 'key_file': key.path}


def prepare(scenario: Scenario, out: Path, mode: str, agent_processes: int = 0,
            watcher: bool = True, key_file: str | Path | None = None) -> dict[str, Path]:
    """Create the run directory with scenario.yaml, the team key (:func:`team_key`) and the
    parameter files (``watcher``: the simulator also waits for the runner's progress
    watcher, as in ``coverage run``). The key's path is ``paths['key']`` when there is one.
    """
    given = team_key(scenario, out, key_file) if key_file is not None else None   # checked first
    (out / 'logs').mkdir(parents=True)
    (out / 'params').mkdir()
    team = given if key_file is not None else team_key(scenario, out)
    raw = dict(scenario.raw)
    raw['simulator'] = {**raw.get('simulator', {}), 'mode': mode}
    (out / 'scenario.yaml').write_text(yaml.safe_dump(raw, sort_keys=False))
    n = scenario.n_robots
    agent = dict(scenario.agent_parameters)
    agent.update({'use_sim_time': True, 'expected_robots': n,
                  'neighbour_timeout': scenario.barrier_timeout / 2 if mode == 'lockstep'
                  else 0.0,
                  'state_drop_probability': scenario.network['drop_probability'],
                  'state_delay': scenario.network['delay'],
                  'state_reliability': 'reliable' if mode == 'lockstep' else 'best_effort',
                  'fault_seed': int(scenario.network['seed']), **auth_parameters(team)})
    if mode == 'realtime':   # a scenario's own setting wins
        agent.setdefault('broadcast_drift', list(REALTIME_BROADCAST_DRIFT))
        agent.setdefault('broadcast_heartbeat', REALTIME_BROADCAST_HEARTBEAT)
        agent.setdefault('staleness', REALTIME_STALENESS)
        agent['status_period'] = REALTIME_STATUS_PERIOD
        if not scenario.sensing.exact:
            agent.setdefault('model_acceleration_error', REALTIME_ACCELERATION_ERROR)
    if scenario.sensing.pose_output == 'pose' and mode == 'realtime':
        # as a motion-capture driver's writer (sensor-data QoS); lockstep needs every one
        agent['measurement_reliability'] = 'best_effort'
    for key, value in agent.items():
        if isinstance(value, list):
            agent[key] = [float(v) for v in value]
    plant = scenario.plant
    bounds = scenario.agent(0).bounds
    sim = {
        'robot_count': n, 'radius': scenario.radius, 'mass': plant.mass,
        'inertia': plant.inertia, 'wheel_radius': plant.wheel_radius,
        'half_wheelbase': plant.half_wheelbase, 'friction_v': plant.friction_v,
        'friction_w': plant.friction_w, 'control_rate': scenario.control_rate,
        'substeps': scenario.substeps, 'mode': mode, 'recorder': True,
        'status_subscribers': 2 if watcher else 1,   # the recorder (and the runner's watcher)
        'agent_processes': agent_processes,
        'barrier_timeout': scenario.barrier_timeout, 'duration': scenario.duration,
        'startup_timeout': scenario.startup_timeout,
        'realtime_factor': scenario.realtime_factor,
        'command_timeout': scenario.command_timeout,
        'max_catchup_ticks': scenario.max_catchup_ticks,
        'max_realtime_factor': scenario.max_realtime_factor,
        'command_interface': scenario.command_interface,
        'velocity_time_constant': scenario.velocity_time_constant,
        # Commands beyond the robots' limits are rejected; without limits, beyond what a
        # robot's state can be (the agents' accepted bounds).
        'velocity_limits': [min(scenario.velocity_limits[0], bounds.max_speed),
                            min(scenario.velocity_limits[1], bounds.max_yaw_rate)],
        'density_program': program_text(scenario.density_program),
        'initial_poses': [float(v) for v in scenario.initial_poses.ravel()],
        'domain_vertices': [float(c) for v in scenario.domain.vertices for c in v],
        **auth_parameters(team),
    }
    if not scenario.sensing.exact:
        s = scenario.sensing
        sim.update({f'sensing_{key}': getattr(s, key) for key in (
            'position_noise', 'heading_noise', 'velocity_noise', 'yaw_rate_noise', 'latency',
            'dropout', 'seed', 'pose_output', 'rate')})
        sim['scenario_seed'] = scenario.seed
    paths = {'agents': out / 'params' / 'agents.yaml', 'simulator': out / 'params' /
             'simulator.yaml'}
    ros_params_file(paths['agents'], agent)
    ros_params_file(paths['simulator'], sim)
    if team is not None:
        paths['key'] = Path(team.path)
    return paths
