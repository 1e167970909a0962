"""Noisy, late and lost measurements on the ROS graph: what the simulator publishes, what the
agents take, what the bag keeps, and the lockstep run equal to the reference engine."""

from __future__ import annotations

import numpy as np
import pytest

from coverage_agents.messages.ros_math import observed_yaw
from coverage_agents.messages.wire import decode_odometry
from coverage_sim.record.analysis import bag_messages, read_bag
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario
from ros_helpers import ROOT, coverage_run

pytestmark = pytest.mark.ros
S3 = str(ROOT / 'config' / 'scenarios' / 's3_bimodal_barrier.yaml')
NOISE = ['--set', 'sensing.position_noise=0.01', '--set', 'sensing.heading_noise=0.02',
         '--set', 'sensing.latency=0.05', '--set', 'sensing.dropout=0.1',
         '--set', 'robots.count=4', '--duration', '3']


@pytest.mark.parametrize('output', [
    ['--set', 'sensing.velocity_noise=0.01', '--set', 'sensing.yaw_rate_noise=0.05'],
    ['--set', 'sensing.pose_output=pose', '--set', 'sensing.rate=100']],
    ids=['odometry', 'pose_100Hz'])
def test_a_lockstep_run_with_noisy_late_lost_measurements_equals_the_reference(tmp_path,
                                                                               output):
    out, summary = coverage_run(tmp_path, 'run', S3, *NOISE, *output, '--no-markers')
    data = read_bag(out)
    ref = simulate(load_scenario(out / 'scenario.yaml'), ticks=len(data.t) - 1)
    # The bag's truth is the reference's plant, bit for bit (headings through the quaternion):
    # every agent took, estimated and commanded what the reference's agents did.
    assert len(data.t) == 61
    assert np.array_equal(data.states[..., [0, 1, 3, 4]], ref.states[..., [0, 1, 3, 4]])
    assert np.array_equal(data.states[..., 2], np.vectorize(observed_yaw)(ref.states[..., 2]))
    sensing = summary['sensing']
    topic = 'pose' if 'sensing.pose_output=pose' in output else 'odom'
    per_tick = 5 if topic == 'pose' else 1
    # what the sensors reported and the lost ticks announced without a pose: the 60 ticks
    # captured before the end (the 61st comes one tick late), the first alone at t = 0
    sent = 4 * (1 + 59 * per_tick)
    assert 0 < sensing['ticks_without_measurement'] < 0.2 * 4 * 60
    if topic == 'odom':
        assert sensing['measurements'] + sensing['ticks_without_measurement'] == sent
    else:
        assert 0.8 * sent < sensing['measurements'] < sent
    assert sensing['measured']['position_rms_m'] == pytest.approx(0.01, rel=0.25)
    assert sensing['estimated']['position_rms_m'] < 0.5 * sensing['measured']['position_rms_m']
    assert summary['messages']['/robot_0/ground_truth']['missing'] == 0
    assert summary['messages'][f'/robot_0/{topic}']['received'] > 50 * per_tick
    # every robot answered every tick from the first measurement on (one tick late)
    assert summary['messages']['/robot_0/wheel_torques']['missing'] == 0
    assert summary['collisions'] == ref.collisions == 0


def test_a_real_time_run_whose_last_measurements_were_lost_ends_at_once(tmp_path):
    """In real time a robot does not step on a measurement its sensor lost, so the last tick
    may go unanswered: the runner takes an answer to one of the last ticks, names no robot
    silent, and does not wait out its timeout for them.
    """
    out, summary = coverage_run(tmp_path, 'rt', S3, '--mode', 'realtime', '--seed', '2',
                                '--set', 'sensing.dropout=0.3', '--set', 'sensing.latency=0.05',
                                '--set', 'sensing.seed=16',
                                '--set', 'robots.count=4', '--duration', '3', '--no-markers')
    newest = {}
    for i in range(4):
        stamps = [decode_odometry(raw).stamp
                  for _, _, raw in bag_messages(out / 'bag', {f'/robot_{i}/odom'})[0]]
        newest[i] = max(stamps)
    # the case: some robot's last measurement was lost (seeded: the same every run)
    assert min(newest.values()) < max(newest.values()), newest
    assert summary['silent_at_end'] == []
