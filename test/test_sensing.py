"""Noisy, late and lost measurements (no ROS): the sensing model, the estimator, the
controller that copes with them, and the reference engine with them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from coverage_agents.core.agent_core import (
    SPEED_RANGE_TOLERANCE,
    SPEED_SIGMAS,
    AgentCore,
    Spread,
    averaged_ticks,
)
from coverage_agents.core.avoidance import Steering
from coverage_agents.core.config import agent_config
from coverage_agents.core.control import KinematicCommand
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.estimation import Estimator, Measurement, SensorModel, step_time
from coverage_agents.core.state import RobotState
from coverage_sim.world.metrics import motion_quality
from coverage_sim.world.plant import Plant
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import ScenarioError, load_scenario
from coverage_sim.world.sensing import SensingConfig, Sensors
from ros_helpers import ROOT

SCENARIOS = ROOT / 'config' / 'scenarios'
TARGET = ['sensing.position_noise=0.01', 'sensing.heading_noise=0.02',
          'sensing.velocity_noise=0.01', 'sensing.yaw_rate_noise=0.05', 'sensing.latency=0.05',
          'sensing.dropout=0.05']
#: The standard deviations of the target noise on (x, y, theta, v, w).
TARGET_SIGMAS = [0.01, 0.01, 0.02, 0.01, 0.05]
#: An agent's model of sensors with the target noise (its estimator's parameters).
NOISY_AGENT = {'radius': 0.08, 'position_noise': 0.01, 'heading_noise': 0.02,
               'velocity_noise': 0.01, 'yaw_rate_noise': 0.05}
TRUSTING = [f'controller.{k}=0' for k in ('position_noise', 'heading_noise', 'velocity_noise',
                                          'yaw_rate_noise')]


def alone_on_plant(config, state, ticks, rng=None, driven=False):
    """A robot alone (no neighbours) on a plant without friction that starts at ``state``
    (x, y, theta, v, w): its core steps on measurements of the plant, exact or, with ``rng``,
    with the noise of TARGET_SIGMAS; ``driven``: as a robot that has driven before (not known
    to stand where it started). Yields each tick, once the plant has stepped, (the tick, the
    core, its own state, the step's result, the plant's position before the tick, the plant).
    """
    core = AgentCore(config)
    core._driven = driven
    plant = Plant([config.model], np.array([state]))
    for k in range(ticks):
        now = k * config.period
        x, y, th, v, w = plant.state[0]
        if rng is not None:
            n = rng.standard_normal(5) * TARGET_SIGMAS
            x, y, th, v, w = x + n[0], y + n[1], th + n[2], v + n[3], w + n[4]
        core.observe(Measurement(now, (x, y, th), (v, w)))
        own = core.own_state(now)
        res = core.step(own, [], now)
        before = plant.state[0, :2].copy()
        plant.step(np.array([[res.tau_right, res.tau_left]]), config.period)
        yield k, core, own, res, before, plant


def states(n, rng):
    return np.column_stack([rng.uniform(0.2, 1.8, (n, 2)), rng.uniform(-3, 3, n),
                            rng.uniform(-0.2, 0.2, n), rng.uniform(-1, 1, n)])


def test_the_sensors_are_seeded_per_tick_late_by_whole_ticks_and_lose_what_they_say():
    config = SensingConfig(position_noise=0.01, heading_noise=0.02, velocity_noise=0.01,
                           yaw_rate_noise=0.05, latency=0.1, dropout=0.2, seed=3)
    rng = np.random.default_rng(0)
    truth = [states(8, rng) for _ in range(400)]
    a, b = Sensors(config, 8, 20.0, 1), Sensors(config, 8, 20.0, 1)
    out = [a.tick(k, truth[k][None]) for k in range(400)]
    assert out == [b.tick(k, truth[k][None]) for k in range(400)]     # seeded
    assert out[0] == out[1] == [[]] * 8 and all(len(m) == 1 for m in out[2])   # 2 ticks late
    assert all(m[0].stamp == 0.0 and m[0].pose is not None for m in out[2])   # never lost
    errors, lost = [], 0
    for k in range(2, 400):
        for i, (m,) in enumerate(out[k]):
            assert m.stamp == pytest.approx((k - 2) / 20.0, abs=1e-9)   # time of capture
            if m.pose is None:
                lost += 1
                continue
            x, y, th, v, w = truth[k - 2][i]
            errors.append([m.pose[0] - x, m.pose[1] - y,
                           math.remainder(m.pose[2] - th, 2 * math.pi),
                           m.twist[0] - v, m.twist[1] - w])
    assert lost / (398 * 8) == pytest.approx(0.2, abs=0.03)
    assert np.std(errors, axis=0) == pytest.approx([0.01, 0.01, 0.02, 0.01, 0.05], rel=0.06)
    other = Sensors(dataclasses.replace(config, seed=4), 8, 20.0, 1)
    assert [other.tick(k, truth[k][None]) for k in range(3)][2] != out[2]
    # real time: a lost measurement is not published at all
    quiet = Sensors(config, 8, 20.0, 1, markers=False)
    assert all(m.pose is not None for k in range(400)
               for ms in quiet.tick(k, truth[k][None]) for m in ms)


def test_a_motion_capture_pose_comes_at_its_rate_without_velocities():
    config = SensingConfig(position_noise=0.002, pose_output='pose', rate=100.0)
    plant = Plant([DriveModel(1.0, 0.5, 0.03, 0.1)], np.array([[1.0, 1.0, 0.0, 0.2, 0.5]]))
    plant.trace(5)
    sensors = Sensors(config, 1, 20.0, 1)
    first = sensors.tick(0, plant.state[None])
    plant.step(np.zeros((1, 2)), 0.05)
    second = sensors.tick(1, plant.samples)
    assert [m.stamp for m in first[0]] == [0.0]
    assert [m.stamp for m in second[0]] == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05])
    assert all(m.twist is None for m in second[0])
    assert second[0][-1].pose[0] == pytest.approx(plant.state[0, 0], abs=0.01)


@pytest.mark.parametrize('override, field', [
    ('sensing.latency=0.03', 'sensing.latency'),
    ('sensing.dropout=1.0', 'sensing.dropout'),
    ('sensing.position_noise=-0.1', 'sensing.position_noise'),
    ('sensing.rate=30', 'sensing.rate'),
    ('sensing.pose_output=gps', 'sensing.pose_output'),
    ('sensing.seed=1.5', 'sensing.seed'),
    ('sensing.wind=1', 'sensing.wind'),
    ('controller.measurement_latency=0.1', 'controller.measurement_latency'),
])
def test_a_bad_sensing_block_is_named_before_anything_runs(override, field):
    with pytest.raises(ScenarioError, match=field.replace('.', r'\.')):
        load_scenario(SCENARIOS / 's1_gaussian.yaml', [override])


def test_the_sensing_block_sets_the_controllers_model_of_its_sensors():
    sc = load_scenario(SCENARIOS / 's1_gaussian.yaml', TARGET)
    sensors = sc.agent(0).sensors
    assert (sensors.position, sensors.latency, sensors.trusted) == (0.01, 0.05, False)
    trusting = load_scenario(SCENARIOS / 's1_gaussian.yaml', TARGET + TRUSTING)
    assert trusting.agent(0).sensors.trusted
    assert load_scenario(SCENARIOS / 's1_gaussian.yaml').sensing.exact


def test_a_late_exact_measurement_is_carried_over_the_commands_sent_since():
    # With a latency of one tick and no noise, the measurement moved on with its own
    # velocities left out the last command: the torque computed on it repeated the last
    # tick's acceleration, and s3_bimodal_barrier's robots drove at up to 0.36 m/s and
    # touched twice. Carried over the commands, the run is the one without latency.
    _, exact, _ = run('s3_bimodal_barrier', [])
    sc, late, motion = run('s3_bimodal_barrier', ['sensing.latency=0.05'])
    core = AgentCore(sc.agent(0))
    assert core.estimator is None and core._carrier is not None
    assert late.collisions == 0
    assert np.abs(late.states[:, :, 3]).max() <= sc.agent(0).v_max + 1e-5
    assert motion.path_last_5s_m.max() <= 0.02 and motion.mean_abs_w.mean() <= 0.1
    assert late.mse[-1] == pytest.approx(exact.mse[-1], rel=0.05)


def test_the_estimator_of_a_robot_at_rest_is_as_uncertain_as_it_says():
    model = SensorModel(0.01, 0.02, 0.01, 0.05, 0.0, 0.0002, 0.002)
    est = Estimator(model, DriveModel(1.0, 0.5, 0.03, 0.11), False)
    rng = np.random.default_rng(2)
    z = []
    for k in range(400):
        noise = rng.standard_normal(5) * [0.01, 0.01, 0.02, 0.01, 0.05]
        est.observe(Measurement(k * 0.05, (1.0 + noise[0], 1.0 + noise[1], 0.5 + noise[2]),
                                (noise[3], noise[4])))
        e = est.estimate(k * 0.05)
        est.command(k * 0.05, 0.0, 0.0)
        if k >= 40:
            z.append(math.hypot(e.state[0] - 1.0, e.state[1] - 1.0) / e.position_sigma)
    assert e.position_sigma < 0.0015        # 1 cm measurements, 20 s of them
    assert np.percentile(z, 95) < 3.0       # honest: the error within its standard deviations


def test_the_covariance_is_propagated_as_the_dense_product_bit_for_bit():
    # _sandwich leaves out the products by the zeros of F; the estimates of lockstep runs and
    # of the reference engine (and the run's figures) rest on every bit of F P F^T.
    from coverage_agents.core.estimation import _sandwich

    rng = np.random.default_rng(5)
    for trial in range(300):
        a = rng.normal(0.0, 1.0, (5, 5)) * 10.0 ** rng.integers(-6, 2)
        p = (a @ a.T).tolist()
        if trial % 5 == 0:
            p[3] = [0.0, -0.0, 0.0, 1e-300, -0.0]   # signed zeros and tiny values
        f = [float(v) for v in rng.normal(0.0, 1.0, 9) * 10.0 ** rng.integers(-4, 1)]
        if trial % 3 == 0:
            f[2] = f[5] = -0.0                        # a velocity robot's zeros
            f[6] = 0.0
        fxt, fxv, fxw, fyt, fyv, fyw, ftw, fvv, fww = f
        dense = [[1.0, 0.0, fxt, fxv, fxw], [0.0, 1.0, fyt, fyv, fyw],
                 [0.0, 0.0, 1.0, 0.0, ftw], [0.0, 0.0, 0.0, fvv, 0.0],
                 [0.0, 0.0, 0.0, 0.0, fww]]
        fp = [[sum(dense[i][m] * p[m][j] for m in range(5)) for j in range(5)]
              for i in range(5)]
        want = [[sum(fp[i][m] * dense[j][m] for m in range(5)) for j in range(5)]
                for i in range(5)]
        got = _sandwich(p, *f)
        assert [[v.hex() for v in row] for row in got] == \
            [[v.hex() for v in row] for row in want]


def test_the_estimate_predicts_a_late_measurement_over_the_commands_sent():
    drive = DriveModel(1.0, 0.5, 0.03, 0.11)
    plant = Plant([drive], np.array([[1.0, 1.0, 0.3, 0.0, 0.0]]))
    model = SensorModel(0.002, 0.005, 0.0, 0.0, 0.1, 0.0002, 0.002, pose_only=True)
    est = Estimator(model, drive, False)
    history = [plant.state[0].copy()]
    rng = np.random.default_rng(5)
    worst = 0.0
    for k in range(100):
        now = k * 0.05
        if k >= 2:   # the measurement taken two ticks ago arrives now
            x, y, th = history[k - 2][:3] + rng.standard_normal(3) * [0.002, 0.002, 0.005]
            est.observe(Measurement(now - 0.1, (x, y, th)))
            e = est.estimate(now)
            if k >= 20:
                worst = max(worst, math.hypot(e.state[0] - history[k][0],
                                              e.state[1] - history[k][1]),
                            abs(e.state[3] - history[k][3]) / 10)
        tau = (0.02 * math.sin(0.2 * k), 0.02 * math.cos(0.1 * k))   # accelerating, turning
        est.command(now, *tau)
        plant.step(np.array([tau]), 0.05)
        history.append(plant.state[0].copy())
    assert abs(history[-1][3]) > 0.05                 # it moved (v from the poses alone)
    assert worst < 0.004                              # 2 ticks late, 2 mm noise: a few mm


def test_with_exact_measurements_the_core_takes_them_as_they_come():
    config = agent_config({'radius': 0.08})
    core = AgentCore(config)
    assert core.estimator is None
    assert core.own_state(1.0) is None
    assert core.observe(Measurement(1.0, (0.5, 0.6, 0.7), (0.1, 0.2))) == ''
    assert core.own_state(1.0) == RobotState(0, 0.5, 0.6, 0.7, 0.1, 0.2, 0.08, 1.0)
    assert 'older' in core.observe(Measurement(0.5, (0.5, 0.6, 0.7), (0.1, 0.2)))
    assert 'outside' in core.observe(Measurement(2.0, (1e5, 0.6, 0.7), (0.1, 0.2)))


def test_step_time_is_a_ros_stamp():
    assert step_time(0.15, 0.0) == 0.15
    assert step_time(0.15000000000000002, 0.05) == 0.2


def run(name, overrides, seed=1):
    sc = load_scenario(SCENARIOS / f'{name}.yaml', overrides, seed=seed)
    res = simulate(sc, metrics_every=50)
    return sc, res, motion_quality(res.t, res.states)


def test_the_barrier_mode_keeps_the_bodies_apart_under_noise_and_settles():
    # The controller that trusts its measurements packs the robots to 2r + 1 cm of
    # their measured positions and the bodies touch; the one that copes keeps them apart.
    _, trusting, _ = run('s3_bimodal_barrier', TARGET + TRUSTING + ['duration=10'])
    assert trusting.collisions > 10
    sc, res, motion = run('s3_bimodal_barrier', TARGET + ['duration=10'])
    assert res.collisions == 0 and res.boundary_exits == 0
    assert res.min_distance.min() > 2 * sc.radius
    # All stand: no robot walks more than the 2 cm of the target in the last 5 s (1.1 cm
    # here; the robot that crossed its hold band here walked 2 cm while the margins of the
    # standing shrank with their estimates' spread).
    assert motion.mean_abs_w.mean() <= 0.1 and np.median(motion.path_last_5s_m) <= 0.005
    assert motion.path_last_5s_m.max() <= 0.02
    assert motion.sign_change_fraction.mean() <= 0.05
    est = res.estimates - res.states[:-1]
    assert np.sqrt(np.nanmean(est[..., :2] ** 2)) < 0.004   # 1 cm measurements, 2-3 mm


def test_s1_still_converges_and_stands_still_under_noise():
    sc, res, motion = run('s1_gaussian', TARGET + ['duration=12'])
    converged = res.t[np.nonzero(res.mse < 1e-4)[0][0]]
    assert converged <= 5.0 and res.mse[-1] < 1e-4
    assert motion.mean_abs_w.mean() <= 0.1 and motion.path_last_5s_m.max() <= 0.02
    assert motion.sign_change_fraction.mean() <= 0.05
    # trusting its measurements, it never stands still
    _, _, chatter = run('s1_gaussian', TARGET + TRUSTING + ['duration=12'])
    assert chatter.sign_change_fraction.mean() > 0.2


def test_a_robot_standing_on_its_estimate_damps_a_drift_within_its_noise(monkeypatch):
    # Alone at its centroid, drifting at 0.4 mm/s on a plant without friction (as a stop
    # leaves it: it has driven). Its sensors happen to be exact, but its model of them says
    # 1 cm: the drift is within three standard deviations of its estimated speed (0.15 mm/s
    # after 20 s), so it does not brake within a tick.
    def drift(damping):
        monkeypatch.setattr('coverage_agents.core.agent_core.HOLD_DAMPING', damping)
        config = agent_config({**NOISY_AGENT, 'goal_tolerance': 0.01})
        path, held = 0.0, True
        for k, _, _, res, before, plant in alone_on_plant(config, (1.0, 1.0, 0.3, 0.0004, 0.0),
                                                          400, driven=True):
            held = held and res.command.v == res.command.w == 0.0
            if k >= 200:
                path += math.hypot(*(plant.state[0, :2] - before))
        return held, path, abs(plant.state[0, 3])

    held, path, speed = drift(1.0)
    assert held and path < 4e-4 and speed < 4e-5      # it comes to stand
    coasting = drift(math.inf)                        # no torque within the noise
    assert coasting[0] and coasting[1] > 0.0035 and coasting[2] > 3.5e-4


def test_a_standing_robot_keeps_the_pose_it_stopped_at(monkeypatch):
    # Alone at its centroid on noisy measurements, on a plant without friction, for 25 s, as
    # a robot that has driven there (one known to stand where it started sends no torque at
    # all, below). The pose it keeps (and sends its team) changes when its estimate leaves 2
    # standing deviations of it; every change moves its team mates' goals. Steering back to
    # the kept pose (HOLD_POSE_SPRING) keeps its estimate within them; damping its velocity
    # alone lets the estimate wander off (in a team of 20, twice the changes).
    def kept_poses(spring, seed):
        monkeypatch.setattr('coverage_agents.core.agent_core.HOLD_POSE_SPRING', spring)
        config = agent_config({**NOISY_AGENT, 'goal_tolerance': 0.005,
                               'avoidance': 'potential'})
        poses, standing = set(), 0
        for k, core, own, _, _, _ in alone_on_plant(config, (1.0, 1.0, 0.3, 0.0, 0.0), 600,
                                                    np.random.default_rng(seed), driven=True):
            if k >= 100:
                standing += core._holding
                poses.add((own.x, own.y, own.theta))
        assert standing == 500, seed
        return len(poses)

    seeds = range(1, 17)
    steered = [kept_poses(2.0, seed) for seed in seeds]
    damped = [kept_poses(math.inf, seed) for seed in seeds]
    assert max(steered) <= 2 and sum(n > 1 for n in steered) <= 2   # 14 of 16 keep one
    assert sum(n > 1 for n in damped) >= 10                          # 10 of 16 change it


def test_a_standing_team_does_not_walk_late_in_the_potential_mode():
    # s3_gaussian seed 36, the target noise: robot 13 stands in a balance of the potential
    # 15 cm from its centroid. With damping alone, the standing robots' kept poses jumped 48
    # times after 3 s; at 14.25 s robot 9's moved 4.9 mm at the edge of the potential's
    # band, robot 13's error went from 5 to 170 mm, and it walked 12 cm in the last 5 s.
    sc, res, motion = run('s3_gaussian', TARGET, seed=36)
    assert res.collisions == 0 and res.boundary_exits == 0
    assert motion.path_last_5s_m.max() <= 0.02 and motion.mean_abs_w.mean() <= 0.1


def uwb_pair(name, seed, i, j, duration=12.0):
    """Scenario ``name``, ``seed``, with UWB-grade noise (3 cm) for ``duration`` [s] in the
    reference engine: (the scenario, the result, the distance of robots ``i`` and ``j`` at
    each tick [m]).
    """
    uwb = [item.replace('position_noise=0.01', 'position_noise=0.03') for item in TARGET]
    sc = load_scenario(SCENARIOS / f'{name}.yaml', uwb + [f'duration={duration}'], seed=seed)
    res = simulate(sc, metrics_every=1)
    return sc, res, np.hypot(*(res.states[:, i, :2] - res.states[:, j, :2]).T)


def test_the_way_back_to_a_kept_pose_never_leads_into_a_neighbour(monkeypatch):
    # UWB-grade noise, s3_gaussian_barrier seed 13: robots 6 and 18 are placed 4 mm apart
    # (1.016 x 2r), both heading the same way, one behind the other, and stand there; here as
    # robots that have driven (one known to stand where it started sends no torque at all,
    # below). Each is steered back to the pose it keeps, and where its estimate is wrong its
    # body moves by the error: with the way back unfiltered they came 11.5 mm into each other
    # by 12 s. Through the barrier's filter, neither is steered toward the other.
    monkeypatch.setattr(AgentCore, '_at_rest', property(lambda self: False))
    sc, res, pair = uwb_pair('s3_gaussian_barrier', 13, 6, 18)
    assert pair[0] < 1.02 * 2 * sc.radius                 # the pair this test is about
    assert res.collisions == 0 and pair.min() > 2 * sc.radius


def test_a_standing_robot_resumes_within_a_second_of_an_error_beyond_its_band():
    # A robot standing judges the mean of its last second of errors: noise that averages out
    # keeps it standing, however large each error; an error that lasts counts in full
    # within that second, even just beyond the band (an exponential average with a time
    # constant of a second took some 77 ticks to cross at 2 % beyond).
    config = agent_config({**NOISY_AGENT, 'goal_tolerance': 0.005})
    core = AgentCore(config)
    core.spread = Spread(position=0.002)
    steering = Steering(goal=(0.0, 0.0))
    band = 2.0 * 0.005 + config.hold_sigmas * math.sqrt(2.0) * 0.002

    def tick(rho, theta_d=0.0):
        core._holding = core._holds(KinematicCommand(v=0.0, w=0.0, rho=rho, e_theta=0.0,
                                                     theta_d=theta_d), steering)
        return core._holding

    ticks = averaged_ticks(config)
    assert ticks == 20
    for _ in range(3):
        assert tick(0.004)                              # within the tolerance: it stands
        assert all(tick(band + 0.005, math.pi * (k % 2)) for k in range(3 * ticks))
        resumed = next(k for k in range(200) if not tick(1.02 * band)) + 1
        assert resumed == ticks                         # and stands again at its goal


def test_a_standing_robot_is_no_more_certain_of_its_pose_than_when_it_stopped():
    # Alone near its centroid on noisy measurements, it stands from its first ticks on. Its
    # filter grows ever more certain (about 1 / sqrt(t)); with avoidance, the spread its
    # margins and hold band take follows it only until the filter has taken
    # MATURE_MEASUREMENTS, then stays. Without avoidance (no margins) it follows the filter.
    def standing(avoidance):
        config = agent_config({**NOISY_AGENT, 'goal_tolerance': 0.01,
                               'avoidance': avoidance})
        core = AgentCore(config)
        rng = np.random.default_rng(3)
        spreads, sigmas = [], []
        for k in range(400):
            now = k * config.period
            noise = rng.standard_normal(5) * TARGET_SIGMAS
            core.observe(Measurement(now, (1.0 + noise[0], 1.0 + noise[1], 0.3 + noise[2]),
                                     (noise[3], noise[4])))
            own = core.own_state(now)
            if core._holding:
                spreads.append(core.spread.position)
                sigmas.append(core.estimator.estimate(now).position_sigma)
            core.step(own, [], now)
        assert len(spreads) > 380 and len(set(sigmas)) == len(sigmas)
        assert all(sigma <= spread for spread, sigma in zip(spreads, sigmas))
        return spreads, sigmas

    for avoidance in ('barrier', 'potential'):
        spreads, sigmas = standing(avoidance)
        assert spreads[-350:] == [spreads[-1]] * 350
        assert sigmas[-1] < 0.5 * spreads[-1]           # its filter grew more certain
    spreads, sigmas = standing('none')
    assert spreads == sigmas


def test_a_robot_braking_on_a_young_estimate_does_not_brake_its_noise():
    # Real time, waiting for its team at start-up: its first measurement says 1 cm/s (noise of
    # a robot at rest), which its filter weighs against rest. A speed within 3 of its standard
    # deviations is noise, not braked (braking it drove a robot at rest at -1 cm/s); a
    # runaway still is.
    core = AgentCore(agent_config(NOISY_AGENT))
    core.observe(Measurement(0.0, (1.0, 1.0, 0.3), (0.01, 0.05)))
    own = core.own_state(0.0)
    assert abs(own.v) < 1e-3 and abs(own.w) < 0.01
    res = core.brake(own, 'waiting for the first states')
    assert (res.tau_right, res.tau_left) == (0.0, 0.0)
    noise = dataclasses.replace(own, v=2.5 * core.spread.speed, w=-2.5 * core.spread.yaw_rate)
    res = core.brake(noise, 'waiting for the first states')
    assert (res.tau_right, res.tau_left) == (0.0, 0.0)
    runaway = core.brake(dataclasses.replace(own, v=0.5), 'runaway')
    assert runaway.tau_right < 0.0 and runaway.tau_left < 0.0
    exact = AgentCore(agent_config({'radius': 0.08}))   # without an estimate: as measured
    res = exact.brake(dataclasses.replace(own, v=0.01, w=0.0), 'waiting')
    assert res.tau_right < 0.0 and res.tau_left < 0.0


def test_a_robot_starting_on_a_young_estimate_sends_no_torque_whatever_it_says():
    # With avoidance, a robot drives only from its 10th measurement. Before, its estimate's
    # noise passes for motion: its first measurements say 5 cm/s and 0.3 rad/s (beyond 3 of
    # its standard deviations) of a robot at rest. Stopping that drove a robot backward at
    # 2 cm/s into its neighbour; it sends no torque, and from the 10th it drives.
    from coverage_agents.core.agent_core import START_MEASUREMENTS
    core = AgentCore(agent_config({**NOISY_AGENT, 'avoidance': 'barrier'}))
    for k in range(START_MEASUREMENTS + 1):
        now = k * core.config.period
        core.observe(Measurement(now, (1.0, 1.0, 0.3), (0.05, 0.3)))
        own = core.own_state(now)
        res = core.step(own, [], now)
        if k == 0:                                        # beyond what its noise explains
            assert own.v > 3 * core.spread.speed and own.w > 3 * core.spread.yaw_rate
        if k < START_MEASUREMENTS - 1:
            assert (res.tau_right, res.tau_left) == (0.0, 0.0), k
    assert (res.tau_right, res.tau_left) != (0.0, 0.0)     # the 10th: the law drives it


def test_a_filter_starts_at_rest_unless_its_first_measurement_shows_motion():
    # A robot starts at rest. Its first odometry reads what the noise of a robot at rest
    # makes of it (1 cm/s and 0.05 rad/s, one standard deviation each): weighed against rest,
    # the filter starts within REST_SPEED and REST_YAW_RATE of it. Taken as it came (UWB-grade
    # noise, s3_bimodal_barrier seed 24), a young estimate 7.5 mm/s off was tracked and drove
    # a robot placed 0.2 mm from another into it. 5 cm/s and 0.3 rad/s are motion: as they come.
    from coverage_agents.core.estimation import REST_SPEED, REST_YAW_RATE
    drive = DriveModel(1.0, 0.5, 0.03, 0.11)
    model = SensorModel(0.01, 0.02, 0.01, 0.05, 0.0, 0.0002, 0.002)
    still = Estimator(model, drive, False)
    still.observe(Measurement(0.0, (1.0, 1.0, 0.3), (0.01, 0.05)))
    e = still.estimate(0.0)
    assert abs(e.state[3]) < 0.02 * 0.01 and abs(e.state[4]) < 0.05 * 0.05
    assert e.speed_sigma < REST_SPEED and e.yaw_rate_sigma < REST_YAW_RATE
    moving = Estimator(model, drive, False)
    moving.observe(Measurement(0.0, (1.0, 1.0, 0.3), (0.05, 0.3)))
    e = moving.estimate(0.0)
    assert e.state[3:] == (0.05, 0.3) and e.speed_sigma == pytest.approx(0.01)
    pose = Estimator(dataclasses.replace(model, pose_only=True), drive, False)
    pose.observe(Measurement(0.0, (1.0, 1.0, 0.3)))       # no velocities: at rest
    e = pose.estimate(0.0)
    assert e.state[3:] == (0.0, 0.0) and e.speed_sigma == pytest.approx(REST_SPEED)
    # moved (beyond the gate): the filter restarts from the measurement, not at rest
    assert still.observe(Measurement(0.05, (1.5, 1.0, 0.3), (0.004, 0.0)))
    assert still.restarts == 1 and still.estimate(0.05).state[3] == 0.004


def test_a_robot_that_has_only_ever_stood_sends_no_torque():
    # At its centroid from the start, on noisy measurements: it stands from its first steps
    # while its estimate wanders (millimetres, tenths of mm/s). It has sent nothing but zeros
    # and its filter never restarted, so it stands where it started, at rest, and no torque
    # keeps it there exactly. Damping and steering back on the estimate move a body by the
    # estimate's error: two robots standing from the start 2.6 mm apart came 6.2 mm into
    # each other (UWB-grade noise, s3_bimodal_barrier seed 35). Once it has driven, it damps.
    def standing(driven):
        config = agent_config({**NOISY_AGENT, 'goal_tolerance': 0.005,
                               'avoidance': 'barrier'})
        torques, stood = set(), 0
        for k, core, _, res, _, plant in alone_on_plant(config, (1.0, 1.0, 0.3, 0.0, 0.0),
                                                        400, np.random.default_rng(4),
                                                        driven=driven):
            if k >= 20:
                stood += core._holding
                torques.add((res.tau_right, res.tau_left))
            state = plant.state[0].tolist()
        return stood, torques, state

    stood, torques, state = standing(False)
    assert stood == 380 and torques == {(0.0, 0.0)} and state == [1.0, 1.0, 0.3, 0.0, 0.0]
    stood, torques, state = standing(True)
    assert stood == 380 and len(torques) > 300 and state[:2] != [1.0, 1.0]


def test_two_robots_standing_from_the_start_mm_apart_stay_apart():
    # UWB-grade noise, s3_bimodal_barrier seed 35: robots 6 and 18 are placed 2.6 mm apart,
    # one behind the other with the same heading, and stand from the start. Damping their
    # estimates and steering them back moved both bodies (at 1-2 mm/s) into each other.
    sc, res, pair = uwb_pair('s3_bimodal_barrier', 35, 6, 18)
    assert pair[0] < 1.011 * 2 * sc.radius                # the pair this test is about
    assert res.collisions == 0 and pair.min() > 2 * sc.radius


def test_a_standing_robots_damping_counts_the_plants_friction():
    from coverage_agents.core.agent_core import _standing_force
    # Within the noise (3 x 1 mm/s): a drift of 2 mm/s decays over 1 s, friction included.
    assert _standing_force(0.002, 0.001, 3.0, 0.05, 1.0, 0.0, 1.0) == pytest.approx(-0.002)
    assert _standing_force(0.002, 0.001, 3.0, 0.05, 1.0, 0.4, 1.0) == pytest.approx(-0.0012)
    assert _standing_force(0.002, 0.001, 3.0, 0.05, 1.0, 2.0, 1.0) == 0.0   # friction is faster
    assert _standing_force(0.002, 0.001, 3.0, 0.05, 1.0, 0.0, math.inf) == 0.0   # no damping
    # Beyond it: stopped within the tick, the friction it meets compensated.
    assert _standing_force(0.01, 0.001, 3.0, 0.05, 1.0, 0.4, 1.0) == pytest.approx(-0.196)


def test_a_start_after_a_stop_the_driver_never_applied_stays_within_the_speed_limit():
    # Real time, measurements a tick late: a robot driving at v_max sends a stop that comes
    # late to its driver, which applies no torque then (the robot coasts on). Its estimate
    # takes the stop as done (v = 0), and the start that follows asked for v_max more than
    # the robot had: 0.4 m/s in a real-time run. Limited, it ends the tick within v_max
    # however the stop went, and once a measurement has shown what came, nothing is limited.
    config = agent_config({**NOISY_AGENT, 'v_max': 0.2, 'measurement_latency': 0.05,
                           'friction_v': 0.1})
    core = AgentCore(config)
    model, dt = config.model, config.period
    truth = Plant([model], np.array([[1.0, 1.0, 0.0, 0.2, 0.0]]))
    core.observe(Measurement(0.0, (1.0, 1.0, 0.0), (0.2, 0.0)))
    stop = model.torques(-model.mass * 0.2 / dt + model.friction_v * 0.2, 0.0)
    core._sent(dt, *stop)                          # sent at step time 0.05, arrives late
    truth.step(np.zeros((1, 2)), dt)               # the driver applied nothing
    core.observe(Measurement(dt, (1.0 + 0.2 * dt, 1.0, 0.0), (0.2, 0.0)))
    own = core.own_state(2 * dt)
    assert abs(own.v) < 0.01                       # the estimate: stopped
    slowest, fastest = core.estimator.speed_range(2 * dt)
    assert slowest == pytest.approx(own.v, abs=1e-9)         # the stop applied
    assert fastest == pytest.approx(float(truth.state[0, 3]), abs=2e-3)   # or not
    start = model.torques(model.mass * 0.2 / dt, 0.0)   # from 0 to v_max within the tick
    unlimited = Plant([model], truth.state.copy())
    unlimited.step(np.array([start]), dt)
    assert unlimited.state[0, 3] > 0.35                 # what the start did unlimited
    limited = core._within_speed_limit(own, *start, dt)
    truth.step(np.array([limited]), dt)
    assert abs(truth.state[0, 3]) <= 0.2 + 1e-3        # (the plant's friction is exact)
    # Had the stop been applied (v = 0), the limited start still moves the robot forward
    # no faster than v_max, and never backward.
    applied = Plant([model], np.array([[1.0, 1.0, 0.0, 0.0, 0.0]]))
    applied.step(np.array([limited]), dt)
    assert 0.0 <= applied.state[0, 3] <= 0.2 + 1e-3
    # Once a measurement taken after the stop has come, every command is confirmed, and
    # only what the estimate does not know of the speed bounds a command: for every speed
    # within SPEED_SIGMAS of the estimate the robot ends the tick within v_max and the
    # tolerance, and a command that does so already passes unchanged.
    core.observe(Measurement(2 * dt, (1.0 + 0.4 * dt, 1.0, 0.0), (0.2, 0.0)))
    assert core.estimator.speed_range(3 * dt) is None
    own = core.own_state(3 * dt)
    top = (1.0 + SPEED_RANGE_TOLERANCE) * 0.2
    fastest = own.v + SPEED_SIGMAS * core.spread.speed
    assert fastest < top

    def end(torques, v):
        force = model.wrench(*torques)[0]
        return v + (force - model.friction_v * v) * dt / model.mass

    bounded = core._within_speed_limit(own, *start, dt)
    assert end(start, fastest) > top and end(bounded, fastest) == pytest.approx(top)
    within = model.torques(0.5 * (model.mass * (top - fastest) / dt
                                  + model.friction_v * fastest), 0.0)
    assert end(within, fastest) < top
    assert core._within_speed_limit(own, *within, dt) == within


def test_the_speed_range_spans_every_outcome_of_the_unconfirmed_commands():
    # A lost measurement leaves two commands unconfirmed: a start and a stop. The robot may be
    # at rest (both or neither applied), at v_max (the start alone) or backing (the stop alone).
    config = agent_config({**NOISY_AGENT, 'v_max': 0.2, 'measurement_latency': 0.05})
    core = AgentCore(config)
    model, dt = config.model, config.period
    core.observe(Measurement(0.0, (1.0, 1.0, 0.0), (0.0, 0.0)))
    core._sent(dt, *model.torques(model.mass * 0.2 / dt, 0.0))         # start
    core._sent(2 * dt, *model.torques(-model.mass * 0.2 / dt, 0.0))    # stop
    slowest, fastest = core.estimator.speed_range(3 * dt)
    assert slowest == pytest.approx(-0.2) and fastest == pytest.approx(0.2)
    assert abs(core.own_state(3 * dt).v) < 1e-9                     # the estimate: both
    # Any start now is held to what leaves the fastest case within v_max.
    limited = core._within_speed_limit(core.own_state(3 * dt),
                                       *model.torques(model.mass * 0.2 / dt, 0.0), dt)
    assert model.wrench(*limited)[0] == pytest.approx(0.0, abs=1e-9)


def test_a_robot_that_measures_only_its_pose_stays_within_its_speed_limit():
    # Poses without velocities (a motion-capture system's), the target noise at 20 Hz and the
    # estimator of real time (acceleration error 1), s3_bimodal: a reversal commanded at 5 N
    # left a robot's speed known only to 0.27 m/s, and the torques computed on its estimate
    # drove it to 0.39 m/s, twice v_max; bounded over what the estimate does not know of the
    # speed (2 standard deviations), at most 0.21.
    sc = load_scenario(SCENARIOS / 's3_bimodal.yaml',
                       TARGET + ['sensing.pose_output=pose',
                                 'controller.model_acceleration_error=1'], seed=1)
    res = simulate(sc, ticks=200)
    assert res.collisions == 0
    assert np.abs(res.states[:, :, 3]).max() <= 1.05 * sc.agent(0).v_max


def test_a_lossy_torque_driver_leaves_every_robot_within_its_speed_limit(monkeypatch):
    # The reference engine with a driver that loses 5 % of the commands (seeded; a lost one
    # applies no torque, as a real-time driver does with a late one), the target noise and
    # the estimator of real time (acceleration error 1), s3_gaussian: without the limit a
    # lost stop followed by a start drove robots at 0.30 m/s (v_max 0.2); with it 0.219
    # (tracking on the noisy estimate reaches 0.21-0.22 without any loss).
    from coverage_sim.world import reference
    original = Plant.step
    ticks = iter(range(10**6))

    def lossy(self, torques, dt, active=None):
        lost = np.random.default_rng([1, next(ticks)]).random(len(torques)) < 0.05
        return original(self, np.where(lost[:, None], 0.0, torques), dt, active)

    monkeypatch.setattr(Plant, 'step', lossy)
    sc = load_scenario(SCENARIOS / 's3_gaussian.yaml',
                       TARGET + ['controller.model_acceleration_error=1'], seed=1)
    res = reference.simulate(sc, ticks=200)
    assert np.abs(res.states[:, :, 3]).max() <= sc.agent(0).v_max + 0.03   # tracking noise
