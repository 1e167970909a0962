"""Closed-loop properties of the paper's controllers on the reference simulation (no ROS)."""

import math

import numpy as np
import pytest

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.config import agent_config
from coverage_agents.core.control import computed_torque, kinematic_law, repulsion_gradient
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.state import RobotState
from coverage_sim.world.metrics import converged_time, coverage_frame, motion_quality
from coverage_sim.world.plant import Plant, pairwise_min_distance
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario


@pytest.mark.parametrize('name', ['s1_gaussian', 's1_bimodal'])
def test_kinematic_law_decreases_H_and_converges(name):
    sc = load_scenario(f'config/scenarios/{name}.yaml')
    res = simulate(sc, kinematic=True)
    # Theorem 1: H is non-increasing along the trajectory (up to integration round-off).
    assert np.all(np.diff(res.H) <= 1e-12 * res.H[0]), np.diff(res.H).max()
    assert res.mse[-1] < 1e-6
    assert res.mse[0] > 1e-3


@pytest.mark.parametrize('name', ['s1_gaussian', 's1_bimodal'])
def test_dynamic_loop_converges_theorem_3(name):
    sc = load_scenario(f'config/scenarios/{name}.yaml')
    res = simulate(sc, metrics_every=20)
    assert res.mse[-1] < 1e-6
    assert res.H[-1] < 0.5 * res.H[0]


def test_the_printed_sign_of_18_would_drive_the_robot_away():
    cmd = kinematic_law(0.0, 0.0, 0.0, (1.0, 0.0), k_v=3.0, k_w=6.0)
    assert cmd.v == pytest.approx(3.0)   # heading at the centroid: forward, toward it
    behind = kinematic_law(0.0, 0.0, math.pi, (1.0, 0.0), k_v=3.0, k_w=6.0)
    assert behind.v == pytest.approx(-3.0)  # bidirectional: backs toward it
    assert behind.e_theta == pytest.approx(math.pi)


@pytest.mark.parametrize('dt, friction, tol', [(0.05, 0.0, 1e-9), (0.01, 0.0, 1e-9),
                                               (0.001, 0.0, 1e-9), (0.05, 0.3, 0.01)])
def test_velocity_error_decays_at_rate_K_on_a_matched_plant(dt, friction, tol):
    # With friction, the model compensates F(v(t_k)) held over the tick while the plant's
    # friction acts on v(t): the ratio is off by O(c dt / m), hence the looser tolerance.
    model = DriveModel(mass=1.0, inertia=0.5, wheel_radius=0.03, half_wheelbase=0.068,
                       friction_v=friction, friction_w=friction / 3)
    plant = Plant([model], np.array([[0.0, 0.0, 0.0, 0.0, 0.0]]), substeps=20)
    gain, v_d, w_d = 10.0, 0.4, -1.0
    errors = []
    for _ in range(int(round(0.3 / dt))):
        v, w = plant.state[0, 3], plant.state[0, 4]
        errors.append(np.array([v_d - v, w_d - w]))
        # dv_d/dt = 0 here; friction is in the model, so it is compensated exactly.
        tau = computed_torque(model, v, w, v_d, w_d, 0.0, 0.0, gain)
        plant.step(np.array([tau]), dt)
    errors = np.array(errors)
    # Sampled loop: e(k+1) = (1 - K dt) e(k), i.e. exp(-K t) as dt -> 0 ((44)).
    ratio = errors[1:] / errors[:-1]
    assert np.allclose(ratio, 1.0 - gain * dt, atol=tol)
    t = len(errors) * dt
    if dt <= 0.001:
        assert errors[-1, 0] / errors[0, 0] == pytest.approx(math.exp(-gain * (t - dt)),
                                                           rel=0.02)


@pytest.mark.parametrize('name', ['s3_gaussian', 's3_bimodal', 's3_gaussian_barrier',
                                  's3_bimodal_barrier'])
def test_avoidance_keeps_robots_apart_inside_and_the_error_bounded_and_settles(name):
    sc = load_scenario(f'config/scenarios/{name}.yaml')
    res = simulate(sc, metrics_every=20)
    cfg = sc.agent(0)
    dmin = min(pairwise_min_distance(s[:, :2]) for s in res.states)
    assert dmin > 2 * sc.radius
    assert res.collisions == 0 and res.boundary_exits == 0
    edge = min(sc.domain.boundary_distance(p) for s in res.states for p in s[:, :2])
    assert edge > sc.radius     # the bodies stay in the arena
    delta = sc.radius + cfg.repulsion_radius / 2   # Remark 2
    assert res.max_error_final < delta
    assert res.mse[-1] > 1e-4   # the trade-off: a non-zero residual error
    motion = motion_quality(res.t, res.states)   # settled, within the speed bound
    assert motion.mean_abs_w.max() <= 0.1 and motion.path_last_5s_m.max() <= 0.01
    assert motion.max_abs_v <= 1.05 * cfg.v_max


@pytest.mark.parametrize('name', ['s1_gaussian', 's1_bimodal'])
def test_near_the_centroid_the_heading_does_not_spin(name):
    # The paper's heading law spun robots at 10-20 rad/s as rho -> 0 (the direction to a
    # centroid millimetres away turns over); now |w| <= 3 rad/s within 1 cm of the centroid.
    sc = load_scenario(f'config/scenarios/{name}.yaml', ['duration=6'])
    res = simulate(sc, metrics_every=5)
    errors = np.array([np.hypot(*(s[:, :2] - coverage_frame(s[:, :2], sc.domain,
                                                             sc.density).centroids).T)
                       for s in res.states[::2]])
    w = np.abs(res.states[::2, :, 4])
    assert (errors < 0.01).sum() > 100
    assert w[errors < 0.01].max() <= 3.0
    assert converged_time(res.t, res.mse) <= 4.0


def test_repulsion_is_saturated_in_contact_never_zero_or_nan():
    r, rr = 0.13, 0.338
    for d in (0.0, 0.1, 0.26, 0.26 + 1e-12, 0.27, 0.3):
        gx, gy, count = repulsion_gradient((0.0, 0.0), [(d, 0.0)], r, rr, 100.0, 0, [1])
        assert math.isfinite(gx) and math.isfinite(gy)
        assert math.hypot(gx, gy) > 0 and count == 1
        assert math.hypot(gx, gy) <= 100.0 + 1e-9
        if d > 0:
            assert gx > 0   # dV/dx points toward the other robot: descending it moves away
    assert repulsion_gradient((0.0, 0.0), [(0.34, 0.0)], r, rr, 100.0)[:2] == (0.0, 0.0)


def test_gradient_formula_matches_a_finite_difference_of_V_a():
    r, rr = 0.13, 0.338

    def va(x):
        d2 = x * x
        return min(0.0, (d2 - rr * rr) / (d2 - 4 * r * r)) ** 2

    x, eps = 0.30, 1e-7
    fd = (va(x + eps) - va(x - eps)) / (2 * eps)
    # robot i at (x, 0), j at the origin: dV/dx_i
    g = repulsion_gradient((x, 0.0), [(0.0, 0.0)], r, rr, 1e9)[0]
    assert g == pytest.approx(fd, rel=1e-6)


def test_an_empty_cell_steers_back_into_the_domain():
    core = AgentCore(agent_config({'robot_id': 0}))
    res = core.step(RobotState(0, 3.5, 1.0, math.pi), [RobotState(1, 1.0, 1.0, 0.0)])
    assert res.cell.polygon == ()
    assert res.target == (2.0, 1.0)
    assert res.command.v > 0   # heading -x, toward the domain


@pytest.mark.parametrize('params, name', [
    ({'k_v': -1.0}, 'k_v'), ({'k_w': 0.0}, 'k_w'), ({'k_torque': float('nan')}, 'k_torque'),
    ({'radius': 0.1, 'repulsion_radius': 0.2}, 'repulsion_radius'),
    ({'radius': 0.1, 'repulsion_radius': 0.3, 'detection_radius': 0.25}, 'detection_radius'),
    ({'density_weights': [], 'density_means': [], 'density_sigmas': []}, 'density'),
    ({'density_sigmas': [-0.2]}, 'density.components[0].sigma'),
    ({'mass': float('inf')}, 'mass'), ({'integration_method': 'monte_carlo'},
                                       'integration_method'),
    ({'domain_vertices': [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]}, 'domain_vertices'),
    ({'robot_id': -1}, 'robot_id'), ({'gains': 1.0}, 'gains'),
])
def test_bad_agent_parameters_name_the_parameter(params, name):
    with pytest.raises(ValueError) as info:
        agent_config(params)
    assert name in str(info.value)


@pytest.mark.parametrize('name', ['s3_gaussian', 's3_gaussian_barrier'])
def test_a_robot_gone_silent_on_the_way_to_a_centroid_is_driven_around_not_into(name):
    # Robot 1 is heard once, standing on the centroid robot 0 will have once robot 1 no longer
    # counts (its state stale: the whole domain is robot 0's cell), and never again, as a
    # robot whose agent died stands. Its body is still there: robot 0 must not drive into it.
    sc = load_scenario(f'config/scenarios/{name}.yaml')
    core = AgentCore(sc.agent(0))
    r = sc.radius
    start = RobotState(0, 0.3, 0.3, 0.0, radius=r)
    goal = core.step(start, [], 0.0, sc.period).target   # its centroid alone
    silent = RobotState(1, goal[0], goal[1], 0.0, radius=r, stamp=0.0)
    plant = Plant([sc.plant], np.array([[0.3, 0.3, 0.0, 0.0, 0.0]]), sc.substeps)
    closest = math.inf
    for k in range(int(10.0 / sc.period)):
        x, y, theta, v, w = plant.state[0]
        t = k * sc.period
        res = core.step(RobotState(0, x, y, theta, v, w, r, t), [silent], t, sc.period)
        plant.step(np.array([[res.tau_right, res.tau_left]]), sc.period)
        closest = min(closest, math.dist(plant.state[0, :2], goal))
    assert 2 * r < closest < 0.5 * math.dist((0.3, 0.3), goal)   # it came, and stopped
    assert res.neighbour_count == 1 and res.cell.neighbours_used == 0   # avoided, no generator
