"""Robots on separate machines: `coverage run --hosts` places the simulator and recorder on one
host and the agents on two others (network namespaces joined by a bridge, DDS over UDP only),
and the lockstep run equals the single-host run bit for bit."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from coverage_sim.record.analysis import bag_messages, read_bag
from coverage_sim.tools.hosts import HostsError, load_hosts, writer_element
from ros_helpers import ROOT, coverage, executable, private_domain, ros_env
from virtual_lan import Capture, VirtualLan

S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')
ARGS = ['--seed', '4', '--set', 'robots.count=4', '--duration', '2']
AGENT_HOSTS = {'left': [0, 1], 'right': [2, 3]}


def hosts_file(path: Path, hosts: dict) -> Path:
    """Write ``{'hosts': hosts}`` as YAML at ``path``."""
    path.write_text(yaml.safe_dump({'hosts': hosts}))
    return path


# --- the hosts file: checked before anything starts (no ROS, no namespaces) ---------------

GOOD = {'base': {'netns': 'ns-base', 'address': '198.18.0.1',
                 'run': ['simulator', 'recorder']},
        'left': {'netns': 'ns-left', 'run': ['robot_0', 'robot_1']},
        'right': {'netns': 'ns-right', 'run': ['agents']}}


def test_a_valid_hosts_file_places_every_process(tmp_path):
    placement = load_hosts(hosts_file(tmp_path / 'h.yaml', GOOD), 4, check_namespaces=False)
    assert placement.host_of('simulator').name == 'base'
    assert placement.host_of('visualizer').name == 'base'   # unplaced: beside the simulator
    assert placement.host_of('runner').name == 'base'
    assert [placement.host_of('agent', (i,)).name for i in range(4)] == \
        ['left', 'left', 'right', 'right']
    assert placement.host_of('agent', (0,)).prefix == ['ip', 'netns', 'exec', 'ns-left']
    env = placement.environment(placement.host_of('simulator'), {'ROS_DOMAIN_ID': '61'},
                                tmp_path / 'profiles')
    profile = Path(env['FASTDDS_DEFAULT_PROFILES_FILE']).read_text()
    assert '<type>UDPv4</type>' in profile and 'SHM' not in profile
    assert '<address>198.18.0.1</address>' in profile
    assert writer_element() in profile     # the HEARTBEAT period of the localhost runs
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert env['ROS_DOMAIN_ID'] == '61'


@pytest.mark.parametrize(('change', 'message'), [
    ({'left': {'netns': 'ns-left', 'run': ['robot_0', 'robot_0']}},
     r'hosts\.left\.run: robot_0 is placed twice'),
    ({'right': {'netns': 'ns-right', 'run': ['robot_1']}},
     r'hosts\.right\.run: robot_1 is placed twice \(also on hosts\.left\)'),
    ({'right': {'netns': 'ns-right', 'run': ['robot_2']}}, r'robot_3 is placed on no host'),
    ({'right': {'netns': 'ns-right', 'run': ['robot_9']}},
     r'hosts\.right\.run: .robot_9.: the run has robots robot_0\.\.robot_3'),
    ({'right': {'netns': 'ns-right', 'run': ['agents', 'planner']}},
     r"hosts\.right\.run: unknown role 'planner'"),
    ({'right': {'netns': 'ns-right', 'run': ['agents', 'simulator']}},
     r'hosts\.right\.run: simulator is placed twice \(also on hosts\.base\)'),
    ({'base': {'netns': 'ns-base', 'run': ['simulator']}}, r'no host runs the recorder'),
    ({'right': {'run': ['agents']}}, r'hosts\.right\.netns: the name of a network namespace'),
    ({'right': {'netns': 'ns-right', 'run': ['agents'], 'adress': '1.2.3.4'}},
     r'hosts\.right\.adress: unknown key'),
    ({'right': {'netns': 'ns-right', 'address': '198.18.0.300', 'run': ['agents']}},
     r'hosts\.right\.address: .198\.18\.0\.300. is not an IPv4 address'),
])
def test_a_bad_hosts_file_is_rejected_naming_the_field(tmp_path, change, message):
    with pytest.raises(HostsError, match=message):
        load_hosts(hosts_file(tmp_path / 'h.yaml', {**GOOD, **change}), 4,
                   check_namespaces=False)


@pytest.mark.parametrize(('discovery', 'message'), [
    ({'server': 'hub'}, r"discovery\.server: unknown host 'hub' \(hosts: base, left, right\)"),
    ({'server': 'left'}, r'discovery\.server: host left needs an address'),
    ({'server': 'base', 'port': 70000}, r'discovery\.port: 70000 is not a port'),
    ('broadcast', r"discovery: 'multicast' or \{server: HOST, port: PORT\}"),
])
def test_a_bad_discovery_setting_is_rejected_naming_the_field(tmp_path, discovery, message):
    path = tmp_path / 'h.yaml'
    path.write_text(yaml.safe_dump({'hosts': GOOD, 'discovery': discovery}))
    with pytest.raises(HostsError, match=message):
        load_hosts(path, 4, check_namespaces=False)


def test_a_discovery_server_gives_clients_its_address_and_counters_a_super_client(tmp_path):
    path = tmp_path / 'h.yaml'
    path.write_text(yaml.safe_dump({'hosts': GOOD, 'discovery': {'server': 'base'}}))
    placement = load_hosts(path, 4, check_namespaces=False)
    sim = placement.environment(placement.host_of('simulator'), {}, tmp_path, 'simulator')
    agent = placement.environment(placement.host_of('agent', (0,)), {}, tmp_path, 'agent')
    assert sim['ROS_DISCOVERY_SERVER'] == agent['ROS_DISCOVERY_SERVER'] == '198.18.0.1:11811'
    assert sim['ROS_SUPER_CLIENT'] == 'TRUE' and 'ROS_SUPER_CLIENT' not in agent
    assert placement.server_command()[:4] == ['ip', 'netns', 'exec', 'ns-base']
    assert placement.server_command()[5:] == ['-i', '0', '-l', '198.18.0.1', '-p', '11811']


def test_coverage_run_rejects_a_namespace_that_does_not_exist_before_anything_starts(tmp_path):
    absent = {h: {**spec, 'netns': f'coverage-test-absent-{h}'} for h, spec in GOOD.items()}
    out = tmp_path / 'run'
    res = coverage(['run', S1, '--out', str(out), '--hosts',
                    str(hosts_file(tmp_path / 'h.yaml', absent)), *ARGS],
                   private_domain(), timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "hosts.base.netns: no network namespace 'coverage-test-absent-base'" in res.stderr
    assert not out.exists()


# --- real processes on three hosts -----------------------------------------------------------

@pytest.fixture
def lan():
    """Three hosts (base, left, right) on one switch; deleted afterwards."""
    try:
        lan = VirtualLan(['base', *AGENT_HOSTS], tag=f'cov{private_domain()}t')
    except (subprocess.CalledProcessError, FileNotFoundError, OSError) as exc:
        detail = getattr(exc, 'stderr', '') or exc
        pytest.skip(f'cannot create network namespaces here (needs root and iproute2): '
                    f'{str(detail).strip()}')
    try:
        yield lan
    finally:
        lan.close()


def messages(bag: Path) -> dict[str, list[bytes]]:
    """The serialized messages (CDR, as sent) per topic of a bag."""
    msgs, _, _ = bag_messages(bag)
    by_topic: dict[str, list[bytes]] = {}
    for topic, _, raw in msgs:
        by_topic.setdefault(topic, []).append(raw)
    return by_topic


def crossed(sent: list[bytes], frames: list[bytes]) -> int:
    """How many of the messages ``sent`` appear, byte for byte, inside a captured frame."""
    return sum(any(raw in frame for frame in frames) for raw in sent)


def to_multicast(frames: list[bytes], group: bytes = bytes([239, 255, 0, 1])) -> int:
    """How many captured IPv4 frames go to ``group`` (SIMPLE discovery's multicast address)."""
    return sum(f[12:14] == b'\x08\x00' and f[30:34] == group for f in frames)


def lan_hosts_file(path: Path, lan: VirtualLan, discovery: str) -> Path:
    """A hosts file for ``lan`` at ``path``: the simulator, recorder and visualizer on base,
    the robots on the AGENT_HOSTS; ``discovery`` multicast, or server (on base).
    """
    hosts = {'base': {'netns': lan.netns['base'], 'address': lan.address['base'],
                      'run': ['simulator', 'recorder', 'visualizer']}}
    hosts.update({h: {'netns': lan.netns[h], 'address': lan.address[h],
                      'run': [f'robot_{i}' for i in robots]}
                  for h, robots in AGENT_HOSTS.items()})
    path.write_text(yaml.safe_dump(
        {'hosts': hosts, 'discovery': 'multicast' if discovery == 'multicast' else
         {'server': 'base'}}))
    return path


@pytest.fixture(scope='module')
def single_host_run(tmp_path_factory):
    """The reference: the same run with every process on this host (shared memory)."""
    single = tmp_path_factory.mktemp('single') / 'run'
    res = coverage(['run', S1, '--out', str(single), '--no-progress', *ARGS],
                   private_domain(), timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    return single


@pytest.mark.ros
@pytest.mark.parametrize('discovery', ['multicast', 'server'])
def test_agents_on_two_other_hosts_give_the_single_host_run_bit_for_bit(
        tmp_path, lan, discovery, single_host_run):
    hosts_yaml = lan_hosts_file(tmp_path / 'hosts.yaml', lan, discovery)
    multi = tmp_path / 'multi'
    before = {h: lan.counters(h) for h in lan.netns}
    captures = {h: Capture(lan.netns[h]) for h in AGENT_HOSTS}
    try:
        res = subprocess.run(
            [str(executable('coverage')), 'run', S1, '--out', str(multi), '--no-progress',
             '--hosts', str(hosts_yaml), *ARGS], env=ros_env(private_domain()),
            capture_output=True, text=True, timeout=180, cwd=ROOT)
    finally:
        frames = {h: c.stop() for h, c in captures.items()}
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((multi / 'summary.json').read_text())
    assert summary['hosts']['left']['robots'] == [0, 1]

    # Every message between hosts crossed the links, byte for byte: each agent host's eth0
    # carried its robots' odometry (in) and commands (out), and the other host's robots'
    # states. Over shared memory none of them would reach an interface.
    recorded = messages(multi / 'bag')
    grown = {h: {k: v - before[h][k] for k, v in lan.counters(h).items()} for h in lan.netns}
    print(f'link counters grown over the run: {grown}; frames captured: '
          f'{ {h: len(f) for h, f in frames.items()} }; payload bytes per topic: '
          f'{ {t: sum(map(len, m)) for t, m in recorded.items()} }')
    for host, robots in AGENT_HOSTS.items():
        for i in robots:
            for topic in (f'/robot_{i}/odom', f'/robot_{i}/wheel_torques'):
                # (the recorder, at nice +5, may miss the very last tick's messages)
                assert crossed(recorded[topic], frames[host]) == len(recorded[topic]) >= 40, \
                    (host, topic)
        # Its robots' states go out to the other hosts, theirs come in: all of them.
        states = recorded['/coverage/agent_states']
        assert crossed(states, frames[host]) == len(states) >= 160, host
        # The control: what travels between two other hosts never shows up here (unicast
        # through the switch), so a match means the message crossed this very link.
        for i in (i for i in range(4) if i not in robots):
            for topic in (f'/robot_{i}/odom', f'/robot_{i}/wheel_torques'):
                assert crossed(recorded[topic], frames[host]) == 0, (host, topic)
        payload = sum(len(m) for i in robots for m in recorded[f'/robot_{i}/odom'])
        assert grown[host]['rx_bytes'] > payload, (host, grown[host], payload)

    # Discovery went the chosen way: SIMPLE multicast, or only unicast to the server.
    for host in AGENT_HOSTS:
        assert (to_multicast(frames[host]) > 0) == (discovery == 'multicast'), host
    if discovery == 'server':
        assert 'Server Addresses:   UDPv4:[198.18.0.1]:11811' in \
            (multi / 'logs' / 'discovery_server.log').read_text()

    a, b = read_bag(multi), read_bag(single_host_run)
    assert a.states.shape == b.states.shape == (41, 4, 5)
    assert np.array_equal(a.states, b.states)
    both = ~np.isnan(a.torques) & ~np.isnan(b.torques)   # where both bags hold the command
    assert both[:-1].all() and np.array_equal(a.torques[both], b.torques[both])


@pytest.mark.ros
def test_a_real_time_run_with_agents_on_two_other_hosts_hears_every_team_mate(tmp_path, lan):
    # Real time over UDP between hosts: the agents read the states best effort, so a state
    # lost on the wire is replaced by the next one, never repaired, and every agent must
    # still know its whole team at every tick once it has heard it.
    hosts_yaml = lan_hosts_file(tmp_path / 'hosts.yaml', lan, 'multicast')
    out = tmp_path / 'rt'
    res = subprocess.run(
        [str(executable('coverage')), 'run', S1, '--out', str(out), '--no-progress',
         '--hosts', str(hosts_yaml), '--mode', 'realtime', '--seed', '4', '--set',
         'robots.count=4', '--duration', '4'], env=ros_env(private_domain()),
        capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mode'] == 'realtime' and summary['dropped_robots'] == []
    assert summary['mse_final'] < summary['mse_initial'] / 10
    params = yaml.safe_load((out / 'params' / 'agents.yaml').read_text())
    assert params['/**']['ros__parameters']['state_reliability'] == 'best_effort'
    from coverage_sim.record.bagtypes import coverage_typestore
    store = coverage_typestore()
    msgs, _, _ = bag_messages(out / 'bag', {'/coverage/status'})
    statuses = [store.deserialize_cdr(raw, kind) for _, kind, raw in msgs]
    steps = [s for s in statuses if not s.braking]
    # A real-time agent's status goes out every status_period (0.2 s: 20 in 4 s, about 15
    # once it steps) and at once when its neighbour count changes: a tick that lacked a team
    # mate would be in the bag.
    period = params['/**']['ros__parameters']['status_period']
    assert period > 0 and len(steps) >= 4 * 0.75 * 4.0 / period
    assert all(s.neighbour_count == 3 for s in steps), \
        sorted({(s.robot_id, s.neighbour_count) for s in steps})
    # What each used was fresh: the agents broadcast event-triggered, at least every
    # heartbeat, so a team mate's newest state is at most a heartbeat and two periods old
    # unless the one before it was lost on the wire (best effort: a loaded receiver's socket
    # drops a datagram now and then; one made a team mate 0.50 s old, two heartbeats). A
    # sender that missed its heartbeats would make most statuses older than that.
    ros_params = params['/**']['ros__parameters']
    fresh = ros_params['broadcast_heartbeat'] + 2 / ros_params['control_rate']
    ages = np.array([s.max_neighbour_age for s in steps])
    assert np.mean(ages <= fresh) >= 0.9, ages
    assert ages.max() < ros_params['staleness'], ages


def test_coverage_params_prints_each_hosts_commands_with_its_environment(tmp_path):
    out = tmp_path / 'params'
    res = coverage(['params', S1, '--out', str(out), '--hosts',
                    str(hosts_file(tmp_path / 'h.yaml', GOOD)), *ARGS], private_domain())
    assert res.returncode == 0, res.stderr
    blocks = res.stdout.split('# without ros2cli')[0].split('# with ros2cli on host ')[1:]
    by_host = {b.split()[0]: [line.split()[3] for line in b.splitlines()
                              if line.startswith('ros2 run')] for b in blocks}
    assert by_host == {'base': ['recorder', 'visualizer', 'simulator'],
                       'left': ['agent', 'agent'], 'right': ['agent', 'agent']}
    assert f'FASTRTPS_DEFAULT_PROFILES_FILE={out / "hosts" / "left.xml"}' in res.stdout
    assert '<address>198.18.0.1</address>' in (out / 'hosts' / 'base.xml').read_text()
    assert '-p robot_id:=1' in blocks[1] and '-p robot_id:=3' in blocks[2]
