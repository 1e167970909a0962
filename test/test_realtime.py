"""Real time that holds: a starved agent's robot stops instead of running away, a silent
robot is stopped by the driver's command timeout, a robot's own echoes are no impostor."""

from __future__ import annotations

import json
import math
import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from coverage_msgs.msg import AgentState, SimStatus, WheelTorques
from nav_msgs.msg import Odometry

from coverage_agents.messages.auth import Signer, load_key
from coverage_agents.messages.ros_math import from_stamp
from coverage_agents.messages.wire import decode_agent_state, decode_status
from coverage_agents.nodes.ros_common import (
    LATCHED,
    RELIABLE,
    SIM_STATUS_TOPIC,
    STREAM_LATCHED,
)
from coverage_sim.record.analysis import bag_messages, read_bag
from coverage_sim.record.bagtypes import coverage_typestore
from coverage_sim.world.sim_status import status_dict
from ros_helpers import (
    NO_AUTH,
    PYTHON,
    ROOT,
    GraphNode,
    coverage,
    coverage_run,
    executable,
    private_domain,
    ros_env,
    start_node,
    stop,
)

pytestmark = pytest.mark.ros
S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')
RT = ['--no-progress', '--seed', '4', '--set', 'robots.count=5', '--mode', 'realtime']


def sim_statuses(run_dir):
    store = coverage_typestore()
    messages, _, _ = bag_messages(run_dir / 'bag', {SIM_STATUS_TOPIC})
    return [status_dict(store.deserialize_cdr(raw, kind)) for _, kind, raw in messages]


def test_a_frozen_agent_s_robot_is_stopped_and_the_swarm_stays_sound(tmp_path):
    out = tmp_path / 'frozen'
    res = coverage(['run', S1, '--out', str(out), *RT, '--duration', '8',
                    '--fault', 'stop:robot_2@3', '--fault', 'cont:robot_2@4'], private_domain())
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / 'summary.json').read_text())
    statuses = sim_statuses(out)
    stopped_ticks = [s['tick'] for s in statuses if 2 in s['stopped']]
    # Frozen from 3 s to 4 s of sim time: the driver stopped the robot within its command
    # timeout (one period) and kept it stopped until the agent answered again. (On a loaded
    # machine a late command may also stop a robot for a tick elsewhere.)
    frozen = [s['tick'] for s in statuses if 3.5 <= s['t'] <= 3.9]   # runner reacts in ~0.2 s
    assert frozen and set(frozen) <= set(stopped_ticks)
    assert any(s['t'] > 5.0 and 2 not in s['stopped'] for s in statuses)   # moving again
    data = read_bag(out)
    rows = np.isin(np.rint(data.t * 20).astype(int), stopped_ticks)
    assert np.all(data.states[rows, 2, 3:5] == 0.0)        # v = w = 0 while stopped
    # No runaway (issue 10 saw |w| > 100 rad/s): in lockstep this case peaks at 0.91 m/s and
    # 10.7 rad/s; real time on a loaded machine overshoots, within bounds.
    assert np.abs(data.states[:, :, 3]).max() < 3.0
    assert np.abs(data.states[:, :, 4]).max() < 50.0
    assert summary['collisions'] == 0 and summary['dropped_robots'] == []
    assert summary['mse_final'] < 1e-3                     # covering again after it thawed
    assert statuses[-1]['command_timeouts'] >= 1


class Driver(GraphNode):
    """A test node: answers the simulator's odometry of robot 0 with torques, then falls
    silent; records the odometry and the simulator's status."""

    def __init__(self, domain: int, answers: int, skip: frozenset[int] = frozenset(),
                 late_from: int | None = None) -> None:
        super().__init__(domain, 'driver_probe')
        self.answers = answers
        self.skip = skip          # odometry messages (by count from 0) left unanswered
        self.late_from = late_from   # from this one on, each answers the odometry before it
        self.odoms: list[Odometry] = []
        self.status: dict = {}
        self.pub = self.node.create_publisher(WheelTorques, '/robot_0/wheel_torques', RELIABLE)
        self.node.create_subscription(Odometry, '/robot_0/odom', self.on_odom, RELIABLE)
        self.node.create_subscription(SimStatus, SIM_STATUS_TOPIC,
                                      lambda m: self.status.update(status_dict(m)),
                                      STREAM_LATCHED)
        self.states = self.node.create_publisher(AgentState, '/coverage/agent_states', LATCHED)

    def on_odom(self, msg: Odometry) -> None:
        self.odoms.append(msg)
        count = len(self.odoms)
        if count <= self.answers and count - 1 not in self.skip:
            cmd = WheelTorques(right=0.002, left=0.002)
            late = self.late_from is not None and count - 1 >= self.late_from
            cmd.header.stamp = (self.odoms[-2] if late else msg).header.stamp
            cmd.header.frame_id = 'robot_0/base_link'
            self.pub.publish(cmd)



def drive_one_robot(tmp_path, odometry: int, **answering) -> tuple[Driver, str]:
    """A real-time simulator of one robot (no authentication) answered by a :class:`Driver`
    (``answering``: its arguments) until ``odometry`` messages came; the driver (its odometry
    and the simulator's last status) and the simulator's log.
    """
    domain = private_domain()
    log = tmp_path / 'sim.log'
    sim = start_node('simulator', log, domain, '-p', 'robot_count:=1', '-p', 'mode:=realtime',
                     '-p', 'startup_timeout:=2.0', '-p', 'settle_time:=0.0', *NO_AUTH)
    driver = Driver(domain, **answering)
    try:
        assert driver.wait_for(lambda: len(driver.odoms) >= odometry, 30.0)
    finally:
        driver.close()
        stop(sim)
    return driver, log.read_text()


def test_the_drivers_command_timeout_stops_a_robot_whose_agent_fell_silent(tmp_path):
    driver, log = drive_one_robot(tmp_path, 40, answers=10)
    v = [o.twist.twist.linear.x for o in driver.odoms]
    t = [from_stamp(o.header.stamp) for o in driver.odoms]
    assert max(v[:12]) > 0.0                            # it drove while commanded
    last_answer = t[9]
    late = [vi for ti, vi in zip(t, v) if ti > last_answer + 0.05 + 0.05 + 1e-9]
    assert late and all(vi == 0.0 for vi in late)       # stopped within the timeout
    assert driver.status['command_timeouts'] >= 1 and driver.status['stopped'] == [0]
    assert 'stopped: their latest command on time is older than 0.05 s' in log


def test_a_late_torque_command_is_not_applied_twice_the_robot_coasts(tmp_path):
    # Issue 10's runaway and the README's overshoot: a torque held over a second tick applies
    # its feed-forward twice. The driver answers every odometry with an accelerating torque
    # but three of them; over such a tick the robot keeps its velocity (or, if the answer
    # before was late too, is stopped): a late command never accelerates it.
    # Six answers left out: a simulator that wakes up late integrates the missed ticks and
    # publishes only the newest, so the tick after a skipped answer may go unseen (it did for
    # two of three on a machine loaded 40 times over); two seen are enough.
    skipped = frozenset({12, 18, 24, 30, 36, 42})
    driver, _ = drive_one_robot(tmp_path, 50, answers=52, skip=skipped)
    ticks = [round(from_stamp(o.header.stamp) * 20) for o in driver.odoms]
    v = {tick: o.twist.twist.linear.x for tick, o in zip(ticks, driver.odoms)}
    after = [(v[ticks[k]], v[ticks[k] + 1]) for k in sorted(skipped) if ticks[k] + 1 in v]
    assert len(after) >= 2, ticks
    assert all(later in (before, 0.0) for before, later in after), after
    assert any(before > 0.0 and later == before for before, later in after), after
    assert max(v.values()) > max(before for before, _ in after)   # accelerating in between


def test_a_torque_robot_whose_commands_all_come_late_is_stopped_not_left_coasting(tmp_path):
    # Every answer from the 20th odometry on answers the odometry before it: each comes a tick
    # late and is not applied. The robot may coast over the timeout (one period here), then
    # the driver stops it, though commands keep coming.
    driver, log = drive_one_robot(tmp_path, 60, answers=200, late_from=20)
    v = [o.twist.twist.linear.x for o in driver.odoms]
    t = [from_stamp(o.header.stamp) for o in driver.odoms]
    assert max(v[:20]) > 0.0                            # it drove while answered on time
    switched = t[20]
    later = [vi for ti, vi in zip(t, v) if ti > switched + 0.05 + 0.1 + 1e-9]
    assert later and all(vi == 0.0 for vi in later), v[18:40]
    assert 'stopped: their latest command on time is older than 0.05 s' in log


@pytest.mark.parametrize('per_process, leaked', [(1, False), (1, True), (2, True)])
def test_a_robots_own_echoes_are_no_duplicate_but_an_impostor_is(tmp_path, per_process, leaked):
    """Without authentication a second process using robot 1's id is a duplicate robot id;
    with it, a correctly signed state (the team's key leaked) is an impersonation: robot 1
    says so on its status and in its states, keeps the impostor's position as an obstacle,
    and its team treats robot 1 as suspect.
    """
    out = tmp_path / 'echo'
    domain = private_domain()
    args = ['--key', str(tmp_path / 'team.key')] if leaked else ['--set', 'authentication=off']
    if leaked:
        assert coverage(['keys', '--out', str(tmp_path / 'team.key'), '--robots', '0-4'],
                        domain).returncode == 0
    proc = subprocess.Popen([str(executable('coverage')), 'run', S1, '--out', str(out), *RT,
                             '--duration', '6', '--robots-per-process', str(per_process),
                             *args], env=ros_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    driver = Driver(domain, answers=0)      # listens only; publishes the impostor's states
    signer = Signer(load_key(tmp_path / 'team.key')) if leaked else None
    sent = 0
    try:
        while proc.poll() is None and len(driver.odoms) < 100:
            driver.executor.spin_once(timeout_sec=0.05)
            if len(driver.odoms) > 40 and sent < 20:    # from t = 2 s: robot 1's id, elsewhere
                stamp = from_stamp(driver.odoms[-1].header.stamp)
                if signer is not None:
                    driver.states.publish(signer.state(stamp, 'world', 1, 'robot_1',
                                                       round(stamp * 20), 0.3, 1.7, 0.0, 0.0,
                                                       0.0, 0.08, False))
                else:
                    msg = AgentState(robot_id=1, name='robot_1', x=0.3, y=1.7, theta=0.0,
                                     radius=0.08)
                    msg.header.stamp = driver.odoms[-1].header.stamp
                    msg.header.frame_id = 'world'
                    driver.states.publish(msg)
                sent += 1
        _, err = proc.communicate(timeout=120)
    finally:
        driver.close()
        if proc.poll() is None:
            stop(proc)
    assert proc.returncode == 0, err
    assert sent == 20
    text = ''.join(log.read_text() for log in (out / 'logs').iterdir())
    summary = json.loads((out / 'summary.json').read_text())
    assert math.isfinite(summary['mse_final'])
    # Only robot 1 reports it: the others received their own states back, in real time often
    # after a newer one (in a container, through the table its agents share).
    if not leaked:
        claimed = re.findall(r"claiming this robot's id (\d+) \(duplicate robot id\)", text)
        assert set(claimed) == {'1'}, text
        return
    claimed = re.findall(r"a correctly signed state with this robot's id (\d+) that it did "
                         r'not send', text)
    assert set(claimed) == {'1'}, text
    assert summary['collisions'] == 0
    statuses = {}
    for _, _, raw in bag_messages(out / 'bag', {'/coverage/status'})[0]:
        status = decode_status(raw)
        statuses.setdefault(status.robot_id, []).append(status)
    assert 0 < statuses[1][-1].impersonations <= sent
    assert all(s.impersonations == 0 for i in (0, 2, 3, 4) for s in statuses[i])
    # robot 1's team saw it in two places at once: suspect, both positions obstacles
    suspected = {i for i in (0, 2, 3, 4) if any(1 in s.suspect_robots for s in statuses[i])}
    assert suspected == {0, 2, 3, 4}
    # robot 1's own states said it was impersonated (signed by robot 1: its team believed it)
    states = [decode_agent_state(raw) for _, _, raw in
              bag_messages(out / 'bag', {'/coverage/agent_states'})[0]]
    assert any(m.robot_id == 1 and m.impersonated and m.sequence for m in states)


def test_a_containers_agents_step_together_on_the_measurements_of_a_tick(tmp_path):
    """In real time a container takes the steps of the agents whose measurements of a tick
    came together in one step_together (their cells integrated in one pass): 5 robots in one
    process, every tick's 5 odometries published one after the other by the simulator.
    """
    out = tmp_path / 'batched'
    run = coverage(['run', S1, '--out', str(out), *RT, '--duration', '4',
                    '--robots-per-process', '5'], private_domain(), 240)
    assert run.returncode == 0, run.stdout + run.stderr
    log = (out / 'logs' / 'agents_0-4.log').read_text()
    found = re.search(r'real time: (\d+) steps taken in (\d+) batches', log)
    assert found, log
    steps, batches = map(int, found.groups())
    summary = json.loads((out / 'summary.json').read_text())
    # every robot answered (nearly) every tick, most of a tick's steps in one batch
    assert steps >= 5 * 0.8 * summary['ticks'], (steps, summary['ticks'])
    assert steps / batches > 2.0, (steps, batches)
    assert summary['collisions'] == 0 and math.isfinite(summary['mse_final'])


def test_real_time_statuses_go_out_every_status_period_and_at_once_on_news(tmp_path):
    """In real time an agent's CoverageStatus goes out every status_period of sim time (0.2 s
    with coverage run) instead of every tick; an agent given a status_period in lockstep,
    where the runner waits for every tick's, refuses to start.
    """
    out, summary = coverage_run(tmp_path, 'rt', S1, *RT, '--duration', '4')
    stamps: dict[int, list[float]] = {}
    for _, _, raw in bag_messages(out / 'bag', {'/coverage/status'})[0]:
        status = decode_status(raw)
        stamps.setdefault(status.robot_id, []).append(status.stamp)
    assert sorted(stamps) == list(range(5))
    for robot, times in stamps.items():
        gaps = np.diff(sorted(times))
        # about 4 s / 0.2 s of them, not one per tick (80); no two within a tick but news
        assert 10 <= len(times) <= 40, (robot, len(times))
        assert float(np.median(gaps)) == pytest.approx(0.2, abs=0.03), (robot, gaps)
    assert summary['silent_at_end'] == []
    bad = subprocess.run([str(executable('agent')), '--ros-args', '-p', 'status_period:=0.2',
                          '-p', 'neighbour_timeout:=1.0', *NO_AUTH], env=ros_env(private_domain()),
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert 'status_period' in bad.stderr and 'lockstep' in bad.stderr


def state_readers(graph: GraphNode) -> dict[str, str]:
    """Node namespace/name -> reliability of its reader of /coverage/agent_states."""
    return {f'{i.node_namespace.rstrip("/")}/{i.node_name}': i.qos_profile.reliability.name
            for i in graph.node.get_subscriptions_info_by_topic('/coverage/agent_states')}


def test_real_time_agents_read_the_states_best_effort_lockstep_ones_reliably(tmp_path):
    domain = private_domain()
    procs = [start_node('agent', tmp_path / f'agent_{i}.log', domain, '-r',
                        f'__ns:=/robot_{i}', '-p', f'robot_id:={i}', *NO_AUTH,
                        *(['-p', f'state_reliability:={value}'] if value else []))
             for i, value in enumerate(['best_effort', 'reliable', None])]
    graph = GraphNode(domain, 'qos_probe')
    want = {'/robot_0/agent': 'BEST_EFFORT', '/robot_1/agent': 'RELIABLE',
            '/robot_2/agent': 'RELIABLE'}     # the default: what lockstep needs
    try:
        assert graph.wait_for(lambda: state_readers(graph) == want, 30.0), state_readers(graph)
        # Read-only: the reader is made once.
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        client = graph.node.create_client(SetParameters, '/robot_0/agent/set_parameters')
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(SetParameters.Request(parameters=[Parameter(
            name='state_reliability', value=ParameterValue(
                type=ParameterType.PARAMETER_STRING, string_value='reliable'))]))
        assert graph.wait_for(future.done, 10.0)
        assert not future.result().results[0].successful
    finally:
        graph.close()
        for proc in procs:
            stop(proc)
    bad = subprocess.run([str(executable('agent')), '--ros-args', '-p',
                          'state_reliability:=sometimes'], env=ros_env(domain),
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert 'state_reliability' in bad.stderr and 'sometimes' in bad.stderr


@pytest.mark.parametrize('mode, reliability', [('lockstep', 'reliable'),
                                               ('realtime', 'best_effort')])
def test_coverage_run_gives_its_agents_the_state_reliability_of_its_mode(tmp_path, mode,
                                                                       reliability):
    import yaml

    from coverage_sim.tools.run_setup import prepare
    from coverage_sim.world.scenario import load_scenario
    files = prepare(load_scenario(Path(S1)), tmp_path / 'run', mode)
    params = yaml.safe_load(files['agents'].read_text())['/**']['ros__parameters']
    assert params['state_reliability'] == reliability


def test_lockstep_publishes_synchronously_real_time_not_unless_the_user_says_so(
        monkeypatch):
    from coverage_sim.tools.run_setup import run_environment
    monkeypatch.delenv('RMW_FASTRTPS_PUBLICATION_MODE', raising=False)
    assert run_environment(1)['RMW_FASTRTPS_PUBLICATION_MODE'] == 'SYNCHRONOUS'
    assert run_environment(1, mode='realtime')['RMW_FASTRTPS_PUBLICATION_MODE'] == \
        'ASYNCHRONOUS'
    monkeypatch.setenv('RMW_FASTRTPS_PUBLICATION_MODE', 'ASYNCHRONOUS')
    assert run_environment(1)['RMW_FASTRTPS_PUBLICATION_MODE'] == 'ASYNCHRONOUS'


PROBE = ('import rclpy; from std_msgs.msg import String; rclpy.init(); '
         "n = rclpy.create_node('probe'); n.create_publisher(String, 'probe', 10); "
         'n.destroy_node(); rclpy.shutdown()')


def fastdds_errors(profile: Path) -> str:
    """What Fast DDS' XML parser says of ``profile`` in a process that loads it and creates a
    writer (nothing when Fast DDS takes it as it is).
    """
    from coverage_sim.tools.hosts import use_profile
    env = ros_env(private_domain())
    use_profile(env, profile)
    res = subprocess.run([PYTHON, '-c', PROBE], env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    return '\n'.join(line for line in (res.stdout + res.stderr).splitlines()
                     if 'XMLPARSER' in line)


def test_a_run_on_one_host_keeps_its_udp_only_profile_unless_the_user_names_one(monkeypatch):
    from coverage_sim.tools.hosts import LOCALHOST_PROFILE
    from coverage_sim.tools.run_setup import MANY_PROFILE, run_environment
    for key in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env = run_environment(1)
    # rmw_fastrtps' LOCALHOST brings its own shared-memory transport: the range that keeps
    # the profile's UDP on 127.0.0.1
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    for profile in (LOCALHOST_PROFILE, MANY_PROFILE):
        text = profile.read_text()
        assert 'SHM' not in text and '<useBuiltinTransports>false' in text
        assert '<address>127.0.0.1</address>' in text
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', str(LOCALHOST_PROFILE))   # a test's
    assert run_environment(1)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/opt/mine.xml')   # the user's
    assert run_environment(1)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_every_run_s_writers_heartbeat_every_tenth_of_a_second(monkeypatch, tmp_path):
    # With Fast DDS' 3 s HEARTBEAT period the simulator's wait for its readers to
    # acknowledge its last tick took up to 3 s in every run; with its 3 s announcements, the
    # simulator often waited 1-2 s to discover the runner's node.
    from coverage_sim.tools.hosts import LOCALHOST_PROFILE, writer_element
    from coverage_sim.tools.run_setup import MANY_PROFILE, run_environment
    for key in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        monkeypatch.delenv(key, raising=False)
    assert run_environment(1)['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(LOCALHOST_PROFILE)
    assert run_environment(1, participants=37)['FASTRTPS_DEFAULT_PROFILES_FILE'] == \
        str(MANY_PROFILE)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/opt/mine.xml')   # the user's wins
    assert run_environment(1)['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/opt/mine.xml'
    period = ET.fromstring(writer_element()).find('times/heartbeatPeriod')
    assert period is not None
    assert (int(period.findtext('sec', '')), int(period.findtext('nanosec', ''))) == \
        (0, 100_000_000)
    assert writer_element() in MANY_PROFILE.read_text()
    # A starting participant announces itself for 6 s, while the run's processes start.
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    burst = ET.parse(LOCALHOST_PROFILE).find(
        'f:profiles/f:participant/f:rtps/f:builtin/f:discovery_config/f:initialAnnouncements', ns)
    assert burst is not None
    assert (burst.findtext('f:count', '', ns), burst.findtext('f:period/f:nanosec', '', ns)) == \
        ('30', '200000000')
    # Fast DDS itself takes both files; it reports an element it does not know.
    assert fastdds_errors(LOCALHOST_PROFILE) == ''
    assert fastdds_errors(MANY_PROFILE) == ''
    broken = tmp_path / 'broken.xml'
    broken.write_text(LOCALHOST_PROFILE.read_text().replace('heartbeatPeriod', 'heartbeat'))
    assert 'heartbeat' in fastdds_errors(broken)


def test_a_graph_given_already_is_sized_again_for_the_run_and_a_users_profile_is_kept():
    # A test's environment (or a parent run's) has the one-host graph of 32 processes; a run
    # of 37 started with it must get the larger one (it kept the small one: 4 agents unmatched).
    from coverage_sim.tools.hosts import named_profile
    from coverage_sim.tools.run_setup import LOCALHOST_PROFILE, MANY_PROFILE, one_host_graph
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    one_host_graph(env)
    assert (env['ROS_AUTOMATIC_DISCOVERY_RANGE'], named_profile(env)) == \
        ('SYSTEM_DEFAULT', str(LOCALHOST_PROFILE))
    one_host_graph(env, participants=37)
    assert named_profile(env) == str(MANY_PROFILE)
    one_host_graph(env, participants=5)
    assert named_profile(env) == str(LOCALHOST_PROFILE)
    users = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
             'FASTRTPS_DEFAULT_PROFILES_FILE': '/opt/lab/fastdds.xml'}
    one_host_graph(users, participants=37)
    assert named_profile(users) == '/opt/lab/fastdds.xml'


@pytest.mark.slow
def test_more_processes_than_localhost_discovery_finds_run_with_the_profile(tmp_path):
    # 34 agents + simulator + recorder + runner = 37 processes: rmw_fastrtps' LOCALHOST
    # discovery finds 32; config/fastdds/localhost_many.xml finds them all.
    from coverage_sim.tools.run_setup import run_environment
    env = run_environment(1, participants=37)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    with pytest.raises(ValueError, match='--robots-per-process 2'):
        run_environment(1, participants=150)
    out = tmp_path / 'many'
    res = coverage(['run', S1, '--out', str(out), '--no-progress', '--set', 'robots.count=34',
                    '--duration', '0.5'], private_domain(), timeout=400)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['ticks'] == 11 and summary['dropped_robots'] == []
    assert summary['messages']['/coverage/status']['received'] == 34 * 11
