"""Velocity-commanded robots without ROS: the plant's velocity response, the agent core's
velocity command, the reference engine and the scenario's checks.
"""

import math

import numpy as np
import pytest
import yaml

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.config import agent_config
from coverage_agents.core.dynamics import DriveModel
from coverage_agents.core.state import RobotState
from coverage_sim.world.plant import Plant
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import ScenarioError, load_scenario

MODEL = DriveModel(mass=1.0, inertia=0.5, wheel_radius=0.03, half_wheelbase=0.068)


def scenario_raw(name='s1_gaussian', **robot):
    raw = yaml.safe_load(open(f'config/scenarios/{name}.yaml'))
    raw['robot'].update(robot)
    return raw


def test_first_order_response_matches_the_closed_form():
    lag, v_c, dt = 0.1, 0.2, 0.05
    plant = Plant([MODEL], np.zeros((1, 5)), substeps=10)
    for k in range(1, 41):
        plant.follow(np.array([[v_c, 0.0]]), dt, lag)
        t = k * dt
        # RK4 with h = 5 ms on a 0.1 s lag: errors of a few 1e-9 m/s.
        assert plant.state[0, 3] == pytest.approx(v_c * (1 - math.exp(-t / lag)), abs=1e-8)
        assert plant.state[0, 0] == pytest.approx(
            v_c * (t - lag * (1 - math.exp(-t / lag))), abs=1e-8)
    assert plant.state[0, 1] == 0.0 and plant.state[0, 2] == 0.0


def test_ideal_response_moves_with_the_command_from_the_start_of_the_tick():
    plant = Plant([MODEL, MODEL], np.array([[0.0, 0.0, 0.0, 0.0, 0.0],
                                            [1.0, 1.0, 0.0, 0.3, 0.0]]), substeps=10)
    plant.follow(np.array([[0.1, 0.0], [0.5, 0.5]]), 0.05, 0.0,
                 active=np.array([True, False]))
    assert plant.state[0, 3] == 0.1 and plant.state[0, 0] == pytest.approx(0.005, abs=1e-15)
    # A robot not active (dropped, stopped) keeps its state, command or not.
    assert plant.state[1].tolist() == [1.0, 1.0, 0.0, 0.3, 0.0]


def test_the_mass_and_friction_do_not_enter_a_velocity_robot():
    heavy = DriveModel(mass=50.0, inertia=9.0, wheel_radius=0.03, half_wheelbase=0.068,
                       friction_v=3.0, friction_w=1.0)
    a = Plant([MODEL], np.zeros((1, 5)))
    b = Plant([heavy], np.zeros((1, 5)))
    for _ in range(10):
        a.follow(np.array([[0.1, 0.4]]), 0.05, 0.2)
        b.follow(np.array([[0.1, 0.4]]), 0.05, 0.2)
    assert np.array_equal(a.state, b.state)


def test_the_agent_core_commands_bounded_velocities_and_no_torque():
    cfg = agent_config({'command_interface': 'velocity', 'v_max': 0.2, 'w_max': 1.5})
    core = AgentCore(cfg)
    own = RobotState(0, 0.3, 0.3, 0.0, 0.0, 0.0, 0.08, 0.0)
    res = core.step(own, [RobotState(1, 1.5, 1.5, 0.0, 0.0, 0.0, 0.08, 0.0)])
    assert res.tau_right == 0.0 and res.tau_left == 0.0
    assert res.command.v == pytest.approx(0.2)          # far from its centroid: at the limit
    assert abs(res.command.w) <= 1.5
    brake = core.brake(RobotState(0, 0.3, 0.3, 0.0, 3.0, 2.0, 0.08, 0.0), 'test')
    assert (brake.command.v, brake.command.w, brake.tau_right, brake.tau_left) == (0, 0, 0, 0)
    # Torque robots still get the computed torque.
    torque = AgentCore(agent_config({'v_max': 0.2})).step(own, [])
    assert torque.tau_right != 0.0


def test_an_ideal_velocity_team_is_the_kinematic_reference():
    raw = scenario_raw(command_interface='velocity')
    raw['robots']['count'] = 6
    velocity = simulate(load_scenario(raw), ticks=60, metrics_every=20)
    raw = scenario_raw()
    raw['robots']['count'] = 6
    kinematic = simulate(load_scenario(raw), ticks=60, metrics_every=20, kinematic=True)
    assert np.array_equal(velocity.states, kinematic.states)
    assert np.all(velocity.torques == 0.0)
    assert np.array_equal(velocity.commands[1:, :, 0], velocity.states[2:, :, 3])


def test_a_lagging_velocity_team_converges_in_scenario_1():
    raw = scenario_raw(command_interface='velocity', velocity_time_constant=0.1,
                       max_speed=0.5, max_yaw_rate=4.0)
    sc = load_scenario(raw)
    assert sc.agent_parameters['v_max'] == 0.5 and sc.agent_parameters['w_max'] == 4.0
    res = simulate(sc, metrics_every=20)
    assert res.mse[-1] < 1e-5 and res.mse[0] > 1e-2
    assert np.abs(res.commands[:, :, 0]).max() <= 0.5
    assert np.abs(res.commands[:, :, 1]).max() <= 4.0


@pytest.mark.parametrize('robot, field', [
    ({'command_interface': ['torque', 'velocity']}, 'robot.command_interface'),
    ({'command_interface': 'effort'}, 'robot.command_interface'),
    ({'command_interface': 'velocity', 'velocity_time_constant': -0.1},
     'robot.velocity_time_constant'),
    ({'velocity_time_constant': 0.1}, 'robot.velocity_time_constant'),
    ({'command_interface': 'velocity', 'max_speed': math.nan}, 'robot.max_speed'),
])
def test_bad_interfaces_name_the_field(robot, field):
    with pytest.raises(ScenarioError, match=field.replace('.', r'\.')):
        load_scenario(scenario_raw(**robot))


def test_a_controller_limit_beyond_the_robots_is_an_error():
    raw = scenario_raw('s3_bimodal', command_interface='velocity', max_speed=0.1)
    with pytest.raises(ScenarioError, match=r'controller\.v_max = 0\.2 exceeds robot\.max_speed'):
        load_scenario(raw)
    raw = scenario_raw()
    raw['controller']['command_interface'] = 'velocity'
    with pytest.raises(ScenarioError, match=r'controller\.command_interface'):
        load_scenario(raw)
