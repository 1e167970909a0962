"""Bounded inputs: no finite value makes the core raise; absurd states never reach a cell."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.config import agent_config
from coverage_agents.core.state import RobotState
from coverage_agents.core.validation import StateBounds, state_problem

CONFIG = agent_config({'robot_id': 0, 'radius': 0.13, 'avoidance': True, 'v_max': 0.2})
BOUNDS = CONFIG.bounds
HUGE = [1e308, -1e308, 1e150, -1e150, 1e20, 5e-324, -0.0]


@pytest.mark.parametrize('field, value, phrase', [
    ('x', 1e308, 'position'), ('y', -1e150, 'position'), ('x', math.nan, 'non-finite x'),
    ('theta', 1e20, 'heading'), ('v', 1e3, 'speed'), ('w', -1e308, 'yaw rate'),
    ('radius', 1e150, 'radius'), ('radius', -0.1, 'radius'), ('w', math.inf, 'non-finite w'),
])
def test_each_absurd_field_is_named(field, value, phrase):
    state = {'x': 1.0, 'y': 1.0, 'theta': 0.0, 'v': 0.1, 'w': 0.5, 'radius': 0.13}
    state[field] = value
    problem = state_problem(BOUNDS, **state)
    assert problem is not None and phrase in problem


def test_a_plausible_state_passes_and_the_box_follows_the_domain():
    assert state_problem(BOUNDS, 1.0, 1.0, math.pi, 0.2, -3.0, 0.13) is None
    # a robot pushed a little outside the 2 m square is still a robot
    assert state_problem(BOUNDS, -0.5, 2.4, 0.0, 0.0, 0.0) is None
    bounds = StateBounds.for_domain(CONFIG.domain, 10.0, 100.0)
    assert bounds.x_min == pytest.approx(-math.hypot(2, 2))
    assert bounds.max_radius == pytest.approx(math.hypot(2, 2) / 2)


def test_absurd_neighbours_are_dropped_before_the_cell():
    core = AgentCore(CONFIG)
    own = RobotState(0, 0.5, 0.5, 0.0, radius=0.13)
    good = RobotState(1, 1.5, 0.5, 0.0, radius=0.13)
    reference = core.step(own, [good])
    for value in HUGE[:4]:
        core.reset()
        bad = RobotState(3, value, 1.0, 0.0, radius=0.13)
        res = core.step(own, [good, bad])
        assert res.neighbour_count == 1
        assert res.cell.polygon == reference.cell.polygon
        assert (res.tau_right, res.tau_left) == (reference.tau_right, reference.tau_left)


def test_an_impossible_own_state_brakes_and_says_why():
    core = AgentCore(CONFIG)
    res = core.step(RobotState(0, 1.0, 1.0, 0.0, v=0.1, w=150.0, radius=0.13), [])
    assert 'yaw rate' in res.braking
    assert (res.command.v, res.command.w) == (0.0, 0.0)
    # a runaway robot is braked from its measured velocities: the torque opposes the spin
    assert res.tau_right < 0.0 < res.tau_left
    blind = core.brake(RobotState(0, 1.0, 1.0, 0.0, v=math.nan, radius=0.13), 'test')
    assert blind.tau_right == blind.tau_left == 0.0   # nothing to brake against
    spinning = core.brake(RobotState(0, 1.0, 1.0, 0.0, v=0.1, w=20.0, radius=0.13), 'test')
    # the computed torque toward rest opposes the yaw rate: right wheel back, left forward
    assert spinning.tau_right < 0.0 < spinning.tau_left


finite = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(HUGE))


@settings(max_examples=300, deadline=None)
@given(own=st.tuples(finite, finite, finite, finite, finite),
       others=st.lists(st.tuples(finite, finite, finite, finite, finite, finite), max_size=4))
def test_the_core_never_raises_on_finite_input(own, others):
    core = AgentCore(CONFIG)
    x, y, theta, v, w = own
    me = RobotState(0, x, y, theta, v, w, radius=0.13, stamp=1.0)
    states = [RobotState(k + 1, *o, stamp=1.0) for k, o in enumerate(others)]
    for _ in range(2):   # the second step differences against the first
        res = core.step(me, states, dt=0.05)
        assert math.isfinite(res.tau_right) and math.isfinite(res.tau_left)
        assert math.isfinite(res.command.v) and math.isfinite(res.command.w)


def test_neighbour_states_are_predicted_to_the_step_time():
    moving = RobotState(1, 1.0, 1.0, 0.0, v=0.2, w=0.0, radius=0.13, stamp=0.0)
    ahead = moving.predicted(0.5)
    assert (ahead.x, ahead.y, ahead.stamp) == pytest.approx((1.1, 1.0, 0.5))
    turning = RobotState(1, 0.0, 0.0, 0.0, v=1.0, w=math.pi, radius=0.13, stamp=0.0)
    half_turn = turning.predicted(1.0)   # a half circle of radius 1/pi
    assert (half_turn.x, half_turn.y) == pytest.approx((0.0, 2.0 / math.pi), abs=1e-12)
    assert moving.predicted(0.0) is moving and moving.predicted(-1.0) is moving


def test_measured_interval_scales_the_finite_differences():
    def second_step_torque(dt):
        core = AgentCore(CONFIG)
        own = RobotState(0, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0)
        first = core.step(own, []).command
        # Where the first step's tracking leaves a robot at rest (K dt = 0.5 of the way to
        # the command): the ramp goes on from there (a robot elsewhere restarts it).
        share = min(1.0, CONFIG.k_torque * CONFIG.period)
        moved = RobotState(0, 0.5, 0.6, 0.3, share * first.v, share * first.w, radius=0.13,
                           stamp=dt)
        return core.step(moved, [], dt=dt)

    nominal, doubled = second_step_torque(0.05), second_step_torque(0.10)
    gap = second_step_torque(1.0)   # beyond MAX_GAP_PERIODS: no derivative across the gap
    start = AgentCore(CONFIG).step(RobotState(0, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0), [])
    share = min(1.0, CONFIG.k_torque * CONFIG.period)
    fresh = AgentCore(CONFIG).step(RobotState(0, 0.5, 0.6, 0.3, share * start.command.v,
                                              share * start.command.w, radius=0.13,
                                              stamp=1.0), [])
    assert nominal.tau_right != doubled.tau_right
    assert (gap.tau_right, gap.tau_left) == (fresh.tau_right, fresh.tau_left)


def test_a_robot_that_did_not_follow_the_ramp_restarts_it():
    """Its driver stopped it (v = w = 0) after a command toward +v: the next ramp starts
    afresh, as a first step does, instead of feeding forward from a velocity it is not at.
    """
    share = min(1.0, CONFIG.k_torque * CONFIG.period)
    core = AgentCore(CONFIG)
    first = core.step(RobotState(0, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0), []).command
    tracked = RobotState(0, 0.5, 0.6, 0.3, share * first.v, share * first.w, radius=0.13,
                         stamp=0.05)
    stopped = RobotState(0, 0.5, 0.6, 0.3, 0.0, 0.0, radius=0.13, stamp=0.05)
    assert abs(share * first.v) > 0.05          # far enough from rest to count as lost
    following = AgentCore(CONFIG)
    following.step(RobotState(0, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0), [])
    lost = AgentCore(CONFIG)
    lost.step(RobotState(0, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0), [])
    fresh = AgentCore(CONFIG).step(stopped, [])
    restarted = lost.step(stopped, [])
    assert (restarted.tau_right, restarted.tau_left) == (fresh.tau_right, fresh.tau_left)
    ramped = following.step(tracked, [])
    fresh_tracked = AgentCore(CONFIG).step(tracked, [])
    assert (ramped.tau_right, ramped.tau_left) != (fresh_tracked.tau_right,
                                                   fresh_tracked.tau_left)

