"""``coverage density publish``: send one density to a running swarm on /coverage/density.

The density is written as a scenario's ``density:`` block is (a file holding the block, or a
scenario file, whose ``density`` is taken), changed by ``--set KEY=VALUE`` (dotted keys into
the block, values as YAML); a component may move (``velocity: [vx, vy]`` [m/s]). It is
checked as the agents check it before anything is sent (``--scenario``: also against that
run's domain and frame), stamped with the swarm's clock (the newest /clock, or the system
time where none is heard: real robots) plus ``--in``, or with ``--at``, and published once,
reliable and transient local, once every reader the graph shows (or ``--readers``) has
matched; the command returns when they have acknowledged it and ``--keep-alive`` has passed
(exit 0), or 1 when they did not match or acknowledge in time. It also prints the equivalent
``ros2 topic pub`` command.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from coverage_agents.core.density_schedule import (
    DensityUpdate,
    density_problem,
    density_program,
    update_config,
    update_from_config,
)
from coverage_sim.world.scenario import ScenarioError, apply_override, load_scenario

#: [s] Default lead of the stamp over the swarm's clock (--in): every agent has the density
#: before it takes effect, and they all switch at the same tick.
DEFAULT_LEAD = 1.0
#: Wall seconds every reader must stay matched before the density is sent.
SETTLE = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``coverage density publish``."""
    parser.add_argument('file', nargs='?', help="YAML: a density block (as a scenario's "
                                                'density:) or a scenario file')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='change the block, e.g. --set "components=[{mean: [1.5, 0.5], '
                             'sigma: 0.2}]"')
    when = parser.add_mutually_exclusive_group()
    when.add_argument('--at', type=float, metavar='T', help="stamp [s] on the swarm's clock")
    when.add_argument('--in', dest='later', type=float, default=DEFAULT_LEAD, metavar='DT',
                      help=f'in force DT [s] after now (default {DEFAULT_LEAD:g}: every agent '
                           'has it before, and all switch at the same tick; 0: at once, each '
                           'agent from the tick it receives it)')
    parser.add_argument('--frame', default='world', help='world frame (default world)')
    parser.add_argument('--scenario', help="check the density against this scenario's "
                                           'domain and frame before sending')
    parser.add_argument('--readers', type=int, default=0, metavar='N',
                        help='wait for N matched readers (default 0: every reader of the '
                             'topic the graph shows, at least one)')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='wall seconds to wait for the readers and their '
                             'acknowledgements')
    parser.add_argument('--keep-alive', type=float, default=5.0, metavar='S',
                        help='wall seconds the writer stays after the acknowledgements, for '
                             'readers that match late (they get the density: it is '
                             'transient local; default 5)')
    parser.add_argument('--key', metavar='FILE',
                        help="the team's key file (a run's team.key): the density is signed, "
                             'as a swarm with authentication requires; without it, it is sent '
                             'unsigned (taken only by a swarm with authentication off)')
    parser.add_argument('--dry-run', action='store_true',
                        help='check and print, send nothing')


def density_block(file: str | None, overrides: list[str]) -> dict[str, Any]:
    """The density block of ``file`` (a density or a scenario) with ``overrides`` applied;
    ScenarioError says what is wrong.
    """
    block: Any = {'type': 'gaussian_mixture', 'normalization': 'paper'}
    if file is not None:
        try:
            block = yaml.safe_load(Path(file).read_text())
        except OSError as exc:
            raise ScenarioError(f'{file}: {exc.strerror}') from None
        except yaml.YAMLError as exc:
            raise ScenarioError(f'{file} is not valid YAML: {exc}') from None
        if isinstance(block, dict) and 'density' in block:
            block = block['density']
    if not isinstance(block, dict):
        raise ScenarioError(f'{file}: a density block (a mapping) expected')
    for item in overrides:
        apply_override(block, item)
    return block


def build_update(block: dict[str, Any], stamp: float, frame: str) -> DensityUpdate:
    """The update of a density block at ``stamp`` (its moving components' means are where
    the block says at that time); ValueError names what is wrong.
    """
    comps = block.get('components') if isinstance(block, dict) else None
    if isinstance(comps, list) and any(isinstance(c, dict) and 'waypoints' in c
                                       for c in comps):
        raise ValueError('waypoints make a schedule of densities: give the component a '
                         "velocity here, or use a scenario's density_schedule")
    density, program = density_program(block)
    fields = update_config(program[0] if program else DensityUpdate(0.0, density))
    normalization = block.get('normalization', 'paper') if block.get('type') == \
        'gaussian_mixture' else 'none'
    fields.update(stamp=stamp, frame_id=frame, normalization=normalization)
    return update_from_config(fields)


def ros2_command(update: DensityUpdate) -> str:
    """The ``ros2 topic pub`` command that sends ``update`` (its stamp left 0: at once),
    unsigned: only a swarm with authentication off takes it (a comment line above it says
    so).
    """
    fields = update_config(update)
    comps = ', '.join(
        f'{{weight: {c["weight"]!r}, mean: {{x: {c["mean"][0]!r}, y: {c["mean"][1]!r}}}, '
        f'covariance: [{", ".join(repr(v) for row in c["covariance"] for v in row)}]'
        + (f', velocity: {{x: {c["velocity"][0]!r}, y: {c["velocity"][1]!r}}}'
           if any(c['velocity']) else '') + '}'
        for c in fields['components'])
    body = (f'{{header: {{frame_id: {fields["frame_id"]}}}, normalization: '
            f'{fields["normalization"]}, constant: {fields["constant"]!r}, '
            f'components: [{comps}]}}')
    return ('# by hand, unsigned (a swarm with authentication off only):\n'
            'ros2 topic pub --once -w 1 --keep-alive 3.0 --qos-reliability reliable '
            '--qos-durability transient_local --qos-depth 1 /coverage/density '
            f"coverage_msgs/msg/Density '{body}'")


def _readers_matched(node: Any, pub: Any, clock: list[float], args: argparse.Namespace,
                     deadline: float) -> bool:
    """Spin ``node`` until every reader of the density topic has been matched for SETTLE
    seconds (discovery may still be finding others; a reader matched later would get the
    density only while this writer lives) and the clock is heard if the graph shows a
    publisher of it, or until ``deadline``; False (said on stderr) when the readers were not
    all matched, or a clock that is there was not heard.
    """
    import rclpy

    from coverage_agents.nodes.ros_common import CLOCK_TOPIC, DENSITY_TOPIC, DISCOVERY_PERIOD

    def wanted() -> int:
        # Readers the graph shows (other nodes': this node has none of the topic).
        return int(args.readers or max(1, node.count_subscribers(DENSITY_TOPIC)))
    graph: tuple[int, int, int] | None = None
    quiet = since = math.inf
    while time.monotonic() < deadline:
        now_wall = time.monotonic()
        seen = (node.count_subscribers(DENSITY_TOPIC), node.count_publishers(CLOCK_TOPIC),
                len(node.get_node_names()))
        if seen != graph:
            graph, quiet = seen, now_wall
        if pub.get_subscription_count() < wanted():
            since = math.inf
        elif since == math.inf:
            since = now_wall
        # The system time is taken as the clock (a real robot's swarm) only once the graph
        # (the readers of the density, the publishers of /clock, the nodes) has stayed the
        # same without a /clock publisher for DISCOVERY_PERIOD: on a machine loaded by 20
        # agent processes it had shown 6 of 22 readers and no simulator after a second. With
        # a publisher of /clock its sample is waited for until the deadline.
        clock_known = bool(clock) or (now_wall - quiet >= DISCOVERY_PERIOD and seen[1] == 0)
        if now_wall - since >= SETTLE and clock_known:
            break
        rclpy.spin_once(node, timeout_sec=0.05)
    if not clock and node.count_publishers(CLOCK_TOPIC) > 0:
        print(f'coverage density: {CLOCK_TOPIC} has a publisher but no sample of it came '
              f'within {args.timeout} s: the density would be stamped with the system time, '
              f"not the swarm's; not sent", file=sys.stderr)
        return False
    if pub.get_subscription_count() < wanted():
        print(f'coverage density: {pub.get_subscription_count()} of {wanted()} readers of '
              f'{DENSITY_TOPIC} matched within {args.timeout} s (is the swarm running, '
              f'with this ROS_DOMAIN_ID?)', file=sys.stderr)
        return False
    return True


def publish(args: argparse.Namespace) -> int:
    """``coverage density publish``; returns the exit code."""
    from coverage_agents.messages.auth import KeyFileError, Signer, load_key
    try:
        block = density_block(args.file, args.set)
        build_update(block, 0.0, args.frame)   # the numbers, before anything starts
        scenario = load_scenario(args.scenario) if args.scenario else None
    except (ScenarioError, ValueError) as exc:
        print(f'coverage density: invalid density: {exc}', file=sys.stderr)
        return 2
    try:
        signer = Signer(load_key(args.key) if args.key else None)
    except KeyFileError as exc:
        print(f'coverage density: {exc}', file=sys.stderr)
        return 2
    if args.dry_run:
        update = build_update(block, args.at if args.at is not None else 0.0, args.frame)
        print(yaml.safe_dump(update_config(update), sort_keys=False), end='')
        print(ros2_command(update))
        return 0
    import rclpy
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock

    from coverage_agents.messages.ros_math import from_stamp
    from coverage_agents.nodes.density_intake import density_message
    from coverage_agents.nodes.ros_common import CLOCK_READER, DENSITY_QOS, DENSITY_TOPIC
    rclpy.init()
    node = rclpy.create_node('density_publisher')
    try:
        clock: list[float] = []
        node.create_subscription(Clock, '/clock', lambda m: clock.append(from_stamp(m.clock)),
                                 CLOCK_READER)
        pub = node.create_publisher(type(density_message(build_update(block, 0.0, 'world'))),
                                    DENSITY_TOPIC, DENSITY_QOS)
        deadline = time.monotonic() + args.timeout
        if not _readers_matched(node, pub, clock, args, deadline):
            return 1
        now = clock[-1] if clock else time.time()
        source = 'sim time (/clock)' if clock else 'system time'
        stamp = args.at if args.at is not None else now + args.later
        update = build_update(block, stamp, args.frame)
        if scenario is not None:
            cfg = scenario.agent(0)
            problem = density_problem(update, cfg.frame_id, cfg.domain, now,
                                      cfg.density_horizon, cfg.bounds.max_speed)
            if problem is not None:
                print(f'coverage density: the agents would reject it: {problem}',
                      file=sys.stderr)
                return 2
        pub.publish(signer.density(density_message(update)))
        readers = pub.get_subscription_count()   # (a reader may leave while this one lingers)
        acked = pub.wait_for_all_acked(Duration(nanoseconds=int(
            max(0.1, deadline - time.monotonic()) * 1e9)))
        linger = time.monotonic() + max(0.0, args.keep_alive)
        while time.monotonic() < linger:
            rclpy.spin_once(node, timeout_sec=0.05)
        acked = pub.wait_for_all_acked(Duration(seconds=2)) and acked   # late ones too
        print(f'coverage density: sent to {readers} reader(s), stamp '
              f'{stamp:.3f} s ({source} {now:.3f} s), '
              + (f'signed with {args.key}' if args.key else
                 'unsigned (no --key: a swarm with authentication rejects it)')
              + ('' if acked else '; not every reader acknowledged it in time'))
        print(ros2_command(update))
        return 0 if acked else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str]) -> int:
    """``coverage density publish ...`` (argv after ``density``)."""
    parser = argparse.ArgumentParser(prog='coverage density',
                                     description='Densities of a running swarm.')
    sub = parser.add_subparsers(dest='verb', required=True)
    add_arguments(sub.add_parser('publish', help='send one density on /coverage/density'))
    args = parser.parse_args(argv)
    if not math.isfinite(args.timeout) or args.timeout <= 0 or args.readers < 0 or \
            not math.isfinite(args.keep_alive):
        print('coverage density: --timeout must be > 0, --readers >= 0, --keep-alive finite',
              file=sys.stderr)
        return 2
    return publish(args)
