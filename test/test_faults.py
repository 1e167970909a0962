"""Faults and bad input with real processes: the swarm keeps covering, nothing is lost."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from coverage_msgs.msg import AgentState, CoverageStatus, WheelTorques
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMsg

from coverage_agents.messages.ros_math import from_stamp
from coverage_agents.nodes.ros_common import (
    CLOCK_READER,
    LATCHED,
    RELIABLE,
    STATES_QOS,
    to_time,
)
from coverage_sim.record.analysis import compute_metrics, read_bag
from ros_helpers import (
    NO_AUTH,
    ROOT,
    GraphNode,
    coverage,
    executable,
    log_tails,
    private_domain,
    ros_env,
    start_node,
    stop,
    wait_for_line,
)

pytestmark = pytest.mark.ros
S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')


def run(tmp_path, name, *args, expect=0):
    out = tmp_path / name
    res = coverage(['run', S1, '--out', str(out), '--no-progress', '--seed', '4',
                    '--set', 'robots.count=5', *args], private_domain())
    assert res.returncode == expect, res.stdout + res.stderr + log_tails(out)
    return out, res


def first_dropped_tick(data, robot):
    return int(np.nonzero(~data.live[:, robot])[0][0])


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_killed_agent_is_dropped_and_the_rest_converge_without_it(tmp_path, mode):
    # Real time: with N - 1 robots the MSE stays below 1e-4 from t = 4.1 s on (seed 4).
    out, res = run(tmp_path, mode, '--duration', '8', '--mode', mode,
                   '--fault', 'kill:robot_2@2')
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['dropped_robots'] == [2]
    assert 'robot_2 exited' in res.stderr
    data = read_bag(out)
    assert data.t[-1] == 8.0                         # the simulator never deadlocked
    if mode == 'lockstep':
        assert len(data.t) == 161
    k = first_dropped_tick(data, 2)
    assert 2.0 <= data.t[k] <= 5.0                   # dropped within its timeout
    # The dead robot stays where it stopped.
    assert np.allclose(data.states[k:, 2, :2], data.states[k, 2, :2], atol=1e-12)
    assert summary['mse_final'] < 1e-4               # centroidal again, with N - 1 robots
    metrics = compute_metrics(data)
    assert metrics.mse[k] > metrics.mse[-1]
    logs = ' '.join((out / 'logs' / f).read_text() for f in ('robot_0.log', 'robot_1.log'))
    if mode == 'lockstep':
        assert 'no state from robot(s) [2]' in logs


def test_a_restarted_agent_rejoins_and_the_swarm_converges_with_n(tmp_path):
    # Lockstep does not wait for a dropped robot, so the restarted process rejoins some
    # seconds of wall time after t = 3 (3.3 s in CI), sim seconds that depend on the
    # machine: four robots ran 11 sim seconds a wall second there, and robot 2 was back at
    # 37.6 s. Paced at 4x at most, it is back within about 3 + 4 x 3.3 = 16 s.
    out, res = run(tmp_path, 'restart', '--duration', '40', '--fault', 'kill:robot_2@2',
                   '--fault', 'restart:robot_2@3', '--set', 'simulator.max_realtime_factor=4')
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['restarted_robots'] == [2]
    data = read_bag(out)
    assert data.live[-1].all()                       # back in the barrier
    assert not data.live[:, 2].all()                 # it was out for a while
    back = int(np.nonzero(~data.live[:, 2])[0][-1]) + 1
    assert data.t[-1] - data.t[back] >= 10.0, data.t[back]
    assert summary['mse_final'] < 1e-4               # over all five again
    assert 'robot 2 is back' in (out / 'logs' / 'simulator.log').read_text()


def test_a_restart_due_with_the_kill_finds_the_process_gone(tmp_path):
    # CI: the watcher saw t >= 3 only after both faults were due; the restart came a few
    # microseconds after SIGKILL, found robot_2 not yet reaped, and was skipped.
    out, res = run(tmp_path, 'same', '--duration', '3', '--fault', 'kill:robot_2@1',
                   '--fault', 'restart:robot_2@1')
    summary = json.loads((out / 'summary.json').read_text())
    assert 'not restarted' not in res.stderr
    assert summary['restarted_robots'] == [2]


def test_a_killed_simulator_stops_the_run_and_the_bag_keeps_what_came_before(tmp_path):
    out, res = run(tmp_path, 'sim', '--duration', '10', '--fault', 'kill:simulator@2',
                   expect=1)
    assert 'the simulator exited with code -9' in res.stderr
    data = read_bag(out)
    assert 40 <= len(data.t) < 200
    assert np.all(np.isfinite(data.states))


def start_runner(out, duration, domain=None, *args):
    """``coverage run`` of S1 with 3 robots for ``duration`` sim seconds into ``out``, in the
    background (stdout and stderr piped), in ``domain`` (default: a private one), with the
    further command-line ``args``.
    """
    return subprocess.Popen([str(executable('coverage')), 'run', S1, '--out', str(out),
                             '--no-progress', '--set', 'robots.count=3', '--duration',
                             str(duration), *args],
                            env=ros_env(private_domain() if domain is None else domain),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_clock(domain, t, timeout=60.0):
    """True once /clock on ``domain`` has reached ``t`` sim seconds (within ``timeout``)."""
    with GraphNode(domain, 'clock_probe') as probe:
        clock = [0.0]
        probe.node.create_subscription(
            ClockMsg, '/clock', lambda m: clock.append(from_stamp(m.clock)), CLOCK_READER)
        return probe.wait_for(lambda: clock[-1] >= t, timeout)


def test_the_processes_of_a_run_share_no_memory_ports(tmp_path):
    # A process killed while it held a shared-memory port's mutex froze every writer to it
    # (config/fastdds/localhost.xml): a run's processes talk over loopback UDP only.
    from coverage_sim.tools.shm import live_ports
    domain = private_domain()
    out = tmp_path / 'udp'
    runner = start_runner(out, 30, domain)
    try:
        assert wait_for_line(out / 'logs' / 'simulator.log', 'every agent is connected', 60)
        assert len(runner_children(runner.pid, 'robot_')) == 3
        assert live_ports(domain) == []
    finally:
        stop(runner)


def runner_children(runner_pid, name=''):
    """The PIDs of the node processes the runner ``runner_pid`` started as forks of its fork
    server whose name (/proc/PID/comm) starts with ``name`` (robot_, simulator, ...); with no
    name, every process it started: the fork server, its forks, and its own children.
    """
    def children(pid):
        return [int(p) for p in open(f'/proc/{pid}/task/{pid}/children').read().split()]

    found = []
    for pid in children(runner_pid):
        cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        if b'coverage_sim.tools.forkserver' in cmdline:
            forks = children(pid)
            found += [p for p in forks
                      if Path(f'/proc/{p}/comm').read_text().strip().startswith(name)]
            if not name:
                found.append(pid)
        elif not name:
            found.append(pid)
    return found


def test_a_stall_of_every_agent_delays_a_lockstep_tick_and_drops_nobody(tmp_path):
    # Every agent stopped 3 s (SIGSTOP by PID, as a stall of their host would stop them), the
    # barrier 2 s: the tick no robot answered waits one deadline more (4 s) and the run goes
    # on with all three; dropping them all at 2 s would end it with code 4. The simulator is
    # stopped first, so that no agent is stopped halfway through the answers of a tick.
    # Past tick 0 (/clock at 1 s), whose longer wait for the first states would hide a stall.
    out = tmp_path / 'stall'
    domain = private_domain()
    runner = start_runner(out, 20, domain)
    try:
        sim_log = out / 'logs' / 'simulator.log'
        assert wait_for_clock(domain, 1.0)
        [sim] = runner_children(runner.pid, 'simulator')
        agents = runner_children(runner.pid, 'robot_')
        assert len(agents) == 3
        os.kill(sim, signal.SIGSTOP)
        time.sleep(0.5)                  # the agents answer the tick out, then wait
        for pid in agents:
            os.kill(pid, signal.SIGSTOP)
        os.kill(sim, signal.SIGCONT)     # the next tick goes out to stopped agents
        time.sleep(3.0)
        for pid in agents:
            os.kill(pid, signal.SIGCONT)
        _, err = runner.communicate(timeout=120)
    finally:
        if runner.poll() is None:
            stop(runner)
    assert runner.returncode == 0, err + log_tails(out)
    text = sim_log.read_text()
    assert 'no robot answered within 2.0 s; waiting 2.0 s more' in text, text
    assert 'dropped from the barrier' not in text, text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['dropped_robots'] == []
    assert read_bag(out).t[-1] == 20.0


def test_a_stalled_real_time_simulator_integrates_every_tick_and_publishes_the_newest(
        tmp_path):
    # The simulator stopped 0.4 s (SIGSTOP by PID, as a loaded machine holds a process): its
    # timer wakes late, integrates every tick it is due (at most max_catchup_ticks, 5, a
    # wake-up) and publishes the newest, counting the others in /coverage/sim_status. The bag
    # then holds every tick published and none else, and the clock ends on time.
    out = tmp_path / 'late'
    domain = private_domain()
    runner = start_runner(out, 6, domain, '--mode', 'realtime')
    try:
        assert wait_for_clock(domain, 2.0)
        [sim] = runner_children(runner.pid, 'simulator')
        os.kill(sim, signal.SIGSTOP)
        time.sleep(0.4)
        os.kill(sim, signal.SIGCONT)
        _, err = runner.communicate(timeout=120)
    finally:
        if runner.poll() is None:
            stop(runner)
    assert runner.returncode == 0, err + log_tails(out)
    summary = json.loads((out / 'summary.json').read_text())
    data = read_bag(out)
    behind = data.sim_status['ticks_behind']
    assert behind >= 4                               # 8 ticks due at once, 5 a wake-up
    assert data.t[-1] == 6.0 and summary['messages_missing'] == 0
    assert len(data.t) + behind == 121               # each tick integrated once
    assert data.sim_status['published_ticks'] == len(data.t)
    ticks = np.round(data.t * 20).astype(int)
    assert np.all(np.diff(ticks) >= 1) and np.diff(ticks).max() >= 2


def start_agent_0(tmp_path, domain, *params, container=False):
    """A lone agent process for robot 0 with extra ``name:=value`` parameters; its log.
    ``container``: robot 0's agent hosted by an agent_container (which checks the states
    once for its agents and shares what it keeps).
    """
    log = tmp_path / 'agent.log'
    name, args = ('agent_container', ['-p', 'robot_ids:=[0]']) if container else \
        ('agent', ['-p', 'robot_id:=0', '-r', '__ns:=/robot_0'])
    args += NO_AUTH
    for param in ('neighbour_timeout:=0.0', *params):
        args += ['-p', param]
    return start_node(name, log, domain, *args), log


def test_an_agent_without_odometry_exits_3_after_its_timeout(tmp_path):
    domain = private_domain()
    agent, log = start_agent_0(tmp_path, domain, 'odom_timeout:=1.5')
    try:
        assert wait_for_line(log, 'waiting for odometry')
        with Probe(domain) as probe:
            probe.wait_for_subscriber('/robot_0/odom')
            for k in range(5):
                probe.odom(0, k)
                probe.spin(0.05)
        code = agent.wait(timeout=15)
    finally:
        if agent.poll() is None:
            stop(agent)
    assert code == 3
    assert 'no odometry for 1.5 s' in log.read_text()


def test_a_killed_recorder_leaves_a_bag_readable_up_to_its_last_flush(tmp_path):
    # Paced at 4x at most: the ticks the simulator runs on while the runner's kill lands do
    # not grow with the machine's speed (unpaced, 5 robots ran 200 ticks a wall second).
    out, res = run(tmp_path, 'rec', '--duration', '8', '--fault', 'kill:recorder@4',
                   '--set', 'simulator.max_realtime_factor=4', expect=1)
    assert 'the recorder exited with code -9' in res.stderr
    assert not (out / 'bag' / 'metadata.yaml').exists()
    ana = subprocess.run([str(executable('coverage')), 'analyze', str(out), '--no-figures'],
                         capture_output=True, text=True, timeout=120)
    assert ana.returncode == 0, ana.stderr
    assert 'not closed' in ana.stderr
    summary = json.loads(ana.stdout)
    # Killed when the runner saw t >= 4 s (it prints the time it saw; the simulator runs on
    # while the signal is delivered): the bag ends at most a few ticks after it, and a flush
    # every wall second bounds what is lost before it.
    fault_t = float(re.search(r'fault at t=([0-9.]+) s: kill recorder', res.stderr).group(1))
    assert fault_t >= 4.0
    assert 20 <= summary['ticks'] <= round(fault_t * 20) + 1 + 10


def test_sigterm_to_the_recorder_loses_nothing(tmp_path):
    out, res = run(tmp_path, 'term', '--duration', '6', '--fault', 'term:recorder@3',
                   expect=1)
    assert 'the recorder exited with code 0' in res.stderr
    assert (out / 'bag' / 'metadata.yaml').is_file()
    data = read_bag(out)
    # Closed cleanly (index and metadata): no warning but that of the tick in flight when
    # the signal came, which may have only some of its odometry.
    in_flight = "1 tick(s) without every robot's odometry left out"
    assert [w for w in data.warnings if in_flight not in w] == []
    counts = data.topic_counts
    # Everything received is in the bag; the signal can only split the tick in flight.
    assert all(abs(counts[f'/robot_{i}/odom'] - counts['/clock']) <= 1 for i in range(5))
    assert counts['/clock'] - 1 <= len(data.t) <= counts['/clock']
    assert len(data.t) >= 50                        # signalled at t = 3 s (tick 60)


def test_twenty_percent_state_loss_in_realtime_still_converges(tmp_path):
    # A settled robot broadcasts a heartbeat every 0.25 s; a neighbour unheard for four of
    # them (1 s, the run's staleness) counts as gone and its cell is taken over until it is
    # heard again. At 20 % loss that happens about once per run (0.2^4 of a pair's
    # heartbeats), for a few ticks: MSE below 1e-4 from t = 4 s on at 97.5-100 % of the ticks
    # (9 network seeds), final MSE 1.6e-6 to 7.5e-5.
    out, _ = run(tmp_path, 'loss', '--duration', '8', '--mode', 'realtime',
                 '--set', 'network.drop_probability=0.2', '--set', 'network.seed=1')
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mse_final'] < summary['mse_initial'] / 1000
    rows = np.genfromtxt(out / 'metrics.csv', delimiter=',', names=True)   # every tick
    late = rows['t_s'] >= 4.0
    settled = rows['mse_m2'][late]
    # Every tick from 4 s to 8 s is in the bag but those a loaded machine made the simulator
    # integrate without publishing (it publishes the newest of the ticks its timer is late
    # for, and counts the others in /coverage/sim_status).
    ticks = np.round(rows['t_s'][late] * 20).astype(int)
    assert ticks[-1] == 160 and np.all(np.diff(ticks) >= 1)
    assert summary['messages_missing'] == 0, summary['messages']
    assert 81 - len(settled) <= read_bag(out).sim_status['ticks_behind'], summary['warnings']
    assert np.mean(settled < 1e-4) >= 0.9 and settled.max() < 1e-3


class Probe(GraphNode):
    """A test node in its own context: publishes to and listens on the graph."""

    def __init__(self, domain: int) -> None:
        super().__init__(domain, 'probe')
        self.odom_pub = self.node.create_publisher(Odometry, '/robot_0/odom', RELIABLE)
        self.state_pub = self.node.create_publisher(AgentState, '/coverage/agent_states',
                                                    LATCHED)
        self.torque_pub = self.node.create_publisher(WheelTorques, '/robot_0/wheel_torques',
                                                     RELIABLE)
        self.torques: list[WheelTorques] = []
        self.statuses: list[CoverageStatus] = []
        self.odoms: list[Odometry] = []
        self.torque_sub = self.node.create_subscription(WheelTorques, '/robot_0/wheel_torques',
                                                        self.torques.append, RELIABLE)
        self.node.create_subscription(CoverageStatus, '/coverage/status', self.statuses.append,
                                      RELIABLE)
        self.node.create_subscription(Odometry, '/robot_0/odom', self.odoms.append, RELIABLE)
        self.node.create_subscription(AgentState, '/coverage/agent_states', lambda m: None,
                                      STATES_QOS)

    def wait_for_subscriber(self, topic: str) -> None:
        """Until the agent's reader of ``topic`` is matched to this probe's writer and its
        torque writer to this probe's reader. Matched, and matched to another node: the probe
        listens on the topics it writes, so its own reader and writer match at once, and a
        reliable volatile sample sent before the agent's reader is matched is lost (the
        first-step test then got no torque at all, in a loaded suite).
        """
        writer = {'/robot_0/odom': self.odom_pub, '/coverage/agent_states': self.state_pub,
                  '/robot_0/wheel_torques': self.torque_pub}[topic]
        assert self.wait_for(lambda: self.matched_readers(writer) > 0 and
                             self.matched_writers(self.torque_sub) > 0), self.graph()
        self.spin(0.5)   # the agent's side of the match (its reader of this writer) may lag

    def graph(self) -> dict[str, object]:
        """What this probe sees of the graph, for a failure's message."""
        node = self.node
        return {'nodes': sorted(node.get_node_names_and_namespaces()),
                **{t: (self.others(t, readers=False), self.others(t))
                   for t in ('/robot_0/odom', '/robot_0/wheel_torques',
                             '/coverage/agent_states', '/clock')},
                'matched': (self.matched_readers(self.odom_pub),
                            self.matched_writers(self.torque_sub))}

    def odom(self, robot: int, tick: int, x: float = 0.5, y: float = 0.5,
             frame: str = 'world', rate: float = 20.0) -> None:
        msg = Odometry()
        msg.header.stamp = to_time(tick / rate)
        msg.header.frame_id = frame
        msg.pose.pose.position.x = x
        msg.pose.pose.position.y = y
        msg.pose.pose.orientation.w = 1.0
        self.odom_pub.publish(msg)

    def state(self, robot: int, tick: int, x: float, y: float, name: str | None = None,
              frame: str = 'world', v: float = 0.0, stamp: float | None = None) -> None:
        msg = AgentState(robot_id=robot, name=name or f'robot_{robot}', tick=tick, x=x, y=y,
                         theta=0.0, v=v, w=0.0, radius=0.08)
        msg.header.stamp = to_time(tick / 20.0 if stamp is None else stamp)
        msg.header.frame_id = frame
        self.state_pub.publish(msg)


@pytest.mark.parametrize('container', [False, True], ids=['agent', 'container'])
def test_bad_messages_to_an_agent_are_rejected_counted_and_never_reach_a_torque(tmp_path,
                                                                                container):
    domain = private_domain()
    agent, log = start_agent_0(tmp_path, domain, 'expected_robots:=2', container=container)
    try:
        assert wait_for_line(log, 'waiting for odometry')
        with Probe(domain) as probe:
            probe.wait_for_subscriber('/robot_0/odom')
            assert probe.wait_for(lambda: probe.matched_readers(probe.state_pub) > 0)
            probe.spin(0.5)
            probe.state(1, 1, 1.5, 1.5)                       # a good neighbour
            bad_states = [
                dict(robot=1, tick=2, x=math.nan, y=1.0),        # NaN
                dict(robot=1, tick=2, x=math.inf, y=1.0),        # Inf
                dict(robot=1, tick=2, x=1.0, y=1.0, frame='map'),  # wrong frame
                dict(robot=7, tick=2, x=1.0, y=1.0),             # unknown id
                dict(robot=1, tick=2, x=1.0, y=1.0, name='robot_9'),  # name and id disagree
                dict(robot=0, tick=1, x=0.2, y=0.2),             # claims this robot's id
                dict(robot=1, tick=2, x=1.0, y=1.0, v=1e6),      # huge velocity
                dict(robot=1, tick=2, x=1.0, y=1.0, stamp=1e6),  # far future
                dict(robot=1, tick=0, x=1.0, y=1.0, stamp=0.0),  # older than known
            ]
            good_odoms = 0
            probe.odom(0, 1)
            good_odoms += 1
            probe.spin(0.3)
            for bad in bad_states:
                probe.state(**bad)
                probe.spin(0.05)
            probe.odom(0, 2, x=math.nan)                        # NaN odometry
            probe.odom(0, 3, frame='odom')                      # wrong frame
            probe.odom(0, 1)                                    # from the past
            probe.spin(0.2)
            for k in (4, 5, 6):
                probe.odom(0, k)
                good_odoms += 1
                probe.spin(0.1)
            assert probe.wait_for(lambda: len(probe.torques) >= good_odoms)
            probe.spin(0.5)
            assert len(probe.torques) == good_odoms
            assert all(math.isfinite(t.right) and math.isfinite(t.left) for t in probe.torques)
            last = probe.statuses[-1]
            assert last.rejected_messages >= len(bad_states) + 3
            assert last.neighbour_count == 1                   # only the good neighbour
            assert math.isfinite(last.centroid.x) and last.cell_mass > 0
    finally:
        code = stop(agent)
    assert code == 0
    text = log.read_text()
    assert 'duplicate robot id' in text and 'unknown robot 7' in text


def test_the_first_step_waits_for_late_matched_neighbours_and_later_steps_do_not(tmp_path):
    """Tick 0 of a lockstep run may come while two agents are still matching: the first step
    waits first_tick_timeout for the expected robots (a deterministic run needs them); every
    later step waits neighbour_timeout only.
    """
    domain = private_domain()
    agent, log = start_agent_0(tmp_path, domain, 'expected_robots:=2',
                               'neighbour_timeout:=0.3', 'first_tick_timeout:=4.0')
    try:
        assert wait_for_line(log, 'waiting for odometry')
        with Probe(domain) as probe:
            probe.wait_for_subscriber('/robot_0/odom')
            probe.odom(0, 1)
            probe.spin(1.5)                        # five neighbour timeouts: still waiting
            assert probe.torques == []
            sent = time.monotonic()
            probe.state(1, 1, 1.5, 1.5)
            assert probe.wait_for(lambda: len(probe.torques) == 1, timeout=3.0), (
                f'domain {domain}: no torque; the graph: {probe.graph()}; the agent: '
                f'{log.read_text()[-600:]}')
            assert time.monotonic() - sent < 1.0
            assert 'not waiting' not in log.read_text()
            asked = time.monotonic()
            probe.odom(0, 2)                       # robot 1 stays silent
            assert probe.wait_for(lambda: len(probe.torques) == 2, timeout=3.0)
            assert 0.25 < time.monotonic() - asked < 1.5
    finally:
        code = stop(agent)
    assert code == 0
    assert 'tick 2: no state from robot(s) [1] within 0.3 s' in log.read_text()


def test_in_real_time_a_robot_stands_until_it_has_heard_its_team(tmp_path):
    """Real time never waits for states, but a robot that has not yet heard a team mate
    (start-up, discovery still matching) brakes instead of driving blind into it.
    """
    domain = private_domain()
    agent, log = start_agent_0(tmp_path, domain, 'expected_robots:=2',
                               'first_tick_timeout:=30.0')
    try:
        assert wait_for_line(log, 'waiting for odometry')
        with Probe(domain) as probe:
            probe.wait_for_subscriber('/robot_0/odom')
            assert probe.wait_for(lambda: probe.node.count_publishers('/coverage/status') > 0)
            probe.spin(0.5)
            for k in (1, 2, 3):
                probe.odom(0, k)
                assert probe.wait_for(lambda k=k: len(probe.statuses) >= k, timeout=5.0)
            assert all(s.braking.startswith('waiting for the first states of robot(s) [1]')
                       for s in probe.statuses)
            assert all(s.v_desired == 0.0 and s.w_desired == 0.0 for s in probe.statuses)
            probe.state(1, 3, 1.5, 1.5)
            probe.spin(0.3)
            probe.odom(0, 4)
            assert probe.wait_for(lambda: len(probe.statuses) >= 4, timeout=5.0)
            last = probe.statuses[-1]
            assert last.braking == '' and last.neighbour_count == 1 and last.v_desired != 0.0
    finally:
        code = stop(agent)
    assert code == 0


def test_bad_torques_never_reach_the_plant_or_the_odometry(tmp_path):
    domain = private_domain()
    log = tmp_path / 'sim.log'
    sim = start_node('simulator', log, domain, '-p', 'robot_count:=1', *NO_AUTH,
                     '-p', 'barrier_timeout:=30.0', '-p', 'settle_time:=0.0')
    try:
        with Probe(domain) as probe:
            assert probe.wait_for(lambda: len(probe.odoms) >= 1)     # tick 0
            for right, left in ((math.nan, 0.0), (0.0, math.inf), (1e9, 0.0)):
                msg = WheelTorques(right=right, left=left)
                msg.header.stamp = to_time(0.0)
                probe.torque_pub.publish(msg)
                probe.spin(0.1)
            assert len(probe.odoms) == 1                             # nothing integrated
            good = WheelTorques(right=0.01, left=0.01)
            good.header.stamp = to_time(0.0)
            probe.torque_pub.publish(good)
            assert probe.wait_for(lambda: len(probe.odoms) >= 2)
            for o in probe.odoms:
                p = o.pose.pose.position
                assert math.isfinite(p.x) and math.isfinite(p.y)
                assert math.isfinite(o.twist.twist.linear.x)
            assert probe.odoms[1].twist.twist.linear.x > 0
    finally:
        stop(sim)
    assert log.read_text().count('rejected torques') >= 1


def test_a_lockstep_barrier_with_no_robot_left_ends_the_run_with_an_error(tmp_path):
    # A simulator whose only robot never answers: tick 0's deadline drops it, and with nobody
    # left the run ends at once (exit 4) instead of waiting barrier_timeout for nobody, tick
    # after tick.
    from coverage_sim.world.simulator_node import EXIT_NO_ROBOTS
    domain = private_domain()
    log = tmp_path / 'sim.log'
    sim = start_node('simulator', log, domain, '-p', 'robot_count:=1', '-p', 'mode:=lockstep',
                     '-p', 'startup_timeout:=0.5', '-p', 'settle_time:=0.0',
                     '-p', 'barrier_timeout:=0.5', '-p', 'first_tick_timeout:=0.5', *NO_AUTH)
    try:
        code = sim.wait(timeout=20)
    finally:
        if sim.poll() is None:
            stop(sim)
    text = log.read_text()
    assert code == EXIT_NO_ROBOTS, text
    assert 'every robot has left the barrier (dropped: [0])' in text
    assert 'tick 1:' not in text


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT], ids=['term', 'int'])
def test_a_signal_to_the_runner_stops_every_process_it_started(tmp_path, signum):
    # SIGINT too: the runner's own node once installed rclpy's handler, which only shut its
    # context down, and the run went on.
    out = tmp_path / 'term_runner'
    runner = start_runner(out, 60)
    try:
        assert wait_for_line(out / 'logs' / 'simulator.log', 'every agent is connected', 60)
        children = runner_children(runner.pid)
        assert len(children) >= 5          # recorder, 3 agents, simulator
        runner.send_signal(signum)
        _, err = runner.communicate(timeout=60)
    finally:
        if runner.poll() is None:
            stop(runner)
    assert runner.returncode == 130, err
    assert 'interrupted' in err
    time.sleep(1.0)
    alive = [pid for pid in children if subprocess.run(['kill', '-0', str(pid)],
                                                       capture_output=True).returncode == 0]
    assert not alive
    assert (out / 'bag' / 'metadata.yaml').is_file()     # the recorder closed its bag


def test_a_stop_signal_during_the_watchers_spin_lets_the_callback_finish_then_stops():
    # The runner's SIGINT, raised as KeyboardInterrupt inside a callback of its executor, once
    # came out of spin_once as RuntimeError ('Unable to convert call argument') and the run
    # ended with 1 and a traceback instead of stopping cleanly (fresh clone 87). The handler
    # now only marks it while the watcher spins; the spin raises it once it has returned.
    from types import SimpleNamespace

    from coverage_sim.tools.progress import ProgressWatcher
    from coverage_sim.tools.runner import _stopper
    from coverage_sim.world.scenario import load_scenario
    saved = dict(os.environ)           # (the watcher takes the domain into os.environ)
    watcher = ProgressWatcher(ros_env(private_domain()),
                              load_scenario(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml'),
                              show=False)
    finished = []

    def signalled():
        os.kill(os.getpid(), signal.SIGINT)    # handled at once, in this callback
        finished.append(True)

    previous = signal.signal(signal.SIGINT, _stopper(SimpleNamespace(watcher=watcher)))
    try:
        watcher.node.create_timer(0.05, signalled)
        with pytest.raises(KeyboardInterrupt):
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                watcher.spin(0.1)
        assert finished and all(finished)      # the callback ran to its end
        assert not watcher.interrupted
        with pytest.raises(KeyboardInterrupt):  # not spinning: raised at once
            signal.raise_signal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, previous)
        watcher.close()
        os.environ.clear()
        os.environ.update(saved)


HUNG_NODE = """
import sys, time
import rclpy.node
from coverage_agents.nodes.ros_common import run_node

class Hung(rclpy.node.Node):
    def __init__(self):
        super().__init__('hung')
        self.create_timer(0.1, lambda: print('spinning', flush=True))

    def HOOK(self):
        time.sleep(60)   # a shutdown that never ends (as rclpy's once did under a flood)

sys.exit(run_node(Hung, 'hung'))
"""


def _stop_hung_node(tmp_path, hook):
    """Start HUNG_NODE with its 60 s sleep in ``hook``, SIGINT it once it spins: (exit code,
    seconds it took after the signal, its log).
    """
    log = tmp_path / 'hung.log'
    with open(log, 'wb') as sink:
        proc = subprocess.Popen([sys.executable, '-c', HUNG_NODE.replace('HOOK', hook)],
                                stdout=sink, stderr=subprocess.STDOUT,
                                env=ros_env(private_domain()), cwd=ROOT)
    try:
        assert wait_for_line(log, 'spinning')
        signalled = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        took = time.monotonic() - signalled
    finally:
        if proc.poll() is None:      # ended by its PID
            proc.kill()
            proc.wait()
    return code, took, log.read_text()


def test_a_node_whose_shutdown_hangs_exits_within_its_grace_of_sigint(tmp_path):
    from coverage_agents.nodes.ros_common import EXIT_HUNG
    code, took, text = _stop_hung_node(tmp_path, 'farewell')
    assert code == EXIT_HUNG, text
    assert took < 15.0, took    # the grace (5 s), not the 60 s the shutdown would take
    assert 'Timeout' in text and 'farewell' in text   # every thread's stack, in the log


def test_a_node_stopped_by_sigint_ends_without_destroying_its_entities(tmp_path):
    # Stopped from outside, a process ends as soon as its data is safe: its entities are not
    # destroyed one by one (each destruction is a graph update to every participant; at N = 50
    # the median process took 3.9 s to exit). A destroy_node that would take 60 s is not run.
    code, took, text = _stop_hung_node(tmp_path, 'destroy_node')
    assert code == 0, text
    assert took < 5.0, took      # well before the grace: nothing waited for
    assert 'Timeout' not in text, text


def test_a_process_that_ignores_sigint_is_killed_and_named(tmp_path, capsys):
    from coverage_sim.tools.processes import Run
    from coverage_sim.world.scenario import load_scenario
    (tmp_path / 'logs').mkdir()
    run = Run(load_scenario(str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')), tmp_path,
              {})
    deaf = run.start_command('deaf', 'visualizer', [sys.executable, '-c', (
        'import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
        'print("ready", flush=True); time.sleep(60)')], env={})
    # Its own handler: a shell's background job (CI may be one) starts with SIGINT ignored,
    # and Python keeps an ignored SIGINT ignored (rclpy's nodes install their own handler).
    polite = run.start_command('polite', 'visualizer', [sys.executable, '-c', (
        'import signal, sys, time; signal.signal(signal.SIGINT, signal.default_int_handler); '
        'print("ready", flush=True); time.sleep(60)')], env={})
    for name in ('deaf', 'polite'):
        assert wait_for_line(tmp_path / 'logs' / f'{name}.log', 'ready')
    t0 = time.monotonic()
    killed = run.stop([deaf, polite], timeout=1.0)
    assert [c.name for c in killed] == ['deaf'] and time.monotonic() - t0 < 30
    assert deaf.process.returncode == -9 and polite.process.returncode != 0
    err = capsys.readouterr().err
    assert '[coverage] deaf did not exit within 1 s of SIGINT and was killed' in err
    assert 'polite' not in err


def test_a_process_found_exited_when_the_run_stops_it_is_named_gone(tmp_path):
    # The runner fails a run whose recorder is gone when it comes to stop it: the recorder
    # never exits by itself, so whatever came after its death is missing from the bag.
    from coverage_sim.tools.processes import Run
    from coverage_sim.world.scenario import load_scenario
    (tmp_path / 'logs').mkdir()
    run = Run(load_scenario(str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')), tmp_path,
              {})
    dead = run.start_command('recorder', 'recorder', [sys.executable, '-c', 'pass'], env={})
    alive = run.start_command('simulator', 'simulator', [sys.executable, '-c', (
        'import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); '
        'print("ready", flush=True); time.sleep(60)')], env={})
    assert wait_for_line(tmp_path / 'logs' / 'simulator.log', 'ready')
    dead.process.wait()
    assert run.stop([dead, alive], timeout=10.0) == []
    assert run.gone == ['recorder'] and list(run.exit_times) == ['simulator']
    assert alive.process.returncode != 0


@pytest.mark.parametrize('setpriv', [True, False], ids=['setpriv', 'preexec'])
def test_the_processes_of_a_runner_killed_with_sigkill_end_with_it(tmp_path, setpriv):
    # A runner that dies without a word (SIGKILL: no handler runs) leaves no process behind:
    # each child gets SIGTERM from the kernel when the runner's thread that started it ends.
    # The runner starts them with its own node's DDS threads running, as `coverage run` does;
    # through setpriv, or where there is none by the fallback in the child before exec.
    from coverage_sim.tools.processes import SETPRIV
    if setpriv and SETPRIV is None:
        pytest.skip('no setpriv on this machine')
    (tmp_path / 'logs').mkdir()
    runner = subprocess.Popen([sys.executable, '-c', f"""
import sys, time
import rclpy
from coverage_sim.tools import processes
from coverage_sim.tools.processes import Run
from coverage_sim.world.scenario import load_scenario
if not {setpriv!r}:
    processes.SETPRIV = None
rclpy.init()
node = rclpy.create_node('doomed_runner')
run = Run(load_scenario({str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')!r}),
          __import__('pathlib').Path({str(tmp_path)!r}), {{}})
for k in range(3):
    child = run.start_command(f'child_{{k}}', 'visualizer', [sys.executable, '-c',
        'import time; print("ready", flush=True); time.sleep(60)'], env={{}})
    print(child.process.pid, flush=True)
time.sleep(60)
"""], stdout=subprocess.PIPE, bufsize=0, env=ros_env(private_domain()))
    try:
        pids = [int(_line_within(runner.stdout, 60.0)) for _ in range(3)]
        for k in range(3):
            assert wait_for_line(tmp_path / 'logs' / f'child_{k}.log', 'ready')
        # the command itself (setpriv execs it): the same process as the runner's Child
        assert all('time.sleep(60)' in Path(f'/proc/{pid}/cmdline').read_text()
                   for pid in pids)
    finally:
        runner.kill()
        runner.wait()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(pid) for pid in pids):
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in pids)


def _line_within(stream, seconds):
    """The next line of a child's unbuffered ``stream`` (read a byte at a time, so nothing
    waits in a buffer where select cannot see it), or an AssertionError after ``seconds``.
    """
    import select
    ready, _, _ = select.select([stream], [], [], seconds)
    assert ready, f'no line within {seconds} s'
    return stream.readline()


def _alive(pid):
    """True while process ``pid`` exists and is not a zombie (ours are reaped by init)."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().split(') ')[-1][0] != 'Z'
    except (FileNotFoundError, ProcessLookupError):
        return False


def test_zombie_shared_memory_ports_of_one_domain_are_removed_live_ones_kept(tmp_path):
    import fcntl

    from coverage_sim.tools.shm import clean_zombie_ports, domain_ports
    mine, other = domain_ports(7), domain_ports(8)
    files = {}
    for port in (mine[11], mine[13], other[11]):
        for name in (f'fastrtps_port{port}', f'fastrtps_port{port}_el',
                     f'sem.fastrtps_port{port}_mutex'):
            (tmp_path / name).write_bytes(b'')
        files[port] = tmp_path / f'fastrtps_port{port}'
    (tmp_path / 'fastrtps_0123456789abcdef_el').write_bytes(b'')   # a segment: not a port
    with open(tmp_path / f'fastrtps_port{mine[13]}_el', 'ab') as owner:   # a live owner
        fcntl.flock(owner, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert clean_zombie_ports(7, tmp_path) == [mine[11]]
    assert not files[mine[11]].exists()
    assert not (tmp_path / f'sem.fastrtps_port{mine[11]}_mutex').exists()
    assert files[mine[13]].exists() and files[other[11]].exists()
    assert (tmp_path / 'fastrtps_0123456789abcdef_el').exists()
