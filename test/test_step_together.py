"""A container's agents step together (agent_core.step_together): each exactly as alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coverage_agents.core.agent_core import AgentCore, admissible, step_together
from coverage_agents.core.config import agent_config
from coverage_agents.core.neighbours import PHANTOM_BASE
from coverage_agents.core.state import RobotState

BIMODAL = {'density_weights': [1.0, 1.0], 'density_means': [1 / 3, 1 / 3, 5 / 3, 5 / 3],
           'density_sigmas': [0.18, 0.18], 'radius': 0.08}


def team(seed, n):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.1, 1.9, (n, 2))
    return [RobotState(i, float(x), float(y), float(rng.uniform(-3, 3)),
                       float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-1, 1)), 0.08, 1.0)
            for i, (x, y) in enumerate(pts)]


def same(a, b):
    """Two step results alike in everything but the wall-clock compute time."""
    return dataclasses.replace(a, compute_time=0.0) == dataclasses.replace(b, compute_time=0.0)


@pytest.mark.parametrize('extra', [{}, {'avoidance': 'potential'}, {'avoidance': 'barrier'},
                                   {'command_interface': 'velocity'},
                                   {'integration_method': 'grid'}])
def test_steps_together_are_bit_for_bit_the_steps_alone(extra):
    states = team(3, 12)
    config = agent_config({**BIMODAL, **extra})
    alone = [AgentCore(config) for _ in states]
    together = [AgentCore(config) for _ in states]
    for tick in range(3):   # the cores' memory (finite differences) too
        now = 1.0 + 0.05 * tick
        states = [dataclasses.replace(s, stamp=now) for s in states]
        one = [core.step(s, states, now, 0.05) for core, s in zip(alone, states)]
        many = step_together([(core, s, states, now, 0.05)
                              for core, s in zip(together, states)])
        assert len(many) == len(one)
        assert all(same(a, b) for a, b in zip(one, many))
        assert any(r.moments.mass > 0 for r in many)


def test_a_robot_that_cannot_step_brakes_alone_and_the_others_cover():
    states = team(4, 6)
    config = agent_config(BIMODAL)
    absurd = dataclasses.replace(states[2], x=1e308)
    jobs = [(AgentCore(config), absurd if i == 2 else s, states, 1.0, 0.05)
            for i, s in enumerate(states)]
    results = step_together(jobs)
    assert 'own state' in results[2].braking
    assert results[2].command.v == 0.0 and results[2].command.w == 0.0
    for i, r in enumerate(results):
        if i != 2:
            assert r.braking == ''
            assert same(r, AgentCore(config).step(states[i], states, 1.0, 0.05))


def test_robots_sharing_one_list_of_states_share_its_checks_and_each_is_as_alone():
    # One list (a container's table, the reference's team): old states to predict, a stale
    # one, one no robot can have; cores whose staleness and range differ must not share.
    states = team(5, 10)
    states[1] = dataclasses.replace(states[1], stamp=0.9)        # 0.1 s old: predicted
    states[4] = dataclasses.replace(states[4], stamp=-5.0)       # stale for everyone
    states[7] = dataclasses.replace(states[7], v=1e6)            # absurd
    configs = [agent_config({**BIMODAL, **extra}) for extra in (
        {}, {'staleness': 0.05}, {'comm_range': 0.6}, {'avoidance': 'potential'})]
    jobs = [(AgentCore(configs[i % len(configs)]), s, states, 1.0, 0.05)
            for i, s in enumerate(states) if i != 7]
    alone = [AgentCore(core.config).step(own, list(others), now, dt)
             for core, own, others, now, dt in jobs]
    together = step_together(jobs)
    assert all(same(a, b) for a, b in zip(alone, together))
    assert len({r.neighbour_count for r in together}) > 1   # ranges told apart
    assert together[0].neighbour_count == 8   # 9 others but the absurd one (stale: obstacle)


def test_a_stale_state_is_an_obstacle_covering_its_last_position_and_the_predicted_one():
    config = agent_config(BIMODAL)
    moving = RobotState(3, 1.0, 1.0, 0.0, v=0.2, w=0.0, radius=0.13, stamp=0.0)
    fresh = RobotState(4, 1.5, 0.5, 1.0, v=0.1, radius=0.13, stamp=0.9)
    phantom = RobotState(PHANTOM_BASE + 5, 0.5, 0.5, 0.0, radius=0.13, stamp=0.0,
                         obstacle=True)
    kept = admissible(config, [fresh, moving, phantom], 1.0)
    assert [s.robot_id for s in kept] == [3, 4]           # a stale phantom is gone
    silent, ahead = kept[0], kept[1]
    assert ahead == fresh.predicted(1.0) and not ahead.obstacle
    # Last heard at x = 1.0 at 0.2 m/s: predicted at x = 1.1 at the staleness bound (0.5 s).
    assert silent.obstacle and silent.v == 0.0 and silent.w == 0.0 and silent.stamp == 1.0
    assert (silent.x, silent.y) == pytest.approx((1.05, 1.0))
    assert silent.radius == pytest.approx(0.13 + 0.05)
    assert admissible(config, [moving], 100.0)[0].x == pytest.approx(1.05)   # it stays


def test_a_cell_integrated_last_tick_is_not_integrated_again_and_nothing_else_is_reused():
    states = [dataclasses.replace(s, v=0.0, w=0.0) for s in team(6, 8)]   # at rest
    config = agent_config({**BIMODAL, 'avoidance': 'potential'})
    core = AgentCore(config)
    first = core.step(states[0], states, 1.0, 0.05)
    assert core.known_moments(first.cell, core.density) == first.moments
    again = core.step(states[0], states, 1.05, 0.05)        # the swarm at rest: the same cell
    assert again.cell == first.cell and again.moments is first.moments
    moved = [states[0], dataclasses.replace(states[1], x=states[1].x + 1e-9), *states[2:]]
    after = core.step(states[0], moved, 1.1, 0.05)           # one neighbour moved a nanometre
    fresh = AgentCore(config).step(states[0], moved, 1.1, 0.05)
    assert after.cell != first.cell and after.moments is not first.moments
    assert after.moments == fresh.moments
    assert core.known_moments(first.cell, core.density) is None
