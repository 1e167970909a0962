"""The ROS 2 graph end to end: real processes, real DDS, real rosbag2 files."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from coverage_sim.record.analysis import read_bag
from coverage_sim.world.plant import pairwise_min_distance
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario
from ros_helpers import ROOT, coverage, coverage_run, private_domain

pytestmark = pytest.mark.ros
S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')
S3 = str(ROOT / 'config' / 'scenarios' / 's3_gaussian.yaml')


run = coverage_run


@pytest.fixture(scope='module')
def lockstep_runs(tmp_path_factory):
    """Two equal runs, the second without authentication, with each process started by
    python -m instead of forked from the fork server and paced at 3 sim seconds per wall
    second at most; the second shows its progress lines (in stdout.txt of its output).
    """
    tmp = tmp_path_factory.mktemp('lockstep')
    args = ['--seed', '3', '--set', 'robots.count=5', '--duration', '6']
    return [run(tmp, 'run0', S1, *args),
            run(tmp, 'run1', S1, *args, '--set', 'authentication=off', '--no-fork-server',
                '--set', 'simulator.max_realtime_factor=3', progress=True)]


def test_lockstep_run_reproduces_the_reference_simulation(lockstep_runs):
    out, summary = lockstep_runs[0]
    data = read_bag(out / 'bag')
    ref = simulate(load_scenario(out / 'scenario.yaml'), ticks=len(data.t) - 1,
                   metrics_every=20)
    assert len(data.t) == 121
    # The whole trajectory, not only the end: the graph computes what the oracle computes.
    assert np.abs(data.states - ref.states).max() < 1e-9
    assert summary['n_robots'] == 5 and summary['mode'] == 'lockstep'


def test_two_lockstep_runs_with_the_same_seed_are_identical(lockstep_runs):
    # ... with and without authentication, forked or not, paced or not: the tags change no
    # control, a fork of the fork server is the process python -m would be, and a paced
    # tick only waits before it goes out
    a = read_bag(lockstep_runs[0][0] / 'bag')
    b = read_bag(lockstep_runs[1][0] / 'bag')
    assert a.states.shape == b.states.shape
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.torques, b.torques)
    (signed, a_summary), (unsigned, b_summary) = lockstep_runs
    assert (signed / 'team.key').is_file() and not (unsigned / 'team.key').exists()
    assert a_summary['states_verified'] and a_summary['states_accepted'] == 5 * 121
    assert not b_summary['states_verified'] and b_summary['rejected_samples'] == {}
    # 6 s at 3x at most: tick 120 goes out 2 s after tick 0 or later (the runner's own wall
    # clock starts when it sees tick 0, a few milliseconds late)
    assert b_summary['simulation_wall_time_s'] >= 2.0 - 0.05
    assert b_summary['real_time_factor'] <= 3.0 * 1.03
    assert 'AUTHENTICATION IS OFF' in (unsigned / 'logs' / 'robot_0.log').read_text()
    assert a_summary['fork_server'] and (signed / 'logs' / 'forkserver.log').is_file()
    assert not b_summary['fork_server'] and not (unsigned / 'logs' / 'forkserver.log').exists()


def test_scenario_1_run_converges_and_the_bag_holds_every_topic(lockstep_runs):
    out, summary = lockstep_runs[0]
    assert summary['mse_final'] < summary['mse_initial'] / 1000
    assert summary['H_final'] < summary['H_initial']
    counts = read_bag(out / 'bag').topic_counts
    ticks = 121
    assert counts['/clock'] == ticks
    for i in range(5):
        assert counts[f'/robot_{i}/odom'] == ticks
        # Agents also answer the last tick's odometry (the simulator no longer needs it).
        assert counts[f'/robot_{i}/wheel_torques'] == ticks
    assert counts['/coverage/agent_states'] == 5 * ticks
    assert counts['/coverage/status'] == 5 * ticks
    assert counts['/coverage/scenario'] == 1
    for key in ('n_robots', 'seed', 'mode', 'sim_time_s', 'wall_time_s', 'real_time_factor',
                'H_initial', 'H_final', 'mse_initial', 'mse_final', 'converged_time_s',
                'min_pair_distance_m', 'collisions', 'boundary_exits', 'dropped_robots'):
        assert key in summary
    assert {p.name for p in (out / 'logs').iterdir()} == \
        {'forkserver.log', 'recorder.log', 'simulator.log', 'visualizer.log'} | \
        {f'robot_{i}.log' for i in range(5)}


def test_the_progress_line_follows_the_agents_status_and_the_runner_costs_little(
        lockstep_runs):
    out, summary = lockstep_runs[1]
    # The runner reads each robot's error from the agents' status (raw, three fields) for its
    # line; its last line, drawn once every robot answered the last tick, shows the end.
    text = (out / 'stdout.txt').read_text()
    mse = [float(m) for m in re.findall(r'MSE=(\S+) m\^2', text)]
    assert mse and math.isfinite(mse[-1]) and mse[-1] < summary['mse_initial'] / 10, text
    assert 't=  6.00/6.0 s' in text.splitlines()[-2], text
    # Both runs are over in about 1 s wall: an agent's status writer may match the runner's
    # reader only after that, and then only a latched status still reaches it (volatile, the
    # runner heard nothing from some robots in a third of such runs and waited 10 s).
    assert [s['silent_at_end'] for _, s in lockstep_runs] == [[], []]
    runner = summary['processes']['runner']
    assert 0 < runner['cpu_s_steady'] < runner['cpu_s']


def test_scenario_3_run_has_no_collision(tmp_path):
    out, summary = run(tmp_path, 's3', S3, '--seed', '3', '--set', 'robots.count=6',
                       '--duration', '4')
    data = read_bag(out / 'bag')
    radius = 0.13
    assert summary['collisions'] == 0
    assert min(pairwise_min_distance(s[:, :2]) for s in data.states) > 2 * radius
    ref = simulate(load_scenario(out / 'scenario.yaml'), ticks=len(data.t) - 1,
                   metrics_every=20)
    assert np.abs(data.states[-1, :, :2] - ref.states[-1, :, :2]).max() < 1e-6


def test_realtime_mode_runs_and_converges(tmp_path):
    out, summary = run(tmp_path, 'rt', S1, '--seed', '3', '--set', 'robots.count=4',
                       '--duration', '6', '--mode', 'realtime')
    assert summary['mode'] == 'realtime'
    assert summary['mse_final'] < summary['mse_initial'] / 100
    assert 0.5 < summary['real_time_factor'] < 1.5
    # the commands' lateness over time, from the simulator's running counts in the bag
    status = read_bag(out).sim_status
    late = status['lateness']
    # every tick asks each robot for a command but the last (the simulator ends after it)
    assert late['expected'] == 4 * (status['published_ticks'] - 1)
    assert summary['within_one_period'] == late['within_period'] / late['expected']
    assert sum(summary['commands_late_by_second']) == late['expected'] - late['within_period']
    assert len(summary['commands_late_by_second']) in (6, 7)   # seconds 0-5 (and the last tick)
    assert 0.0 <= summary['within_one_period_from_start_up'] <= 1.0


@pytest.mark.parametrize('override, field', [
    ('robots.count=0', 'robots.count'),
    ('controller.k_v=-3', 'k_v'),
    ('controller.repulsion_radius=0.2', 'repulsion_radius'),
    ('density.components=[]', 'density.components'),
    ('density.components[0]=1', 'density'),
    ('robot.radius=-0.1', 'robot.radius'),
    ('simulator.mode=fast', 'simulator.mode'),
    ('colour=blue', 'colour'),
    ('domain.vertices=[[0,0],[2,2],[2,0],[0,2]]', 'domain.vertices'),
    ('robots.positions=[[1,1],[1.05,1]]', 'robots.positions'),
    ('duration=nan', 'duration'),
    ('robot.command_interface=[torque,velocity]', 'robot.command_interface'),
    ('robot.velocity_time_constant=0.1', 'robot.velocity_time_constant'),
])
def test_bad_scenarios_exit_2_naming_the_field(tmp_path, override, field):
    out = tmp_path / 'never'
    res = coverage(['run', S3, '--out', str(out), '--set', override], private_domain(),
                   timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert field in res.stderr
    assert not out.exists()


def test_container_mode_gives_the_same_lockstep_run(lockstep_runs, tmp_path):
    out, summary = run(tmp_path, 'k2', S1, '--seed', '3', '--set', 'robots.count=5',
                       '--duration', '6', '--robots-per-process', '2')
    assert summary['robots_per_process'] == 2
    assert {p.name for p in (out / 'logs').iterdir()} >= {'agents_0-1.log', 'agents_2-3.log',
                                                          'agents_4-4.log'}
    one = read_bag(lockstep_runs[0][0] / 'bag')
    two = read_bag(out / 'bag')
    assert np.array_equal(one.states, two.states)


def test_run_nodes_start_without_parameter_services_by_hand_nodes_with_them(tmp_path):
    # coverage run's environment turns them off (14 of an agent's 22 endpoints); a node
    # started by hand keeps them for ros2 param.
    import os

    from coverage_sim.tools.run_setup import run_environment
    from ros_helpers import NO_AUTH, GraphNode, start_node, stop
    domain = private_domain()
    env = run_environment(domain)
    assert env['COVERAGE_NODE_SERVICES'] == 'off'
    os.environ['COVERAGE_NODE_SERVICES'] = 'off'
    try:
        quiet = start_node('agent', tmp_path / 'quiet.log', domain, '-r', '__ns:=/robot_0',
                           '-p', 'robot_id:=0', *NO_AUTH)
    finally:
        del os.environ['COVERAGE_NODE_SERVICES']
    usual = start_node('agent', tmp_path / 'usual.log', domain, '-r', '__ns:=/robot_1',
                       '-p', 'robot_id:=1', *NO_AUTH)
    graph = GraphNode(domain, 'service_probe')

    def services(ns: str) -> set[str]:
        try:
            return {name for name, _ in
                    graph.node.get_service_names_and_types_by_node('agent', ns)}
        except Exception:   # noqa: BLE001 - the node is not discovered yet
            return {'?'}

    try:
        assert graph.wait_for(lambda: '/robot_1/agent/set_parameters' in services('/robot_1')
                              and services('/robot_0') != {'?'}, 30.0)
        graph.spin(1.0)
        assert services('/robot_0') == set(), services('/robot_0')
        assert '/robot_1/agent/get_type_description' in services('/robot_1')
    finally:
        graph.close()
        for proc in (quiet, usual):
            stop(proc)
