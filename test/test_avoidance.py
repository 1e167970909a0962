"""The potential mode in a sampled loop, the edges as obstacles, the heading and velocity
reference corrections, the avoidance modes' configuration and the motion metrics (no ROS).
"""

import math

import numpy as np
import pytest

from coverage_agents.core.config import agent_config, avoidance_mode
from coverage_agents.core.control import (
    computed_torque,
    half_turn,
    holds,
    implicit_repulsion,
    implicit_speed,
    kinematic_law,
    repulsion,
    repulsion_gradient,
    velocity_reference,
    wall_repulsion,
)
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.geometry import ConvexDomain
from coverage_sim.world.metrics import motion_quality
from coverage_sim.world.plant import Plant
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import ScenarioError, load_scenario

R, RR, GMAX = 0.13, 0.338, 1e6
SQUARE = ConvexDomain.rectangle(2.0, 2.0)


def test_the_hessian_of_V_a_matches_a_finite_difference_of_its_gradient():
    others = [(0.30, 0.05), (-0.1, 0.28)]
    p, eps = (0.0, 0.0), 1e-7
    rep = repulsion(p, others, R, RR, GMAX)
    gxp = repulsion((eps, 0.0), others, R, RR, GMAX)
    gxm = repulsion((-eps, 0.0), others, R, RR, GMAX)
    gyp = repulsion((0.0, eps), others, R, RR, GMAX)
    gym = repulsion((0.0, -eps), others, R, RR, GMAX)
    assert rep.count == 2
    assert rep.hxx == pytest.approx((gxp.gx - gxm.gx) / (2 * eps), rel=1e-5)
    assert rep.hxy == pytest.approx((gyp.gx - gym.gx) / (2 * eps), rel=1e-5)
    assert rep.hxy == pytest.approx((gxp.gy - gxm.gy) / (2 * eps), rel=1e-5)
    assert rep.hyy == pytest.approx((gyp.gy - gym.gy) / (2 * eps), rel=1e-5)


def test_an_edge_repels_like_the_mirror_image_of_the_robot():
    # centre 0.15 m from the left edge: the mirror image is 0.30 m away, inside the band
    wall = wall_repulsion((0.15, 1.0), SQUARE, R, RR, GMAX)
    mirror = repulsion((0.15, 1.0), [(-0.15, 1.0)], R, RR, GMAX)
    assert wall.gx == pytest.approx(mirror.gx) and wall.gx < 0   # descending it: inward
    assert wall.gy == pytest.approx(0.0, abs=1e-12) and wall.count == 1
    assert wall_repulsion((RR / 2 + 1e-6, 1.0), SQUARE, R, RR, GMAX).count == 0
    outside = wall_repulsion((-0.05, 1.0), SQUARE, R, RR, GMAX)
    assert outside.gx == -GMAX and math.isinf(outside.value)


def test_the_sums_of_V_a_are_the_pair_terms_added_in_order_bit_for_bit():
    # repulsion and wall_repulsion add floats as Repulsion() + pair(...) + ... does (the
    # definition: a term within R_r, none beyond); the lockstep runs' bit-identity with the
    # reference rests on the order.
    from coverage_agents.core.control import Repulsion, _term
    from coverage_agents.core.geometry import separation_direction

    def pair(d2, ux, uy, radius, repulsion_radius, gradient_max):
        if d2 >= repulsion_radius * repulsion_radius:
            return Repulsion()
        gx, gy, hxx, hxy, hyy, value = _term(d2, ux, uy, radius, repulsion_radius,
                                             gradient_max)
        return Repulsion(gx, gy, hxx, hxy, hyy, 1, value)

    rng = np.random.default_rng(7)
    for trial in range(300):
        p = tuple(float(c) for c in rng.uniform(-0.1, 2.1, 2))
        others = [(p[0] + float(a), p[1] + float(b))
                  for a, b in rng.normal(0.0, 0.2, (rng.integers(0, 6), 2))]
        if trial % 10 == 0:
            others.append(p)                                 # the very same point
        if trial % 7 == 0 and others:
            others.append((p[0] + 2 * R, p[1]))              # in contact
        ids = list(range(1, len(others) + 1))
        want = Repulsion()
        for k, q in enumerate(others):
            dx, dy = p[0] - q[0], p[1] - q[1]
            d = math.sqrt(dx * dx + dy * dy)
            u = (dx / d, dy / d) if d > 0 else separation_direction(0, ids[k])
            want = want + pair(dx * dx + dy * dy, *u, R, RR, GMAX)
        assert repulsion(p, others, R, RR, GMAX) == want
        walls = Repulsion()
        for e, nx, ny in SQUARE.edge_distances(p):
            walls = walls + pair(4.0 * e * e if e > 0.0 else 0.0, nx, ny, R, RR, GMAX)
        assert wall_repulsion(p, SQUARE, R, RR, GMAX) == walls


@pytest.mark.parametrize('position', [(1.0, 1.0), (1.05, 1.1), (0.17, 1.0)])
def test_the_implicit_term_solves_its_step_and_tends_to_the_explicit_gradient(position):
    target, others = (0.9, 1.2), [(1.0 + 0.30, 1.0), (1.0, 1.0 - 0.31)]
    k_v, dt = 3.0, 0.05
    gx, gy, count = implicit_repulsion(position, target, others, SQUARE, R, RR, GMAX, k_v, dt)
    delta = np.array([-(gx + position[0] - target[0]), -(gy + position[1] - target[1])])
    delta *= k_v * dt
    # stationarity of the step: delta / (k_v dt) + (p - C) + grad V_a(shifted) = 0
    shifted = repulsion(position + 2 * delta, others, R, RR, GMAX)
    shifted = shifted + wall_repulsion(position + delta, SQUARE, R, RR, GMAX)
    residual = delta / (k_v * dt) + np.subtract(position, target) + (shifted.gx, shifted.gy)
    assert np.hypot(*residual) < 1e-6 * max(1.0, math.hypot(shifted.gx, shifted.gy))
    assert math.isfinite(shifted.value)   # the step never lands in contact
    explicit = repulsion(position, others, R, RR, GMAX) + wall_repulsion(position, SQUARE, R,
                                                                        RR, GMAX)
    if explicit.count:
        tiny = implicit_repulsion(position, target, others, SQUARE, R, RR, GMAX, k_v, 1e-12)
        assert tiny[0] == pytest.approx(explicit.gx, rel=1e-4, abs=1e-9)
        assert tiny[1] == pytest.approx(explicit.gy, rel=1e-4, abs=1e-9)
        # in the stiff band the implicit term is far smaller than the explicit one
        assert math.hypot(gx, gy) < math.hypot(explicit.gx, explicit.gy)


def test_the_implicit_term_looks_at_far_edges_only_when_its_step_may_reach_them(monkeypatch):
    # implicit_repulsion leaves out the edges no step shorter than its reach can touch; with
    # the reach infinite (every edge at every step, as the definition has it) or zero (the
    # fewest edges, the most steps beyond the reach) every term is the same to the bit.
    from coverage_agents.core import control

    rng = np.random.default_rng(11)
    cases = []
    for _ in range(300):
        p = tuple(float(c) for c in rng.uniform(0.05, 1.95, 2))
        target = tuple(float(c) for c in rng.uniform(0.0, 2.0, 2))
        others = [(p[0] + float(a), p[1] + float(b))
                  for a, b in rng.normal(0.0, 0.25, (rng.integers(0, 4), 2))]
        heading = float(rng.uniform(-math.pi, math.pi)) if rng.random() < 0.5 else None
        cases.append((p, target, others, heading))

    def terms():
        return [implicit_repulsion(p, target, others, SQUARE, R, RR, GMAX, 3.0, 0.05,
                                   heading=heading) for p, target, others, heading in cases]

    reached = terms()
    assert sum(1 for t in reached if t[2]) > 50   # many of the steps meet a term
    for reach_step in (math.inf, 0.0):
        monkeypatch.setattr(control, 'REACH_STEP', reach_step)
        assert terms() == reached


def test_nothing_in_reach_gives_no_implicit_term():
    assert implicit_repulsion((1.0, 1.0), (1.1, 1.0), [], SQUARE, R, RR, GMAX, 3.0,
                              0.05) == (0.0, 0.0, 0)


def test_a_reversing_heading_backs_up_instead_of_turning_round():
    behind = kinematic_law(0.0, 0.0, math.pi, (1.0, 0.0), 3.0, 6.0, reversing=True)
    assert behind.v == pytest.approx(-3.0) and behind.w == pytest.approx(0.0, abs=1e-12)
    as_printed = kinematic_law(0.0, 0.0, math.pi - 0.1, (1.0, 0.0), 3.0, 6.0)
    assert abs(as_printed.w) > 18    # the paper's w_d turns the robot round
    assert half_turn(math.pi - 0.1) == pytest.approx(-0.1)
    assert half_turn(-math.pi / 2) == pytest.approx(math.pi / 2)


def test_near_the_goal_the_heading_rate_is_scaled_down():
    near = kinematic_law(0.0, 0.0, math.pi / 2, (0.004, 0.0), 3.0, 6.0, reversing=True,
                         heading_radius=0.05)
    far = kinematic_law(0.0, 0.0, math.pi / 2, (0.4, 0.0), 3.0, 6.0, reversing=True,
                        heading_radius=0.05)
    assert abs(near.w) == pytest.approx(abs(far.w) * 0.004 / 0.05)
    assert near.v == pytest.approx(3.0 * 0.004 * math.cos(near.e_theta))


def test_holding_within_the_goal_tolerance_has_hysteresis():
    assert not holds(0.004, False, 0.0)
    assert holds(0.004, False, 0.005) and not holds(0.006, False, 0.005)
    assert holds(0.009, True, 0.005) and not holds(0.011, True, 0.005)


@pytest.mark.parametrize('ramp', [True, False])
def test_a_jump_of_the_command_overshoots_only_with_the_backward_difference(ramp):
    model = DriveModel(mass=1.0, inertia=0.5, wheel_radius=0.03, half_wheelbase=0.11)
    plant = Plant([model], np.zeros((1, 5)), substeps=10)
    dt, previous, speeds = 0.05, None, []
    commands = [0.2] * 10 + [-0.2] * 10     # a command that flips, as a saturated law does
    for v_d in commands:
        v, w = plant.state[0, 3], plant.state[0, 4]
        ref_v, ref_w, dv, dw = velocity_reference(previous, (v_d, 0.0), (v, w), dt, ramp)
        previous = (v_d, 0.0)
        plant.step(np.array([computed_torque(model, v, w, ref_v, ref_w, dv, dw, 10.0)]), dt)
        speeds.append(plant.state[0, 3])
    if ramp:   # a matched plant follows the command one tick late, never beyond it (the
        # first step has no feed-forward: its error 0.1 halves every tick, K dt = 0.5)
        errors = np.abs(np.subtract(speeds, commands))
        assert max(abs(s) for s in speeds) <= 0.2 * 1.001
        assert np.allclose(errors, 0.1 * 0.5 ** np.arange(len(commands)), rtol=1e-6,
                           atol=1e-9)
    else:
        assert max(abs(s) for s in speeds) > 0.35


def test_avoidance_modes_are_named_and_bad_ones_rejected():
    assert avoidance_mode(False) == 'none' and avoidance_mode(True) == 'potential'
    assert agent_config({'avoidance': 'barrier'}).avoidance == 'barrier'
    with pytest.raises(ValueError, match='avoidance'):
        agent_config({'avoidance': 'yes'})
    with pytest.raises(ValueError, match='avoidance_step'):
        agent_config({'avoidance_step': 'backward'})
    assert load_scenario('config/scenarios/s3_gaussian.yaml').agent_parameters[
        'avoidance'] == 'potential'
    with pytest.raises(ScenarioError, match='controller.avoidance'):
        load_scenario('config/scenarios/s3_gaussian.yaml', ['controller.avoidance=maybe'])


def test_motion_quality_counts_sign_changes_paths_and_ignores_rest():
    t = np.arange(11) * 0.5
    states = np.zeros((11, 2, 5))
    states[:, 0, 3] = [0.1, -0.1] * 5 + [0.1]          # robot 0 flips every tick
    states[:, 0, 0] = np.arange(11) * 0.01               # and drives 1 cm per tick
    states[:, 1, 3] = [1e-9, -1e-9] * 5 + [1e-9]         # robot 1 at rest: round-off only
    m = motion_quality(t, states)
    assert m.sign_change_fraction[0] == 1.0 and m.sign_change_fraction[1] == 0.0
    assert m.path_m[0] == pytest.approx(0.05) and m.path_m[1] == 0.0
    assert m.path_last_5s_m[0] == pytest.approx(0.10)
    assert m.mean_abs_v[0] == pytest.approx(0.1) and m.max_abs_v == pytest.approx(0.1)
    assert m.summary()['v_sign_change_fraction_last_half'] == 0.5


def _crowd(avoidance, step='implicit'):
    """Six robots of r = 0.13 crowding one Gaussian in a 1.2 m square: pairs press together
    and against the edges.
    """
    raw = {'duration': 12.0, 'control_rate': 20.0, 'seed': 4,
           'domain': {'vertices': [[0, 0], [1.2, 0], [1.2, 1.2], [0, 1.2]]},
           'density': {'type': 'gaussian_mixture',
                       'components': [{'mean': [0.6, 0.6], 'sigma': 0.15}]},
           'robots': {'count': 6}, 'robot': {'radius': R},
           'controller': {'avoidance': avoidance, 'avoidance_step': step,
                          'repulsion_radius': RR, 'detection_radius': 0.39, 'v_max': 0.2,
                          'goal_tolerance': 0.005}}
    sc = load_scenario(raw)
    return sc, simulate(sc, metrics_every=40)


def test_the_explicit_potential_chatters_where_the_implicit_one_settles():
    sc, explicit = _crowd('potential', 'explicit')
    m = motion_quality(explicit.t, explicit.states)
    assert m.sign_change_fraction.mean() > 0.1
    for mode in ('potential', 'barrier'):
        sc, res = _crowd(mode)
        m = motion_quality(res.t, res.states)
        assert res.collisions == 0 and res.boundary_exits == 0, mode
        assert m.mean_abs_w.mean() <= 0.1 and m.path_last_5s_m.max() <= 0.01, mode
        assert m.max_abs_v <= 0.2 * 1.05, mode
        edge = min(sc.domain.boundary_distance(p) for s in res.states for p in s[:, :2])
        assert edge > sc.radius, mode   # the body stays in the arena


def test_the_implicit_speed_stops_a_robot_heading_into_a_neighbour_short_of_contact():
    # heading +x at a neighbour 0.28 m ahead, the goal 0.5 m beyond it
    p, q, goal = (1.0, 1.0), (1.28, 1.0), (1.5, 1.0)
    k_v, dt = 3.0, 0.05
    v = implicit_speed(p, 0.0, goal, [q], None, R, RR, GMAX, k_v, dt)
    explicit = kinematic_law(*p, 0.0, goal, k_v, 6.0,
                             repulsion_gradient(p, [q], R, RR, GMAX)[:2]).v
    assert explicit < -1.0          # the explicit law, hugely repelled
    assert v < 0.0                  # the implicit step backs off, to where the pair balances:
    assert 2 * R < q[0] - (p[0] + 2 * v * dt) < RR   # in the band (its share: half the gap)
    assert abs(v) < abs(explicit) / 100
    far = implicit_speed(p, 0.0, goal, [q], None, R, RR, GMAX, k_v, 1e-12)
    assert far == pytest.approx(explicit, rel=1e-4)


def test_each_configured_mode_is_one_avoidance_stage_chosen_once():
    from coverage_agents.core.agent_core import AgentCore
    from coverage_agents.core.avoidance import MODES, Avoidance, Barrier, Potential
    from coverage_agents.core.config import AVOIDANCE_MODES
    assert tuple(MODES) == AVOIDANCE_MODES
    for value, kind in ((False, Avoidance), (True, Potential), ('barrier', Barrier)):
        core = AgentCore(agent_config({'avoidance': value, 'radius': 0.13,
                                       'repulsion_radius': 0.338, 'detection_radius': 0.39}))
        assert type(core.avoidance) is kind and core.avoidance.name == core.config.avoidance
    # The stages of 'none' leave the law alone; the barrier's filter stops a robot that heads
    # into a neighbour inside the margin, and its steering keeps the goal off that neighbour.
    none = AgentCore(agent_config({})).avoidance
    steer = none.steer((0.5, 0.5), 0.0, 0, (1.0, 0.5), [(0.6, 0.5)], [1])
    assert steer.goal == (1.0, 0.5) and steer.gradient == (0.0, 0.0) and steer.speed is None
    assert none.filter((0.5, 0.5), 0.0, 0.2, [(0.6, 0.5)], steer) == (0.2, 0)
    barrier = AgentCore(agent_config({'avoidance': 'barrier', 'radius': 0.13,
                                      'repulsion_radius': 0.338,
                                      'detection_radius': 0.39})).avoidance
    steer = barrier.steer((0.5, 0.5), 0.0, 0, (1.0, 0.5), [(0.75, 0.5)], [1])
    assert steer.goal != (1.0, 0.5)
    v, active = barrier.filter((0.5, 0.5), 0.0, 0.2, [(0.75, 0.5)], steer)
    assert v <= 0.0 and active == 1


def test_a_step_whose_inputs_are_the_last_ones_reuses_their_steering():
    from coverage_agents.core.agent_core import AgentCore
    core = AgentCore(agent_config({'avoidance': True, 'radius': 0.13,
                                   'repulsion_radius': 0.338, 'detection_radius': 0.39}))
    stage = core.avoidance
    args = ((0.5, 0.5), 0.3, 0, (0.8, 0.5), [(0.75, 0.52)], [1])
    first = stage.steer(*args)
    assert stage.steer(*args) is first                      # a settled robot's next step
    moved = stage.steer((0.5, 0.5), 0.3, 0, (0.8, 0.5), [(0.75, 0.521)], [1])
    assert moved is not first and moved != first            # a neighbour moved: computed
    assert stage.steer(*args) == first                      # and again the same values


@pytest.mark.parametrize('mode', [True, 'barrier'])
def test_the_steering_memo_keys_on_the_uncertainty_of_the_positions(mode):
    # With noisy sensors the margins grow with the spread of the estimated positions: the
    # same poses with another spread are another step, never the last one's steering.
    from coverage_agents.core.agent_core import AgentCore

    def stage():
        return AgentCore(agent_config({'avoidance': mode, 'radius': 0.13,
                                       'repulsion_radius': 0.338,
                                       'detection_radius': 0.39})).avoidance
    memo = stage()
    args = ((0.5, 0.5), 0.3, 0, (1.0, 0.52), [(0.8, 0.52)], [1])
    exact = memo.steer(*args)
    for spread in (0.01, 0.02, 0.0):
        fresh = stage().steer(*args, spread=spread)   # no memo: computed
        assert memo.steer(*args, spread=spread) == fresh
    assert stage().steer(*args, spread=0.01) != exact   # the case tells spreads apart
    assert memo.steer(*args) is memo.steer(*args, spread=0.0)


def test_a_neighbours_broadcast_drift_widens_the_pairs_margin_in_both_modes():
    # With event-triggered broadcasts a team mate's predicted state may be as far as the
    # drift threshold from its own estimate: the pair keeps that much more, an edge does not.
    from coverage_agents.core.agent_core import AgentCore
    from coverage_agents.core.avoidance import margins

    def stage(mode, drift):
        return AgentCore(agent_config({
            'avoidance': mode, 'radius': 0.13, 'repulsion_radius': 0.338,
            'detection_radius': 0.39, 'broadcast_drift': [drift, 0.02, 0.01, 0.05],
            'broadcast_heartbeat': 0.25})).avoidance

    every_tick = stage('barrier', 0.0).config
    assert margins(every_tick, 0.0) == (0.0, 0.0)
    drifting = stage('barrier', 0.02).config
    assert margins(drifting, 0.0) == (0.02, 0.0)
    z = drifting.safety_sigmas
    assert margins(drifting, 0.003) == pytest.approx((z * math.sqrt(2) * 0.003 + 0.02, z * 0.003))
    # 1 cm beyond the barrier's contact distance, heading at the neighbour: free to go on
    # when its states come every tick, stopped when they may be 2 cm off
    gap = 2 * 0.13 + drifting.barrier_margin + 0.01
    args = ((0.5, 0.5), 0.0, 0.2, [(0.5 + gap, 0.5)])
    for drift, moving in ((0.0, True), (0.02, False)):
        barrier = stage('barrier', drift)
        steer = barrier.steer((0.5, 0.5), 0.0, 0, (1.5, 0.5), args[3], [1])
        v, _ = barrier.filter(*args, steer)
        assert (v > 0.0) == moving, (drift, v)
    # the potential repels from farther off
    near = ((0.5, 0.5), 0.0, 0, (1.5, 0.5), [(0.5 + 0.3, 0.5)], [1])
    assert stage(True, 0.02).steer(*near).gradient != stage(True, 0.0).steer(*near).gradient


def test_the_potential_gives_no_speed_toward_a_neighbour_it_finds_in_contact():
    # Within the grown contact distance V_a is infinite and its term saturated, so the law's
    # speed saturates whatever the heading: the filter lets a robot leave, not come closer,
    # at the heading of the tick's start or of its end (a robot reversing while it turns).
    from coverage_agents.core.agent_core import AgentCore
    from coverage_agents.core.avoidance import Steering, grown_radius, margins

    stage = AgentCore(agent_config({'avoidance': True, 'radius': 0.13,
                                    'repulsion_radius': 0.338, 'detection_radius': 0.39,
                                    'safety_sigmas': 3.0})).avoidance
    config, steer = stage.config, Steering(goal=(1.0, 1.0), active=1)
    me, near, far = (1.0, 1.0), [(1.262, 1.0)], [(1.40, 1.0)]   # 2 mm and 14 cm apart
    assert 2.0 * grown_radius(config, margins(config, 0.01)[0]) > 0.262 > 0.26

    def speed(others, theta, v, w=0.0, spread=0.01):
        return stage.filter(me, theta, v, others, steer, spread=spread, w_desired=w)[0]

    assert speed(near, 0.0, 0.2) == 0.0                  # forward, into it
    assert speed(near, 0.0, -0.2) == -0.2                # backing out
    assert speed(near, math.pi / 2 + 0.05, 0.2) == 0.2   # past it, a little away
    # backing away at the start of the tick, into it at its end (turning 0.4 rad)
    assert speed(near, math.pi / 2 - 0.1, -0.2) == -0.2
    assert speed(near, math.pi / 2 - 0.1, -0.2, w=8.0) == 0.0
    assert speed(far, 0.0, 0.2) == 0.2                   # beyond the grown contact
    assert speed(near, 0.0, 0.2, spread=0.0) == 0.2      # exact poses: 2 mm is no contact
    # the other modes pass the law's speed on (none) or filter it their way (barrier)
    assert AgentCore(agent_config({'radius': 0.13})).avoidance.filter(
        me, 0.0, 0.2, near, steer, spread=0.01, w_desired=8.0)[0] == 0.2
