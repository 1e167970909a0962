"""The ``coverage`` command: ``coverage run``, ``coverage analyze``, ``coverage simulate``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from coverage_sim import ROOT
from coverage_sim.tools.reproduce import CASES
from coverage_sim.world.scenario import Scenario, ScenarioError, load_scenario


def _add_run(sub: Any) -> None:
    """``coverage run``: run a scenario as a ROS 2 graph and record it."""
    run = sub.add_parser('run', help='run a scenario as a ROS 2 graph and record it')
    run.add_argument('scenario', help='scenario YAML (config/scenarios/...)')
    run.add_argument('--out', required=True, help='run directory to create')
    run.add_argument('--seed', type=int, help='seed of the initial positions')
    run.add_argument('--duration', type=float, help='sim seconds (default: the scenario)')
    run.add_argument('--mode', choices=['lockstep', 'realtime'], help='timing mode')
    run.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                     help='override a scenario field, e.g. --set robots.count=6')
    run.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a private one)')
    run.add_argument('--no-progress', action='store_true', help='no progress line')
    run.add_argument('--robots-per-process', type=int, default=1, metavar='K',
                     help='container mode: K agent nodes per process (default 1)')
    run.add_argument('--no-markers', action='store_true',
                     help='do not start the visualization node (markers on /coverage/markers)')
    run.add_argument('--live', action='store_true',
                     help='serve the markers and odometry to the Foxglove app over WebSocket '
                          '(open ws://HOST:PORT in Foxglove)')
    run.add_argument('--live-host', default='127.0.0.1', help='address of --live (default '
                                                              '127.0.0.1)')
    run.add_argument('--live-port', type=int, default=8765, help='port of --live (default 8765)')
    run.add_argument('--fault', action='append', default=[], metavar='ACTION:TARGET@T',
                     help='inject a fault at sim time T: kill (SIGKILL), term (SIGTERM), '
                          'stop (SIGSTOP), cont (SIGCONT) or '
                          'restart robot_<i>, simulator or recorder, e.g. kill:robot_2@3')
    run.add_argument('--hosts', metavar='FILE',
                     help='place the processes on hosts (network namespaces, YAML; see '
                          'docs/real_robots.md, "Robots on separate machines")')
    run.add_argument('--no-fork-server', action='store_true',
                     help='start each node process with python -m (it imports rclpy and the '
                          'node modules itself) instead of forking it from one that imported '
                          'them once')
    run.add_argument('--key', metavar='FILE',
                     help="the team's key file (coverage keys); default: a new one in the run "
                          'directory (team.key), none with --set authentication=off')

def _add_analyze(sub: Any) -> None:
    """``coverage analyze``: metrics and figures of a recorded run."""
    ana = sub.add_parser('analyze', help='metrics of a recorded run (a run dir or a bag)')
    ana.add_argument('path')
    ana.add_argument('--out', help='where to write summary.json, metrics.csv and figures/ '
                                   '(default: the run directory)')
    ana.add_argument('--no-figures', action='store_true', help='skip the figures')
    ana.add_argument('--scenario', help='the scenario YAML of a bag recorded without one '
                                        '(e.g. the scenario.yaml written by coverage params)')
    ana.add_argument('--video', action='store_true',
                     help='also write an animation of the run: figures/run.mp4 (ffmpeg) or '
                          'figures/run.gif, 10-20 s long')
    ana.add_argument('--video-format', choices=['auto', 'mp4', 'gif'], default='auto',
                     help='auto: mp4 when ffmpeg is installed, else gif')
    ana.add_argument('--key', metavar='FILE',
                     help="the team's key file, to check the recorded states (default: the run "
                          "directory's team.key, or the key its summary.json names)")

def _add_params(sub: Any) -> None:
    """``coverage params``: the parameter files and commands of a by-hand run."""
    par = sub.add_parser('params', help='write the parameter files of a run and print the '
                                        'command that starts each node (by hand, ros2 run)')
    par.add_argument('scenario', help='scenario YAML (config/scenarios/...)')
    par.add_argument('--out', required=True, help='directory to create (params/, '
                                                  'scenario.yaml, commands.txt)')
    par.add_argument('--seed', type=int, help='seed of the initial positions')
    par.add_argument('--duration', type=float, help='sim seconds (default: the scenario)')
    par.add_argument('--mode', choices=['lockstep', 'realtime'], help='timing mode')
    par.add_argument('--set', action='append', default=[], metavar='KEY=VALUE')
    par.add_argument('--robots-per-process', type=int, default=1, metavar='K')
    par.add_argument('--no-markers', action='store_true', help='no visualization node')
    par.add_argument('--hosts', metavar='FILE',
                     help='group the commands by host (the hosts file of coverage run '
                          "--hosts), with each host's environment")
    par.add_argument('--key', metavar='FILE',
                     help="the team's key file (default: a new one, DIR/team.key)")

def _add_keys(sub: Any) -> None:
    """``coverage keys``: a new team key file."""
    keys = sub.add_parser('keys', help='write a new team key file (mode 0600): every node of '
                                       'the team is given its path (key_file)')
    keys.add_argument('--out', required=True, help='the key file to create (never replaced)')
    keys.add_argument('--robots', default='0-19', metavar='FIRST-LAST',
                      help='the robot ids of the team (default 0-19)')
    keys.add_argument('--name', default='team', help='a name for the team (default team)')

def _add_reproduce(sub: Any) -> None:
    """``coverage reproduce``: the paper's cases."""
    rep = sub.add_parser('reproduce', help="the paper's six cases and s3 in the barrier mode: "
                                      'figures, tables, claims')
    rep.add_argument('--out', required=True, help='report directory')
    rep.add_argument('--seeds', type=int, default=1, help='seeds 1..K per case')
    rep.add_argument('--engine', choices=['ros', 'reference'], default='ros',
                     help='ros: the ROS 2 graph in lockstep (default); reference: the '
                          'one-process reference simulation (same trajectories, faster)')
    rep.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                     help='override a field in every case, e.g. --set duration=10')
    rep.add_argument('--jobs', type=int, default=1, metavar='J',
                     help='cases at once, each in its own process (reference engine only; '
                          'e.g. the number of cores)')
    rep.add_argument('--case', action='append', choices=CASES,
                     help='only these cases (default: all; s3_*_barrier: the barrier mode)')
    rep.add_argument('--readme', help='also rewrite the generated section of this page '
                                      '(docs/reproduction.md)')
    rep.add_argument('--reuse', action='store_true',
                     help='analyse earlier runs of the same scenarios in --out again instead '
                          'of running them (engine ros)')
    rep.add_argument('--video', action='store_true',
                     help='also an animation of seed 1 of each case (<case>/figures/run.mp4)')

def _add_delegated(sub: Any) -> None:
    """The commands with parsers of their own (named here for --help)."""
    sub.add_parser('bench', help='benchmarks: agent step, accuracy, swarm, transport, system '
                                 '(coverage bench --help)', add_help=False)
    sub.add_parser('noise-study', help='noisy, late and lost measurements over seeds: the '
                                       'targets per case (coverage noise-study --help)',
                   add_help=False)
    sub.add_parser('density', help='send a density to a running swarm: coverage density '
                                   'publish FILE.yaml [--set KEY=VALUE] (docs/densities.md)',
                   add_help=False)

def _add_simulate(sub: Any) -> None:
    """``coverage simulate``: the reference engine."""
    sim = sub.add_parser('simulate', help='the reference simulation, one process, no ROS')
    sim.add_argument('scenario')
    sim.add_argument('--seed', type=int)
    sim.add_argument('--set', action='append', default=[], metavar='KEY=VALUE')

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='coverage', description='Decentralized Voronoi coverage with nonholonomic robots.')
    sub = parser.add_subparsers(dest='command', required=True)
    for add in (_add_run, _add_analyze, _add_params, _add_keys, _add_reproduce, _add_delegated,
                _add_simulate):
        add(sub)
    return parser


def _scenario_of(args: argparse.Namespace) -> Scenario | None:
    """The scenario of ``run`` and ``params`` (with --set, --duration, --mode, --seed), or
    None after printing why it is invalid.
    """
    overrides = list(args.set)
    if args.duration is not None:
        overrides.append(f'duration={args.duration}')
    if args.mode is not None:
        overrides.append(f'simulator.mode={args.mode}')
    try:
        return load_scenario(args.scenario, overrides, seed=args.seed)
    except ScenarioError as exc:
        print(f'coverage: invalid scenario: {exc}', file=sys.stderr)
        return None


def _params(args: argparse.Namespace) -> int:
    """``coverage params``: the run directory without the run, and the commands to start it."""
    scenario = _scenario_of(args)
    if scenario is None:
        return 2
    out = Path(args.out).resolve()
    if args.robots_per_process < 1:
        print('coverage: --robots-per-process must be >= 1', file=sys.stderr)
        return 2
    if out.exists() and any(out.iterdir()):
        print(f'coverage: --out {out} exists and is not empty', file=sys.stderr)
        return 2
    from coverage_sim.tools.hosts import LOCALHOST_PROFILE, HostsError, check_groups, load_hosts
    from coverage_sim.tools.run_setup import agent_groups, node_commands, prepare
    k = args.robots_per_process
    n = scenario.n_robots
    placement = None
    if args.hosts is not None:
        try:   # namespaces are the test's stand-in for machines: not needed here
            placement = load_hosts(args.hosts, n, not args.no_markers, check_namespaces=False)
            check_groups(placement, agent_groups(n, k))
        except HostsError as exc:
            print(f'coverage: invalid hosts file: {exc}', file=sys.stderr)
            return 2
    try:
        paths = prepare(scenario, out, scenario.mode, -(-n // k), watcher=False,
                        key_file=args.key)
    except ValueError as exc:
        print(f'coverage: {exc}', file=sys.stderr)
        return 2
    commands = node_commands(scenario, out, paths, k, not args.no_markers)
    lib = ROOT / 'install' / 'nonholonomic_coverage' / 'lib' / \
        'nonholonomic_coverage'
    lines = [f'# {scenario.name}: {n} robots, {scenario.mode}; every process with the same '
             f'ROS_DOMAIN_ID; start the simulator last (it waits for the others)']
    if 'key' in paths:
        lines += [f"# the team's key: {paths['key']} (mode 0600); every parameter file names it "
                  f'(key_file), never the key itself.',
                  '# On several machines copy it to the same path on each, over a channel you '
                  f"trust, keeping its mode: scp -p {paths['key']} HOST:{paths['key']}",
                  '# (docs/security.md). Keep it out of bags, logs and version control.',
                  f"# A density for this swarm is signed with it: coverage density publish "
                  f"FILE.yaml --key {paths['key']}"]
    else:
        lines.append('# authentication is off (authentication: off): any process on the '
                     'domain can steer the swarm (docs/security.md)')
    # coverage run's profile of localhost runs (UDP on 127.0.0.1 without shared memory,
    # HEARTBEAT period, announcements), with the discovery range that keeps its transports.
    # Fast DDS 2.14 (Jazzy) reads FASTRTPS_DEFAULT_PROFILES_FILE, not FASTDDS_.
    groups = [('', f'ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT '
                   f'FASTRTPS_DEFAULT_PROFILES_FILE={LOCALHOST_PROFILE}', commands)]
    if placement is not None:
        groups = []
        for host in placement.hosts:
            env = placement.environment(host, {}, out / 'hosts')
            mine = [c for c in commands if placement.host_of(c.role, c.robots) == host]
            groups.append((f' on host {host.name} ({host.address or "any address"})',
                           ' '.join(f'{key}={env[key]}' for key in (
                               'ROS_AUTOMATIC_DISCOVERY_RANGE',
                               'FASTRTPS_DEFAULT_PROFILES_FILE')), mine))
    for how, prefix in (('with ros2cli', 'ros2 run nonholonomic_coverage '),
                        ('without ros2cli, the installed executables', f'{lib}/')):
        for where, env_line, mine in groups:
            lines += [f'# {how}{where}:', f'export ROS_DOMAIN_ID=42 {env_line}']
            lines += [f'{prefix}{c.executable} --ros-args {" ".join(c.ros_args)}' for c in mine]
    lines += lab_remapping(scenario)
    text = '\n'.join(lines) + '\n'
    (out / 'commands.txt').write_text(text)
    print(text, end='')
    return 0


def _keys(args: argparse.Namespace) -> int:
    """``coverage keys``: a new team key file, readable by its owner only."""
    from coverage_agents.messages.auth import KeyFileError, new_key, write_key
    try:
        first_text, _, last_text = args.robots.partition('-')
        first, last = int(first_text), int(last_text or first_text)
    except ValueError:
        print(f'coverage: --robots must be FIRST-LAST, e.g. 0-19, got {args.robots!r}',
              file=sys.stderr)
        return 2
    try:
        key = write_key(args.out, new_key(args.name, first, last))
    except KeyFileError as exc:
        print(f'coverage: {exc}', file=sys.stderr)
        return 2
    print(f'{key.path}: the key of team {key.name!r} ({key.team_text()}), mode 0600. Give every '
          f'node of the team its path: key_file:={Path(key.path).resolve()} (coverage run '
          f'--key {key.path}, coverage params --key {key.path}); docs/security.md')
    return 0


def lab_remapping(scenario: Scenario) -> list[str]:
    """The comment lines of ``coverage params`` that tell a lab how to feed the agents its
    own measurements instead of the simulator's: the topic each agent reads (its pose input)
    and the remapping of a driver's topic onto it, to add to each agent's --ros-args.
    """
    cfg = scenario.agent(0)
    last = f'robot_{scenario.n_robots - 1}'
    if cfg.pose_input == 'pose':
        return [
            '# A lab with motion capture instead of the simulator: each agent reads',
            f'# geometry_msgs/PoseStamped on /robot_<i>/pose, frame {cfg.frame_id!r}. Map each',
            "# tracked body onto it and take the driver's sensor-data QoS; for vrpn_mocap",
            '# (trackers named robot_<i>) add to the --ros-args of the agent of robot_<i>:',
            '#   -r /robot_0/pose:=/vrpn_mocap/robot_0/pose '
            '-p measurement_reliability:=best_effort',
            f'#   ... -r /{last}/pose:=/vrpn_mocap/{last}/pose (a container: the rules of all',
            '#   its robots); mocap_optitrack: the pose topic it is configured with.',
            f'# The agents take the latency for {cfg.sensors.latency} s '
            f'(measurement_latency) and the noise for',
            f'# {cfg.sensors.position} m, {cfg.sensors.heading} rad (position_noise, '
            'heading_noise): set what the lab measures.']
    return [
        '# A lab instead of the simulator: each agent reads nav_msgs/Odometry on',
        f'# /robot_<i>/odom (pose in frame {cfg.frame_id!r}, body velocities in the twist).',
        "# Remap the robot's driver onto it; for diff_drive_controller add to the --ros-args",
        '# of the agent of robot_<i>:  -r /robot_0/odom:=/robot_0/diff_drive_controller/odom',
        '# Motion capture instead: sensing.pose_output: pose (then these lines say how).']


def simulate_summary(scenario: Scenario, res: Any) -> dict[str, Any]:
    """What ``coverage simulate`` prints of a reference run (of the true states): coverage,
    contacts and exits, and how settled the robots are (the motion figures of summary.json);
    with a sensing model, the errors of the measurements and of the agents' estimates.
    """
    from coverage_sim.world.metrics import estimation_errors, motion_quality
    motion = motion_quality(res.t, res.states).summary()
    out: dict[str, Any] = {
        'scenario': scenario.name, 'mse_initial': res.mse[0], 'mse_final': res.mse[-1],
        'H_initial': res.H[0], 'H_final': res.H[-1], 'collisions': res.collisions,
        'boundary_exits': res.boundary_exits, 'max_error_final_m': res.max_error_final,
        'min_pair_distance_m': float(res.min_distance.min()),
        **{key: motion[key] for key in ('mean_abs_w_last_half',
                                        'v_sign_change_fraction_last_half',
                                        'path_last_5s_max_m', 'max_abs_v', 'max_abs_w')}}
    if res.measured_errors is not None:
        out['measured'] = res.measured_errors
        out['estimated'] = estimation_errors(res.states[:-1], res.estimates)
    return out


def _run(args: argparse.Namespace) -> int:
    """``coverage run``: check the arguments, then run the scenario."""
    scenario = _scenario_of(args)
    if scenario is None:
        return 2
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        print(f'coverage: --out {out} exists and is not empty', file=sys.stderr)
        return 2
    from coverage_sim.tools.runner import Fault, execute
    try:
        faults = [Fault.parse(f, scenario.n_robots) for f in args.fault]
    except ValueError as exc:
        print(f'coverage: {exc}', file=sys.stderr)
        return 2
    if not 0 < args.live_port < 65536:
        print('coverage: --live-port must be in 1..65535', file=sys.stderr)
        return 2
    if args.robots_per_process < 1:
        print('coverage: --robots-per-process must be >= 1', file=sys.stderr)
        return 2
    placement = None
    if args.hosts is not None:
        from coverage_sim.tools.hosts import HostsError, load_hosts
        try:
            placement = load_hosts(args.hosts, scenario.n_robots, not args.no_markers,
                                   args.live)
        except HostsError as exc:
            print(f'coverage: invalid hosts file: {exc}', file=sys.stderr)
            return 2
    try:
        return execute(scenario, out, scenario.mode, progress=not args.no_progress,
                       domain_id=args.domain_id, faults=faults,
                       robots_per_process=args.robots_per_process,
                       markers=not args.no_markers,
                       live=(args.live_host, args.live_port) if args.live else None,
                       placement=placement, key_file=args.key,
                       fork_server=not args.no_fork_server)
    except ValueError as exc:   # raised before any process starts or anything is written
        print(f'coverage: {exc}', file=sys.stderr)
        return 2


def _analyze(args: argparse.Namespace) -> int:
    """``coverage analyze``: metrics (and figures) of a run directory or a bag."""
    from coverage_agents.messages.auth import KeyFileError, load_key
    from coverage_sim.record.analysis import BagError
    from coverage_sim.tools.report import analyze
    path = Path(args.path)
    out = Path(args.out) if args.out else (path if (path / 'bag').is_dir() else path.parent)
    try:
        result = analyze(path, out, figures=not args.no_figures, progress=True,
                         video=args.video_format if args.video else None,
                         scenario_file=args.scenario,
                         key=load_key(args.key) if args.key else None)
    except (BagError, ScenarioError, FileNotFoundError, KeyFileError) as exc:
        print(f'coverage: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    """``coverage reproduce``: check every case first, then run them."""
    from coverage_sim.tools.reproduce import reproduce
    if args.seeds < 1:
        print('coverage: --seeds must be >= 1', file=sys.stderr)
        return 2
    if args.jobs < 1 or (args.jobs > 1 and args.engine != 'reference'):
        print('coverage: --jobs must be >= 1, and above 1 only with --engine reference '
              '(a ROS run uses every core)', file=sys.stderr)
        return 2
    try:
        for case in args.case or CASES:  # validate every case before running any
            load_scenario(ROOT / 'config' / 'scenarios' /
                          f'{case}.yaml', args.set)
    except ScenarioError as exc:
        print(f'coverage: invalid scenario: {exc}', file=sys.stderr)
        return 2
    reproduce(Path(args.out), args.seeds, args.engine, args.set,
              tuple(args.case or CASES), readme=Path(args.readme) if args.readme else None,
              reuse=args.reuse, video=args.video, jobs=args.jobs)
    return 0


def _simulate(args: argparse.Namespace) -> int:
    """``coverage simulate``: one reference run; its summary on stdout."""
    from coverage_sim.world.reference import simulate
    try:
        scenario = load_scenario(args.scenario, args.set, seed=args.seed)
    except ScenarioError as exc:
        print(f'coverage: invalid scenario: {exc}', file=sys.stderr)
        return 2
    res = simulate(scenario, metrics_every=10)
    print(json.dumps(simulate_summary(scenario, res), indent=2))
    return 0


#: The commands with parsers of their own: name -> the module whose main() takes the rest.
DELEGATED = {'bench': 'coverage_sim.tools.bench', 'noise-study': 'coverage_sim.tools.noise_study',
             'density': 'coverage_sim.tools.density_cli'}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``coverage`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in DELEGATED:   # their own parsers: many options of their own
        import importlib
        delegated: Any = importlib.import_module(DELEGATED[argv[0]])
        return int(delegated.main(argv[1:]))
    args = _parser().parse_args(argv)
    commands = {'run': _run, 'params': _params, 'keys': _keys, 'analyze': _analyze,
                'reproduce': _reproduce, 'simulate': _simulate}
    return commands[args.command](args)


if __name__ == '__main__':
    sys.exit(main())
