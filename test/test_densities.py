"""Densities that change while the swarm runs, without ROS: the message's density, the
schedule's rule, the checks of a received density, the scenario's program, the feed-forward
of a moving density, the reference engine and the analysis under a changing density."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.config import agent_config, density_params_from_config
from coverage_agents.core.density import Density, density_from_config
from coverage_agents.core.density_schedule import (
    DensitySchedule,
    DensityUpdate,
    density_problem,
    density_update,
    program_of,
    program_text,
    still,
)
from coverage_agents.core.geometry import ConvexDomain, voronoi_cell
from coverage_agents.core.integration import cell_moments
from coverage_agents.core.state import RobotState
from coverage_agents.messages.density_msg import fill_message, update_from_message
from coverage_sim.record.density_timeline import Switch, adoption, densities_per_tick, phases
from coverage_sim.tools.density_cli import build_update, density_block
from coverage_sim.tools.quadrature import reference_moments
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import ScenarioError, load_scenario
from ros_helpers import ROOT

SQUARE = ConvexDomain.rectangle(2.0, 2.0)
S1 = ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml'
BIMODAL = ('{type: gaussian_mixture, normalization: paper, components: ['
           '{mean: [0.3333333333333333, 0.3333333333333333], sigma: 0.18}, '
           '{mean: [1.6666666666666667, 1.6666666666666667], sigma: 0.18}]}')


def message():
    """An empty coverage_msgs/Density shaped object (the reader takes any such object)."""
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0),
                                                  frame_id=''),
                           normalization='', constant=0.0, components=[])


def component():
    return SimpleNamespace(weight=0.0, mean=SimpleNamespace(x=0.0, y=0.0, z=0.0),
                           covariance=[0.0] * 4, velocity=SimpleNamespace(x=0.0, y=0.0, z=0.0))


def rotated(sigmas, angle):
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    cov = r @ np.diag(np.square(sigmas)) @ r.T
    return [[float(cov[0, 0]), float(cov[0, 1])], [float(cov[0, 1]), float(cov[1, 1])]]


# -- the density of a message -------------------------------------------------------------------

@pytest.mark.parametrize('sigmas, angle', [((0.3, 0.03), 0.3), ((0.05, 0.4), 1.1),
                                           ((0.2, 0.02), 2.0), ((0.25, 0.25), 0.7)])
def test_rotated_anisotropic_gaussians_meet_1e9_against_adaptive_quadrature(sigmas, angle):
    config = {'type': 'gaussian_mixture', 'normalization': 'paper', 'offset': 0.01,
              'components': [{'weight': 1.5, 'mean': [0.9, 1.1],
                              'covariance': rotated(sigmas, angle)}]}
    density = density_from_config(config)
    rng = np.random.default_rng(7)
    pts = rng.uniform(0.0, 2.0, (6, 2))
    pts[0] = (0.92, 1.05)     # a cell about the peak, cut by the long axis
    for i in range(len(pts)):
        cell = voronoi_cell(pts[i], np.delete(pts, i, 0), SQUARE)
        mom = cell_moments(cell.polygon, cell.generator, density)
        ref = reference_moments(cell.polygon, density, tuple(pts[i]))
        got = np.array([mom.mass, *mom.first_moment, mom.cost])
        assert np.all(np.abs(got - ref) <= 1e-9 * np.abs(ref)), (got, ref)


def test_a_message_gives_the_scenarios_density_bit_for_bit():
    sc = load_scenario(S1, [f'density={BIMODAL}'])
    update = still(sc.density, stamp=2.5)
    msg = fill_message(message(), update, component)
    got = update_from_message(msg)
    assert got.density == sc.density and got.stamp == 2.5 and got.frame_id == 'world'
    cell = voronoi_cell((0.5, 0.4), [(1.2, 1.0), (0.3, 1.5)], SQUARE)
    assert cell_moments(cell.polygon, cell.generator, got.density) == \
        cell_moments(cell.polygon, cell.generator, sc.agent(0).density)


def test_moving_components_keep_their_velocity_through_the_message():
    msg = fill_message(message(), density_update(1.0, 'world', 'pdf', 0.2, [
        (2.0, 0.5, 0.6, 0.04, 0.01, 0.01, 0.02, 0.05, -0.02)]), component)
    got = update_from_message(msg)
    assert got.moving and got.velocities == ((0.05, -0.02),)
    assert got.at(3.0).components[0].mean == pytest.approx((0.6, 0.56))
    assert got.at(3.0) is got.at(3.0)      # one object per time: the cells' cache holds


@pytest.mark.parametrize('values, reason', [
    ((1.0, math.nan, 1.0, 0.04, 0, 0, 0.04, 0, 0), 'non-finite'),
    ((1.0, 1.0, 1.0, 0.04, 0.05, 0.05, 0.04, 0, 0), 'not positive definite'),
    ((1.0, 1.0, 1.0, 0.04, 0.01, 0.0, 0.04, 0, 0), 'not symmetric'),
    ((1.0, 1.0, 1.0, 1e-8, 0.0, 0.0, 1e-8, 0, 0), 'sigma 1 mm'),
    ((0.0, 1.0, 1.0, 0.04, 0.0, 0.0, 0.04, 0, 0), 'weight'),
])
def test_numbers_no_density_may_have_are_refused_with_the_reason(values, reason):
    with pytest.raises(ValueError, match=reason):
        density_update(0.0, 'world', 'paper', 0.0, [values])
    with pytest.raises(ValueError, match='normalization'):
        density_update(0.0, 'world', 'gauss', 0.0, [(1, 1, 1, 0.04, 0, 0, 0.04, 0, 0)])
    with pytest.raises(ValueError, match='phi = 0'):
        density_update(0.0, 'world', 'paper', 0.0, [])


@pytest.mark.parametrize('mean, frame, stamp, velocity, reason', [
    ((4.5, 1.0), 'world', 0.0, (0.0, 0.0), 'no mass inside the domain'),
    ((1e9, 1.0), 'world', 0.0, (0.0, 0.0), 'away from the domain'),
    ((1.0, 1.0), 'map', 0.0, (0.0, 0.0), 'not the world frame'),
    ((1.0, 1.0), 'world', 100.0, (0.0, 0.0), 'ahead of the clock'),
    ((1.0, 1.0), 'world', 0.0, (30.0, 0.0), 'faster than a robot'),
])
def test_densities_a_robot_cannot_use_are_rejected_with_the_reason(mean, frame, stamp,
                                                                   velocity, reason):
    update = density_update(stamp, frame, 'paper', 0.0,
                            [(1.0, *mean, 0.04, 0.0, 0.0, 0.04, *velocity)])
    problem = density_problem(update, 'world', SQUARE, 10.0, 60.0, 10.0)
    assert problem is not None and reason in problem
    good = density_update(stamp if stamp < 60 else 0.0, 'world', 'paper', 0.0,
                          [(1.0, 1.0, 1.0, 0.04, 0.0, 0.0, 0.04, 0.0, 0.0)])
    assert density_problem(good, 'world', SQUARE, 10.0, 60.0, 10.0) is None


# -- the schedule ---------------------------------------------------------------------------------

def _update(stamp, x=1.0):
    return density_update(stamp, 'world', 'paper', 0.0, [(1.0, x, 1.0, 0.04, 0, 0, 0.04, 0, 0)])


def test_a_density_takes_effect_at_the_first_tick_at_or_after_its_stamp():
    first = still(density_from_config({'type': 'uniform'}))
    schedule = DensitySchedule(first)
    later, sooner = _update(1.02, 0.5), _update(0.5, 1.5)
    schedule.add(later)
    ticks = [round(0.05 * k, 10) for k in range(30)]
    seen = [schedule.in_force(t) for t in ticks]
    assert all(u is first for u, t in zip(seen, ticks) if t < 1.02)
    assert all(u is later for u, t in zip(seen, ticks) if t >= 1.02)
    assert schedule.changes == 1
    # A density received later supersedes the pending ones not stamped earlier, and a stamp
    # in the past takes effect at the next tick.
    schedule.add(_update(3.0))
    schedule.add(sooner)
    assert schedule.pending == [sooner]
    assert schedule.in_force(1.6) is sooner and schedule.changes == 2
    # An observer's density takes effect only after it arrived.
    observer = DensitySchedule(first)
    observer.add(_update(0.0), arrival=0.4)
    assert observer.in_force(0.4) is first and observer.in_force(0.45) is not first


def test_the_cells_integrals_are_not_reused_under_another_density():
    params = density_params_from_config({'type': 'gaussian_mixture', 'components': [
        {'mean': [1.0, 1.0], 'sigma': 0.2}]})
    core = AgentCore(agent_config({**params, 'robot_id': 0}))
    states = [RobotState(i, x, y, 0.0, 0.0, 0.0, 0.08, 0.0)
              for i, (x, y) in enumerate([(0.6, 0.7), (1.3, 1.2), (0.4, 1.6)])]
    first = core.step(states[0], states, 1.0, 0.05)
    core.densities.add(_update(1.05, 0.3))
    again = core.step(states[0], states, 1.05, 0.05)           # the same cell
    fresh = AgentCore(core.config)
    fresh.densities.add(_update(0.0, 0.3))
    assert again.cell == first.cell and again.moments != first.moments
    assert again.moments == fresh.step(states[0], states, 1.05, 0.05).moments
    assert core.density_update.stamp == 1.05 and core.densities.changes == 1


# -- the scenario's program -----------------------------------------------------------------------

def test_a_scenario_schedules_and_moves_densities():
    sc = load_scenario(S1, [f'density_schedule=[{{t: 10.0, density: {BIMODAL}}}]'])
    assert [u.stamp for u in sc.density_program] == [10.0]
    assert sc.density_program[0].density == load_scenario(S1, [f'density={BIMODAL}']).density
    moving = load_scenario(S1, [
        'density.components=[{sigma: 0.25, waypoints: [{t: 2, mean: [0.5, 1.0]}, '
        '{t: 12, mean: [1.5, 1.0]}, {t: 15, mean: [1.5, 1.5]}]}]'])
    program = moving.density_program
    assert [u.stamp for u in program] == [2.0, 12.0, 15.0]
    assert program[0].velocities == ((0.1, 0.0),) and not program[2].moving
    assert program[1].density.components[0].mean == (1.5, 1.0)
    schedule = moving.densities()
    assert schedule.in_force(7.0).at(7.0).components[0].mean == pytest.approx((1.0, 1.0))
    assert tuple(program_of(program_text(program))) == program
    assert load_scenario(S1).density_program == ()      # a still density: no update


@pytest.mark.parametrize('override, field', [
    ('density_schedule=[{t: 0.0, density: {type: uniform}}]', 'density_schedule[0].t'),
    ('density_schedule=[{t: 5, density: {type: uniform}}, {t: 4, density: {type: uniform}}]',
     'density_schedule[1].t'),
    ('density_schedule=[{t: 5, density: {type: gaussian_mixture, components: '
     '[{mean: [1, 1], sigma: -1}]}}]', 'density_schedule[0].density.components[0].sigma'),
    ('density_schedule=[{t: 5, density: {type: gaussian_mixture, components: '
     '[{mean: [4.5, 1], sigma: 0.1}]}}]', 'no mass inside the domain'),
    ('density.components=[{mean: [1.0, 1.0], sigma: 0.2, velocity: [0.12, 0.0]}]',
     'at t = 20 s: no mass'),
    ('density.components=[{sigma: 0.2, waypoints: [{t: 1, mean: [1, 1]}]}]',
     'density.components[0].waypoints'),
    ('density.components=[{mean: [1, 1], sigma: 0.0005, velocity: [0.01, 0]}]', 'sigma 1 mm'),
])
def test_bad_schedules_are_refused_naming_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace('[', r'\[').replace(']', r'\]')):
        load_scenario(S1, [override])


def test_the_operators_density_is_written_as_a_scenarios_block(tmp_path):
    path = tmp_path / 'd.yaml'
    path.write_text(f'density: {BIMODAL}\n')           # a scenario's block, or the block
    block = density_block(str(path), [])
    update = build_update(block, 4.0, 'world')
    assert update.stamp == 4.0 and update.density == load_scenario(
        S1, [f'density={BIMODAL}']).density
    moving = build_update(density_block(None, [
        'components=[{mean: [1, 1], sigma: 0.2, velocity: [0, 0.05]}]']), 4.0, 'world')
    assert moving.velocities == ((0.0, 0.05),) and moving.density.components[0].mean == (1, 1)
    with pytest.raises(ValueError, match='waypoints'):
        build_update(density_block(None, [
            'components=[{sigma: 0.2, waypoints: [{t: 0, mean: [1, 1]}, '
            '{t: 1, mean: [1, 2]}]}]']), 0.0, 'world')


# -- the feed-forward of a moving density ---------------------------------------------------------

def _moving_core(feedforward, velocity, extra=()):
    params = density_params_from_config({'type': 'gaussian_mixture', 'components': [
        {'mean': [1.0, 1.0], 'sigma': 0.25}, *extra]})
    core = AgentCore(agent_config({**params, 'robot_id': 0, 'radius': 0.08,
                                   'density_feedforward': feedforward}))
    comps = [(1.0, 1.0, 1.0, 0.0625, 0.0, 0.0, 0.0625, *velocity)] + [
        (1.0, *c['mean'], c['sigma'] ** 2, 0.0, 0.0, c['sigma'] ** 2, 0.0, 0.0) for c in extra]
    core.densities.add(density_update(0.0, 'world', 'paper', 0.0, comps))
    return core


def test_the_feedforward_adds_the_densitys_velocity_to_the_law():
    u = (0.04, 0.03)
    alone = RobotState(0, 1.0, 1.0, math.atan2(u[1], u[0]), 0.0, 0.0, 0.08, 0.0)
    # One robot, its cell the domain; it stands at its centroid, heading along u.
    still_law = _moving_core(False, u).step(alone, [alone], 0.0, 0.05)
    centroid = still_law.target
    at_centroid = dataclasses.replace(alone, x=centroid[0], y=centroid[1])
    off = _moving_core(False, u).step(at_centroid, [at_centroid], 0.0, 0.05)
    on = _moving_core(True, u).step(at_centroid, [at_centroid], 0.0, 0.05)
    assert abs(off.command.v) < 1e-9
    assert on.command.v == pytest.approx(math.hypot(*u), rel=1e-9)   # k_v * |u| / k_v
    assert on.target == off.target          # the centroid is still what is reported
    # A still component shares the cell: the velocity is weighted by the mass it holds.
    mixed = _moving_core(True, u, [{'mean': [1.0, 1.0], 'sigma': 0.25}])
    half = mixed.step(at_centroid, [at_centroid], 0.0, 0.05)
    assert half.command.v == pytest.approx(0.5 * math.hypot(*u), rel=1e-6)
    # With a still density the option changes nothing, bit for bit.
    a, b = (dataclasses.replace(_moving_core(on, (0.0, 0.0)).step(
        alone, [alone], 0.0, 0.05), compute_time=0.0) for on in (True, False))
    assert a == b


def test_the_feedforward_tracks_a_moving_density_closer():
    base = ROOT / 'config' / 'scenarios' / 's1_moving.yaml'
    gaps = []
    for on in ('false', 'true'):
        sc = load_scenario(base, ['robots.count=6', 'duration=8',
                                  f'controller.density_feedforward={on}'])
        res = simulate(sc, metrics_every=10 ** 9)
        schedule = sc.densities()
        means = np.array([schedule.in_force(t).at(t).components[0].mean for t in res.t])
        gap = np.hypot(*(res.states[:, :, :2].mean(axis=1) - means).T)
        gaps.append(gap[res.t >= 5.0].mean())
    assert gaps[1] < 0.5 * gaps[0], gaps


# -- the feed-forward of the centroid's measured motion -----------------------------------------

def _centroid_core(velocity, feedforward=True):
    """A core of one robot under a Gaussian moving at ``velocity``."""
    params = density_params_from_config({'type': 'gaussian_mixture', 'components': [
        {'mean': [1.0, 1.0], 'sigma': 0.25}]})
    core = AgentCore(agent_config({**params, 'robot_id': 0, 'radius': 0.08,
                                   'centroid_feedforward': feedforward}))
    core.densities.add(density_update(0.0, 'world', 'paper', 0.0,
                                      [(1.0, 1.0, 1.0, 0.0625, 0.0, 0.0, 0.0625, *velocity)]))
    return core


def _steps(core, states, times):
    return [dataclasses.replace(core.step(own, others, t, 0.05), compute_time=0.0)
            for (own, others), t in zip(states, times, strict=True)]


def test_the_centroid_feedforward_adds_the_centroids_motion_over_the_coming_period():
    u = (0.04, 0.03)
    # Alone, the robot's cell is the domain wherever it is: its centroid moves with the
    # density only (less than u: the domain cuts the Gaussian).
    c0, c1 = (_centroid_core(u, False).step(
        RobotState(0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.08, t), [], t, 0.05).target for t in (0.0, 0.05))
    heading = math.atan2(c1[1] - c0[1], c1[0] - c0[0])
    at = RobotState(0, c0[0], c0[1], heading, 0.0, 0.0, 0.08, 0.0)
    (on,), (off,) = (_steps(_centroid_core(u, ff), [(at, [])], (0.0,)) for ff in (True, False))
    assert abs(off.command.v) < 1e-9     # at its centroid the paper's law stands
    rate = math.hypot(c1[0] - c0[0], c1[1] - c0[1]) / 0.05
    assert 0.5 * math.hypot(*u) < rate < math.hypot(*u)
    assert on.command.v == pytest.approx(rate, rel=1e-9)    # k_v |dC/dt| / k_v
    assert on.target == off.target      # the centroid is still what is reported


def test_the_centroid_feedforward_takes_the_neighbours_motion_and_stands_down_near_c():
    still = (0.0, 0.0)
    neighbour = RobotState(1, 1.3, 1.0, math.pi, 0.5, 0.0, 0.08, 0.0)   # coming at 0.5 m/s
    c = (1.0, 1.0)
    for _ in range(60):      # Lloyd's iteration: where the robot is its cell's centroid
        c = _centroid_core(still, False).step(RobotState(0, *c, 0.0, 0.0, 0.0, 0.08, 0.0),
                                              [neighbour], 0.0, 0.05).target
    for offset, differs in ((0.03, True), (0.005, False)):
        own = RobotState(0, c[0] - offset, c[1], 0.0, 0.0, 0.0, 0.08, 0.0)
        (on,), (off,) = (_steps(_centroid_core(still, ff), [(own, [neighbour])], (0.0,))
                         for ff in (True, False))
        # 3 cm from its centroid the neighbour's approach pushes the goal back (the cell
        # shrinks toward the robot); within FEEDFORWARD_MIN_ERROR (1 cm) the paper's law.
        assert (on.command.v != off.command.v) is differs, offset
        if differs:
            assert on.command.v < off.command.v
    # Nobody moving under a still density: the same step as the paper's law, bit for bit.
    own = RobotState(0, c[0] - 0.03, c[1], 0.0, 0.0, 0.0, 0.08, 0.0)
    resting = dataclasses.replace(neighbour, v=0.0)
    (on,), (off,) = (_steps(_centroid_core(still, ff), [(own, [resting])], (0.0,))
                     for ff in (True, False))
    assert on == off


def test_one_feedforward_at_a_time():
    with pytest.raises(ValueError, match='choose one'):
        agent_config({'robot_id': 0, 'density_feedforward': True,
                      'centroid_feedforward': True})
    with pytest.raises(ValueError, match='centroid_feedforward must be true or false'):
        agent_config({'robot_id': 0, 'centroid_feedforward': 'yes'})


def test_the_switch_scenario_reconverges_within_4_s_with_the_centroid_feedforward():
    # config/scenarios/s1_switch.yaml, 20 robots: back below 1e-4 against the new density
    # within 4 s of the switch at 10 s with the centroid feed-forward, sooner than the paper's
    # law (4.05-4.30 s over seeds 1-6), at the same peak speed (v_max).
    times = {}
    for on in ('true', 'false'):
        sc = load_scenario(ROOT / 'config' / 'scenarios' / 's1_switch.yaml',
                           ['duration=14.5', 'controller.v_max=1.6',
                            f'controller.centroid_feedforward={on}'])
        res = simulate(sc, metrics_every=1)
        after = res.t >= 10.0 - 1e-9
        below = np.nonzero(res.mse[after] < 1e-4)[0]
        times[on] = res.t[after][below[0]] - 10.0 if len(below) else math.inf
        assert np.abs(res.states[:, :, 3]).max() <= 1.6 + 1e-9
    assert times['true'] < 4.0 < times['false'], times
    assert times['true'] < 0.6 * times['false'], times


# -- the reference engine and the analysis --------------------------------------------------------

def test_the_reference_switches_every_agent_at_the_stamps_tick():
    sc = load_scenario(S1, ['robots.count=4', 'duration=1.0',
                            f'density_schedule=[{{t: 0.52, density: {BIMODAL}}}]'])
    res = simulate(sc)
    plain = simulate(load_scenario(S1, ['robots.count=4', 'duration=1.0']))
    switch = int(np.nonzero(res.t >= 0.52)[0][0])            # tick 11 (0.55 s)
    assert np.array_equal(res.states[:switch + 1], plain.states[:switch + 1])
    assert not np.array_equal(res.states[switch + 1], plain.states[switch + 1])
    assert res.mse[switch] > 10 * res.mse[switch - 1]        # against the new density
    densities, switches = densities_per_tick(sc, None, res.t)
    assert [s.row for s in switches] == [switch] and densities[switch] is not densities[0]


def test_phases_and_adoption_say_when_the_team_converged_and_took_each_density():
    t = np.arange(0, 10.0, 0.5)
    mse = np.where(t < 4, 1e-2 / (1 + t), np.where(t < 6, 1e-2, 1e-5))
    mse[3] = 1e-5
    abs_w = np.where((t > 4) & (t < 7), 1.0, 0.01)
    switch = Switch(8, 4.0, _update(4.0))
    got = phases(t, mse, abs_w, [switch])
    assert got[0]['converged_after_s'] == 1.5 and got[0]['settled_after_s'] == 0.0
    assert got[1]['converged_after_s'] == 2.0 and got[1]['settled_after_s'] == 3.0
    reports = {0: [(3.5, 0, 0), (4.0, 1, 0)], 1: [(4.0, 0, 0), (4.5, 1, 0)]}
    took = adoption([switch], reports, 0.5)[0]
    assert (took['agents'], took['latest_ticks_after'], took['earliest_ticks_after']) == \
        (2, 1, 0)


def test_a_density_stays_as_it_was_when_nothing_changes_it():
    d = Density(0.0, ())
    update = DensityUpdate(0.0, d)
    assert not update.moving and update.at(5.0) is d


def test_the_analysis_of_a_run_measures_against_the_density_in_force():
    from coverage_sim.record.analysis import compute_metrics, summary
    from coverage_sim.record.figures import h_increases
    from coverage_sim.tools.reproduce import reference_run
    sc = load_scenario(S1, ['robots.count=4', 'duration=1.0',
                            f'density_schedule=[{{t: 0.5, density: {BIMODAL}}}]'])
    data = reference_run(sc)
    metrics = compute_metrics(data)
    ref = simulate(sc)
    assert np.allclose(metrics.mse, ref.mse, rtol=1e-12, atol=0.0)
    assert [s.t for s in metrics.switches] == [0.5]
    rises = np.nonzero(np.diff(metrics.H) > 0)[0]
    assert 9 in rises and 9 not in h_increases(metrics)   # the switch raised H, not the law
    facts = summary(data, metrics)
    assert [p['start_s'] for p in facts['density_phases']] == [0.0, 0.5]
    assert facts['density_switches'][0]['means'] == [[1 / 3, 1 / 3], [5 / 3, 5 / 3]]
