"""Nothing lost, nothing trusted: foreign and absurd samples (and plausible ones from a
process without the team's key) change no result, every bag of a finished run is closed with
every message in it, an unreadable bag is named."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from coverage_msgs.msg import AgentState, Tags, WheelTorques
from nav_msgs.msg import Odometry

from coverage_agents.messages.auth import Signer, load_key, new_key, odometry_body_of
from coverage_agents.messages.ros_math import from_stamp
from coverage_agents.messages.wire import decode_odometry, encode_odometry
from coverage_agents.nodes.ros_common import LATCHED, RELIABLE, to_time
from coverage_sim.record.analysis import read_bag
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario
from ros_helpers import (
    ROOT,
    GraphNode,
    coverage,
    executable,
    private_domain,
    ros_env,
    wait_for_line,
)

pytestmark = pytest.mark.ros
S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')
RUN = ['--no-progress', '--seed', '4', '--set', 'robots.count=5', '--duration', '4']
ABSURD = [1e308, -1e308, 1e150, -1e150]


class Intruder(GraphNode):
    """A foreign participant on the run's domain: it publishes well-formed messages with
    current stamps (read from /robot_0/odom) that no robot of the run would send: absurd
    states, and plausible ones signed with a key of its own (a state of robot 2 near where
    it starts, torques for robot 3, odometry of robot 4 with its tags).
    """

    def __init__(self, domain: int) -> None:
        super().__init__(domain, 'intruder')
        self.states = self.node.create_publisher(AgentState, '/coverage/agent_states', LATCHED)
        self.odom = self.node.create_publisher(Odometry, '/robot_1/odom', RELIABLE)
        self.torques = self.node.create_publisher(WheelTorques, '/robot_3/wheel_torques',
                                                  RELIABLE)
        self.odom_4 = self.node.create_publisher(Odometry, '/robot_4/odom', RELIABLE)
        self.odom_tags = self.node.create_publisher(Tags, '/coverage/odometry_tags', RELIABLE)
        self.signer = Signer(new_key('intruder', 0, 99))
        self.stamp = None
        self.due = False   # a tick's odometry came that no round has answered yet
        self.node.create_subscription(Odometry, '/robot_0/odom', self.on_odom, RELIABLE)
        self.sent = 0
        self.saw_publisher = False   # for a failure's message: discovery or delivery

    def on_odom(self, msg: Odometry) -> None:
        if msg.header.frame_id == 'world':
            self.stamp = msg.header.stamp
            self.due = True

    def publish_round(self) -> None:
        # One round per tick of the run (each new odometry of robot 0): foreign samples, not a
        # flood. A flood starves a reader (docs/security.md: not protected): thousands of
        # rounds a second beside a busy loop kept robot 1 from answering a tick for 2 s.
        if self.stamp is None or not self.due:
            return
        self.due = False
        value = ABSURD[self.sent % len(ABSURD)]   # each in turn
        for robot, fields in ((3, dict(x=value, y=1.0, radius=0.08)),
                              (2, dict(x=1.0, y=1.0, radius=value)),
                              (4, dict(x=1.0, y=1.0, radius=0.08, v=value, w=value))):
            msg = AgentState(robot_id=robot, name=f'robot_{robot}', theta=0.0, **fields)
            msg.header.stamp = self.stamp
            msg.header.frame_id = 'world'
            self.states.publish(msg)
        wrong_frame = AgentState(robot_id=1, name='robot_1', x=0.1, y=0.1, radius=0.08)
        wrong_frame.header.stamp, wrong_frame.header.frame_id = self.stamp, 'map'
        self.states.publish(wrong_frame)
        for frame, x in (('world', math.nan), ('map', 0.5)):   # NaN pose, wrong frame
            odom = Odometry()
            odom.header.stamp, odom.header.frame_id = self.stamp, frame
            odom.pose.pose.position.x, odom.pose.pose.position.y = x, 0.5
            odom.pose.pose.orientation.w = 1.0
            self.odom.publish(odom)
        # Plausible, and signed: but not with the team's key.
        t = from_stamp(self.stamp) + 0.05
        self.states.publish(self.signer.state(t, 'world', 2, 'robot_2', round(t * 20), 1.0,
                                              1.0, 0.0, 0.0, 0.0, 0.08, False))
        self.torques.publish(self.signer.torques(3, t - 0.05, 'robot_3/base_link', 0.05,
                                                 0.02))
        odom = encode_odometry(t - 0.05, 'world', 'robot_4/base_link', 1.2, 0.8, 0.0, 1.0,
                               0.1, 0.0)
        self.odom_tags.publish(self.signer.odometry_tags(
            t - 0.05, 'world', [(4, odometry_body_of(decode_odometry(odom)))]))
        self.odom_4.publish(odom)
        self.sent += 1

    def run_beside(self, proc: subprocess.Popen, timeout: float = 240.0) -> None:
        deadline = time.monotonic() + timeout
        k = 0
        while proc.poll() is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.005)
            if k % 50 == 0 and not self.saw_publisher:
                self.saw_publisher = self.others('/robot_0/odom', readers=False) > 0
            self.publish_round()
            k += 1


def test_foreign_and_absurd_samples_leave_every_result_as_without_them(tmp_path):
    clean = tmp_path / 'clean'
    res = coverage(['run', S1, '--out', str(clean), *RUN], private_domain())
    assert res.returncode == 0, res.stdout + res.stderr

    # The intruder acts once it hears the run's odometry, and a lockstep run of 5 robots ticks
    # for about 2 s of wall time. It is created first, with the run's Fast DDS profile
    # (conftest.py), so the run's processes learn of it from its announcements as they start.
    # A run it never heard tells nothing, so it is made again (at most three runs in all).
    for attempt in range(3):
        dirty = tmp_path / f'dirty{attempt}'
        domain = private_domain()
        intruder = Intruder(domain)    # first: it must have discovered the run by tick 0
        proc = subprocess.Popen([str(executable('coverage')), 'run', S1, '--out', str(dirty),
                                 *RUN], env=ros_env(domain), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            intruder.run_beside(proc)
            _, err = proc.communicate(timeout=60)
        finally:
            intruder.close()
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        if intruder.sent > 10:
            break
    assert intruder.sent > 10, (
        'the intruder never heard the run in three runs; it saw the publisher of /robot_0/odom '
        f'in the last: {intruder.saw_publisher}; Fast DDS profile '
        f'{os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")}')
    a, b = (json.loads((d / 'summary.json').read_text()) for d in (clean, dirty))
    assert b['dropped_robots'] == [] and 'exited' not in err        # no agent died
    # The swarm moved exactly as without the intruder (lockstep is deterministic) ...
    key = load_key(dirty / 'team.key')
    assert np.array_equal(read_bag(clean).states, read_bag(dirty, key=key).states)
    # ... and the analysis of the bag that recorded the foreign samples says the same.
    for name in ('mse_initial', 'mse_final', 'H_final', 'min_pair_distance_m', 'collisions',
                 'ticks'):
        assert a[name] == b[name], name
    # every foreign sample the recorder took is counted (it publishes until the run ends):
    # checked first, none of them carries a tag of the team's key
    for topic, kinds in (('/robot_1/odom', 2), ('/robot_4/odom', 1),
                         ('/robot_3/wheel_torques', 1)):
        assert set(b['rejected_reasons'][topic]) == {'no valid tag'}, topic
        assert 0 < b['rejected_samples'][topic] <= kinds * intruder.sent, topic
    states = b['rejected_reasons']['/coverage/agent_states']
    assert set(states) == {'unsigned', 'wrong tag'}
    assert abs(states['unsigned'] - 4 * states['wrong tag']) <= 4     # 4 and 1 per round
    assert 0 < states['wrong tag'] <= intruder.sent
    assert a['rejected_samples'] == {} and b['states_verified']
    # the simulator reported the second writer of robot 3's torques, and refused its commands
    assert b['contested'] == [3] and b['sim_rejected_unauthenticated'] > 0
    logs = (dirty / 'logs' / 'robot_0.log').read_text()
    # named, throttled to one line per kind every 2 s
    assert re.search(r'rejected agent state of robot [1234]: (unsigned|wrong tag)', logs)
    assert '2 writers of /robot_4/odom' in (dirty / 'logs' / 'robot_4.log').read_text()


def test_a_second_run_started_on_the_domain_of_a_running_one_never_starts_and_changes_nothing(
        tmp_path):
    # Once, the second run started: the first run's readers passed for its own, its recorder
    # missed its first 13 ticks, and the analysis began at t = 0.65 s without saying so.
    domain = private_domain()
    first, second = tmp_path / 'first', tmp_path / 'second'
    args = ['--no-progress', '--no-markers', '--seed', '4', '--set', 'robots.count=3']
    proc = subprocess.Popen([str(executable('coverage')), 'run', S1, '--out', str(first),
                             *args, '--duration', '600'], env=ros_env(domain),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for_line(first / 'logs' / 'simulator.log', 'every agent is connected', 60)
        res = coverage(['run', S1, '--out', str(second), *args, '--duration', '4',
                        '--set', 'simulator.startup_timeout=4'], domain, 120)
        proc.send_signal(signal.SIGINT)    # the first run ends when the second has given up
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert res.returncode == 1, res.stdout + res.stderr
    assert 'the simulator exited with code 5 (1 other publisher(s) of /clock on ' \
        f'ROS_DOMAIN_ID {domain}: another run' in res.stderr, res.stderr
    log = (second / 'logs' / 'simulator.log').read_text()
    assert 'tick 0 waits until it is gone' in log and 'tick 1' not in log
    # The first run: every tick from 0 in its bag, the reference engine's states exactly.
    assert proc.returncode == 130, err
    data = read_bag(first, key=load_key(first / 'team.key'))
    assert data.t[0] == 0.0 and len(data.t) > 100
    ref = simulate(load_scenario(first / 'scenario.yaml'), ticks=len(data.t) - 1)
    assert np.abs(data.states - ref.states).max() < 1e-9
    summary = json.loads((first / 'summary.json').read_text())
    assert summary['dropped_robots'] == []
    # The second run's agents are second writers of the first run's command topics while they
    # live: reported (its writer check runs every second, so which ones it saw varies), and
    # nothing of theirs was applied (the states above are the reference's).
    first_log = (first / 'logs' / 'simulator.log').read_text()
    assert set(summary['contested']) <= {0, 1, 2}, summary['contested']
    for i in summary['contested']:
        assert f'robot {i}: 2 writers of /robot_{i}/wheel_torques' in first_log


def test_a_run_on_a_busy_machine_closes_its_bag_with_every_message(tmp_path):
    burners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
               for _ in range(2)]
    try:
        out = tmp_path / 'busy'
        res = coverage(['run', S1, '--out', str(out), *RUN], private_domain())
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['bag_closed'] is True and summary['recorder_exit_code'] == 0
    ticks = summary['ticks']
    assert ticks == 81
    graph = ['/clock', '/coverage/sim_status', '/coverage/agent_states', '/coverage/status',
             *(f'/robot_{i}/{kind}' for i in range(5) for kind in ('odom', 'wheel_torques'))]
    for topic in graph:
        count = summary['messages'][topic]
        assert count['expected'] is not None, topic
        assert count['received'] == count['expected'], (topic, count)
    assert summary['messages']['/coverage/status']['expected'] == 5 * ticks
    assert summary['messages_missing'] == 0


def test_analyze_names_a_bag_that_cannot_be_read(tmp_path):
    bag = tmp_path / 'run' / 'bag'
    bag.mkdir(parents=True)
    (bag / 'bag.mcap').write_bytes(bytes(range(256)) * 20)
    res = subprocess.run([str(executable('coverage')), 'analyze', str(tmp_path / 'run')],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert 'Traceback' not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and 'bag.mcap' in lines[0] and 'MCAP' in lines[0]


def test_analysis_rejects_stamps_off_the_tick_grid_and_conflicting_repeats():
    from coverage_sim.record.analysis import SampleCheck
    from coverage_sim.world.scenario import load_scenario
    check = SampleCheck(load_scenario(S1))
    odom = Odometry()
    odom.header.frame_id = 'world'
    odom.pose.pose.orientation.w = 1.0
    odom.pose.pose.position.x = 0.5
    odom.header.stamp = to_time(0.05)
    assert check.odometry('/robot_0/odom', odom)[0] == 1
    odom.header.stamp = to_time(0.0731)
    assert check.odometry('/robot_0/odom', odom) is None            # not a tick
    odom.header.stamp = to_time(1e6)
    assert check.odometry('/robot_0/odom', odom) is None            # beyond the run
    odom.header.stamp = to_time(0.05)
    odom.pose.pose.position.x = 1e150
    assert check.odometry('/robot_0/odom', odom) is None            # no robot is there
    table = {}
    check.keep('/robot_0/odom', table, (1, 0), (0.5,))
    check.keep('/robot_0/odom', table, (1, 0), (0.5,))              # a repeat: no conflict
    check.keep('/robot_0/odom', table, (1, 0), (0.7,))              # disagrees: rejected
    assert table == {(1, 0): (0.5,)}
    assert check.rejected['/robot_0/odom'] == {'stamp not a tick': 2, 'no robot state': 1,
                                               'conflicts with an earlier sample': 1}
