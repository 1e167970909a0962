"""``coverage run --hosts FILE``: place the run's processes on hosts (Linux network namespaces).

A hosts file is YAML::

    hosts:
      base:                       # any name
        netns: cov-base           # the network namespace its processes run in (ip netns exec)
        address: 198.18.0.1       # optional: DDS binds to this address only
        run: [simulator, recorder, visualizer]
      left:
        netns: cov-left
        address: 198.18.0.2
        run: [robot_0, robot_1]
      right:
        netns: cov-right
        run: [agents]             # every robot no host names

      discovery: multicast        # optional, the default; or {server: base, port: 11811}

Every robot runs on exactly one host; the simulator and the recorder must be placed; the
visualizer and the live view, when not placed, run on the simulator's host, and so does the
runner's own node (the operator's console). Each host's processes get a Fast DDS profile with
UDPv4 only (no shared memory, so two namespaces of one machine talk over their network as two
machines do), bound to the host's address (ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT keeps
the profile's transports). They discover each other by multicast (SIMPLE discovery), or with
``discovery: {server: HOST}`` through a Fast DDS Discovery Server (``fast-discovery-server``,
started on HOST): every process gets ROS_DISCOVERY_SERVER, and those that count endpoints
they do not match (simulator, recorder, the runner's node) also ROS_SUPER_CLIENT=TRUE.
:func:`load_hosts` checks everything before anything starts and raises :class:`HostsError`
naming the field.
"""

from __future__ import annotations

import ctypes
import functools
import ipaddress
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from coverage_sim import ROOT

#: Where ``ip netns add`` puts a namespace's handle.
NETNS_DIR = Path('/run/netns')
ROLES = ('simulator', 'recorder', 'visualizer', 'live')
#: Roles that run on the simulator's host unless a host names them.
DEFAULT_TO_SIMULATOR = ('visualizer', 'live')
HOST_KEYS = {'netns', 'address', 'run'}
DISCOVERY_PORT = 11811
#: Roles that count publishers and subscribers of topics they do not subscribe to (without
#: ROS_SUPER_CLIENT the simulator never sees every agent: tried).
SUPER_CLIENTS = ('simulator', 'recorder', 'runner')
CLONE_NEWNET = 0x40000000

PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by coverage run --hosts for host {host}: UDPv4 only (no shared memory), {bound}.
     Discovery: SIMPLE (multicast 239.255.0.1 on the host's network). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>coverage_udp_host</transport_id>
        <type>UDPv4</type>{whitelist}
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="coverage_host" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>coverage_udp_host</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    {writer}
  </profiles>
</dds>
"""
#: The Fast DDS profile of coverage run's processes on localhost discovery (up to 32 of them;
#: localhost_many.xml beside it beyond). Its <data_writer> element, which every host's profile
#: carries too, makes reliable writers send a HEARTBEAT every 0.1 s, not 3 s: the simulator's
#: wait for its readers' acknowledgements after its last tick went from 0-3 s to 0.03-0.05 s
#: (N = 20), and a lost sample is repaired as soon.
LOCALHOST_PROFILE = ROOT / 'config' / 'fastdds' / 'localhost.xml'


def use_profile(env: MutableMapping[str, str], profile: Path) -> None:
    """Make ``profile`` the Fast DDS profile of the processes started with ``env`` (under both
    names: Fast DDS 2.14 reads FASTRTPS_DEFAULT_PROFILES_FILE, 3.x FASTDDS_).
    """
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile)


def named_profile(env: Mapping[str, str]) -> str:
    """The Fast DDS profile ``env`` names (under either name), '' when it names none."""
    return env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or \
        env.get('FASTDDS_DEFAULT_PROFILES_FILE') or ''


def names_profile(env: Mapping[str, str]) -> bool:
    """True when ``env`` names a Fast DDS profile already (under either name): the user's."""
    return bool(named_profile(env))


@functools.cache
def writer_element() -> str:
    """The ``<data_writer>`` element of config/fastdds/localhost.xml, as written there."""
    text = LOCALHOST_PROFILE.read_text()
    start = text.index('<data_writer profile_name=')
    end = text.index('</data_writer>') + len('</data_writer>')
    return text[start:end]


class HostsError(ValueError):
    """An invalid hosts file; the message names the field."""


@dataclass(frozen=True)
class Host:
    """One host of a run: its namespace, address (or None) and what runs on it."""

    name: str
    netns: str
    address: str | None
    roles: frozenset[str]
    robots: frozenset[int]

    @property
    def prefix(self) -> list[str]:
        """The command prefix that starts a process on this host."""
        return ['ip', 'netns', 'exec', self.netns]


@dataclass(frozen=True)
class Placement:
    """Which host runs which process."""

    hosts: tuple[Host, ...]
    #: (host, port) of the Discovery Server, or None for multicast discovery
    server: tuple[Host, int] | None = None

    def host_of(self, role: str, robots: tuple[int, ...] = ()) -> Host:
        """The host of a process of ``role`` (for an agent process: hosting ``robots``)."""
        if role == 'agent':
            return next(h for h in self.hosts if robots[0] in h.robots)
        if role == 'discovery' and self.server is not None:
            return self.server[0]
        if role == 'runner':
            role = 'simulator'
        return next(h for h in self.hosts if role in h.roles)

    def environment(self, host: Host, base: dict[str, str], directory: Path, role: str = ''
                    ) -> dict[str, str]:
        """The environment of a process of ``role`` on ``host``: ``base`` with the host's
        Fast DDS profile (written to ``directory``/<host>.xml) and the discovery settings.
        """
        directory.mkdir(parents=True, exist_ok=True)
        profile = directory / f'{host.name}.xml'
        whitelist = ('' if host.address is None else
                     f'\n        <interfaceWhiteList>\n          <address>{host.address}'
                     f'</address>\n        </interfaceWhiteList>')
        profile.write_text(PROFILE.format(
            host=host.name, whitelist=whitelist, writer=writer_element(),
            bound='every interface' if host.address is None else f'bound to {host.address}'))
        env = dict(base)
        for key in ('ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT', 'ROS_STATIC_PEERS'):
            env.pop(key, None)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'   # rmw keeps the profile's
        use_profile(env, profile)
        if self.server is not None and role != 'discovery':
            env['ROS_DISCOVERY_SERVER'] = f'{self.server[0].address}:{self.server[1]}'
            if role in SUPER_CLIENTS:
                env['ROS_SUPER_CLIENT'] = 'TRUE'
        return env

    def server_command(self) -> list[str]:
        """The command of the Discovery Server (server id 0, on its host's address)."""
        assert self.server is not None
        host, port = self.server
        return [*host.prefix, discovery_server_executable(), '-i', '0', '-l',
                str(host.address), '-p', str(port)]


def discovery_server_executable() -> str:
    """The path of ``fast-discovery-server`` (installed with the Fast DDS wheel in the venv's
    bin), or '' when there is none.
    """
    beside = Path(sys.executable).parent / 'fast-discovery-server'
    return str(beside) if beside.is_file() else shutil.which('fast-discovery-server') or ''


def _robot(item: str, n: int, where: str) -> int:
    """The robot id of ``robot_<i>``; HostsError unless 0 <= i < n."""
    suffix = item[len('robot_'):]
    if not suffix.isdigit() or int(suffix) >= n:
        raise HostsError(f'{where}: {item!r}: the run has robots robot_0..robot_{n - 1}')
    return int(suffix)


class _Placing:
    """What a hosts file has placed so far, while :func:`load_hosts` reads it."""

    def __init__(self, n_robots: int) -> None:
        self.n_robots = n_robots
        self.role: dict[str, str] = {}      # role -> host
        self.robot: dict[int, str] = {}     # robot -> host
        self.rest: str | None = None        # the host of 'agents' (every robot not named)

    def place(self, name: str, item: str, where: str) -> tuple[set[str], set[int]]:
        """Place ``item`` of host ``name``'s run: ({role}, set()), (set(), {robot}) or two
        empty sets for 'agents'; HostsError for an unknown item or one placed twice.
        """
        if item.startswith('robot_'):
            rid = _robot(item, self.n_robots, where)
            if rid in self.robot:
                raise HostsError(f'{where}: {item} is placed twice (also on '
                                 f'hosts.{self.robot[rid]})')
            self.robot[rid] = name
            return set(), {rid}
        if item == 'agents':
            if self.rest is not None:
                raise HostsError(f'{where}: agents is placed twice (also on hosts.{self.rest})')
            self.rest = name
            return set(), set()
        if item in ROLES:
            if item in self.role:
                raise HostsError(f'{where}: {item} is placed twice (also on '
                                 f'hosts.{self.role[item]})')
            self.role[item] = name
            return {item}, set()
        raise HostsError(f'{where}: unknown role {item!r} (known: {", ".join(ROLES)}, agents, '
                         f'robot_<i>)')


def _entry(name: str, spec: Any, placing: _Placing
           ) -> tuple[str, str, str | None, set[str], set[int]]:
    """One host of a hosts file: (name, netns, address, roles, robots)."""
    where = f'hosts.{name}'
    if not isinstance(spec, dict):
        raise HostsError(f'{where}: must be a mapping with netns, address, run')
    unknown = set(spec) - HOST_KEYS
    if unknown:
        raise HostsError(f'{where}.{sorted(unknown)[0]}: unknown key (known: '
                         f'{", ".join(sorted(HOST_KEYS))})')
    netns = spec.get('netns')
    if not isinstance(netns, str) or not netns or '/' in netns:
        raise HostsError(f'{where}.netns: the name of a network namespace is required')
    address = spec.get('address')
    if address is not None:
        try:
            address = str(ipaddress.IPv4Address(str(address)))
        except ValueError:
            raise HostsError(f'{where}.address: {address!r} is not an IPv4 address') from None
    run = spec.get('run', [])
    if not isinstance(run, list) or not all(isinstance(r, str) for r in run):
        raise HostsError(f'{where}.run: a list of roles ({", ".join(ROLES)}, agents) and '
                         f'robots (robot_<i>)')
    roles: set[str] = set()
    robots: set[int] = set()
    for item in run:
        more_roles, more_robots = placing.place(str(name), item, f'{where}.run')
        roles |= more_roles
        robots |= more_robots
    return str(name), netns, address, roles, robots


def _check_system(hosts: list[Host], server: tuple[Host, int] | None) -> None:
    """HostsError unless this machine has the ip command, every host's namespace and address,
    and (with a Discovery Server) fast-discovery-server.
    """
    if shutil.which('ip') is None:
        raise HostsError('--hosts: the ip command (iproute2) is not installed')
    for host in hosts:
        if not (NETNS_DIR / host.netns).exists():
            raise HostsError(f'hosts.{host.name}.netns: no network namespace '
                             f'{host.netns!r} (ip netns list; create it with ip netns add)')
        if host.address is not None and host.address not in namespace_addresses(host.netns):
            raise HostsError(f'hosts.{host.name}.address: {host.address} is not an address '
                             f'of network namespace {host.netns} (ip -n {host.netns} addr)')
    if server is not None and not discovery_server_executable():
        raise HostsError('discovery.server: fast-discovery-server is not installed (it '
                         'comes with the Fast DDS wheel; run scripts/setup.sh)')


def load_hosts(path: str | Path, n_robots: int, markers: bool = True, live: bool = False,
               check_namespaces: bool = True) -> Placement:
    """Read and check a hosts file for a run of ``n_robots`` (see the module docstring).

    HostsError names the field: a host without netns or with an unknown key, an address that
    is not IPv4, an unknown role or robot, a robot or role placed twice or a robot placed
    nowhere, no simulator or recorder; with ``check_namespaces`` also a namespace that does
    not exist, an address that is not the namespace's, or no ``ip`` command.
    """
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise HostsError(f'--hosts {path}: cannot read it: {exc}') from None
    if not isinstance(data, dict) or 'hosts' not in data or \
            not set(data) <= {'hosts', 'discovery'} or \
            not isinstance(data['hosts'], dict) or not data['hosts']:
        raise HostsError(f'--hosts {path}: must be a mapping with hosts (host names to '
                         f'{{netns, address, run}}) and optionally discovery')
    placing = _Placing(n_robots)
    entries = [_entry(name, spec, placing) for name, spec in data['hosts'].items()]
    for role in ('simulator', 'recorder'):
        if role not in placing.role:
            raise HostsError(f"hosts: no host runs the {role} (add it to a host's run)")
    unplaced = [i for i in range(n_robots) if i not in placing.robot]
    if unplaced and placing.rest is None:
        raise HostsError(f'hosts: robot_{unplaced[0]} is placed on no host '
                         f"(name it, or add agents to a host's run)")
    wanted = {'visualizer': markers, 'live': live}
    hosts = []
    for name, netns, address, roles, robots in entries:
        if name == placing.rest:
            robots |= set(unplaced)
        if name == placing.role['simulator']:
            roles |= {r for r in DEFAULT_TO_SIMULATOR if r not in placing.role}
        roles = {r for r in roles if wanted.get(r, True)}
        hosts.append(Host(name, netns, address, frozenset(roles), frozenset(robots)))
    server = _discovery(data.get('discovery', 'multicast'), {h.name: h for h in hosts})
    if check_namespaces:
        _check_system(hosts, server)
    return Placement(tuple(hosts), server)


def _discovery(spec: Any, hosts: dict[str, Host]) -> tuple[Host, int] | None:
    """The Discovery Server's host and port of a hosts file's ``discovery`` (None: multicast)."""
    if spec == 'multicast':
        return None
    if not isinstance(spec, dict) or not set(spec) <= {'server', 'port'} or 'server' not in spec:
        raise HostsError("discovery: 'multicast' or {server: HOST, port: PORT}")
    name = spec['server']
    if name not in hosts:
        raise HostsError(f'discovery.server: unknown host {name!r} (hosts: '
                         f'{", ".join(hosts)})')
    if hosts[name].address is None:
        raise HostsError(f'discovery.server: host {name} needs an address (hosts.{name}.address)'
                         f', the one every process contacts')
    port = spec.get('port', DISCOVERY_PORT)
    if not isinstance(port, int) or isinstance(port, bool) or not 0 < port < 65536:
        raise HostsError(f'discovery.port: {port!r} is not a port (1..65535)')
    return hosts[name], port


def namespace_addresses(netns: str) -> set[str]:
    """The IPv4 addresses of the interfaces in network namespace ``netns``."""
    res = subprocess.run(['ip', '-n', netns, '-j', '-4', 'addr', 'show'], capture_output=True,
                         text=True, timeout=30)
    if res.returncode != 0:
        return set()
    return {a['local'] for link in json.loads(res.stdout or '[]')
            for a in link.get('addr_info', []) if 'local' in a}


def check_groups(placement: Placement, groups: list[tuple[int, ...]]) -> None:
    """HostsError unless every agent process's robots (``groups``) are on one host."""
    for group in groups:
        homes = {placement.host_of('agent', (i,)).name for i in group}
        if len(homes) > 1:
            raise HostsError(f'--robots-per-process: robots {list(group)} share a process but '
                             f'are placed on hosts {", ".join(sorted(homes))}')


def enter_netns(netns: str) -> None:
    """Move the calling thread (and the threads it starts later) into network namespace
    ``netns``; OSError when that fails.
    """
    libc = ctypes.CDLL('libc.so.6', use_errno=True)
    fd = os.open(NETNS_DIR / netns, os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f'setns into network namespace {netns}: {os.strerror(err)}')
    finally:
        os.close(fd)


def describe(placement: Placement) -> dict[str, Any]:
    """The placement as summary.json gives it: per host its namespace, address and processes."""
    return {h.name: {'netns': h.netns, 'address': h.address, 'roles': sorted(h.roles),
                     'robots': sorted(h.robots)} for h in placement.hosts}
